"""`calibrate` on fisheye rigs (issue 31): the generator's field rig (four wide lenses metres
apart, scale 20) and small arena (six wide lenses, scale 0.5), corners projected through the
true lenses with the noise of rendered boards; a pinhole rig still gets a pinhole model."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from jaxpose.calib import pipeline
from jaxpose.calib.config import CalibrationConfig, load_calibration_config
from jaxpose.calib.detect import Detections
from jaxpose.calib.lens import FISHEYE, choose_lens_model
from jaxpose.geometry.align import align_rig, rig_centres
from jaxpose.io.session import load_session
from jaxpose.synth.board_corners import board_corners
from jaxpose.synth.config import load_config

REPO = Path(__file__).resolve().parents[1]
NOISE_PX = 0.05  # per coordinate: about the corner error measured on rendered boards
INSTANTS = 24


def _detections(bc) -> Detections:
    return Detections.of_corners(bc.rig.names, bc.corners, bc.rig.sizes, bc.board_points)


def _session(root: Path, bc, square_mm: float):
    root.mkdir()
    (root / "session.toml").write_text(
        f"[recording]\ncameras = {list(bc.rig.names)!r}\n".replace("'", '"')
        + f"[board]\ninner_corners = [9, 6]\nsquare_mm = {square_mm}\n"
    )
    return load_session(root)


@pytest.fixture(scope="module", params=["fisheye_field", "fisheye_arena"])
def calibrated(request, tmp_path_factory):
    """One calibration per rig: the truth, the corners and what `calibrate` made of them."""
    cfg = load_config(REPO / "configs" / "synth" / f"{request.param}.toml")
    cfg = dataclasses.replace(cfg, board=dataclasses.replace(cfg.board, instants=INSTANTS))
    bc = board_corners(cfg, seed=0, noise_px=NOISE_PX)
    mp = pytest.MonkeyPatch()
    mp.setattr(pipeline, "detect_session", lambda session, cfg, **kw: _detections(bc))
    session = _session(
        tmp_path_factory.mktemp(request.param) / "s", bc, cfg.board.square_mm * cfg.scale
    )
    try:
        result = pipeline.calibrate(session, CalibrationConfig(progress=False, report_png=False))
    finally:
        mp.undo()
    return request.param, bc, result


@pytest.mark.slow
def test_the_configs_are_fisheye_rigs_at_two_scales(calibrated):
    name, bc, _ = calibrated
    centres = np.asarray(rig_centres(bc.rig))
    size = np.max(np.linalg.norm(centres[:, None] - centres[None], axis=-1))
    assert np.all(np.asarray(bc.rig.fisheye) == 1.0)
    # the field rig spans metres, the arena a few decimetres
    assert (3000 < size < 8000) if name == "fisheye_field" else (100 < size < 400), size
    # every lens sees 150-180 degrees across its diagonal (412 px from the centre to a
    # corner; the small k1..k4 move that angle by under a degree)
    f = np.asarray(bc.rig.focal)[:, 0]
    assert np.all((2 * 412 / f > np.radians(150)) & (2 * 412 / f < np.radians(180)))


@pytest.mark.slow
def test_every_fisheye_camera_gets_the_fisheye_model(calibrated):
    _, bc, result = calibrated
    assert result.metadata["lens_model"] == dict.fromkeys(bc.rig.names, FISHEYE.name)
    assert result.metadata["lens_model_chosen_by"] == "cross-validation over instants"
    np.testing.assert_array_equal(np.asarray(result.rig.fisheye), 1.0)
    for cam, rms in result.metadata["lens_heldout_rms_px"].items():
        # held out, the fisheye lens is at the noise, and below every pinhole model
        assert rms[FISHEYE.name] < 1.2 * NOISE_PX * np.sqrt(2), (cam, rms)
        assert rms[FISHEYE.name] == min(rms.values()), (cam, rms)


@pytest.mark.slow
def test_camera_centres_hold_to_a_thousandth_of_the_rig(calibrated):
    _, bc, result = calibrated
    a = align_rig(result.rig, bc.rig, with_scale=True, use_orientations=False)
    centres = np.asarray(rig_centres(bc.rig))
    size = np.max(np.linalg.norm(centres[:, None] - centres[None], axis=-1))
    assert a.centre_errors_mm.max() < 1e-3 * size, (a.centre_errors_mm, size)


@pytest.mark.slow
def test_reprojection_rms_is_the_corners_noise(calibrated):
    _, bc, result = calibrated
    # the RMS of the corner error's norm is sqrt(2) x the per-coordinate noise, less the share
    # the unknowns absorb (6 per board, 14 per camera: 2-3% here); a lens model short of the
    # truth leaves more (the best pinhole model: 1.4-6x, the test above)
    noise = NOISE_PX * np.sqrt(2)
    assert 0.9 * noise < result.rms_px < noise, result.rms_px


def test_a_pinhole_rig_still_chooses_a_pinhole_model():
    """The generator's default rig (pinhole lenses with k1 k2 and a little tangential
    distortion, 49-60 degrees across): the fisheye lens is not compared there (too narrow to
    need it), and where it is made a candidate it loses."""
    from jaxpose.calib.lens import DISTORTION_LADDER, FISHEYE_MIN_FOV_DEG, LensModel

    cfg = load_config(None, {"board": {"instants": INSTANTS}})
    bc = board_corners(cfg, seed=0, noise_px=NOISE_PX)
    for c in (0, 2):  # a floor camera and a lateral one
        choice = choose_lens_model(bc.corners[c], bc.board_points, bc.rig.sizes[c])
        assert not choice.model.fisheye, choice.heldout_rms_px
        assert FISHEYE.name not in choice.heldout_rms_px, choice.heldout_rms_px
        models = [LensModel(d) for d in DISTORTION_LADDER] + [FISHEYE]
        forced = choose_lens_model(bc.corners[c], bc.board_points, bc.rig.sizes[c], models=models)
        assert not forced.model.fisheye, forced.heldout_rms_px
        assert forced.heldout_rms_px[FISHEYE.name] > forced.heldout_rms_px[forced.model.name]
    assert FISHEYE_MIN_FOV_DEG > 60  # the widest camera of that rig reads 60 degrees


def test_the_fisheye_rigs_read_wide_enough_to_compare_the_fisheye_lens():
    """Every camera of both synthetic fisheye rigs (160-175 degree lenses) reads at least
    FISHEYE_MIN_FOV_DEG from OpenCV's first estimate, so the fisheye lens is compared."""
    from jaxpose.calib.intrinsics import usable_views, view_points
    from jaxpose.calib.lens import FISHEYE_MIN_FOV_DEG, field_of_view_deg

    for name in ("fisheye_field", "fisheye_arena"):
        cfg = load_config(REPO / "configs" / "synth" / f"{name}.toml", {"board": {"instants": 30}})
        bc = board_corners(cfg, seed=0, noise_px=NOISE_PX)
        for c in range(len(bc.rig.names)):
            obj, img = view_points(bc.corners[c], bc.board_points, usable_views(bc.corners[c], 20))
            fov = field_of_view_deg(obj, img, bc.rig.sizes[c])
            assert fov >= FISHEYE_MIN_FOV_DEG + 5, (name, c, fov)


def test_a_config_forces_the_fisheye_lens(tmp_path):
    p = tmp_path / "exp.toml"
    p.write_text("[calibration]\nfisheye = true\n")
    cfg = load_calibration_config(p)
    assert cfg.lens_model == "config" and cfg.fisheye
    free = pipeline.free_mask(2, 0, cfg, [cfg, CalibrationConfig(distortion=("k1",))])
    # the fisheye camera frees k1..k4 and holds the unused fifth entry; the pinhole one k1
    np.testing.assert_array_equal(free[:, 10:], [[1, 1, 1, 1, 0], [1, 0, 0, 0, 0]])


def test_the_opencv_fisheye_wrappers_agree_with_the_camera_core():
    """``fisheye_cv``'s projection equals the core's for a fisheye camera, and a view's pose
    from noise-free corners is the true one (the pixel refinement after
    ``cv2.fisheye.solvePnP``)."""
    import jax.numpy as jnp

    from jaxpose.calib import fisheye_cv
    from jaxpose.calib.boards import chessboard_points
    from jaxpose.geometry import make_camera, project

    k = np.array([[280.0, 0.0, 331.0], [0.0, 281.0, 245.0], [0.0, 0.0, 1.0]])
    dist = np.array([0.02, -0.006, 0.002, -0.0005, 0.0])
    rvec, tvec = np.array([0.3, -0.5, 0.2]), np.array([-60.0, 20.0, 300.0])
    obj = chessboard_points((9, 6), 25.0)
    cam = make_camera(rvec, tvec, k[[0, 1], [0, 1]], k[:2, 2], dist, fisheye=True)
    core = np.asarray(project(cam, jnp.asarray(obj)))
    px = fisheye_cv.project(obj, rvec, tvec, k, dist, True)
    np.testing.assert_allclose(px, core, atol=1e-9)
    r, t = fisheye_cv.view_pose(obj, px, k, dist, True)
    np.testing.assert_allclose(np.r_[r, t], np.r_[rvec, tvec], atol=1e-7)
    assert fisheye_cv.view_rms(obj, px, r, t, k, dist, True) < 1e-8
