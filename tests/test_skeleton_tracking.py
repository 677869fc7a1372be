"""`jaxpose track` of a skeleton session (.slp files, no [keypoints]/[animal] table): chunks,
resume, every node a point or a stated reason, and the record and exports in node names.

One 20-frame, 3-camera scene (tests/skeleton_scene.py); every run tracks it in chunks of 12
frames (2 chunks, each solve 20 frames with its overlap), so the fit compiles once for the
module and the whole-run reference solve reuses it.
"""

from __future__ import annotations

import csv
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import skeleton_scene as scene  # noqa: E402

N_FRAMES, CHUNK = 20, 12


def _config():
    from jaxpose.track.config import TrackConfig, TrackingConfig

    return TrackingConfig(track=TrackConfig(chunk_size=CHUNK, progress=False))


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Path:
    pytest.importorskip("sleap_io")
    return scene.write_session(tmp_path_factory.mktemp("skeleton") / "mouse", N_FRAMES)


@pytest.fixture(scope="module")
def run(session) -> Path:
    from jaxpose.track.pipeline import track_session

    return track_session(session, _config(), "two")


@pytest.fixture(scope="module")
def poses(run):
    from jaxpose.record.poses import read_poses

    return read_poses(run)


def test_two_chunks_equal_one_solve_of_the_whole_run(session, poses):
    from jaxpose.fit.skeleton_fit import fit_skeleton_run
    from jaxpose.fit.skeleton_init import skeleton_problem, skeleton_start
    from jaxpose.io.node_keypoints import read_node_keypoints
    from jaxpose.io.session import load_session
    from jaxpose.track.skeleton_tracking import SOLVER

    skeleton, kp = read_node_keypoints(load_session(session))
    uv, conf = kp.points[:, :, :, 0], kp.confidence[..., 0]
    start = skeleton_start(scene.rig(), uv, conf, skeleton)
    problem = skeleton_problem(scene.rig(), uv, conf, start)
    whole = np.asarray(fit_skeleton_run(problem, start.points, SOLVER).params)
    truth = scene.walk(N_FRAMES)
    err_whole = np.linalg.norm(whole - truth, axis=-1).mean()
    err_run = np.linalg.norm(poses.points - truth, axis=-1).mean()
    assert np.max(np.abs(poses.points - whole)) < 0.02  # mm; the noise is ~0.1 mm
    assert err_run < 0.2 and abs(err_run - err_whole) < 0.005


def test_a_resumed_run_equals_the_run_in_one_call(session, poses):
    from jaxpose.record.poses import read_poses
    from jaxpose.track.pipeline import track_session

    first = track_session(session, _config(), "resumed", max_chunks=1)
    assert not (first / "poses.npz").exists() and (first / "chunks" / "chunk_000000.npz").exists()
    track_session(session, _config(), "resumed")
    np.testing.assert_array_equal(read_poses(first).points, poses.points)


def test_a_node_shared_by_three_chains_is_one_point(poses, run):
    # the neck anchors the head, both forelimbs and the spine: one point, on every edge
    assert poses.point_names == scene.NODES
    assert poses.points.shape == (N_FRAMES, len(scene.NODES), 3)
    truth = scene.walk(N_FRAMES)
    neck = scene.NODES.index("neck")
    for other in ("head", "elbow_L", "elbow_R", "spine"):
        j = scene.NODES.index(other)
        fitted = np.linalg.norm(poses.points[:, neck] - poses.points[:, j], axis=-1)
        true = np.linalg.norm(truth[:, neck] - truth[:, j], axis=-1)
        assert np.max(np.abs(fitted - true)) < 0.3
    with open(run / "poses.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert sum(r["node"] == "neck" and r["frame"] == "3" for r in rows) == 1


def test_the_record_names_the_nodes(run, poses):
    with np.load(run / "poses.npz", allow_pickle=False) as z:
        assert tuple(str(n) for n in z["node_names"]) == scene.NODES
        assert z["points"].shape == (N_FRAMES, len(scene.NODES), 3)
        assert "joints" not in z.files
        skeleton = json.loads(str(z["skeleton"]))
    assert ["neck", "spine"] in skeleton["edges"] and "fore_L" in skeleton["limbs"]
    header = (run / "poses.csv").read_text().splitlines()[0].split(",")
    assert header[:5] == ["frame", "node", "x", "y", "z"]
    report = json.loads((run / "report.json").read_text())
    assert report["nodes"]["not_placed"] == 0 and report["nodes"]["unplaced"] == []
    assert report["convergence"]["main"]["total"] == N_FRAMES * len(scene.NODES)


def test_a_node_no_two_cameras_see_is_nan_and_named(tmp_path):
    from jaxpose.errors import JaxposeError
    from jaxpose.record.poses import read_poses
    from jaxpose.track.pipeline import track_session

    pytest.importorskip("sleap_io")
    root = scene.write_session(tmp_path / "blind", N_FRAMES, blind={"tail": ("cam0", "cam1")})
    # seen by one camera, its neighbour (spine) by three: placed by its ray and the edge
    run = track_session(root, _config(), "one_view")
    assert np.isfinite(read_poses(run).points).all()
    root2 = scene.write_session(tmp_path / "blind2", N_FRAMES, blind={"tail": scene.CAMERAS})
    with pytest.raises(JaxposeError) as err:  # every frame lacks a node: degraded, and told
        track_session(root2, _config(), "none")
    assert "'tail'" in err.value.problem and "never seen by two cameras" in err.value.problem
    report = json.loads((root2 / "runs" / "none" / "report.json").read_text())
    assert report["nodes"]["unplaced"] == [
        {"node": "tail", "frames": N_FRAMES, "why": report["nodes"]["unplaced"][0]["why"]}
    ]
    run2 = track_session(root2, _config(), "none", allow_degraded=True)
    points = read_poses(run2).points
    tail = scene.NODES.index("tail")
    assert np.isnan(points[:, tail]).all() and np.isfinite(np.delete(points, tail, 1)).all()


def test_a_long_gap_is_nan_and_the_console_says_so(tmp_path):
    from typer.testing import CliRunner

    from jaxpose.cli import app
    from jaxpose.record.poses import read_poses

    pytest.importorskip("sleap_io")
    gap = slice(2, 17)  # 15 frames unseen by every camera: longer than the step prior bridges
    root = scene.write_session(
        tmp_path / "gap", N_FRAMES, blind={"tail": scene.CAMERAS}, blind_frames=gap
    )
    config = tmp_path / "exp.toml"
    config.write_text(f"[track]\nchunk_size = {CHUNK}\nprogress = false\n")
    result = CliRunner().invoke(app, ["track", str(root), "--config", str(config)])
    assert result.exit_code == 0, result.output
    assert "node 'tail': no 3D point in 15 frame(s)" in " ".join(result.output.split())
    points = read_poses(root / "runs" / "default").points
    tail = scene.NODES.index("tail")
    assert np.isnan(points[gap, tail]).all()
    assert np.isfinite(np.delete(points, np.r_[gap], 0)).all()


def test_exports_speak_the_nodes(session, run, tmp_path):
    pytest.importorskip("pynwb")
    pytest.importorskip("ezc3d")
    from jaxpose.export import export_run
    from jaxpose.skeleton import Skeleton
    from jaxpose.skeleton.angles import angle_triples

    out = export_run(session, "two", ["nwb", "c3d", "netcdf", "angles"], out_dir=tmp_path)
    files = {p.suffix: p for p in out}
    import ezc3d
    import pynwb
    import xarray as xr

    labels = ezc3d.c3d(str(files[".c3d"]))["parameters"]["POINT"]["LABELS"]["value"]
    assert tuple(labels) == scene.NODES
    with pynwb.NWBHDF5IO(str(files[".nwb"]), "r") as io:
        nwb = io.read()
        skeleton = nwb.processing["behavior"]["Skeletons"].skeletons["animal"]
        nodes = list(skeleton.nodes[:])
        edges = {frozenset((nodes[a], nodes[b])) for a, b in skeleton.edges[:]}
    assert tuple(nodes) == scene.NODES
    assert edges == {frozenset(e) for e in scene.EDGES}
    with xr.open_dataset(files[".nc"]) as ds:
        assert tuple(str(k) for k in ds["keypoints"].values) == scene.NODES
    header = files[".csv"].read_text().splitlines()[0].split(",")
    assert "neck-elbow_L-paw_L_deg" in header and "elbow_L-neck-spine_deg" in header
    assert len(header) == 2 + len(angle_triples(Skeleton(scene.NODES, scene.EDGES)))


def test_check_track_plot_export_through_the_cli(session, tmp_path):
    from typer.testing import CliRunner

    from jaxpose.cli import app

    root = tmp_path / "cli"
    shutil.copytree(session, root, ignore=shutil.ignore_patterns("runs"))
    config = tmp_path / "exp.toml"
    config.write_text(f"[track]\nchunk_size = {CHUNK}\nprogress = false\n")
    runner = CliRunner()
    checked = runner.invoke(app, ["check", str(root)])
    assert checked.exit_code == 0, checked.output
    assert "does not fit" not in checked.output
    tracked = runner.invoke(app, ["track", str(root), "--config", str(config)])
    assert tracked.exit_code == 0, tracked.output
    plotted = runner.invoke(app, ["plot", str(root)])
    assert plotted.exit_code == 0, plotted.output
    plots = root / "runs" / "default" / "plots"
    assert {"trajectories.png", "joint_angles.png", "gait.png"} <= {p.name for p in plots.iterdir()}
    gait = json.loads((plots / "gait.json").read_text())
    assert set(gait["legs"]) == {"fore_L", "fore_R"}  # the limbs only: not the spine, head
    exported = runner.invoke(app, ["export", str(root), "--to", "c3d,angles"])
    assert exported.exit_code == 0, exported.output
    assert (root / "runs" / "default" / "export" / "poses.c3d").is_file()


def test_evaluate_against_truth_per_node(session, run, tmp_path):
    from jaxpose.experiment.evaluate import evaluate_run

    root = tmp_path / "truth"
    shutil.copytree(session, root)
    (root / "truth").mkdir()
    shutil.copy(root / "calibration.toml", root / "truth" / "calibration.toml")
    np.savez(root / "truth" / "joints.npz", joints=scene.walk(N_FRAMES))
    evaluation = evaluate_run(root, "two", quiet=True)
    got = evaluation["methods"]["skeleton"]
    truth = scene.walk(N_FRAMES)
    with np.load(run / "poses.npz") as z:
        mean = np.linalg.norm(z["points"] - truth, axis=-1).mean()
    assert got["mean"] == pytest.approx(mean, rel=1e-4)
    assert set(got["per_leg"]) == set(scene.NODES)


def test_overlays_draw_the_animals_edges(session, poses, tmp_path):
    import cv2

    from jaxpose.io.session import load_session
    from jaxpose.report.overlays import write_overlays
    from jaxpose.report.skeleton_plots import edge_chains

    root = tmp_path / "videos"
    shutil.copytree(session, root, ignore=shutil.ignore_patterns("runs"))
    frames = root / "videos" / "cam0"
    frames.mkdir(parents=True)
    for t in range(3):
        cv2.imwrite(str(frames / f"{t:04d}.png"), np.zeros((*scene.SIZE[::-1], 3), np.uint8))
    chains = edge_chains(poses)
    assert chains.shape == (N_FRAMES, len(scene.EDGES), 2, 3)
    out = tmp_path / "overlays"
    written = write_overlays(
        load_session(root), scene.rig(), chains[:3], out, 1, video=False, legs=()
    )
    (still,) = written
    image = cv2.imread(str(still))
    t = int(still.stem.rsplit("_", 1)[1])
    uv = scene.project(poses.points[t : t + 1])[0, 0]  # cam0
    for a, b in (("neck", "spine"), ("elbow_L", "paw_L")):
        mid = (uv[scene.NODES.index(a)] + uv[scene.NODES.index(b)]) / 2
        x, y = np.round(mid).astype(int)
        assert image[y - 1 : y + 2, x - 1 : x + 2].any(), (a, b)  # on the line between them
