"""Rig calibration end to end: real stereo images against OpenCV, a synthetic session against its
truth, ChArUco, board orientation, the detection cache and bad input."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from jaxpose.calib import detect as detect_mod
from jaxpose.calib.config import CalibrationConfig, load_calibration_config
from jaxpose.calib.detect import detect_chessboard
from jaxpose.calib.extrinsics import init_extrinsics
from jaxpose.calib.pipeline import calibrate_session, rig_rms_on
from jaxpose.calib.symmetry import board_symmetries
from jaxpose.cli import app
from jaxpose.errors import JaxposeError
from jaxpose.geometry.align import align_rig
from jaxpose.io.rigfile import read_rig
from jaxpose.io.session import BoardSpec, load_session
from jaxpose.synth.board_corners import ring_rig, synthetic_boards

QUIET = CalibrationConfig(progress=False)


def _copy_stereo(shared_data: Path, dest: Path) -> Path:
    shutil.copytree(shared_data / "opencv-stereo", dest)
    return dest


@pytest.fixture(scope="session")
def stereo(shared_data, tmp_path_factory) -> Path:
    return _copy_stereo(shared_data, tmp_path_factory.mktemp("stereo") / "session")


@pytest.fixture(scope="session")
def stereo_result(stereo):
    return calibrate_session(stereo, QUIET)


def _opencv_reference(result):
    """cv2.calibrateCamera per camera and cv2.stereoCalibrate (intrinsics fixed) on the same
    corners with the same model (5 distortion terms, full K)."""
    obj = result.board_points.astype(np.float32)
    corners = result.detections.corners
    found = result.detections.found
    both = found[0] & found[1]
    out = []
    for c in range(2):
        img = [corners[c, b].astype(np.float32).reshape(-1, 1, 2) for b in np.nonzero(found[c])[0]]
        rms, k, d, _, _ = cv2.calibrateCamera([obj] * len(img), img, (640, 480), None, None)
        out.append((k, d))
    pts = [
        [corners[c, b].astype(np.float32).reshape(-1, 1, 2) for b in np.nonzero(both)[0]]
        for c in range(2)
    ]
    st = cv2.stereoCalibrate(
        [obj] * len(pts[0]),
        pts[0],
        pts[1],
        out[0][0],
        out[0][1],
        out[1][0],
        out[1][1],
        (640, 480),
        flags=cv2.CALIB_FIX_INTRINSIC,
    )
    return out, st[5], st[6].ravel()


def test_real_stereo_matches_opencv(stereo_result):
    r = stereo_result
    assert r.views_per_camera == {"left": 13, "right": 13}
    intr, rot, t = _opencv_reference(r)
    for c in range(2):
        k = intr[c][0]
        fx, fy = np.asarray(r.rig.focal[c])
        cx, cy = np.asarray(r.rig.center[c])
        assert abs(fx / k[0, 0] - 1) < 0.01 and abs(fy / k[1, 1] - 1) < 0.01
        assert abs(cx - k[0, 2]) < 2.0 and abs(cy - k[1, 2]) < 2.0
    # world = left camera: the right camera's pose is the stereo extrinsics
    r_right = cv2.Rodrigues(np.array(r.rig.rvec[1]))[0]
    t_right = np.array(r.rig.tvec[1])
    assert abs(np.linalg.norm(t_right) / np.linalg.norm(t) - 1) < 0.005
    angle = np.degrees(np.arccos(np.clip((np.trace(r_right @ rot.T) - 1) / 2, -1, 1)))
    assert angle < 0.1
    np.testing.assert_array_equal(np.asarray(r.rig.rvec[0]), 0.0)
    assert r.rms_px < 0.5


def test_real_board_score_no_worse_than_stereo_calibrate(stereo_result):
    """The board as referee on real images: our rig against cv2.stereoCalibrate's on the same
    corners, scored the same way: its usual two steps (calibrateCamera, then the pose with
    the intrinsics fixed) and intrinsics refined with it, both with the lens model chosen
    here; and the default 5-term model refined (k3 did not help held-out views here)."""
    import json

    from jaxpose.calib.intrinsics import calibration_flags
    from jaxpose.calib.lens import DISTORTION_LADDER, LensModel
    from jaxpose.calib.referee import board_score
    from jaxpose.geometry.camera import make_camera

    r = stereo_result
    ours = r.board_score
    assert ours.instants == 13 and np.isfinite(ours.rms_mm)
    models = set(r.metadata["lens_model"].values())
    assert len(models) == 1  # both cameras: one model, so one set of OpenCV flags
    chosen = next(LensModel(d) for d in DISTORTION_LADDER if LensModel(d).name in models)
    obj = r.board_points.astype(np.float32)
    both = np.all(np.isfinite(r.corners[..., 0]), -1).all(0)
    pts = [
        [r.corners[c, b].astype(np.float32).reshape(-1, 1, 2) for b in np.nonzero(both)[0]]
        for c in range(2)
    ]

    def stereo_rig(model_flags, stereo_flags):
        guess = [
            cv2.calibrateCamera([obj] * len(p), p, (640, 480), None, None, flags=model_flags)[1:3]
            for p in pts
        ]
        st = cv2.stereoCalibrate(
            [obj] * len(pts[0]), *pts, *guess[0], *guess[1], (640, 480), flags=stereo_flags
        )
        k0, d0, k1, d1, rot, t = st[1:7]
        rig = make_camera(
            [np.zeros(3), cv2.Rodrigues(rot)[0].ravel()],
            [np.zeros(3), t.ravel()],
            [[k0[0, 0], k0[1, 1]], [k1[0, 0], k1[1, 1]]],
            [[k0[0, 2], k0[1, 2]], [k1[0, 2], k1[1, 2]]],
            [d0.ravel()[:5], d1.ravel()[:5]],
            names=("left", "right"),
        )
        return board_score(rig, r.corners, r.board_points, 25.0)

    flags = calibration_flags(chosen.apply(QUIET))
    two_step = stereo_rig(flags, cv2.CALIB_FIX_INTRINSIC)
    refined = stereo_rig(flags, flags | cv2.CALIB_USE_INTRINSIC_GUESS)
    default = stereo_rig(0, cv2.CALIB_USE_INTRINSIC_GUESS)
    print(
        f"board RMS mm: ours {ours.rms_mm:.4f}, stereoCalibrate two-step {two_step.rms_mm:.4f}, "
        f"refined {refined.rms_mm:.4f}, 5-term refined {default.rms_mm:.4f}"
    )
    assert ours.rms_mm <= two_step.rms_mm
    assert ours.rms_mm <= refined.rms_mm * (1 + 1e-4)  # the same optimum
    assert ours.rms_mm <= default.rms_mm * 1.01
    assert abs(ours.square_bias_mm) < 0.05  # 25 mm squares measured within 0.2%
    report = json.loads((r.report_json).read_text())
    assert report["board_rms_mm"] == pytest.approx(ours.rms_mm)
    assert len(report["board_per_instant"]) == 13
    assert report["board_worst_instants"][0].startswith(ours.per_instant[0].instant)
    # the cameras' standard errors: the reference camera defines the frame; the right camera's
    # centre is placed to a fraction of a mm by 13 boards at 0.2 px, its focal to < 1 px
    assert report["centre_sd_mm"]["left"] == 0.0
    assert 0.01 < report["centre_sd_mm"]["right"] < 1.0
    assert all(0.01 < report["focal_sd_px"][c] < 1.0 for c in ("left", "right"))
    assert report["corner_sigma_px"] == pytest.approx(r.rms_px / np.sqrt(2), rel=0.2)


def test_real_detection_agrees_with_sector_detector(stereo_result):
    """Our corners vs OpenCV's own findChessboardCornersSB (with CALIB_CB_ACCURACY, no
    refinement of ours) on the same real images, in either corner order."""
    det = stereo_result.detections
    diffs = []
    for c, _cam in enumerate(det.cameras):
        for b in range(0, len(det.instants), 4):
            gray = cv2.imread(det.sources[c][b], cv2.IMREAD_GRAYSCALE)
            flags = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_ACCURACY
            ok, sb = cv2.findChessboardCornersSB(gray, (9, 6), flags=flags)
            assert ok
            sb = sb.reshape(-1, 2)
            ours = det.corners[c, b]
            diffs.append(min(np.linalg.norm(s - ours, axis=1).mean() for s in (sb, sb[::-1])))
    assert np.median(diffs) < 0.3


@pytest.mark.slow
def test_sector_fallback_finds_the_true_corners(synth_session):
    """Where the classic detector misses a whole rendered board, the sector detector's
    corners (refined like the classic ones) lie within 0.1 px of the generator's."""
    boards = np.load(synth_session / "truth" / "boards.npz")
    truth, in_view = boards["corners_2d"], boards["corners_in_view"]
    errors = []
    for c in range(truth.shape[0]):
        for k in np.nonzero(in_view[c].all(axis=1))[0]:
            gray = cv2.imread(str(synth_session / "calibration" / f"cam{c}" / f"{k:04d}.png"), 0)
            if detect_mod._classic(gray, (9, 6)) is not None:
                continue
            if not cv2.checkChessboard(gray, (9, 6)):
                continue
            corners = detect_chessboard(gray, (9, 6))
            if corners is not None:
                d = np.linalg.norm(corners[:, None] - truth[c, k][None], axis=-1).min(axis=1)
                errors.append(d.mean())
    assert len(errors) >= 5, errors
    assert max(errors) < 0.1, errors


def test_orientation_survives_a_half_turn(stereo):
    """A 9x6 board's first corner is the one by the dark square, however the image is turned."""
    gray = cv2.imread(str(stereo / "calibration" / "left" / "01.jpg"), cv2.IMREAD_GRAYSCALE)
    a = detect_chessboard(gray, (9, 6))
    turned = detect_chessboard(np.ascontiguousarray(gray[::-1, ::-1]), (9, 6))
    back = np.array([gray.shape[1] - 1, gray.shape[0] - 1]) - turned
    np.testing.assert_allclose(back, a, atol=0.3)


def test_calibration_files_written(stereo, stereo_result):
    rig, meta = read_rig(stereo / "calibration.toml")
    assert rig.names == ("left", "right")
    np.testing.assert_allclose(np.asarray(rig.focal), np.asarray(stereo_result.rig.focal))
    assert meta["reference_camera"] == "left"
    assert set(meta["rms_per_camera_px"]) == {"left", "right"}
    assert meta["views_per_camera"] == {"left": 13, "right": 13}
    assert meta["boards_used"] == 13
    png = stereo / "calibration_report.png"
    assert png.is_file() and png.read_bytes()[:4] == b"\x89PNG"


def test_rerun_uses_the_detection_cache(stereo, stereo_result, monkeypatch):
    calls = []
    real = detect_mod.detect_chessboard

    def counting(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(detect_mod, "detect_chessboard", counting)
    touched = stereo / "calibration" / "right" / "03.jpg"
    touched.write_bytes(touched.read_bytes())  # new mtime: only this image is detected again
    cfg = CalibrationConfig(progress=False, report_png=False)
    again = calibrate_session(stereo, cfg)
    assert len(calls) == 1
    np.testing.assert_allclose(
        np.asarray(again.rig.focal), np.asarray(stereo_result.rig.focal), rtol=1e-9
    )


def test_config_from_experiment_toml(tmp_path):
    p = tmp_path / "exp.toml"
    p.write_text('[calibration]\nsolver = "optimistix"\ndistortion = ["k1", "k2"]\n')
    cfg = load_calibration_config(p)
    assert cfg.solver == "optimistix" and cfg.distortion == ("k1", "k2")
    p.write_text('[calibration]\ndistorsion = ["k1"]\n')
    with pytest.raises(JaxposeError, match="distortion"):
        load_calibration_config(p)
    p.write_text('[calibration]\ndistortion = ["k1", "p1"]\n')
    with pytest.raises(JaxposeError, match="p1 and p2"):
        load_calibration_config(p)


# ---- board symmetries: flipped and turned-over detections are made consistent ----------------


def test_symmetric_relabellings_are_resolved():
    rig = ring_rig(4, seed=7)
    sb = synthetic_boards(rig, 24, noise_px=0.1, seed=8)
    spec = BoardSpec(inner_corners=(9, 6), square_mm=25.0)
    syms = board_symmetries(spec, sb.board_points)
    assert [s.name for s in syms] == ["identity", "turn180", "mirror_x", "mirror_y"]
    rng = np.random.default_rng(9)
    corners = sb.corners.copy()
    found = np.all(np.isfinite(corners[..., 0]), axis=-1)
    applied = np.where(found, rng.integers(0, 4, found.shape), -1)
    for c, b in zip(*np.nonzero(found), strict=False):
        corners[c, b] = corners[c, b][syms[applied[c, b]].perm]
    n_cams, n_inst = found.shape
    rv, tv, err = (
        np.zeros((n_cams, n_inst, 3)),
        np.zeros((n_cams, n_inst, 3)),
        np.zeros(found.shape),
    )
    for c, b in zip(*np.nonzero(found), strict=False):
        cam = rig[int(c)]
        k = np.array(
            [[cam.focal[0], 0, cam.center[0]], [0, cam.focal[1], cam.center[1]], [0, 0, 1]]
        )
        _, r, t = cv2.solvePnP(sb.board_points, corners[c, b], k, np.array(cam.dist))
        rv[c, b], tv[c, b] = r.ravel(), t.ravel()
    ext = init_extrinsics(rig.names, rv, tv, found, err, 0, syms)
    ok = found.sum(0) >= 2
    for b in np.nonzero(ok)[0]:
        cams = np.nonzero(found[:, b])[0]
        fixed = [corners[c, b][syms[ext.correction[c, b]].perm] for c in cams]
        # after correction, every view of the instant labels the corners the same way
        ref = sb.corners[cams[0], b]
        perms = [s.perm for s in syms]
        labels = {
            min(range(4), key=lambda i: np.abs(f - sb.corners[c, b][perms[i]]).max())
            for f, c in zip(fixed, cams, strict=False)
        }
        assert len(labels) == 1, (b, labels)
        del ref
    align = align_rig(
        type(rig)(
            np.asarray(ext.rvecs),
            np.asarray(ext.tvecs),
            rig.focal,
            rig.center,
            rig.dist,
            rig.names,
            rig.sizes,
        ),
        rig,
    )
    assert align.centre_errors_mm.max() < 5.0


# ---- synthetic session against its truth ------------------------------------------------------


@pytest.fixture(scope="session")
def synth_copy(synth_session, tmp_path_factory) -> Path:
    """The shared synthetic session's calibration inputs, copied (calibrating writes files)."""
    dest = tmp_path_factory.mktemp("synth_calib") / "session"
    dest.mkdir()
    shutil.copy(synth_session / "session.toml", dest / "session.toml")
    shutil.copytree(synth_session / "calibration", dest / "calibration")
    shutil.copytree(synth_session / "truth", dest / "truth")
    return dest


@pytest.mark.slow
def test_synthetic_session_matches_truth(synth_copy):
    result = calibrate_session(synth_copy, QUIET)
    truth, _ = read_rig(synth_copy / "truth" / "calibration.toml")
    a = align_rig(result.rig, truth)
    assert a.centre_errors_mm.mean() <= 0.3
    assert a.rotation_errors_deg.mean() <= 0.05
    assert np.abs(a.focal_errors_pct).max() <= 0.1
    assert a.principal_point_errors_px.max() <= 1.0
    true_rms = rig_rms_on(truth, result.corners, result.board_points)
    assert abs(result.rms_px / true_rms - 1) <= 0.10
    assert min(result.views_per_camera.values()) >= 15
    # detected corners against the generator's true corners (orientation-corrected)
    z = np.load(synth_copy / "truth" / "boards.npz")
    used = np.all(np.isfinite(result.corners), axis=-1)
    syms = board_symmetries(BoardSpec(inner_corners=(9, 6)), result.board_points)
    errs = []
    for c, b in zip(*np.nonzero(used.any(-1)), strict=False):
        errs.append(
            min(
                np.linalg.norm(result.corners[c, b][s.perm] - z["corners_2d"][c, b], axis=1).mean()
                for s in syms
            )
        )
    assert np.median(errs) < 0.1
    # the sector detector, deferred until the chained rig shows where the board is, was
    # tried on fewer images but missed no board it finds when tried on all of them
    det, tally = result.detections, result.metadata["sector_detector"]
    everywhere = detect_mod.detect_deferred(load_session(synth_copy), det, QUIET, det.deferred)
    assert tally["found"] == int((everywhere.found & det.deferred).sum()) >= 5
    assert tally["tried"] < tally["deferred"] == int(det.deferred.sum())
    np.testing.assert_array_equal(everywhere.corners, det.corners)


# ---- ChArUco ---------------------------------------------------------------------------------


@pytest.fixture(scope="session")
def charuco_session(tmp_path_factory) -> tuple[Path, object]:
    """Two undistorted cameras seeing a ChArUco board, rendered by homography."""
    from jaxpose.calib.boards import charuco_board
    from jaxpose.geometry.camera import make_camera
    from jaxpose.synth.board_corners import look_at

    spec = BoardSpec(kind="charuco", inner_corners=(6, 4), square_mm=20.0, marker_mm=15.0)
    board = charuco_board(spec)
    ppmm = 8
    img = board.generateImage((7 * 20 * ppmm, 5 * 20 * ppmm), marginSize=0)
    rvecs, tvecs = zip(
        *[
            look_at(np.array(c, float), np.zeros(3), up=(0, -1, 0))
            for c in ([0, -60, -380], [90, -40, -370])
        ],
        strict=False,
    )
    size = (640, 480)
    rig = make_camera(
        rvecs,
        tvecs,
        [[800, 802], [760, 758]],
        [[322, 238], [318, 243]],
        names=("a", "b"),
        sizes=(size, size),
    )
    root = tmp_path_factory.mktemp("charuco") / "session"
    rng = np.random.default_rng(11)
    for c in range(2):
        (root / "calibration" / rig.names[c]).mkdir(parents=True)
    for b in range(10):
        tilt = cv2.Rodrigues(np.r_[rng.uniform(-0.5, 0.5, 2), rng.uniform(-0.4, 0.4)])[0]
        centre = np.r_[rng.uniform(-30, 30, 2), rng.uniform(-20, 20)]
        for c in range(2):
            cam = rig[c]
            r = cv2.Rodrigues(np.array(cam.rvec))[0]
            k = np.array(
                [[cam.focal[0], 0, cam.center[0]], [0, cam.focal[1], cam.center[1]], [0, 0, 1]]
            )
            # board mm (x, y) -> world -> pixels; the image pixel (u, v) is mm (u, v) / ppmm
            r_bw = tilt
            t_bw = centre - tilt @ np.array([70.0, 50.0, 0.0])
            h_mm = k @ np.column_stack(
                [(r @ r_bw)[:, 0], (r @ r_bw)[:, 1], r @ t_bw + np.array(cam.tvec)]
            )
            scale = np.diag([1 / ppmm, 1 / ppmm, 1.0])
            h = h_mm @ scale
            warped = cv2.warpPerspective(img, h, size, flags=cv2.INTER_AREA, borderValue=200)
            cv2.imwrite(str(root / "calibration" / rig.names[c] / f"{b:03d}.png"), warped)
    (root / "session.toml").write_text(
        '[recording]\ncameras = ["a", "b"]\n[board]\nkind = "charuco"\n'
        "inner_corners = [6, 4]\nsquare_mm = 20.0\nmarker_mm = 15.0\n"
        'dictionary = "DICT_4X4_50"\n'
    )
    return root, rig


@pytest.mark.slow
def test_charuco_calibration(charuco_session):
    root, truth = charuco_session
    cfg = CalibrationConfig(progress=False, distortion=("k1", "k2"), report_png=False)
    result = calibrate_session(root, cfg)
    assert min(result.views_per_camera.values()) >= 8
    a = align_rig(result.rig, truth)
    assert a.centre_errors_mm.max() < 3.0
    assert np.abs(a.focal_errors_pct).max() < 1.5
    assert result.rms_px < 0.5


# ---- bad input ---------------------------------------------------------------------------------


@pytest.fixture()
def small_stereo(shared_data, tmp_path) -> Path:
    root = _copy_stereo(shared_data, tmp_path / "session")
    for cam in ("left", "right"):
        for p in sorted((root / "calibration" / cam).glob("*.jpg"))[6:]:
            p.unlink()
    return root


def _fails(root: Path, *words: str) -> JaxposeError:
    with pytest.raises(JaxposeError) as info:
        calibrate_session(root, QUIET)
    for w in words:
        assert w in info.value.message, info.value.message
    assert not (root / "calibration.toml").exists()
    result = CliRunner().invoke(app, ["calibrate", str(root)])
    assert result.exit_code != 0
    assert not (root / "calibration.toml").exists()
    return info.value


def test_unreadable_image(small_stereo):
    bad = small_stereo / "calibration" / "right" / "03.jpg"
    bad.write_bytes(b"not an image")
    _fails(small_stereo, "right", "03.jpg", "cannot be read")


def test_camera_that_never_sees_the_board(small_stereo):
    for p in (small_stereo / "calibration" / "right").glob("*.jpg"):
        cv2.imwrite(str(p), np.full((480, 640), 128, np.uint8))
    _fails(small_stereo, "right", "0 of its 6 images")


def test_cameras_without_a_shared_view(small_stereo):
    left = sorted((small_stereo / "calibration" / "left").glob("*.jpg"))
    right = sorted((small_stereo / "calibration" / "right").glob("*.jpg"))
    for p in left[3:]:
        p.unlink()
    for p in right[:3]:
        p.unlink()
    err = _fails(small_stereo, "right", "left: none")
    assert err.key == "right"


def test_board_size_that_does_not_match(small_stereo):
    toml = small_stereo / "session.toml"
    toml.write_text(toml.read_text().replace("[9, 6]", "[10, 7]"))
    _fails(small_stereo, "10x7", "inner_corners")
