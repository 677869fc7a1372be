"""The advice of a ChArUco board found nowhere: a right dictionary is never called wrong (a
board's squares given as its inner corners is named as such; a wrong dictionary's advice is
tested in test_calib_edges)."""

from __future__ import annotations

import types

import cv2
import pytest

from jaxpose.calib.board_advice import diagnose_charuco
from jaxpose.calib.boards import charuco_board
from jaxpose.calib.detect import holds_markers_of
from jaxpose.errors import JaxposeError
from jaxpose.io.session import BoardSpec, parse_session

BOARD = {"kind": "charuco", "square_mm": 20.0, "marker_mm": 15.0}


@pytest.fixture(scope="module")
def images(tmp_path_factory):
    """Two images of a 6x5-square DICT_4X4_1000 board (its 15 markers: ids 0-14)."""
    folder = tmp_path_factory.mktemp("board")
    spec = BoardSpec(inner_corners=(5, 4), dictionary="DICT_4X4_1000", **BOARD)
    image = charuco_board(spec).generateImage((700, 600), marginSize=40)
    paths = [folder / f"{k}.png" for k in range(2)]
    for p in paths:
        cv2.imwrite(str(p), image)
    return types.SimpleNamespace(sources=[[str(p) for p in paths]])


def _advice(images, tmp_path, **board):
    session = parse_session(
        {"recording": {"cameras": ["a"]}, "board": {**BOARD, **board}}, tmp_path
    )
    with pytest.raises(JaxposeError) as e:
        diagnose_charuco(images, session, "charuco board")
    return e.value


def test_squares_given_as_inner_corners_are_named_not_the_dictionary(images, tmp_path):
    err = _advice(images, tmp_path, inner_corners=[6, 5], dictionary="DICT_4X4_1000")
    assert err.key == "board.inner_corners"
    assert "inner_corners = [5, 4]" in err.fix and "DICT_4X4_50" not in err.message


def test_a_family_holds_its_smaller_dictionaries_markers():
    assert holds_markers_of("DICT_4X4_1000", "DICT_4X4_50")
    assert not holds_markers_of("DICT_4X4_50", "DICT_4X4_100")
    assert not holds_markers_of("DICT_5X5_1000", "DICT_4X4_50")
    assert holds_markers_of("DICT_ARUCO_ORIGINAL", "DICT_ARUCO_ORIGINAL")
