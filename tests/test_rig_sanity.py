"""The calibration sanity check: every kind of broken camera is named by `check` and stops
`track` before anything is fitted; real rigs (the synthetic session's, DANNCE's six cameras,
OpenCV's stereo sample) raise no false alarm."""

from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest
import tomli_w

from jaxpose.calib import sanity
from jaxpose.check import blocking, check_session
from jaxpose.check.rig_sanity import detection_findings
from jaxpose.config import read_toml
from jaxpose.errors import JaxposeError
from jaxpose.geometry.camera import make_camera
from jaxpose.io.init_file import read_init
from jaxpose.io.rigfile import read_rig
from jaxpose.io.session import load_session
from jaxpose.synth.writer import write_synthetic_session

KEYPOINTS_ONLY = {"output": {"videos": False, "boards": False, "init": False, "keypoints": True}}


@pytest.fixture(scope="module")
def kp_session(tmp_path_factory):
    """A 12-frame keypoints-only synthetic session (6 cameras, calibration.toml = the truth)."""
    root = tmp_path_factory.mktemp("rigsanity") / "session"
    return write_synthetic_session(root, frames=12, seed=3, overrides=KEYPOINTS_ONLY)


def _broken(kp_session, tmp_path, edit):
    """A copy of the keypoints session whose calibration.toml tables ``edit`` changed."""
    root = tmp_path / "session"
    shutil.copytree(kp_session, root, ignore=shutil.ignore_patterns("runs"))
    path = root / "calibration.toml"
    tables = read_toml(path)
    edit(tables)
    path.write_text(tomli_w.dumps(tables))
    return root


def _rig_errors(root):
    return [p for p in blocking(check_session(root)) if p.area == "rig"]


def _rotate(table, degrees, axis=(0.0, 1.0, 0.0)):
    """Turn a camera about its own axis (its centre stays)."""
    R = cv2.Rodrigues(np.asarray(table["rotation"], float))[0]
    turn = cv2.Rodrigues(np.radians(degrees) * np.asarray(axis))[0]
    table["rotation"] = cv2.Rodrigues(turn @ R)[0].ravel().tolist()
    table["translation"] = (turn @ np.asarray(table["translation"], float)).tolist()


def _fold(tables):
    tables["cam_1"]["distortions"] = [-5.0, 0.0, 0.0, 0.0, 0.0]


def _focal(value):
    def edit(tables):
        tables["cam_2"]["matrix"][0][0] = value
        tables["cam_2"]["matrix"][1][1] = value

    return edit


def _centre_outside(tables):
    tables["cam_4"]["matrix"][0][2] = 2000.0


def _same_pose(tables):
    for key in ("rotation", "translation"):
        tables["cam_2"][key] = list(tables["cam_1"][key])


def _turned(tables):
    _rotate(tables["cam_3"], 20.0)


BREAKAGES = {
    "k1 folds": (_fold, "cam1", "folds back"),
    "focal 1 px": (_focal(1.0), "cam2", "implausible focal length"),
    "focal 1e6 px": (_focal(1e6), "cam2", "focal length"),
    "centre outside": (_centre_outside, "cam4", "principal point"),
    "same pose": (_same_pose, "cam1+cam2", "same pose"),
    "rotated 20 deg": (_turned, "cam3", "from where the other cameras place them"),
}


def test_the_intact_session_raises_no_alarm(kp_session):
    problems = check_session(kp_session)
    assert [p for p in problems if p.area == "rig"] == []
    rig, _ = read_rig(kp_session / "calibration.toml")
    assert sanity.rig_findings(rig) == []


@pytest.mark.parametrize("kind", list(BREAKAGES))
def test_check_names_the_broken_camera(kp_session, tmp_path, kind):
    """Each of these passed `check` as OK before: the camera is now named, as an error."""
    edit, camera, words = BREAKAGES[kind]
    root = _broken(kp_session, tmp_path, edit)
    bad = _rig_errors(root)
    assert [p.key for p in bad] == [camera], [str(p) for p in bad]
    assert words in bad[0].message and bad[0].file.name == "calibration.toml"


@pytest.mark.parametrize("kind", ["k1 folds", "same pose", "rotated 20 deg"])
def test_track_stops_naming_the_camera_before_fitting(kp_session, tmp_path, monkeypatch, kind):
    from jaxpose.track import adapters
    from jaxpose.track.pipeline import track_session

    edit, camera, words = BREAKAGES[kind]
    root = _broken(kp_session, tmp_path, edit)

    def fitted(*args, **kwargs):
        raise AssertionError("the model was built from a broken rig")

    monkeypatch.setattr(adapters, "load_model", fitted)
    with pytest.raises(JaxposeError) as e:
        track_session(root, progress=False)
    assert e.value.key == camera and words in str(e.value)
    assert e.value.file.name == "calibration.toml"
    assert not (root / "runs" / "default" / "poses.npz").exists()


def test_the_cli_check_fails_naming_the_camera(kp_session, tmp_path):
    from typer.testing import CliRunner

    from jaxpose.cli import app

    root = _broken(kp_session, tmp_path, _turned)
    result = CliRunner().invoke(app, ["check", str(root)])
    assert result.exit_code == 2
    assert "[cam3]" in " ".join(result.output.split())


def test_size_zero_is_a_calibration_problem(kp_session, tmp_path):
    """`size = [0, 0]` was reported as keypoints lying far outside a 0x0 image."""

    def zero(tables):
        tables["cam_0"]["size"] = [0, 0]

    root = _broken(kp_session, tmp_path, zero)
    bad = blocking(check_session(root))
    assert [(p.area, p.file.name, p.key) for p in bad] == [
        ("rig", "calibration.toml", "cam_0.size")
    ], [str(p) for p in bad]
    assert sanity.intrinsics_findings("c", np.eye(3), (0, 0))[0].kind == "size"


def test_a_rotation_matrix_is_read_and_a_non_rotation_refused(kp_session, tmp_path):
    rig, _ = read_rig(kp_session / "calibration.toml")

    def as_matrix(tables):
        for key in ("cam_0", "cam_1"):
            R = cv2.Rodrigues(np.asarray(tables[key]["rotation"], float))[0]
            tables[key]["rotation"] = R.tolist()
        tables["cam_1"]["rotation"][0] = [2 * v for v in tables["cam_1"]["rotation"][0]]

    root = _broken(kp_session, tmp_path, as_matrix)
    bad = blocking(check_session(root))
    assert [p.key for p in bad] == ["cam_1.rotation"] and "not a rotation" in bad[0].message
    tables = read_toml(root / "calibration.toml")
    tables["cam_1"]["rotation"] = [float(v) for v in np.asarray(rig.rvec)[1]]
    (root / "calibration.toml").write_text(tomli_w.dumps(tables))
    back, _ = read_rig(root / "calibration.toml")
    np.testing.assert_allclose(np.asarray(back.rvec), np.asarray(rig.rvec), atol=1e-12)


def test_the_radial_fold_is_where_the_polynomial_turns():
    """k1 < 0 alone: d/dr r (1 + k1 r^2) = 0 at r = 1 / sqrt(-3 k1), reached at 2/3 of it."""
    for k1 in (-0.3, -1.0, -5.0):
        reach, r_fold = sanity.radial_reach(np.array([k1, 0, 0, 0, 0.0]), needed=10.0)
        r = 1 / np.sqrt(-3 * k1)
        assert abs(r_fold - r) < 1e-3 * r and abs(reach - 2 * r / 3) < 1e-3 * r
    assert sanity.radial_reach(np.array([0.2, 0.1, 0, 0, 0.0]), needed=2.0)[0] == np.inf


def test_an_absurd_tangential_term_is_caught_by_the_round_trip():
    """No radial fold, but p1 = 0.5 cannot be undistorted over most of the image: the grid's
    round trip (undistort with the core's iterations, distort back) names it."""
    K = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])
    found = sanity.lens_findings("c", K, np.array([0, 0, 0.5, 0, 0.0]), (640, 480))
    assert [(f.kind, f.severity) for f in found] == [("lens", "error")]
    assert "cannot be inverted" in found[0].message
    assert sanity.lens_findings("c", K, np.array([-0.3, 0.1, 1e-3, 1e-3, 0.0]), (640, 480)) == []


def _dannce_rig(shared_data):
    """DANNCE's six calibrated cameras converted as its README says (skew dropped)."""
    from jaxpose.io.dannce import read_dannce_labels

    labels = read_dannce_labels(shared_data / "dannce-mouse" / "label3d_dannce.mat")
    pixels = np.moveaxis(labels.points_2d, 1, 0).reshape(len(labels.cameras), -1, 2)
    return labels.rig((1152, 1024), skew=False), pixels


def test_the_dannce_rig_raises_no_alarm_and_a_turned_camera_is_named(shared_data):
    rig, pixels = _dannce_rig(shared_data)
    noisy = pixels + np.random.default_rng(0).normal(size=pixels.shape) * 3.0
    assert sanity.rig_findings(rig) == []
    found, result = sanity.reprojection_findings(rig, noisy)
    assert found == [] and np.all(result.others < 10.0)
    R = cv2.Rodrigues(np.asarray(rig.rvec[2], float))[0]
    turn = cv2.Rodrigues(np.radians(20.0) * np.array([0.0, 1.0, 0.0]))[0]
    rvec = np.asarray(rig.rvec, float).copy()
    rvec[2] = cv2.Rodrigues(turn @ R)[0].ravel()
    tvec = np.asarray(rig.tvec, float).copy()
    tvec[2] = turn @ tvec[2]
    turned = make_camera(
        rvec, tvec, rig.focal, rig.center, rig.dist, names=rig.names, sizes=rig.sizes
    )
    found, result = sanity.reprojection_findings(turned, noisy)
    assert [f.camera for f in found] == ["Camera3"]
    others = np.delete(result.others, 2)
    assert result.others[2] > 5 * others.max()


def test_opencv_sample_lenses_are_not_errors(shared_data):
    """OpenCV's own results on its stereo sample: the 5-term left lens is clean; the stereo
    sample's 2-term lenses fold only in the image's corners (an advice, not an error)."""
    ref = shared_data / "opencv-stereo" / "reference"
    fs = cv2.FileStorage(str(ref / "left_intrinsics.yml"), cv2.FILE_STORAGE_READ)
    K, dist = fs.getNode("camera_matrix").mat(), fs.getNode("distortion_coefficients").mat()
    assert sanity.intrinsics_findings("left", K, (640, 480)) == []
    assert sanity.lens_findings("left", K, dist.ravel(), (640, 480)) == []
    fs = cv2.FileStorage(str(ref / "intrinsics.yml"), cv2.FILE_STORAGE_READ)
    for i in ("1", "2"):
        K, dist = fs.getNode("M" + i).mat(), fs.getNode("D" + i).mat().ravel()
        found = sanity.lens_findings(i, K, dist, (640, 480))
        assert sanity.intrinsics_findings(i, K, (640, 480)) == []
        assert [f.severity for f in found] == ["advice"]


def test_the_synthetic_session_rig_and_clicks_raise_no_alarm(synth_session):
    rig, _ = read_rig(synth_session / "truth" / "calibration.toml")
    session = load_session(synth_session)
    clicks = read_init(session.init_toml, session)
    assert sanity.rig_findings(rig) == []
    assert detection_findings(rig, None, clicks) == []


def test_two_cameras_disagreeing_are_both_named():
    """With two cameras nothing tells which is wrong: both are named. (The turn is a tilt
    about the camera's own centre: a turn along the epipolar lines no two views can see.)"""
    rng = np.random.default_rng(1)
    world = rng.normal(size=(40, 3)) * 50
    rvec = np.array([[0.0, 0.3, 0.0], [0.0, -0.3, 0.0]])
    tvec = np.array([[-150.0, 0.0, 600.0], [150.0, 0.0, 600.0]])
    common = dict(names=("a", "b"), sizes=((640, 480),) * 2)
    intrinsics = ([[800.0, 800.0]] * 2, [[320.0, 240.0]] * 2)
    pixels = np.stack(
        [
            cv2.projectPoints(world, r, t, _k(), None)[0][:, 0]
            for r, t in zip(rvec, tvec, strict=True)
        ]
    )
    rig = make_camera(rvec, tvec, *intrinsics, **common)
    assert sanity.reprojection_findings(rig, pixels)[0] == []
    table = {"rotation": rvec[0].tolist(), "translation": tvec[0].tolist()}
    _rotate(table, 20.0, axis=(1.0, 0.0, 0.0))
    turned = make_camera(
        [table["rotation"], rvec[1]], [table["translation"], tvec[1]], *intrinsics, **common
    )
    found, result = sanity.reprojection_findings(turned, pixels)
    assert [f.camera for f in found] == ["a+b"] and np.all(result.all_views > 50)


def _k():
    return np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])
