"""Keypoint sessions: no videos, no init.toml, no reference marks for an image front end (the
body's marks are detected as body points), tracked from the CLI at two scales (the synthetic
spider and the same scene shrunk 20x, a fly-sized rig)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from jaxpose.check import check_session, errors, observation_sources
from jaxpose.cli import app
from jaxpose.errors import JaxposeError
from jaxpose.io.session import load_session
from jaxpose.synth.writer import write_synthetic_session

KEYPOINTS_ONLY = {"output": {"videos": False, "boards": False, "init": False, "keypoints": True}}
SCALES = (1.0, 0.05)


@pytest.fixture(scope="module", params=SCALES, ids=lambda s: f"scale{s}")
def tracked(request, tmp_path_factory):
    """A 12-frame keypoints-only session at one scale, tracked with the CLI's defaults."""
    scale = request.param
    root = tmp_path_factory.mktemp(f"kp{scale}") / "session"
    write_synthetic_session(root, frames=12, seed=3, overrides={**KEYPOINTS_ONLY, "scale": scale})
    result = CliRunner().invoke(app, ["track", str(root), "--run", "k"])
    return scale, root, result


def test_a_keypoints_session_is_valid_without_videos_or_init(tracked):
    _, root, _ = tracked
    session = load_session(root)
    assert not (root / "videos").exists() and not (root / "init.toml").exists()
    assert session.animal.reference_points == 0
    assert observation_sources(session) == ["keypoints"]
    problems = check_session(root)
    assert errors(problems) == []
    assert any("measured on the keypoints" in p.message for p in problems)


def test_cli_tracks_it_to_the_truth_at_both_scales(tracked):
    scale, root, result = tracked
    assert result.exit_code == 0, result.output
    run = root / "runs" / "k"
    poses = np.load(run / "poses.npz")
    truth = np.load(root / "truth" / "joints.npz")["joints"]
    err = np.linalg.norm(poses["joints"] - truth, axis=-1)
    assert np.all(np.isfinite(err))
    # errors scale with the scene: judged per mm of the full-size spider
    assert err.mean() / scale < 0.3, err.mean()
    report = json.loads((run / "report.json").read_text())
    conv = report["convergence"]["main"]
    assert conv["at_step_budget"] == 0 and conv["solved"] == conv["total"]
    assert report["degraded"] == []
    assert np.isfinite(report["reprojection_rms_px"]["keypoints_final"]["cam0"])


def test_body_points_move_rigidly_with_the_body_to_the_truth(tracked):
    scale, root, result = tracked
    assert result.exit_code == 0, result.output
    session = load_session(root)
    assert session.keypoints.body == ("body_0", "body_1")
    run = root / "runs" / "k"
    poses = np.load(run / "poses.npz")
    assert list(poses["body_point_names"]) == ["body_0", "body_1"]
    truth = np.load(root / "truth" / "joints.npz")["reference"]  # the marks, (frames, 2, 3)
    err = np.linalg.norm(poses["body_points"] - truth, axis=-1) / scale
    assert np.all(np.isfinite(err)) and err.mean() < 0.3, err
    # rigid: the two points keep their distance in every frame
    gap = np.linalg.norm(np.diff(poses["body_points"], axis=1)[:, 0], axis=-1)
    assert np.ptp(gap) < 1e-9 * scale
    report = json.loads((run / "report.json").read_text())["body_points"]
    assert set(report) == {"body_0", "body_1"}
    for entry in report.values():
        assert entry["frames_posed"] == len(truth) and entry["frames_used"] >= len(truth) - 2
        assert entry["reprojection_median_px"] < 2.0
    rows = (run / "body_points.csv").read_text().splitlines()
    assert rows[0] == "frame,point,x,y,z" and len(rows) == 1 + 2 * len(truth)


def test_body_points_are_exported_after_the_joints(tracked, tmp_path):
    import ezc3d
    import xarray as xr

    from jaxpose.export import export_run

    scale, root, _ = tracked
    poses = np.load(root / "runs" / "k" / "poses.npz")
    nc, c3d = export_run(root, "k", ["netcdf", "c3d"], out_dir=tmp_path)
    with xr.open_dataset(nc) as ds:
        ds = ds.load()
    names = list(ds.keypoints.values)
    assert names[-2:] == ["body_0", "body_1"] and names[0] == "L1_0" and len(names) == 42
    position = ds.position.values[..., 0].transpose(0, 2, 1)  # time, keypoints, space
    np.testing.assert_allclose(position[:, -2:], poses["body_points"], atol=1e-6, rtol=0)
    np.testing.assert_allclose(position[:, 5], poses["joints"][:, 1, 0], atol=1e-6, rtol=0)
    assert np.all(np.isnan(ds.position_std.values[:, :, -2:]))  # no covariance of their own
    points = ezc3d.c3d(str(c3d))["data"]["points"][:3]  # xyz, points, frames (float32)
    np.testing.assert_allclose(
        points[:, -2:].transpose(2, 1, 0), poses["body_points"], rtol=1e-6, atol=1e-6 * scale
    )


def test_a_misnamed_body_point_is_an_error_with_the_closest_name(tracked, tmp_path):
    import shutil

    from jaxpose.io.keypoints import read_keypoints

    _, root, _ = tracked
    copy = tmp_path / "session"
    shutil.copytree(root, copy, ignore=shutil.ignore_patterns("runs"))
    toml = copy / "session.toml"
    toml.write_text(toml.read_text().replace('"body_1"', '"Body-1x"'))
    with pytest.raises(JaxposeError, match="did you mean 'body_1'") as err:
        read_keypoints(load_session(copy))
    assert err.value.key == "keypoints.body" and "cam0.csv" in str(err.value)


def test_link_lengths_come_from_the_detections(tracked):
    scale, root, _ = tracked
    from jaxpose.fit.model import model_from_keypoints
    from jaxpose.io.keypoints import read_keypoints
    from jaxpose.io.rigfile import read_rig

    session = load_session(root)
    rig, _ = read_rig(root / "calibration.toml")
    kp = read_keypoints(session)
    model, joints = model_from_keypoints(
        kp.points, kp.confidence, rig, session.animal.legs, threshold_px=8.0
    )
    truth = np.load(root / "truth" / "joints.npz")["joints"]
    true_lengths = np.linalg.norm(np.diff(truth[0], axis=1), axis=-1)
    np.testing.assert_allclose(np.asarray(model.lengths), true_lengths, rtol=0.05)
    # the robust triangulation drops the swapped and outlying views: few joints far off
    far = np.linalg.norm(joints - truth, axis=-1) > 2.0 * scale
    assert far.mean() < 0.02


def test_a_degraded_run_exits_non_zero_and_writes_no_poses(tracked, monkeypatch):
    _, root, _ = tracked
    from jaxpose.track import summary

    causes = ["400 of 480 leg-frames have no pose or a failed solve.", "9 frames: tip lost"]
    monkeypatch.setattr(summary, "degradation", lambda report, poses: causes)
    result = CliRunner().invoke(app, ["track", str(root), "--run", "bad"])
    assert result.exit_code == 2
    assert "tip lost" in result.output and "--allow-degraded" in result.output
    run = root / "runs" / "bad"
    assert not (run / "poses.npz").exists()
    assert json.loads((run / "report.json").read_text())["degraded"] == causes
    result = CliRunner().invoke(app, ["track", str(root), "--run", "bad", "--allow-degraded"])
    assert result.exit_code == 0, result.output
    assert (run / "poses.npz").exists()


def test_degradation_names_the_leading_causes():
    from jaxpose.record.poses import Poses
    from jaxpose.record.report import RunReport
    from jaxpose.track.summary import degradation

    n, legs = 10, 4
    poses = Poses(joints=np.zeros((n, legs, 3, 3)), status=np.zeros((n, legs), np.int64))
    report = RunReport(frames=[0, n], n_frames=n, flagged_frames=[])
    assert degradation(report, poses) == []
    poses.joints[:, :3] = np.nan  # 3 of 4 legs lost in every frame
    report = report.replace(
        flagged_frames=[
            {"frame": t, "flags": [f"tip L{t % 3 + 1} lost for 2.5 frames"]} for t in range(6)
        ]
    )
    causes = degradation(report, poses)
    assert causes[0].startswith("30 of 40 leg-frames")
    assert causes[1] == "6 frames: tip <leg> lost for # frames"
    # every frame flagged, every leg fine: degraded too
    poses.joints[:] = 0.0
    report = report.replace(
        flagged_frames=[{"frame": t, "flags": ["skeleton RMS 9.1 px"]} for t in range(n)]
    )
    assert degradation(report, poses)[1] == "10 frames: skeleton RMS # px"


def test_nothing_to_track_is_an_error(tmp_path):
    root = tmp_path / "s"
    write_synthetic_session(root, frames=3, seed=0, overrides=KEYPOINTS_ONLY)
    for f in (root / "keypoints").iterdir():
        f.unlink()
    from jaxpose.track.pipeline import track_session

    with pytest.raises(JaxposeError, match="neither videos/ nor keypoints"):
        track_session(root, run_name="x")
    assert not (root / "runs" / "x" / "config.toml").exists()


def test_a_leg_triangulated_out_of_shape_does_not_start_the_fit():
    """A swap in views that agree can put one frame's root far off: the fit must not start
    there (the robust keypoint loss would then take the right detections for outliers)."""
    from types import SimpleNamespace

    from jaxpose.fit.model import consistent_legs
    from jaxpose.track.adapters import first_pose

    rng = np.random.default_rng(0)
    legs = rng.normal(size=(1, 2, 4, 3)).cumsum(axis=2) * 5.0  # 2 legs, 4 joints
    tri = np.repeat(legs, 5, axis=0) + rng.normal(0, 0.01, (5, 2, 4, 3))
    lengths = np.linalg.norm(np.diff(legs[0], axis=1), axis=-1)
    tri[0, 1, 0] += 3.0  # frame 0: leg 1's root far off (its first link out of shape)
    tri[1, 0] = np.nan  # frame 1: leg 0 not triangulated
    good = consistent_legs(tri, lengths)
    assert good.tolist() == [[True, False], [False, True], *[[True, True]] * 3]
    model = SimpleNamespace(rest_joints=np.zeros((2, 4, 3)), lengths=lengths)
    start = first_pose(model, tri, 0)
    np.testing.assert_array_equal(start[0], tri[0, 0])
    np.testing.assert_array_equal(start[1], tri[1, 1])  # the nearest frame where it is whole
    np.testing.assert_array_equal(first_pose(model, None, 0), model.rest_joints)


def test_check_refuses_an_image_session_without_reference_marks(tracked, tmp_path):
    """The image front end carries the roots with the body's marks: with videos,
    reference_points = 0 is an error of check (track crashed in vision/roots.py)."""
    import shutil

    _, root, _ = tracked
    copy = tmp_path / "with_videos"
    shutil.copytree(root, copy, ignore=shutil.ignore_patterns("runs"))
    (copy / "videos").mkdir()
    problems = errors(check_session(copy))
    assert any(p.key == "animal.reference_points" for p in problems), problems
    assert observation_sources(load_session(copy)) == ["videos", "keypoints"]


def test_the_sequence_method_on_keypoints_alone_is_refused_naming_the_config(tracked, tmp_path):
    from jaxpose.experiment.config import resolve_config
    from jaxpose.track.pipeline import track_session

    _, root, _ = tracked
    exp = tmp_path / "exp.toml"
    exp.write_text('[fit]\nmethods = ["joint", "sequence"]\n')
    config = resolve_config(exp, root)
    with pytest.raises(JaxposeError, match="needs the session's videos") as err:
        track_session(root, config, run_name="seq")
    assert err.value.key == "fit.methods" and str(exp.name) in str(err.value)
    assert not (root / "runs" / "seq" / "chunks").exists()  # refused before any work
