"""Long keypoint sessions in bounded memory: a DeepLabCut CSV read straight into compact
arrays (``movement``'s reader the reference), the robust triangulation in blocks, poses.csv
written a block of frames at a time, and a run tracked in chunks equal to one tracked whole."""

from __future__ import annotations

import csv
import io
import subprocess
import sys
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from test_keypoint_formats import dlc_csv
from toy_scene import toy_rig

from jaxpose.errors import JaxposeError
from jaxpose.io import dlc_csv as lean
from jaxpose.io.keypoints import read_part_table
from jaxpose.io.pose_formats import load_pose_arrays
from jaxpose.record.poses import Names, Poses, _write_poses_csv_rows, poses_csv_text

REPO = Path(__file__).resolve().parents[1]
PARTS = tuple(f"{leg}_{j}" for leg in ("L1", "R1") for j in range(5))


def _detections(rng, rows, animals=1, parts=PARTS):
    values = rng.uniform(0, 640, size=(rows, animals, len(parts), 3))
    values[..., 2] = rng.uniform(0, 1, size=values.shape[:-1])
    values[rng.random(values.shape) < 0.05] = np.nan
    return values[:, 0] if animals == 1 else values


def _arrays(path, individual=None, monkeypatch=None):
    """The file's PoseArrays by this reader, or (``monkeypatch``) by the general path."""
    if monkeypatch is not None:
        monkeypatch.setattr(lean, "read_dlc_csv", lambda *a: None)
    return load_pose_arrays(path, "DeepLabCut", 3 if individual is None else 4, individual)


@pytest.mark.parametrize("case", ["reordered", "image_paths", "multi_animal"])
def test_the_csv_reader_gives_movements_arrays(tmp_path, monkeypatch, case):
    rng = np.random.default_rng(1)
    rows, individual, index, animals = 30, None, None, None
    if case == "reordered":
        index = rng.permutation(np.arange(5, 5 + rows))
    elif case == "image_paths":
        index = [f"labeled-data/vid/img{k:03d}.png" for k in range(0, 2 * rows, 2)]
    else:
        animals, individual = ["m1", "m2"], "m2"
    values = _detections(rng, rows, 1 if animals is None else 2)
    path = dlc_csv(tmp_path / "cam0.csv", values, index, PARTS, animals)
    assert lean.read_dlc_csv(path, 3 if animals is None else 4, individual) is not None
    got = _arrays(path, individual)
    want = _arrays(path, individual, monkeypatch)
    assert got.parts == want.parts and got.individual == want.individual
    np.testing.assert_array_equal(got.frames, want.frames)
    np.testing.assert_array_equal(got.position, want.position)  # NaN = NaN
    np.testing.assert_array_equal(got.confidence, want.confidence)


def test_a_cell_that_is_no_number_is_still_named_with_its_line(tmp_path):
    path = dlc_csv(tmp_path / "cam0.csv", _detections(np.random.default_rng(2), 6), parts=PARTS)
    lines = path.read_text().splitlines()
    cells = lines[5].split(",")
    cells[4] = "oops"
    lines[5] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    assert lean.read_dlc_csv(path, 3, None) is None  # left to the general path
    with pytest.raises(JaxposeError, match="line 6") as e:
        read_part_table(path)
    assert "'oops'" in str(e.value)


def test_reading_a_long_file_peaks_at_a_few_times_its_numbers(tmp_path):
    """A 3,000-frame file of 42 body parts: the read's peak (tracemalloc: numpy's and
    Python's allocations) within 4x the table it returns: a few copies of the numbers, never
    the file as Python objects (3.2x measured)."""
    parts = tuple(f"p{k}" for k in range(42))
    rng = np.random.default_rng(3)
    small = dlc_csv(tmp_path / "small.csv", _detections(rng, 5, parts=parts), parts=parts)
    path = dlc_csv(tmp_path / "long.csv", _detections(rng, 3000, parts=parts), parts=parts)
    read_part_table(small)  # imports and first-call caches outside the measurement
    tracemalloc.start()
    try:
        table = read_part_table(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert table.values.shape == (3000, 42, 3)
    assert peak < 4 * table.values.nbytes, peak / table.values.nbytes


def test_reading_a_csv_imports_neither_movement_nor_xarray(tmp_path):
    """Their imports alone are ~190 MB of a `track` process and seconds of its start-up."""
    path = dlc_csv(tmp_path / "cam0.csv", _detections(np.random.default_rng(6), 4), parts=PARTS)
    code = (
        "import sys; from jaxpose.io.keypoints import read_part_table; "
        f"read_part_table({str(path)!r}); "
        "print(sorted(m for m in ('movement', 'xarray') if m in sys.modules))"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, check=True
    )
    assert done.stdout.strip() == "[]", done.stdout + done.stderr


def test_the_robust_triangulation_in_blocks_equals_one_call(monkeypatch):
    import importlib

    tri = importlib.import_module("jaxpose.geometry.triangulate")
    from jaxpose.geometry.camera import project_rig

    rig = toy_rig()
    rng = np.random.default_rng(4)
    # 128 points, blocks of 64: three compiled shapes in all (whole, block, the search's)
    points = rng.uniform(-5, 5, size=(128, 3))
    uv = np.asarray(project_rig(rig, points)) + rng.normal(0, 0.3, size=(2, 128, 2))
    uv[0, ::7] += 40.0  # a view that disagrees: the subset search's points
    uv[1, ::11] = np.nan
    whole = tri.triangulate_robust_many(rig, uv, threshold_px=5.0)
    monkeypatch.setattr(tri, "ROBUST_BLOCK", 64)
    blocks = tri.triangulate_robust_many(rig, uv, threshold_px=5.0)
    for a, b in zip(whole, blocks, strict=True):
        np.testing.assert_array_equal(a, b)


def _reference_csv(poses: Poses) -> str:
    """poses.csv row by row (the writer before it wrote blocks)."""

    def cell(v):
        return "" if not np.isfinite(v) else f"{v:.6f}"

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    methods = list(poses.methods)
    w.writerow(
        ["frame", "leg", "joint", "x", "y", "z", "status", "steps", "cost", "std_x", "std_y"]
        + ["std_z"]
        + [f"{a}_{m}" for m in methods for a in "xyz"]
    )
    std = np.sqrt(np.clip(np.diagonal(poses.cov, axis1=-2, axis2=-1), 0.0, None))
    for t in range(poses.n_frames):
        for li, leg in enumerate(poses.names.legs):
            for j in range(poses.joints.shape[2]):
                row = [t, leg, j, *map(cell, poses.joints[t, li, j])]
                row += [int(poses.status[t, li]), int(poses.steps[t, li]), cell(poses.cost[t, li])]
                row += [*map(cell, std[t, li, j])]
                for m in methods:
                    row += [*map(cell, poses.methods[m][t, li, j])]
                w.writerow(row)
    return buf.getvalue()


def test_poses_csv_in_blocks_equals_the_row_by_row_writer():
    rng = np.random.default_rng(5)
    names = Names.of(("L1", "nan_leg"), 3)  # a leg whose name holds "nan" keeps it
    poses = Poses.empty(7, names, ["fabrik", "joint"])
    poses.joints[:] = rng.normal(0, 50, poses.joints.shape)
    poses.joints[rng.random(poses.joints.shape) < 0.1] = np.nan
    poses.joints[0, 0, 0] = (np.inf, -np.inf, -0.0)
    poses.methods["joint"][:] = poses.joints
    poses.cov[:] = rng.normal(0, 1, poses.cov.shape)
    poses.status[:] = rng.integers(-1, 4, poses.status.shape)
    poses.steps[:] = rng.integers(0, 30, poses.steps.shape)
    poses.cost[:] = rng.random(poses.cost.shape)
    poses.cost[2, 1] = np.nan
    buf = io.StringIO()
    _write_poses_csv_rows(buf, poses, frames_per_block=3)  # blocks of 3, 3 and 1 frames
    want = _reference_csv(poses)
    assert buf.getvalue() == want
    assert poses_csv_text(poses) == want


def test_a_run_tracked_in_chunks_equals_one_tracked_whole(tmp_path):
    """12 keypoint frames tracked in chunks of 4 (each chunk starts from the last one's
    final pose) and in one chunk: the same poses, bit for bit (the chunks share the
    25-frame compiled loop)."""
    from jaxpose.synth.writer import write_synthetic_session
    from jaxpose.track.config import TrackConfig, TrackingConfig
    from jaxpose.track.pipeline import track_session

    root = tmp_path / "session"
    only = {"output": {"videos": False, "boards": False, "init": False, "keypoints": True}}
    write_synthetic_session(root, frames=12, seed=3, overrides=only)
    runs = {}
    for size in (4, 12):
        cfg = TrackingConfig(track=TrackConfig(chunk_size=size, progress=False))
        run = track_session(root, cfg, f"c{size}")
        with np.load(run / "poses.npz") as z:
            runs[size] = {k: z[k] for k in z.files}
        runs[size]["csv"] = (run / "poses.csv").read_text()
        assert len(list((run / "chunks").glob("chunk_*.npz"))) == 12 // size
    chunked, whole = runs[4], runs[12]
    assert chunked.keys() == whole.keys()
    for key in whole:
        np.testing.assert_array_equal(chunked[key], whole[key], err_msg=key)
    assert np.isfinite(whole["joints"]).all()


def _chunk(rng, a, fit, method, n=3, legs=2, joints=3, cams=2, joints_too=True):
    from jaxpose.record.chunks import FINAL, Chunk, FitChunk, Residuals
    from jaxpose.record.chunks import KEYPOINTS as KP

    pose = (n, legs, joints, 3)
    solve = FitChunk(
        rng.integers(0, 3, (n, legs)), rng.integers(0, 9, (n, legs)), rng.random((n, legs)),
        rng.random(n), rng.normal(size=pose[1:]),
    )  # fmt: skip
    scored = FINAL if joints_too else method
    return Chunk(
        frames=np.arange(a, a + n),
        fits={fit: solve},
        methods={method: rng.normal(size=pose)},
        method_covs={} if joints_too else {method: rng.normal(size=(*pose, 3))},
        residuals={scored: Residuals(rng.random((n, cams)), rng.integers(1, 9, (n, cams)), KP)},
        joints=rng.normal(size=pose) if joints_too else None,
        cov=rng.normal(size=(*pose, 3)) if joints_too else None,
        times_s={"read": rng.random(n)},
        flags={a + 1: ["a flag"]},
    )  # fmt: skip


def test_the_finished_run_read_chunk_by_chunk_equals_the_chunks_read_whole(tmp_path):
    """poses.npz's arrays and everything the report reads, with a sequence stage folded in."""
    from jaxpose.record.chunks import read_chunk, write_chunk
    from jaxpose.track.finished_run import assemble_streamed
    from jaxpose.track.summary import assemble

    rng = np.random.default_rng(7)
    for k, a in enumerate((0, 3)):
        write_chunk(tmp_path, k, _chunk(rng, a, "main", "joint"))
        write_chunk(
            tmp_path, k, _chunk(rng, a, "sequence", "sequence", joints_too=False), "sequence"
        )

    def fold(k, chunk):
        stage = read_chunk(tmp_path, k, ["sequence"], ("fabrik", "paper", "joint"), "sequence")
        return chunk.with_sequence(stage, "sequence")

    methods, names = ["joint", "sequence"], Names.of(("L1", "R1"), 3)
    whole = [
        fold(k, read_chunk(tmp_path, k, ["main"], ("fabrik", "paper", "joint"))) for k in (0, 1)
    ]
    want = assemble(whole, 8, names, methods, [])
    got, kept = assemble_streamed(tmp_path, 2, ["main"], 8, names, methods, [], fold)
    for key, value in want.to_arrays().items():
        np.testing.assert_array_equal(got.to_arrays()[key], value, err_msg=key)
    for light, full in zip(kept, whole, strict=True):
        assert light.joints is None and not light.methods and not light.sequence.methods
        assert dict(light.flags) == dict(full.flags)
        for part in ("all_fits", "all_residuals", "timings_s"):
            a, b = getattr(light, part)(), getattr(full, part)()
            assert list(a) == list(b), part
            for name in b:  # the arrays are small: their reprs are their values
                assert repr(a[name]) == repr(b[name]), (part, name)
