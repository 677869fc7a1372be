"""What to tell a user whose ChArUco board is found nowhere: the dictionary its markers are
from, the other ChArUco pattern, or its size (``inner_corners`` = squares - 1)."""

from __future__ import annotations

import dataclasses

from jaxpose.calib.detect import Detections
from jaxpose.errors import JaxposeError
from jaxpose.io.session import Session


def diagnose_charuco(det: Detections, session: Session, board_txt: str) -> None:
    """No ChArUco board anywhere: raise the advice that names what is wrong, where a few
    images show it; return where they do not (the caller's generic message follows).

    The markers' dictionary is named only where ``[board] dictionary`` cannot hold them: a
    family's smaller dictionaries are the first markers of its larger ones, so the 44 markers
    of an 8x11 DICT_4X4_1000 board are DICT_4X4_50's too, and that board's dictionary is right.
    """
    import cv2

    from jaxpose.calib.detect import detect_charuco, guess_dictionary, holds_markers_of

    spec = session.board
    files = [s for cam in det.sources for s in cam if s and "#" not in s]
    files = files[:: max(1, len(files) // 3)][:3]  # a few images spread over the cameras
    images = [g for g in (cv2.imread(f, cv2.IMREAD_GRAYSCALE) for f in files) if g is not None]
    guess = guess_dictionary(images)
    if guess is None:
        return
    if not holds_markers_of(spec.dictionary, guess[0]):
        raise JaxposeError(
            f"no {board_txt} with {spec.dictionary} markers was found in the calibration "
            f"images, but {guess[0]} markers are there ({guess[1]} in one image).",
            file=session.toml_path,
            key="board.dictionary",
            fix=f'Set [board] dictionary = "{guess[0]}" in session.toml.',
        )
    other = dataclasses.replace(spec, legacy_pattern=not spec.legacy_pattern)
    if any(detect_charuco(g, other, 6) is not None for g in images):
        raise JaxposeError(
            f"no {board_txt} was found, but the board of the other ChArUco pattern is "
            f"(legacy_pattern = {str(other.legacy_pattern).lower()}: boards printed by OpenCV "
            "before 4.6 and by anipose start with a white square).",
            file=session.toml_path,
            key="board.legacy_pattern",
            fix=f"Set [board] legacy_pattern = {str(other.legacy_pattern).lower()} in "
            "session.toml.",
        )
    cols, rows = spec.inner_corners
    raise JaxposeError(
        f"no {board_txt} was found, though the board's {spec.dictionary} markers are there "
        f"({guess[1]} in one image): the dictionary is right, so the board's size is not.",
        file=session.toml_path,
        key="board.inner_corners",
        fix="inner_corners counts the corners between squares, squares - 1 across and down "
        f"(anipose's board_size and sleap-anipose's board_width/height count squares): if "
        f"the board has {cols}x{rows} squares, set inner_corners = [{cols - 1}, {rows - 1}].",
    )
