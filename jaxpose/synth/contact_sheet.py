"""Contact sheets: the views of one instant side by side, labelled (for docs and eyeballing)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from jaxpose.io.atomic import write_image
from jaxpose.io.session import load_session


def contact_sheet(images: list[np.ndarray], labels: list[str], columns: int = 3) -> np.ndarray:
    """Tile equally sized BGR images in rows of ``columns``, each with its label."""
    h, w = images[0].shape[:2]
    rows = (len(images) + columns - 1) // columns
    sheet = np.full((rows * h, columns * w, 3), 255, np.uint8)
    for i, (img, label) in enumerate(zip(images, labels, strict=True)):
        r, c = divmod(i, columns)
        tile = img.copy() if img.ndim == 3 else cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        cv2.putText(
            tile, label, (10, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2, cv2.LINE_AA
        )
        sheet[r * h : (r + 1) * h, c * w : (c + 1) * w] = tile
    return sheet


def write_session_sheets(
    session_dir: str | Path,
    frame_png: str | Path,
    board_png: str | Path,
    frame: int = 0,
    instant: int | None = None,
) -> tuple[Path, Path]:
    """Contact sheets of one video frame and one board instant of a session (all cameras).

    ``instant`` None picks the instant whose board the most cameras show in full.
    """
    session_dir = Path(session_dir)
    s = load_session(session_dir)
    frames, labels = [], []
    for cam in s.cameras:
        frames.append(cv2.imread(str(session_dir / "videos" / cam / f"{frame:06d}.png")))
        labels.append(f"{cam}  frame {frame}")
    if instant is None:
        boards = np.load(session_dir / "truth" / "boards.npz")
        full = boards["corners_in_view"].all(axis=2) & (np.abs(boards["facing_cosine"]) > 0.4)
        instant = int(np.argmax(full.sum(axis=0)))
    names = [p.name for p in s.calibration_images(s.cameras[0])]
    name = names[instant]
    boards_img = [cv2.imread(str(session_dir / "calibration" / cam / name)) for cam in s.cameras]
    out_f = write_image(frame_png, contact_sheet(frames, labels))
    out_b = write_image(board_png, contact_sheet(boards_img, [f"{c}  {name}" for c in s.cameras]))
    return out_f, out_b
