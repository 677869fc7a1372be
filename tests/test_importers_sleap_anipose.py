"""`jaxpose import sleap-anipose`: a session of camera folders (.slp, board images named per
camera, a .MOV board video, board.toml in squares, calibration.toml) as a jaxpose session."""

from __future__ import annotations

import numpy as np
import pytest
import tomli_w
from lab_layouts import EDGES, NODES, toy_points, toy_rig, write_png, write_slp, write_video

from jaxpose.errors import JaxposeError
from jaxpose.importers import import_session
from jaxpose.io.rigfile import write_rig

BOARD = {
    "board_width": 5,
    "board_height": 4,
    "square_length": 24.0,
    "marker_length": 18.0,
    "marker_bits": 4,
    "dict_size": 50,
}


def _layout(root, video_only=("side",)):
    rig = toy_rig()
    points = toy_points(rig)
    root.mkdir()
    (root / "board.toml").write_text(tomli_w.dumps(BOARD))
    write_rig(root / "calibration.toml", rig)
    for c, cam in enumerate(rig.names):
        view = root / cam
        (view / "calibration_images").mkdir(parents=True)
        write_slp(view / f"{cam}_tracks.slp", points[:, c])
        write_video(view / "calibration_images" / f"{root.name}-{cam}-calibration.MOV")
        if cam not in video_only:
            for k in range(3):
                write_png(view / "calibration_images" / f"{cam}-02242022-{k}.png")
    return root


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    base = tmp_path_factory.mktemp("slap")
    src = _layout(base / "session_0")
    dest = base / "jp"
    return src, dest, import_session("sleap-anipose", src, dest)


def test_the_imported_session_passes_check_with_the_files_skeleton(imported):
    from jaxpose.check import blocking, check_session
    from jaxpose.io.session import load_session
    from jaxpose.io.skeleton_files import session_skeleton

    _, dest, _ = imported
    problems = check_session(dest)
    assert blocking(problems) == [], [str(p) for p in problems]
    session = load_session(dest)
    assert session.cameras == ("back", "mid", "side")  # calibration.toml's order
    skeleton = session_skeleton(session)
    assert skeleton.nodes == NODES and set(skeleton.edges) == set(EDGES)


def test_squares_become_inner_corners_and_the_dictionary_is_named(imported):
    from jaxpose.io.session import load_session

    _, dest, notes = imported
    board = load_session(dest).board
    assert board.kind == "charuco" and board.inner_corners == (4, 3)  # 5 x 4 squares
    assert board.dictionary == "DICT_4X4_50" and board.marker_mm == 18.0
    assert any("5x4 squares = inner_corners [4, 3]" in n for n in notes)


def test_board_images_are_named_by_instant_and_a_mov_is_found(imported):
    from jaxpose.io.session import load_session

    src, dest, notes = imported
    session = load_session(dest)
    names = [p.name for p in session.calibration_images("back")]
    assert names == ["02242022-0.png", "02242022-1.png", "02242022-2.png"]
    assert [p.name for p in session.calibration_images("mid")] == names  # one instant, one name
    assert session.calibration_video("back") is None  # its images are used
    assert session.calibration_video("side").name == "side.mov"  # .MOV, read as a video
    assert (dest / "keypoints" / "mid.slp").read_bytes() == (
        src / "mid" / "mid_tracks.slp"
    ).read_bytes()
    assert any("3 instants seen by 2+ cameras" in n for n in notes)


def test_older_board_keys_and_a_chessboard(tmp_path):
    from jaxpose.importers.boards import sleap_anipose_board

    old = {"board_x": 8, "board_y": 11, "square_length": 24.0, "marker_length": 18.75}
    table = sleap_anipose_board({**old, "marker_bits": 4, "dict_size": 1000}, tmp_path)
    assert table["inner_corners"] == [7, 10] and table["dictionary"] == "DICT_4X4_1000"
    checker = sleap_anipose_board({"board_x": 8, "board_y": 11, "square_length": 24.0}, tmp_path)
    assert checker == {"kind": "chessboard", "inner_corners": [7, 10], "square_mm": 24.0}
    with pytest.raises(JaxposeError, match="name no ArUco dictionary"):
        sleap_anipose_board({**old, "marker_bits": 3, "dict_size": 50}, tmp_path / "b.toml")


def test_odd_layouts_are_refused_naming_the_file(tmp_path):
    src = _layout(tmp_path / "s")
    write_slp(src / "mid" / "second.slp", np.zeros((2, 4, 2)))
    with pytest.raises(JaxposeError, match="several pose files") as e:
        import_session("sleap-anipose", src, tmp_path / "a")
    assert e.value.file == src / "mid"
    (src / "mid" / "second.slp").unlink()
    write_rig(src / "calibration.toml", toy_rig(("back", "mid", "top")))
    with pytest.raises(JaxposeError, match="the source has files of") as e:
        import_session("sleap-anipose", src, tmp_path / "b")
    assert e.value.file == src / "calibration.toml"
    (src / "calibration.toml").unlink()
    bad = {**BOARD, "board_width": 30, "board_height": 30}  # 450 markers, DICT_4X4_50 holds 50
    (src / "board.toml").write_text(tomli_w.dumps(bad))
    with pytest.raises(JaxposeError, match="holds only 50") as e:
        import_session("sleap-anipose", src, tmp_path / "c")
    assert e.value.file == src / "board.toml"
    assert not any((tmp_path / n).exists() for n in "abc")


def test_a_view_with_an_analysis_file_only(tmp_path):
    from jaxpose.importers.sleap_files import write_analysis_h5
    from jaxpose.io.keypoints import read_part_table

    src = _layout(tmp_path / "s")
    (src / "side" / "side_tracks.slp").unlink()
    points = toy_points(toy_rig())[:, 2]
    write_analysis_h5(src / "side" / "side.proofread.analysis.h5", points, NODES, EDGES)
    import_session("sleap-anipose", src, tmp_path / "jp")
    got = read_part_table(tmp_path / "jp" / "keypoints" / "side.analysis.h5").values[..., :2]
    np.testing.assert_allclose(got, points)
