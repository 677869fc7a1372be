"""`jaxpose track` of a skeleton session: any animal's named nodes, chunk by chunk.

A session whose skeleton comes from its pose files or ``[skeleton]`` (no ``[keypoints]``
legs) is fitted by :class:`~jaxpose.fit.skeleton_fit.SkeletonLM`: every node of every frame
of a chunk in one solve, each node once whatever the number of edges through it. The start,
the lengths and the noise levels are measured once on the whole tracked range
(:func:`~jaxpose.fit.skeleton_init.skeleton_start`), so every chunk fits the same problem.
Each chunk is fitted with the :data:`OVERLAP` frames before it (refitted, not kept), so the
step prior holds across chunk boundaries; every chunk's solve has the same shape (the last is
padded with unseen frames), so it compiles once. Chunks are saved as they finish, like any
run's (:mod:`jaxpose.record.chunks`), and a re-run resumes after the last finished one.

Node-frames without the views to place them are NaN, each such node named with its frame
count and reason in report.json (``nodes``) and in the console
(:mod:`jaxpose.track.node_support`); they count toward the run's degradation rule.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import equinox as eqx
import jax
import numpy as np
import tomli_w

import jaxpose
from jaxpose.check.rig_sanity import refuse_broken_rig
from jaxpose.errors import JaxposeError
from jaxpose.fit.skeleton_fit import SkeletonLM, fit_skeleton_run, total_cost
from jaxpose.fit.skeleton_init import skeleton_problem, skeleton_start
from jaxpose.geometry.camera import project_rig
from jaxpose.io.atomic import write_text
from jaxpose.io.node_keypoints import read_node_keypoints
from jaxpose.io.session import Session
from jaxpose.record.chunks import (
    FINAL,
    KEYPOINTS,
    MAIN,
    STAGE_TIMES,
    Chunk,
    FitChunk,
    Residuals,
    finished_chunks,
    read_chunk,
    write_chunk,
)
from jaxpose.record.poses import Names, write_poses, write_poses_csv
from jaxpose.record.report import report_path, write_report
from jaxpose.track.node_support import MAX_GAP, node_support, unplaced_lines
from jaxpose.track.store import file_digest, prepare_run

METHOD = "skeleton"
"""The method's name in the run's files (``points_skeleton`` in poses.npz)."""

OVERLAP = 8
"""Frames before each chunk fitted with it (and dropped), so its first frame has a past."""

SOLVER = SkeletonLM(max_steps=100)
"""The chunks' solver: more steps than the fit's default (60), which a chunk of the DANNCE
mouse's non-consecutive samples used up (the step prior barely couples them)."""


def _manifest(cfg, session: Session, skeleton, frames, n_total: int) -> dict:
    from jaxpose.track.pipeline import _config_manifest

    folder = session.root / "keypoints"
    files = sorted(str(p.relative_to(session.root)) for p in folder.iterdir() if p.is_file())
    return {
        "version": 1,
        "jaxpose": jaxpose.__version__,
        "config": _config_manifest(cfg),
        "skeleton": skeleton.to_dict(),
        "skeleton_fit": {
            "overlap": OVERLAP,
            "max_gap": MAX_GAP,
            "method": METHOD,
            "max_steps": SOLVER.max_steps,
        },
        "inputs": {
            name: file_digest(session.root / name)
            for name in ("session.toml", "calibration.toml", *files)
        },
        "frames": list(frames),
        "recording_frames": n_total,
    }


@eqx.filter_jit
def _frame_costs(problem, xs):
    """Each frame's share of the objective: its reprojection and length terms (its steps
    are between frames and belong to none)."""

    def one(x, uv, w):
        single = eqx.tree_at(lambda p: (p.points_2d, p.weights), problem, (uv[None], w[None]))
        return total_cost(single, x[None])

    return jax.vmap(one)(xs, problem.points_2d, problem.weights)


def _residuals(rig, xs: np.ndarray, uv: np.ndarray, w: np.ndarray) -> Residuals:
    """Per frame and camera, the squared reprojection errors (px²) of the seen nodes."""
    proj = np.asarray(jax.vmap(lambda x: project_rig(rig, x))(xs))  # (n, cams, N, 2)
    seen = (w > 0) & np.all(np.isfinite(uv), axis=-1) & np.all(np.isfinite(proj), axis=-1)
    err = np.where(seen[..., None], proj - np.where(seen[..., None], uv, 0.0), 0.0)
    return Residuals(np.sum(err**2, axis=(-1, -2)), seen.sum(-1).astype(float), KEYPOINTS)


def _window(arr: np.ndarray, lo: int, hi: int, size: int, fill) -> np.ndarray:
    """``arr[lo:hi]`` padded to ``size`` frames with ``fill`` (None: the last frame)."""
    part = arr[lo:hi]
    pad = size - len(part)
    if pad <= 0:
        return part
    shape = (pad, *part.shape[1:])
    tail = np.repeat(part[-1:], pad, axis=0) if fill is None else np.full(shape, fill)
    return np.concatenate([part, tail])


def fit_chunk(rig, uv, conf, measured, a: int, b: int, first: int, size: int, solver) -> Chunk:
    """Frames ``a..b`` fitted with up to :data:`OVERLAP` frames before them (not before
    ``first``, the run's first frame), in a window of ``size`` frames.

    Args:
        uv, conf: ``(frames, cams, N, 2)`` px and ``(frames, cams, N)`` over the tracked range
            (index 0 = frame ``first``).
        measured: :func:`skeleton_start`'s result on the same range.
    """
    lo = max(a - OVERLAP, first)
    i0, i1 = lo - first, b - first
    xs0 = _window(np.asarray(measured.points), i0, i1, size, None)
    uv_w = _window(uv, i0, i1, size, np.nan)
    conf_w = _window(conf, i0, i1, size, 0.0)
    problem = skeleton_problem(rig, uv_w, conf_w, measured)
    t0 = time.perf_counter()
    res = fit_skeleton_run(problem, xs0, solver)
    xs = np.asarray(res.params)
    seconds = time.perf_counter() - t0
    keep = slice(a - lo, b - lo)
    n, n_nodes = b - a, xs.shape[1]
    points = xs[keep]
    costs = np.asarray(_frame_costs(problem, res.params))[keep]
    joints = points[:, :, None, :]
    residuals = _residuals(rig, points, uv_w[keep], conf_w[keep])
    fit = FitChunk(
        status=np.full((n, n_nodes), int(res.status), np.int64),
        steps=np.full((n, n_nodes), int(res.steps), np.int64),
        cost=np.repeat(costs[:, None] / n_nodes, n_nodes, axis=1),
        time_s=np.full(n, seconds / n),
        carry=joints[-1],
    )
    return Chunk(
        frames=np.arange(a, b),
        fits={MAIN: fit},
        methods={METHOD: joints},
        residuals={METHOD: residuals, FINAL: residuals},
        joints=joints,
        times_s={k: np.zeros(n) for k in STAGE_TIMES},
    )


def track_skeleton(
    session: Session,
    cfg,
    run_name: str,
    *,
    force: bool = False,
    max_chunks: int | None = None,
    progress: bool | None = None,
    allow_degraded: bool | None = None,
    restart: bool = False,
) -> Path:
    """Track a skeleton session (see the module's text); writes ``SESSION/runs/RUN/``.

    Raises:
        JaxposeError: bad input, or a degraded run (its report.json is written, naming the
            causes and the nodes without points; its poses are not).
    """
    from jaxpose.track.config import tracking_config
    from jaxpose.track.pipeline import _config_manifest, _frame_range, _toml_ready, load_rig_for

    t_start = time.perf_counter()
    run_dir = session.run_dir(run_name)
    rig, rig_meta = load_rig_for(session)
    sizes = tuple(tuple(int(v) for v in s) for s in rig.sizes) if rig.sizes else None
    skeleton, keypoints = read_node_keypoints(session, image_sizes=sizes)
    refuse_broken_rig(session, rig, keypoints)
    n_total = keypoints.n_frames
    start, end = _frame_range(cfg, 0, n_total, session)
    chunk = cfg.track.chunk_size
    bounds = [(a, min(a + chunk, end)) for a in range(start, end, chunk)]
    manifest = _manifest(cfg, session, skeleton, (start, end), n_total)
    defaults = {"config": _config_manifest(tracking_config(None))}
    resumed = prepare_run(run_dir, manifest, force=force, defaults=defaults, restart=restart)
    write_text(run_dir / "config.toml", tomli_w.dumps(_toml_ready(cfg.to_dict())))
    done = finished_chunks(run_dir, len(bounds))
    uv = keypoints.points[start:end, :, :, 0]
    conf = keypoints.confidence[start:end, :, :, 0]
    measured = skeleton_start(rig, uv, conf, skeleton)
    t_setup = time.perf_counter() - t_start
    if done < len(bounds):
        todo = bounds[done:] if max_chunks is None else bounds[done : done + max_chunks]
        show = cfg.track.progress if progress is None else progress
        _fit_chunks(run_dir, rig, uv, conf, measured, todo, done, start, chunk, show)
        if done + len(todo) < len(bounds):
            return run_dir
    views = np.sum(keypoints.confidence[..., 0] > 0, axis=1)  # (frames, N)
    info = {"setup": t_setup, "resumed": resumed, "chunks_before": done}
    allow = cfg.track.allow_degraded if allow_degraded is None else allow_degraded
    _finish(run_dir, session, cfg, skeleton, bounds, n_total, views, rig_meta, info, allow)
    return run_dir


def _fit_chunks(run_dir, rig, uv, conf, measured, todo, first_index, first, chunk, show):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    solver = SOLVER
    size = chunk + OVERLAP
    columns = (TextColumn("tracking (skeleton)"), BarColumn(), MofNCompleteColumn())
    with Progress(*columns, disable=not show, transient=False) as bar:
        task = bar.add_task("frames", total=sum(b - a for a, b in todo))
        for k, (a, b) in enumerate(todo, start=first_index):
            result = fit_chunk(rig, uv, conf, measured, a, b, first, size, solver)
            write_chunk(run_dir, k, result)
            bar.advance(task, b - a)


def _finish(run_dir, session, cfg, skeleton, bounds, n_total, views, rig_meta, info, allow):
    from jaxpose.track.summary import assemble, degradation, run_report

    t0 = time.perf_counter()
    chunks = [read_chunk(run_dir, k, [MAIN], [METHOD]) for k in range(len(bounds))]
    names = Names.of_skeleton(skeleton, session.cameras)
    poses = assemble(chunks, n_total, names, [METHOD], [])
    start, end = bounds[0][0], bounds[-1][1]
    support = node_support(views[start:end], skeleton)
    gone = np.zeros(poses.joints.shape[:2], bool)
    gone[start:end] = ~support.placed
    for arr in (poses.joints, *poses.methods.values()):
        arr[gone] = np.nan
    poses = dataclasses.replace(poses, cov=None, skeleton=skeleton)
    report = run_report(chunks, poses, session, cfg, rig_meta, info)
    fit_ms = report.ms_per_frame.get(cfg.fit.per_frame_methods[-1], float("nan"))
    report = report.replace(ms_per_frame={METHOD: fit_ms}, nodes=support.summary())
    causes = degradation(report, poses)
    report = report.replace(degraded=causes)
    if causes and not allow:
        write_report(run_dir, report)
        nodes = " ".join(unplaced_lines(report.nodes))
        raise JaxposeError(
            "the run could not do its job: " + " ".join(causes) + (f" {nodes}" if nodes else ""),
            file=report_path(run_dir),
            fix="Fix the leading cause (`jaxpose check` on the session names nodes that no "
            "two cameras see), or rerun with --allow-degraded to write the poses anyway (the "
            "finished chunks are reused).",
        )
    write_poses(run_dir, poses)
    write_poses_csv(run_dir, poses)
    report.timings_s["write"] = time.perf_counter() - t0
    write_report(run_dir, report)


__all__ = ["METHOD", "OVERLAP", "SOLVER", "fit_chunk", "track_skeleton"]
