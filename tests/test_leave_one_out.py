"""Truth-free evaluation: each camera left out of the fit and scored on its own detections.

One 12-frame, 6-camera synthetic keypoint session (the shapes of test_keypoint_sessions, so
the compiled fit is shared through the compilation cache), tracked once; a toy 4-camera
skeleton session written as DeepLabCut files (no [keypoints] table).
"""

from __future__ import annotations

import dataclasses
import shutil

import cv2
import jax.numpy as jnp
import numpy as np
import pytest
import tomli_w
import yaml

from jaxpose.errors import JaxposeError
from jaxpose.experiment import leave_one_out as loo
from jaxpose.experiment.evaluate import evaluate_run
from jaxpose.record.report import read_report

KEYPOINTS_ONLY = {"output": {"videos": False, "boards": False, "init": False, "keypoints": True}}
FRAMES = 12


@pytest.fixture(scope="module")
def tracked(tmp_path_factory):
    """The session with truth, and a copy of it (run included) without truth/."""
    from jaxpose.synth.writer import write_synthetic_session
    from jaxpose.track.pipeline import track_session

    root = tmp_path_factory.mktemp("loo") / "session"
    write_synthetic_session(root, frames=FRAMES, seed=3, overrides=KEYPOINTS_ONLY)
    track_session(root, None, "k", progress=False)
    bare = root.parent / "no_truth"
    shutil.copytree(root, bare)
    shutil.rmtree(bare / "truth")
    return root, bare


@pytest.fixture(scope="module")
def bare_evaluation(tracked):
    _, bare = tracked
    return evaluate_run(bare, "k", quiet=True)


def test_a_session_without_truth_is_evaluated_into_report_json_and_md(tracked, bare_evaluation):
    _, bare = tracked
    entry = bare_evaluation["truth_free"]["leave_one_out"]
    cams = [f"cam{c}" for c in range(6)]
    assert list(entry["per_camera"]) == cams
    assert len(entry["per_node"]) == 40 and "L1_0" in entry["per_node"]
    # read back through the one reader
    back = read_report(bare / "runs" / "k").evaluation["truth_free"]
    assert back["kind"] == "keypoints"
    assert list(back["leave_one_out"]["per_camera"]) == cams
    for stat in ("median", "mean", "p95"):
        assert back["leave_one_out"]["overall"][stat] > 0
    assert back["leave_one_out"]["confidence_threshold"] == 0.5
    # the left-out refits reuse the first one's compiled fit
    assert back["leave_one_out"]["compiles_after_first"] == 0
    assert len(back["edges"]) == 8 * 4 and back["edges"]["L1_0-L1_1"]["n_frames"] == FRAMES
    md = (bare / "runs" / "k" / "report.md").read_text()
    assert "## Truth-free evaluation" in md and "| cam5 |" in md and "L1_3-L1_4" in md


def test_the_left_out_error_is_larger_than_the_in_sample_one(bare_evaluation):
    entry = bare_evaluation["truth_free"]["leave_one_out"]
    assert entry["overall"]["median"] > entry["in_sample"]["median"]
    for cam, e in entry["per_camera"].items():
        assert e["median"] > e["in_sample_median"], cam


def test_the_camera_with_noisier_detections_has_the_largest_left_out_error(tracked):
    from jaxpose.io.session import load_session
    from jaxpose.track import adapters
    from jaxpose.track.config import tracking_config
    from jaxpose.track.pipeline import load_rig_for

    _, bare = tracked
    session = load_session(bare)
    rig = load_rig_for(session)[0]
    kp = adapters.load_keypoints(session, None, rig)
    noisy = np.array(kp.points)
    noisy[:, 2] += np.random.default_rng(0).normal(0, 4.0, noisy[:, 2].shape)
    kp = dataclasses.replace(kp, points=noisy)
    fit = tracking_config(None).fit
    result = loo.keypoint_leave_one_out(session, rig, kp, fit, [(0, FRAMES)])
    medians = [np.nanmedian(d) for d in result.loo_px]
    assert int(np.argmax(medians)) == 2, medians
    assert medians[2] > 2 * np.median(medians), medians
    assert result.compiles_after_first == 0


def test_a_camera_whose_refit_cannot_run_is_named_and_left_empty(tracked, monkeypatch):
    from jaxpose.experiment.truth_free import keypoint_evaluation
    from jaxpose.io.session import load_session
    from jaxpose.record.poses import Names, read_poses
    from jaxpose.track.pipeline import load_rig_for

    _, bare = tracked
    real, calls = loo.track_legs, []

    def second_fails(*args):
        calls.append(1)
        if len(calls) == 2:
            raise JaxposeError("link L1 0-1 is measured in 2 frames.", file=bare)
        return real(*args)

    monkeypatch.setattr(loo, "track_legs", second_fails)
    session = load_session(bare)
    run = bare / "runs" / "k"
    poses = read_poses(run, Names.of(session.animal.legs, 0, session.cameras))
    report = read_report(run)
    out, result = keypoint_evaluation(session, run, report, poses, load_rig_for(session)[0])
    entry = out["leave_one_out"]
    assert entry["failed"] == {"cam1": "link L1 0-1 is measured in 2 frames."}
    assert entry["per_camera"]["cam1"]["n"] == 0 and entry["per_camera"]["cam0"]["n"] > 0
    assert np.all(np.isnan(result.loo_px[1])) and np.isfinite(entry["overall"]["median"])


def test_with_truth_the_truth_errors_stand_beside_the_left_out_figures(tracked):
    root, _ = tracked
    ev = evaluate_run(root, "k", quiet=True, leave_one_out=True)
    assert "methods" in ev  # the truth's evaluation is kept
    beside = ev["truth_free"]["beside_truth"]
    assert len(beside["per_node"]) == 40
    assert beside["per_node"]["L1_4"]["loo_px_median"] > 0
    # a camera fewer: the points are farther from the truth than the run's
    left_out = np.mean([v["loo_truth_mm_mean"] for v in beside["per_camera"].values()])
    assert 0 < beside["truth_mm_mean"] < left_out
    for key in ("spearman_nodes", "pearson_nodes", "spearman_cameras"):
        assert beside[key] is None or -1 <= beside[key] <= 1
    # the run's truth error is the evaluation's own
    assert beside["truth_mm_mean"] == pytest.approx(ev["methods"]["joint"]["mean"], rel=1e-9)


def test_without_truth_turning_the_leave_one_out_off_is_refused(tracked):
    _, bare = tracked
    with pytest.raises(JaxposeError, match="truth-free evaluation is turned off"):
        evaluate_run(bare, "k", quiet=True, leave_one_out=False)


def test_edge_spreads_against_numpy():
    rng = np.random.default_rng(0)
    lengths = 10 + rng.normal(0, 0.5, 50)
    points = np.zeros((50, 3, 3))
    points[:, 1, 0] = lengths
    points[:, 2] = points[:, 1] + [0, 3, 4]  # a rigid 5 mm link
    points[7, 2] = np.nan
    out = loo.edge_spreads(points, [(0, 1), (1, 2)], ("a", "b", "c"))
    e = out["a-b"]
    assert e["median_mm"] == pytest.approx(np.median(lengths))
    assert e["std_mm"] == pytest.approx(np.std(lengths))
    rng_mm = np.percentile(lengths, 95) - np.percentile(lengths, 5)
    assert e["p5_p95_mm"] == pytest.approx(rng_mm)
    assert e["std_rel"] == pytest.approx(np.std(lengths) / np.median(lengths))
    assert out["b-c"]["n_frames"] == 49 and out["b-c"]["std_mm"] == pytest.approx(0, abs=1e-12)


def test_an_image_session_says_why_there_is_no_leave_one_out():
    from jaxpose.experiment.truth_free import image_evaluation
    from jaxpose.record.poses import Names, Poses
    from jaxpose.record.report import RunReport

    names = Names.of(("L1",), 3, ("cam0", "cam1"))
    poses = Poses.empty(4, names, ["joint"])
    poses = dataclasses.replace(poses, joints=np.cumsum(np.ones((4, 1, 3, 3)), axis=2))
    rms = {"skeleton_final": {"cam0": 1.5, "cam1": 2.0}, "calibration": {"cam0": 0.3}}
    out = image_evaluation(RunReport(reprojection_rms_px=rms), poses)
    assert out["leave_one_out"] is None and "needs 2D detections" in out["leave_one_out_note"]
    assert out["camera_residuals_px"] == {"skeleton_final": rms["skeleton_final"]}
    assert out["edges"]["L1_0-L1_1"]["median_mm"] == pytest.approx(np.sqrt(3))


# a toy skeleton session: 4 cameras around a 6-node animal, DeepLabCut files, no [keypoints]
NODES = ("nose", "earL", "earR", "neck", "hip", "tail")
EDGES = [["nose", "earL"], ["nose", "earR"], ["earL", "neck"], ["earR", "neck"], ["neck", "hip"]]
EDGES += [["hip", "tail"]]


def _rig(n_cams=4):
    from jaxpose.geometry.camera import make_camera

    rvecs, tvecs = [], []
    for k in range(n_cams):
        a = 2 * np.pi * k / n_cams
        centre = np.array([400.0 * np.cos(a), 400.0 * np.sin(a), 150.0])
        z = -centre / np.linalg.norm(centre)
        x = np.cross([0.0, 0.0, 1.0], z)
        x /= np.linalg.norm(x)
        rot = np.stack([x, np.cross(z, x), z])
        rvecs.append(cv2.Rodrigues(rot)[0].ravel())
        tvecs.append(-rot @ centre)
    return make_camera(
        rvecs, tvecs, np.full((n_cams, 2), 800.0), np.full((n_cams, 2), [320.0, 240.0]),
        np.zeros((n_cams, 5)), names=tuple(f"cam{k}" for k in range(n_cams)),
        sizes=[(640, 480)] * n_cams,
    )  # fmt: skip


@pytest.fixture(scope="module")
def skeleton_session(tmp_path_factory):
    """24 frames; camera 1's detections 4 px noisier than the others' 0.5 px."""
    from jaxpose.geometry.camera import project_rig
    from jaxpose.io.rigfile import write_rig
    from jaxpose.synth.keypoints import dlc_csv_text

    root = tmp_path_factory.mktemp("skel") / "session"
    (root / "keypoints").mkdir(parents=True)
    rig = _rig()
    t = np.linspace(0, 1, 24)[:, None]
    base = np.array([[30, 0, 20], [22, 6, 24], [22, -6, 24], [10, 0, 20], [-15, 0, 18],
                     [-40, 0, 12]], float)  # fmt: skip
    truth = base[None] + np.concatenate([40 * t, 10 * np.sin(3 * t), 0 * t], axis=1)[:, None]
    uv = np.moveaxis(np.asarray(project_rig(rig, jnp.asarray(truth))), 0, 1)  # T C N 2
    rng = np.random.default_rng(1)
    uv = uv + rng.normal(0, 0.5, uv.shape)
    uv[:, 1] += rng.normal(0, 4.0, uv[:, 1].shape)
    for c in range(4):
        csv = dlc_csv_text(uv[:, c], np.ones(uv.shape[:1] + uv.shape[2:3]), list(NODES))
        (root / "keypoints" / f"cam{c}.csv").write_text(csv)
    config = {"bodyparts": list(NODES), "skeleton": EDGES}
    (root / "keypoints" / "config.yaml").write_text(yaml.safe_dump(config))
    cams = [f"cam{c}" for c in range(4)]
    (root / "session.toml").write_text(tomli_w.dumps({"recording": {"cameras": cams}}))
    write_rig(root / "calibration.toml", rig)
    return root


def test_a_skeleton_session_is_refitted_from_its_files(skeleton_session):
    ev = evaluate_run(skeleton_session, "s", quiet=True)
    tf = ev["truth_free"]
    assert tf["kind"] == "skeleton" and "no poses.npz" in tf["edges_from"]
    entry = tf["leave_one_out"]
    assert list(entry["per_node"]) == list(NODES)
    medians = {cam: e["median"] for cam, e in entry["per_camera"].items()}
    assert max(medians, key=medians.get) == "cam1", medians
    assert entry["overall"]["median"] > entry["in_sample"]["median"]
    assert entry["compiles_after_first"] == 0
    # the edges are rigid in the truth: the fitted length is the true one, its spread noise
    edge = tf["edges"]["nose-earL"]
    assert edge["median_mm"] == pytest.approx(np.sqrt(8**2 + 6**2 + 4**2), rel=0.02)
    assert 0 < edge["std_rel"] < 0.05 and edge["n_frames"] == 24
    back = read_report(skeleton_session / "runs" / "s").evaluation["truth_free"]
    assert back["leave_one_out"]["per_camera"]["cam1"]["median"] == pytest.approx(medians["cam1"])
