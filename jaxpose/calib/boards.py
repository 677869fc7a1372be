"""Calibration boards: corner positions in the board frame and OpenCV board objects."""

from __future__ import annotations

import numpy as np

from jaxpose.errors import JaxposeError
from jaxpose.io.session import BoardSpec


def chessboard_points(inner_corners: tuple[int, int], square_mm: float) -> np.ndarray:
    """Inner corners in the board frame (mm, z = 0), in OpenCV's row-major detection order."""
    cols, rows = inner_corners
    jj, ii = np.mgrid[0:rows, 0:cols]
    pts = np.stack([ii.ravel(), jj.ravel(), np.zeros(cols * rows)], axis=1)
    return pts * float(square_mm)


def charuco_board(spec: BoardSpec):
    """The ``cv2.aruco.CharucoBoard`` of a spec (``inner_corners`` = squares - 1)."""
    import cv2

    name = spec.dictionary
    if not hasattr(cv2.aruco, name):
        raise JaxposeError(
            f"unknown ArUco dictionary '{name}'.",
            key="board.dictionary",
            fix="Use an OpenCV name such as DICT_4X4_50.",
        )
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
    cols, rows = spec.inner_corners
    return cv2.aruco.CharucoBoard(
        (cols + 1, rows + 1), float(spec.square_mm), float(spec.marker_mm), dictionary
    )


def board_points(spec: BoardSpec) -> np.ndarray:
    """Corner positions (mm) of a board spec, indexed like the detections."""
    if spec.kind == "charuco":
        # ChArUco corner ids run row-major over the inner corners, like a chessboard's
        pts = np.asarray(charuco_board(spec).getChessboardCorners(), dtype=float).reshape(-1, 3)
        return pts
    return chessboard_points(spec.inner_corners, spec.square_mm)
