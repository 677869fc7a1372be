"""What a finished run writes: poses.npz, poses.csv (the chunks joined) and the run report."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any

import numpy as np

from jaxpose.io.atomic import save_npz, write_text

# poses.npz: these keys per DATASET.md, plus joints_<variant> for each fit variant of the run
POSE_KEYS = (
    "joints",
    "joints_fabrik",
    "joints_paper",
    "joints_joint",
    "joints_cov",
    "status",
    "steps",
    "cost",
)
NOT_TRACKED = -1  # status of a frame outside the tracked range


def empty_poses(
    n_frames: int, n_legs: int, n_joints: int, methods: list[str]
) -> dict[str, np.ndarray]:
    """poses.npz arrays for a whole recording before anything is tracked (NaN, not tracked).

    ``joints_cov`` (frames, legs, J, 3, 3) mm² is the covariance of ``joints`` (the joint
    solve's Gauss–Newton estimate; NaN where none ran)."""
    out = {f"joints_{m}": np.full((n_frames, n_legs, n_joints, 3), np.nan) for m in methods}
    out["joints"] = np.full((n_frames, n_legs, n_joints, 3), np.nan)
    out["joints_cov"] = np.full((n_frames, n_legs, n_joints, 3, 3), np.nan)
    out["status"] = np.full((n_frames, n_legs), NOT_TRACKED, dtype=np.int64)
    out["steps"] = np.zeros((n_frames, n_legs), dtype=np.int64)
    out["cost"] = np.full((n_frames, n_legs), np.nan)
    return out


def write_poses(run_dir: Path, poses: dict[str, np.ndarray]) -> Path:
    """poses.npz, atomically."""
    return save_npz(run_dir / "poses.npz", **poses)


def _cell(v: float) -> str:
    """A CSV cell: mm to 1e-6, empty for NaN."""
    return "" if not np.isfinite(v) else f"{v:.6f}"


def poses_csv_text(poses: dict[str, np.ndarray], legs: tuple[str, ...], methods: list[str]) -> str:
    """One row per frame and joint: frame, leg, joint, x, y, z, status, steps, cost, std_x,
    std_y, std_z (mm, the square roots of ``joints_cov``'s diagonal), then x_<method>,
    y_<method>, z_<method> for each method (empty cell = NaN)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    header = ["frame", "leg", "joint", "x", "y", "z", "status", "steps", "cost"]
    header += ["std_x", "std_y", "std_z"]
    for m in methods:
        header += [f"x_{m}", f"y_{m}", f"z_{m}"]
    w.writerow(header)
    joints = poses["joints"]
    n_frames, n_legs, n_joints, _ = joints.shape
    per_method = [poses[f"joints_{m}"] for m in methods]
    cov = poses.get("joints_cov")
    if cov is None:
        std = np.full_like(joints, np.nan)
    else:
        std = np.sqrt(np.clip(np.diagonal(cov, axis1=-2, axis2=-1), 0.0, None))

    for t in range(n_frames):
        for li in range(n_legs):
            st, sp, co = poses["status"][t, li], poses["steps"][t, li], poses["cost"][t, li]
            for j in range(n_joints):
                row = [
                    t,
                    legs[li],
                    j,
                    *(_cell(v) for v in joints[t, li, j]),
                    int(st),
                    int(sp),
                    _cell(co),
                    *(_cell(v) for v in std[t, li, j]),
                ]
                for arr in per_method:
                    row += [_cell(v) for v in arr[t, li, j]]
                w.writerow(row)
    return buf.getvalue()


def write_poses_csv(run_dir: Path, poses, legs, methods) -> Path:
    return write_text(run_dir / "poses.csv", poses_csv_text(poses, legs, methods))


def write_body_points_csv(run_dir: Path, arrays: dict[str, np.ndarray]) -> Path:
    """body_points.csv: one row per frame and body point: frame, point, x, y, z (mm; empty
    cells where the frame has no body pose)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["frame", "point", "x", "y", "z"])
    names = [str(n) for n in arrays["body_point_names"]]
    for t, frame in enumerate(arrays["body_points"]):
        for name, p in zip(names, frame, strict=True):
            w.writerow([t, name, *(_cell(v) for v in p)])
    return write_text(run_dir / "body_points.csv", buf.getvalue())


def json_ready(value: Any) -> Any:
    """Plain JSON values (NaN/inf as null, numpy as Python)."""
    if isinstance(value, dict):
        return {str(k): json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_ready(value.tolist())
    if isinstance(value, np.generic):
        return json_ready(value.item())
    if isinstance(value, float) and not np.isfinite(value):
        return None
    if isinstance(value, Path):
        return str(value)
    return value


def write_report(run_dir: Path, report: dict) -> Path:
    """report.json, atomically."""
    return write_text(run_dir / "report.json", json.dumps(json_ready(report), indent=1))


def read_report(run_dir: Path) -> dict:
    f = run_dir / "report.json"
    return json.loads(f.read_text()) if f.is_file() else {}
