"""Calibration boards: corner positions in the board frame and OpenCV board objects."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxpose.errors import JaxposeError
from jaxpose.io.session import BoardSpec, chessboard_points


def aruco_dictionaries() -> tuple[str, ...]:
    """The names of OpenCV's predefined ArUco dictionaries (``DICT_4X4_50`` ...)."""
    import cv2

    names = (n for n in dir(cv2.aruco) if n.startswith("DICT_"))
    return tuple(sorted(n for n in names if isinstance(getattr(cv2.aruco, n), int)))


def dictionary_size(name: str) -> int:
    """How many markers an ArUco dictionary holds."""
    import cv2

    return int(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name)).bytesList.shape[0])


def n_markers(spec: BoardSpec) -> int:
    """Markers printed on a ChArUco board (in the white squares: half of them, rounded down)."""
    cols, rows = spec.inner_corners
    return (cols + 1) * (rows + 1) // 2


def validate_board(spec: BoardSpec, file: str | Path | None = None) -> BoardSpec:
    """The checks of ``[board]`` that need OpenCV; `jaxpose check` and `calibrate` share them.

    Raises:
        JaxposeError: an unknown dictionary, a marker not smaller than its square, or more
            markers than the dictionary holds.
    """
    if spec.kind != "charuco":
        return spec
    names = aruco_dictionaries()
    if spec.dictionary not in names:
        raise JaxposeError(
            f"unknown ArUco dictionary '{spec.dictionary}'.",
            file=file,
            key="board.dictionary",
            fix=f"Use one of OpenCV's: {', '.join(names)}.",
        )
    if spec.marker_mm is None or not 0 < spec.marker_mm < spec.square_mm:
        raise JaxposeError(
            f"marker_mm = {spec.marker_mm} must be positive and smaller than square_mm = "
            f"{spec.square_mm} (a ChArUco marker sits inside a white square).",
            file=file,
            key="board.marker_mm",
            fix="Measure the printed marker's black outline and the square's side; "
            "maybe the two are swapped.",
        )
    need, have = n_markers(spec), dictionary_size(spec.dictionary)
    if need > have:
        cols, rows = spec.inner_corners
        raise JaxposeError(
            f"a board of {cols + 1}x{rows + 1} squares carries {need} markers but "
            f"{spec.dictionary} holds only {have}.",
            file=file,
            key="board",
            fix="Check inner_corners (squares minus one) and the dictionary the board was "
            "printed from.",
        )
    return spec


def charuco_board(spec: BoardSpec):
    """The ``cv2.aruco.CharucoBoard`` of a spec (``inner_corners`` = squares - 1)."""
    import cv2

    validate_board(spec)
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, spec.dictionary))
    cols, rows = spec.inner_corners
    board = cv2.aruco.CharucoBoard(
        (cols + 1, rows + 1), float(spec.square_mm), float(spec.marker_mm), dictionary
    )
    board.setLegacyPattern(bool(spec.legacy_pattern))
    return board


def board_points(spec: BoardSpec) -> np.ndarray:
    """Corner positions (mm) of a board spec, indexed like the detections."""
    if spec.kind == "charuco":
        # ChArUco corner ids run row-major over the inner corners, like a chessboard's
        pts = np.asarray(charuco_board(spec).getChessboardCorners(), dtype=float).reshape(-1, 3)
        return pts
    return chessboard_points(spec.inner_corners, spec.square_mm)
