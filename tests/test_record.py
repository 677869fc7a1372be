"""The run record (jaxpose.record): each file of a run has one writer and one reader, and
files written before the record existed read back the same."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import numpy as np
import pytest

from jaxpose.errors import JaxposeError
from jaxpose.io.atomic import save_npz
from jaxpose.record.poses import Names, Poses, read_poses, write_poses

PACKAGE = Path(__file__).resolve().parents[1] / "jaxpose"
RECORD = PACKAGE / "record"
# a run's files: named (opened, built as a path) only by the record's modules
RUN_FILES = {"poses.npz", "poses.csv", "body_points.csv"}


def _file_names_in(path: Path) -> set[str]:
    """The string constants of a module that are exactly a run file's name (f-strings and
    docstrings aside: messages may mention the files)."""
    text = path.read_text()
    if not any(name in text for name in RUN_FILES):
        return set()
    tree = ast.parse(text)
    inside_fstrings = {
        id(n) for j in ast.walk(tree) if isinstance(j, ast.JoinedStr) for n in ast.walk(j)
    }
    return {
        n.value
        for n in ast.walk(tree)
        if isinstance(n, ast.Constant) and id(n) not in inside_fstrings and n.value in RUN_FILES
    }


def test_only_the_record_names_a_runs_files():
    named = {
        str(p.relative_to(PACKAGE)): sorted(found)
        for p in PACKAGE.rglob("*.py")
        if RECORD not in p.parents and (found := _file_names_in(p))
    }
    assert named == {}


def _old_run(n_frames=4, n_legs=2, n_joints=3, body=True) -> dict[str, np.ndarray]:
    """poses.npz as jaxpose wrote it before the record: arrays in the file's order."""
    rng = np.random.default_rng(0)
    shape = (n_frames, n_legs, n_joints, 3)
    arrays = {f"joints_{m}": rng.normal(size=shape) for m in ("fabrik", "paper", "joint", "v1")}
    arrays["joints"] = arrays["joints_joint"].copy()
    arrays["joints"][0] = np.nan
    arrays["joints_cov"] = rng.normal(size=(*shape, 3))
    arrays["status"] = rng.integers(-1, 3, size=shape[:2]).astype(np.int64)
    arrays["steps"] = rng.integers(0, 30, size=shape[:2]).astype(np.int64)
    arrays["cost"] = rng.normal(size=shape[:2])
    if body:
        arrays["body_points"] = rng.normal(size=(n_frames, 2, 3))
        arrays["body_point_names"] = np.array(["body_0", "body_1"])
    return arrays


def _arrays(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


@pytest.mark.parametrize("body", [True, False])
def test_an_old_poses_file_reads_and_writes_back_the_same(tmp_path, body):
    old = _old_run(body=body)
    save_npz(tmp_path / "a" / "poses.npz", **old)
    poses = read_poses(tmp_path / "a", Names.of(("L1", "R1"), 0, ("cam0",)))
    assert list(poses.methods) == ["fabrik", "paper", "joint", "v1"]
    assert poses.names.nodes == ("L1_0", "L1_1", "L1_2", "R1_0", "R1_1", "R1_2")
    assert poses.body_point_names == (("body_0", "body_1") if body else ())
    write_poses(tmp_path / "b", poses)
    new = _arrays(tmp_path / "b" / "poses.npz")
    assert list(new) == list(old)  # the same keys, in the same order
    for k, v in old.items():
        assert new[k].dtype == v.dtype and new[k].shape == v.shape
        np.testing.assert_array_equal(new[k], v)


def test_a_run_without_covariances_or_solver_figures_reads(tmp_path):
    joints = np.zeros((2, 1, 2, 3))
    save_npz(tmp_path / "poses.npz", joints=joints, joints_paper=joints + 1)
    poses = read_poses(tmp_path)
    assert poses.cov is None and poses.status is None
    assert poses.keys() == ("joints_paper", "joints")
    np.testing.assert_array_equal(poses.joints_of("joints_paper"), joints + 1)
    with pytest.raises(KeyError):
        poses.joints_of("joints_cov")


def test_missing_and_foreign_files_are_clear_errors(tmp_path):
    run = tmp_path / "session" / "runs" / "r"
    (tmp_path / "session" / "runs" / "other").mkdir(parents=True)
    with pytest.raises(JaxposeError, match="has no poses.npz. Runs here: other") as info:
        read_poses(run)
    assert "jaxpose track" in info.value.message and info.value.file.name == "poses.npz"
    save_npz(run / "poses.npz", joints=np.zeros((1, 1, 1, 3)), mystery=np.zeros(1))
    with pytest.raises(JaxposeError, match="mystery"):
        read_poses(run)


def test_empty_poses_are_not_tracked(tmp_path):
    poses = Poses.empty(3, Names.of(("L1",), 2), ["joint"])
    assert np.all(poses.status == -1) and np.all(np.isnan(poses.methods["joint"]))
    assert poses.cov.shape == (3, 1, 2, 3, 3)


# the keys of a chunk file: built and parsed only by jaxpose.record.chunks
CHUNK_KEY_PARTS = {
    "status_", "steps_", "cost_", "carry_", "carrycov_", "rsq_", "rcnt_", "ksq_", "kcnt_",
    "frontend_", "time_fit_", "chunk_", "_meta",
}  # fmt: skip


def _chunk_key_parts_in(path: Path) -> set[str]:
    text = path.read_text()
    if not any(part in text for part in CHUNK_KEY_PARTS):
        return set()
    return {
        n.value
        for n in ast.walk(ast.parse(text))
        if isinstance(n, ast.Constant) and isinstance(n.value, str) and n.value in CHUNK_KEY_PARTS
    }


def test_only_the_record_builds_or_parses_a_chunks_keys():
    named = {
        str(p.relative_to(PACKAGE)): sorted(found)
        for p in PACKAGE.rglob("*.py")
        if RECORD not in p.parents and (found := _chunk_key_parts_in(p))
    }
    assert named == {}


def _old_chunk(n=3, legs=2, joints=3, cams=2) -> tuple[dict[str, np.ndarray], dict]:
    """A chunk file's arrays as jaxpose wrote them before the record (an image run with a
    variant whose name has underscores, and the methods timed)."""
    rng = np.random.default_rng(1)
    pose = (n, legs, joints, 3)
    out: dict[str, np.ndarray] = {}
    for fit in ("main", "no_smooth"):
        out[f"status_{fit}"] = rng.integers(0, 3, (n, legs))
        out[f"steps_{fit}"] = rng.integers(0, 9, (n, legs))
        out[f"cost_{fit}"] = rng.normal(size=(n, legs))
    out["joints"], out["joints_cov"] = rng.normal(size=pose), rng.normal(size=(*pose, 3))
    for m in ("fabrik", "paper", "joint", "no_smooth"):
        out[f"joints_{m}"] = rng.normal(size=pose)
    out["cov_no_smooth"] = rng.normal(size=(*pose, 3))
    for m in ("fabrik", "paper", "joint", "final", "no_smooth"):
        out[f"rsq_{m}"], out[f"rcnt_{m}"] = (
            rng.normal(size=(n, cams)),
            rng.integers(0, 9, (n, cams)),
        )
    out["frames"] = np.arange(10, 10 + n)
    for k in ("read", "frontend", "prepare", "fit_main", "fit_main_fabrik_only", "fit_no_smooth"):
        out[f"time_{k}"] = rng.random(n)
    for fit in ("main", "no_smooth"):
        out[f"carry_{fit}"], out[f"carrycov_{fit}"] = (
            rng.normal(size=pose[1:]),
            np.eye(3) + 0 * (rng.normal(size=(*pose[1:], 3))),
        )
    out["frontend_last_frame"], out["frontend_roots"] = np.array(12), rng.normal(size=(legs, 3))
    return out, {"first_frame": 10, "last_frame": 12, "flags": {"11": ["cam1: no tip"]}}


def test_an_old_chunk_reads_typed_and_writes_back_the_same(tmp_path):
    from jaxpose.record.chunks import chunk_path, load_chunk, read_chunk, write_chunk

    arrays, meta = _old_chunk()
    save_npz(chunk_path(tmp_path, 0), **arrays, _meta=np.array(json.dumps(meta)))
    chunk = read_chunk(tmp_path, 0, ["main", "no_smooth"], ("fabrik", "paper", "joint"))
    assert list(chunk.fits) == ["main", "no_smooth"]
    assert (
        list(chunk.fits["main"].time_only_s) == ["fabrik"]
        and not chunk.fits["no_smooth"].time_only_s
    )
    assert list(chunk.methods) == ["fabrik", "paper", "joint", "no_smooth"]
    assert list(chunk.residuals) == ["fabrik", "paper", "joint", "final", "no_smooth"]
    assert chunk.residuals["final"].source == "skeleton"
    assert (chunk.first_frame, chunk.last_frame, dict(chunk.flags)) == (
        10,
        12,
        {11: ["cam1: no tip"]},
    )
    assert set(chunk.frontend) == {"last_frame", "roots"}
    assert list(chunk.timings_s()) == [
        "read", "frontend", "prepare", "fit_main", "fit_main_fabrik_only", "fit_no_smooth"
    ]  # fmt: skip
    write_chunk(tmp_path / "again", 0, chunk)
    back, back_meta = load_chunk(tmp_path / "again", 0)
    assert back_meta == meta and set(back) == set(arrays)
    for k, v in arrays.items():
        assert back[k].dtype == v.dtype
        np.testing.assert_array_equal(back[k], v)


def test_a_sequence_chunk_folded_in_is_the_runs_answer(tmp_path):
    from jaxpose.record.chunks import FINAL, Chunk, FitChunk, Residuals

    arrays, _ = _old_chunk()
    main = Chunk(
        frames=np.arange(3),
        fits={
            "main": FitChunk(
                arrays["status_main"], arrays["steps_main"], arrays["cost_main"], np.ones(3)
            )
        },
        joints=arrays["joints"],
        residuals={FINAL: Residuals(np.zeros((3, 2)), np.ones((3, 2)), "skeleton")},
        times_s={"read": np.ones(3)},
    )
    seq_fit = FitChunk(
        arrays["status_no_smooth"], arrays["steps_no_smooth"], arrays["cost_no_smooth"], np.ones(3)
    )
    stage = Chunk(
        frames=np.arange(3),
        fits={"sequence": seq_fit},
        methods={"sequence": arrays["joints_fabrik"]},
        method_covs={"sequence": arrays["cov_no_smooth"]},
        residuals={"sequence": Residuals(np.ones((3, 2)), np.ones((3, 2)), "skeleton")},
        times_s={"read": np.ones(3)},
    )
    both = main.with_sequence(stage, "sequence")
    assert both.answer_fit == "sequence" and both.final_joints is arrays["joints_fabrik"]
    assert both.final_cov is arrays["cov_no_smooth"]
    assert both.all_residuals()[FINAL] is stage.residuals["sequence"]
    assert list(both.timings_s()) == ["read", "fit_main", "read_sequence", "fit_sequence"]
    with pytest.raises(ValueError):
        main.with_sequence(Chunk(frames=np.arange(1, 4), fits={}), "sequence")


def test_only_the_record_names_report_json():
    found = {
        str(p.relative_to(PACKAGE))
        for p in PACKAGE.rglob("*.py")
        if RECORD not in p.parents
        and "report.json" in p.read_text()
        and any(
            isinstance(n, ast.Constant) and n.value == "report.json"
            for n in ast.walk(ast.parse(p.read_text()))
        )
    }
    assert found == set(), found  # the run summary reads it through the record too


def test_a_report_reads_and_writes_back_the_same(tmp_path):
    from jaxpose.record.report import RunReport, read_report, write_report

    text = json.dumps(
        {
            "session": "s",
            "frames": [0, 4],
            "timings_s": {"read": 0.5, "setup": 1.0},
            "flagged_frames": [{"frame": 2, "flags": ["x"]}],
            "degraded": [],
            "evaluation": {"methods": {"joint": {"mean": None}}},
            "from_a_newer_jaxpose": {"a": 1},
        },
        indent=1,
    )
    (tmp_path / "report.json").write_text(text)
    report = read_report(tmp_path)
    assert report.frames == [0, 4] and report.degraded == [] and report.sequence is None
    assert report.other == {"from_a_newer_jaxpose": {"a": 1}}
    write_report(tmp_path / "again", report.replace(ms_per_frame={"joint": float("nan")}))
    again = read_report(tmp_path / "again")
    assert again.ms_per_frame == {"joint": None}  # NaN is written as null
    write_report(tmp_path / "same", report)
    assert (tmp_path / "same" / "report.json").read_text() == text
    assert read_report(tmp_path / "none") == RunReport()
