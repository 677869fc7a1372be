"""`jaxpose import anipose`: a session of an anipose project (config.toml above it, pose-2d/
DeepLabCut .h5 per camera and trial, calibration/ videos and calibration.toml), the camera
parsed from file names by the project's cam_regex."""

from __future__ import annotations

import numpy as np
import pytest
import tomli_w
from lab_layouts import EDGES, NODES, toy_points, toy_rig, write_dlc_h5, write_video

from jaxpose.errors import JaxposeError
from jaxpose.importers import import_session
from jaxpose.importers.anipose import DEFAULT_CAM_REGEX, split_name
from jaxpose.io.rigfile import write_rig

CONFIG = {
    "project": "mice",
    "nesting": 1,
    "calibration": {
        "board_type": "charuco",
        "board_size": [5, 4],
        "board_marker_bits": 4,
        "board_marker_dict_number": 50,
        "board_marker_length": 18.0,
        "board_square_side_length": 24.0,
    },
    "labeling": {"scheme": [["nose", "neck", "hip"], ["hip", "tail"]]},
    "triangulation": {"cam_regex": "^cam-([a-z]+)_"},
}


def _project(root, trials=("trial1", "trial2")):
    rig = toy_rig()
    points = toy_points(rig)
    (root / "session1" / "pose-2d").mkdir(parents=True)
    (root / "config.toml").write_text(tomli_w.dumps(CONFIG))
    session = root / "session1"
    write_rig(session / "calibration" / "calibration.toml", rig)
    for c, cam in enumerate(rig.names):
        write_video(session / "calibration" / f"cam-{cam}_board.mp4")
        for k, trial in enumerate(trials):
            write_dlc_h5(session / "pose-2d" / f"cam-{cam}_{trial}.h5", points[:, c] + k)
            write_video(session / "videos-raw" / f"cam-{cam}_{trial}.avi")
    return session


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    base = tmp_path_factory.mktemp("anipose")
    src = _project(base / "project")
    dest = base / "jp"
    return src, dest, import_session("anipose", src, dest, trial="trial2", videos=True)


def test_the_imported_trial_passes_check_with_the_schemes_skeleton(imported):
    from jaxpose.check import blocking, check_session
    from jaxpose.io.session import load_session
    from jaxpose.io.skeleton_files import session_skeleton

    _, dest, _ = imported
    problems = check_session(dest)
    assert blocking(problems) == [], [str(p) for p in problems]
    session = load_session(dest)
    assert session.cameras == ("back", "mid", "side")
    skeleton = session_skeleton(session)
    assert skeleton.nodes == NODES and set(skeleton.edges) == set(EDGES)
    board = session.board
    assert board.kind == "charuco" and board.inner_corners == (4, 3)  # 5 x 4 squares
    assert board.dictionary == "DICT_4X4_50"


def test_the_chosen_trials_files_by_the_cam_regex(imported):
    from jaxpose.io.keypoints import read_part_table
    from jaxpose.io.session import load_session

    src, dest, _ = imported
    session = load_session(dest)
    for cam in session.cameras:
        got = read_part_table(dest / "keypoints" / f"{cam}.h5").values
        want = read_part_table(src / "pose-2d" / f"cam-{cam}_trial2.h5").values
        np.testing.assert_array_equal(got, want)
        assert session.calibration_video(cam).name == f"{cam}.mp4"
        assert session.video_source(cam).name == f"{cam}.avi"
    one = read_part_table(src / "pose-2d" / "cam-mid_trial1.h5").values
    assert not np.allclose(one, read_part_table(dest / "keypoints" / "mid.h5").values)


def test_anipose_names_split_as_anipose_splits_them():
    import re

    default = re.compile(DEFAULT_CAM_REGEX)
    assert split_name("vid-2019-08-07-camA", default) == ("vid-2019-08-07", "A")
    assert split_name("vid-2019-08-07-cam1", default) is None
    assert split_name("cam-back_trial1", re.compile("^cam-([a-z]+)_")) == ("trial1", "back")


def test_several_trials_need_one_named(tmp_path):
    src = _project(tmp_path / "p")
    with pytest.raises(JaxposeError, match="2 trials \\('trial1', 'trial2'\\)") as e:
        import_session("anipose", src, tmp_path / "a")
    assert e.value.key == "--trial"
    with pytest.raises(JaxposeError, match="no trial 'trial3'"):
        import_session("anipose", src, tmp_path / "a", trial="trial3")
    (src / "pose-2d" / "cam-mid_trial1.h5").rename(src / "pose-2d" / "mid-trial1.h5")
    with pytest.raises(JaxposeError, match="finds no camera in the name 'mid-trial1.h5'") as e:
        import_session("anipose", src, tmp_path / "a", trial="trial1")
    assert e.value.key == "triangulation.cam_regex"
    assert not (tmp_path / "a").exists()


def test_a_checkerboards_size_is_inner_corners(tmp_path):
    from jaxpose.importers.boards import anipose_board

    table = {"board_type": "checkerboard", "board_size": [9, 6], "board_square_side_length": 25}
    assert anipose_board(table, tmp_path) == {
        "kind": "chessboard",
        "inner_corners": [9, 6],
        "square_mm": 25.0,
    }
    with pytest.raises(JaxposeError, match="board_type 'aruco'"):
        anipose_board({**table, "board_type": "aruco"}, tmp_path)


def test_without_a_scheme_the_deeplabcut_projects_skeleton_travels(tmp_path):
    import yaml

    from jaxpose.io.session import load_session
    from jaxpose.io.skeleton_files import session_skeleton

    src = _project(tmp_path / "p", trials=("trial1",))
    dlc = tmp_path / "p" / "dlc-model"
    dlc.mkdir()
    (dlc / "config.yaml").write_text(
        yaml.safe_dump({"bodyparts": list(NODES), "skeleton": [list(e) for e in EDGES]})
    )
    config = {k: v for k, v in CONFIG.items() if k != "labeling"} | {"model_folder": "dlc-model"}
    (tmp_path / "p" / "config.toml").write_text(tomli_w.dumps(config))
    notes = import_session("anipose", src, tmp_path / "jp")
    session = load_session(tmp_path / "jp")
    assert session.skeleton is None and (tmp_path / "jp" / "keypoints" / "config.yaml").is_file()
    assert session_skeleton(session).nodes == NODES
    assert any("DeepLabCut project" in n for n in notes)
