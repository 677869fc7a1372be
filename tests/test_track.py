"""The tracking loop: run folder, chunks, resume, outputs; end to end on a synthetic session."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from jaxpose.errors import JaxposeError
from jaxpose.experiment.config import experiment_from_dict, resolve_config
from jaxpose.geometry.camera import make_camera
from jaxpose.io.rigfile import write_rig
from jaxpose.track import adapters
from jaxpose.track.pipeline import track_session

LEGS = ("L1", "L2", "L3", "L4", "R1", "R2", "R3", "R4")
N_FRAMES, N_CAMS, J = 11, 3, 5


class _FakeFrontEnd:
    """Carries a state from frame to frame (as the real one tracks marks and tips)."""

    def __init__(self, count=0):
        self.count = count

    def process(self, t, images):
        self.count += 1
        return SimpleNamespace(
            skeleton_dt=np.full((N_CAMS, 20, 30), 0.5, np.float32),
            view_ok=np.ones(N_CAMS, bool),
            value=float(t) + 0.01 * self.count,
            flags=["odd"] if t % 2 else [],
        )

    def state(self):
        return SimpleNamespace(to_arrays=lambda: {"count": np.array(self.count)})


def _make_frontend(session, rig, clicks, config, frames, saved=None):
    """As adapters.make_frontend: from the saved state, or replayed where a chunk has none."""
    state, first, last, _ = saved or ({}, 0, -1, None)
    if state:
        return _FakeFrontEnd(int(state["count"]))
    frontend = _FakeFrontEnd()
    for t in range(first, last + 1):
        frontend.process(t, frames.read(t)[0])
    return frontend


def _fake_fit(fitter, data):
    """A 'fit' whose answer depends on the previous pose and on the front end's state."""
    obs, prev = data
    fab = prev + obs.value
    joint = 0.5 * (prev + fab)
    steps = np.full(len(LEGS), int(10 * obs.value) % 7)
    status = np.where(np.arange(len(LEGS)) == 3, int(obs.value) % 3 == 0, 0)
    return {
        "joints": joint,
        "joints_fabrik": fab,
        "joints_paper": fab + 1,
        "joints_joint": joint,
        "joints_cov": np.broadcast_to(np.eye(3), (*joint.shape, 3)) * obs.value,
        "status": status,
        "steps": steps,
        "cost": np.full(len(LEGS), obs.value),
    }


class _Frames:
    n_frames = N_FRAMES

    def read(self, t):
        return [None] * N_CAMS, []


@pytest.fixture
def fake_session(tmp_path, monkeypatch):
    cams = [f"c{i}" for i in range(N_CAMS)]
    root = tmp_path / "session"
    root.mkdir()
    (root / "session.toml").write_text(f"[recording]\ncameras = {json.dumps(cams)}\n")
    rig = make_camera(
        np.zeros((N_CAMS, 3)),
        [[i * 10.0, 0, 100] for i in range(N_CAMS)],
        [[500.0, 500.0]] * N_CAMS,
        [[15.0, 10.0]] * N_CAMS,
        names=tuple(cams),
        sizes=((30, 20),) * N_CAMS,
    )
    write_rig(root / "calibration.toml", rig)
    rest = np.arange(len(LEGS) * J * 3, dtype=float).reshape(len(LEGS), J, 3)
    model = SimpleNamespace(rest_joints=rest, n_legs=len(LEGS), n_joints=J)
    monkeypatch.setattr(
        adapters, "load_model", lambda s, r, kp, cfg: (model, SimpleNamespace(frame=0), None)
    )
    monkeypatch.setattr(adapters, "has_videos", lambda s: True)
    monkeypatch.setattr(adapters, "open_frames", lambda s: _Frames())
    monkeypatch.setattr(adapters, "make_frontend", _make_frontend)
    monkeypatch.setattr(adapters, "make_fitter", lambda *a: SimpleNamespace())
    monkeypatch.setattr(adapters, "frame_data", lambda obs, prev, kp=None, cov=None: (obs, prev))
    monkeypatch.setattr(adapters, "with_prev", lambda data, prev, cov=None: (data[0], prev))
    monkeypatch.setattr(adapters, "fit_data", _fake_fit)
    monkeypatch.setattr(adapters, "load_keypoints", lambda s, n, rig: None)
    return root


def _cfg(root, chunk=4, **fit):
    return experiment_from_dict(
        {
            "experiment": {"session": str(root)},
            "track": {"chunk_size": chunk, "progress": False, "time_methods": True},
            "fit": fit,
        }
    )


def _poses(run_dir):
    with np.load(run_dir / "poses.npz") as z:
        return {k: z[k] for k in z.files}


def test_outputs_follow_the_dataset_layout(fake_session):
    run = track_session(fake_session, _cfg(fake_session), run_name="a")
    assert run == fake_session / "runs" / "a"
    poses = _poses(run)
    assert set(poses) == {
        "joints",
        "joints_fabrik",
        "joints_paper",
        "joints_joint",
        "joints_cov",
        "status",
        "steps",
        "cost",
        "evidence",
    }
    for k in ("joints", "joints_fabrik", "joints_paper", "joints_joint"):
        assert poses[k].shape == (N_FRAMES, len(LEGS), J, 3) and poses[k].dtype == np.float64
    assert poses["status"].shape == (N_FRAMES, len(LEGS))
    assert np.issubdtype(poses["status"].dtype, np.integer)
    assert poses["steps"].shape == poses["cost"].shape == (N_FRAMES, len(LEGS))
    # frame t started from frame t-1: recompute the fake chain independently
    prev = np.arange(len(LEGS) * J * 3, dtype=float).reshape(len(LEGS), J, 3)
    for t in range(N_FRAMES):
        value = t + 0.01 * (t + 1)
        prev = 0.5 * (prev + prev + value)
        np.testing.assert_allclose(poses["joints"][t], prev)
    rows = (run / "poses.csv").read_text().splitlines()
    assert len(rows) == 1 + N_FRAMES * len(LEGS) * J
    assert rows[0].startswith("frame,leg,joint,x,y,z,status")
    first = rows[1].split(",")
    assert first[:3] == ["0", "L1", "0"]
    assert float(first[3]) == pytest.approx(poses["joints"][0, 0, 0, 0])
    report = json.loads((run / "report.json").read_text())
    assert report["n_frames"] == N_FRAMES and report["frames_lost"] == 0
    assert report["convergence"]["main"]["total"] == N_FRAMES * len(LEGS)
    assert report["convergence"]["main"]["solved"] == int(np.sum(poses["status"] == 0))
    # skeleton_dt is 0.5 everywhere inside the image: RMS 0.5 in views that see the joints
    assert {"skeleton_joint", "skeleton_fabrik"} <= set(report["reprojection_rms_px"])
    assert {"frontend", "fabrik", "paper", "joint", "joint_refinement"} <= set(
        report["ms_per_frame"]
    )
    flagged = {f["frame"] for f in report["flagged_frames"]}
    assert {1, 3, 5} <= flagged
    assert (run / "config.toml").is_file()
    assert not list(fake_session.glob("*.tmp")) and (fake_session / "session.toml").is_file()


@pytest.mark.parametrize("saved_state", [True, False])
def test_interrupted_run_resumes_without_losing_or_changing_frames(
    fake_session, monkeypatch, saved_state
):
    if not saved_state:  # chunks of an older run: a resume replays the finished frames
        monkeypatch.setattr(adapters, "frontend_state", lambda frontend: {})
    full = _poses(track_session(fake_session, _cfg(fake_session), run_name="full"))
    run = track_session(fake_session, _cfg(fake_session), run_name="cut", max_chunks=2)
    chunks = sorted((run / "chunks").glob("chunk_*.npz"))
    assert len(chunks) == 2 and not (run / "poses.npz").exists()
    # a kill mid-write leaves a temporary file of the atomic writer: it must not matter
    (run / "chunks" / ".chunk_000002.npz.abc.tmp").write_bytes(b"half a chunk")
    track_session(fake_session, _cfg(fake_session), run_name="cut", max_chunks=1)
    resumed = _poses(track_session(fake_session, _cfg(fake_session), run_name="cut"))
    for k in full:
        np.testing.assert_array_equal(resumed[k], full[k], err_msg=k)
    report = json.loads((run / "report.json").read_text())
    assert report["resumed"] and report["chunks_finished_before_this_call"] == 3
    assert not list((run / "chunks").glob(".*.tmp"))


def test_a_changed_config_is_refused_unless_forced(fake_session):
    track_session(fake_session, _cfg(fake_session), run_name="x", max_chunks=1)
    with pytest.raises(JaxposeError) as e:
        track_session(fake_session, _cfg(fake_session, max_steps=3), run_name="x")
    assert "fit.max_steps" in e.value.message and "--force" in e.value.message
    with pytest.raises(JaxposeError, match="track.chunk_size"):
        track_session(fake_session, _cfg(fake_session, chunk=5), run_name="x")
    run = track_session(fake_session, _cfg(fake_session, max_steps=3), run_name="x", force=True)
    assert len(list((run / "chunks").glob("chunk_*.npz"))) == 3  # 11 frames in chunks of 4


def test_restart_computes_a_finished_run_again(fake_session):
    """`--force` on the command line starts afresh even where the settings are the same (a
    plain rerun, or ``force`` alone, reuses the finished run)."""
    import json

    run = track_session(fake_session, _cfg(fake_session), run_name="again")
    mtimes = [p.stat().st_mtime_ns for p in sorted((run / "chunks").glob("chunk_*.npz"))]
    track_session(fake_session, _cfg(fake_session), run_name="again", force=True)
    report = json.loads((run / "report.json").read_text())
    assert report["resumed"] and report["chunks_finished_before_this_call"] == 3
    track_session(fake_session, _cfg(fake_session), run_name="again", restart=True)
    report = json.loads((run / "report.json").read_text())
    assert not report["resumed"] and report["chunks_finished_before_this_call"] == 0
    after = [p.stat().st_mtime_ns for p in sorted((run / "chunks").glob("chunk_*.npz"))]
    assert len(after) == 3 and all(b > a for a, b in zip(mtimes, after, strict=True))


def test_variants_fit_the_same_front_end_output(fake_session):
    cfg = experiment_from_dict(
        {
            "experiment": {
                "session": str(fake_session),
                "variants": [{"name": "v_a", "fit": {"terms": {"smooth": 0.0}}}],
            },
            "track": {"chunk_size": 6, "progress": False},
        }
    )
    poses = _poses(track_session(fake_session, cfg, run_name="v"))
    assert "joints_v_a" in poses
    # same fake fit on the same observations from the same start: identical chains
    np.testing.assert_array_equal(poses["joints_v_a"], poses["joints"])


def test_missing_calibration_says_run_calibrate(fake_session):
    (fake_session / "calibration.toml").unlink()
    with pytest.raises(JaxposeError, match="jaxpose calibrate"):
        track_session(fake_session, _cfg(fake_session))


def test_a_run_never_writes_into_its_inputs(fake_session):
    before = {p: p.stat().st_mtime_ns for p in fake_session.rglob("*") if p.is_file()}
    track_session(fake_session, _cfg(fake_session), run_name="ro")
    after = {
        p: p.stat().st_mtime_ns
        for p in fake_session.rglob("*")
        if p.is_file() and "runs" not in p.relative_to(fake_session).parts
    }
    assert after == before
    shutil.rmtree(fake_session / "runs")


# ----------------------------------------------------------------------------- end to end


@pytest.fixture(scope="module")
def tracked_synth(synth_session, tmp_path_factory):
    """The conftest synthetic session (12 frames) with its true calibration, tracked with the
    shipped default config in two calls (interrupted after one chunk, then resumed)."""
    pytest.importorskip("jaxpose.vision.frontend")
    pytest.importorskip("jaxpose.fit.pipeline")
    from jaxpose.experiment.run import run_experiment

    root = tmp_path_factory.mktemp("e2e")
    session = root / "session"
    shutil.copytree(synth_session, session, ignore=shutil.ignore_patterns("runs"))
    config = root / "experiment.toml"
    default = (Path(__file__).resolve().parents[1] / "configs" / "default.toml").as_posix()
    config.write_text(
        f'extends = "{default}"\n'
        '[experiment]\nname = "e2e"\nsession = "session"\noutput = "report"\nsynth = false\n'
        'calibrate = "truth"\nrun = "e2e"\n'
        "[track]\nchunk_size = 5\nprogress = false\ntime_methods = false\n"
    )
    (session / "calibration.toml").write_text((session / "truth" / "calibration.toml").read_text())
    # "killed" after one chunk
    track_session(session, resolve_config(config, session), run_name="e2e", max_chunks=1)
    out = run_experiment(config)  # resumes the same run, then evaluates
    return session, out


@pytest.mark.slow
def test_end_to_end_errors_are_small_and_joint_beats_fabrik(tracked_synth):
    session, out = tracked_synth
    report = json.loads((out / "report.json").read_text())
    assert report["resumed"] and report["chunks_finished_before_this_call"] == 1
    methods = report["evaluation"]["methods"]
    joint, fabrik = methods["joint"], methods["fabrik"]
    assert joint["frames_lost"] == 0
    # the roots come from two-view init clicks (1-3 mm off); everything else is sub-mm
    assert joint["mean"] < 1.5 and joint["p95"] < 5.0, joint
    assert joint["per_joint"]["4"]["mean"] < 0.6, joint["per_joint"]
    assert joint["mean"] < fabrik["mean"], (joint["mean"], fabrik["mean"])
    assert joint["median"] < fabrik["median"], (joint["median"], fabrik["median"])
    # calibration = truth: the alignment is the identity
    assert report["evaluation"]["alignment"]["scale"] == pytest.approx(1.0, abs=1e-9)
    assert (out / "report.md").read_text().count("| joint |") >= 1
    poses = _poses(session / "runs" / "e2e")
    with np.load(session / "truth" / "joints.npz") as z:
        assert poses["joints"].shape == z["joints"].shape


def test_bilinear_sampling_matches_scipy():
    from scipy.ndimage import map_coordinates

    from jaxpose.track.reprojection import bilinear

    rng = np.random.default_rng(3)
    image = rng.random((17, 23))
    xy = np.column_stack([rng.uniform(0, 22, 50), rng.uniform(0, 16, 50)])
    xy[:3] = [[22.0, 16.0], [0.0, 0.0], [22.0, 3.5]]  # the far edges are inside
    ref = map_coordinates(image, [xy[:, 1], xy[:, 0]], order=1)
    np.testing.assert_allclose(bilinear(image, xy), ref, atol=1e-12)
    out = bilinear(image, np.array([[-0.5, 3.0], [3.0, 16.5], [np.nan, 1.0]]))
    assert np.all(np.isnan(out))


def test_track_config_file_needs_no_experiment_table(fake_session, tmp_path):
    config = tmp_path / "fit.toml"
    config.write_text("[track]\nchunk_size = 20\nprogress = false\n[fit]\nmax_steps = 4\n")
    run = track_session(fake_session, resolve_config(config, fake_session), run_name="cfgfile")
    assert len(list((run / "chunks").glob("chunk_*.npz"))) == 1
    assert "max_steps = 4" in (run / "config.toml").read_text()
    # the tracking loop takes parsed configs only (reading files is the experiment's layer)
    with pytest.raises(TypeError, match="resolve_config"):
        track_session(fake_session, config, run_name="cfgfile")


def test_a_leg_found_again_restarts_from_the_rest_pose_carried_with_the_body():
    from jaxpose.fit.model import model_from_joints

    rng = np.random.default_rng(3)
    rest = rng.normal(0, 10, (8, 5, 3))
    model = model_from_joints(rest, tuple(f"L{i}" for i in range(8)))
    t = np.radians(70.0)
    rot = np.array([[np.cos(t), -np.sin(t), 0.0], [np.sin(t), np.cos(t), 0.0], [0.0, 0.0, 1.0]])
    moved = rest @ rot.T + [5.0, -3.0, 1.0]
    prev = moved + rng.normal(0, 4.0, moved.shape)  # last poses, far off
    again = np.zeros(8, bool)
    again[[2, 6]] = True
    obs = SimpleNamespace(roots=moved[:, 0], tip_reacquired=again)
    start = adapters.start_pose(SimpleNamespace(model=model), prev, obs)
    np.testing.assert_allclose(start[again], moved[again], atol=1e-9)
    np.testing.assert_array_equal(start[~again], prev[~again])
    # without the flag (or with none found again) the last pose is the start
    none = SimpleNamespace(roots=moved[:, 0], tip_reacquired=np.zeros(8, bool))
    np.testing.assert_array_equal(adapters.start_pose(None, prev, none), prev)
