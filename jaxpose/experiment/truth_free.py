"""`jaxpose evaluate` without truth: what a session's own data say of its 3D.

Three kinds of session, each told what it gets:

- keypoints with legs (a ``[keypoints]`` table): each camera left out of the fit in turn
  (:func:`jaxpose.experiment.leave_one_out.keypoint_leave_one_out`), and the run's links'
  length spreads;
- a skeleton from the pose files or ``[skeleton]`` (no ``[keypoints]`` table): the same from
  the session's inputs (:mod:`jaxpose.experiment.loo_skeleton`), the edges' spreads from the
  run's poses where it has them (else from the fit with every camera);
- images alone: no detections to leave out, so no leave-one-out (said so, with why); the
  run's per-camera skeleton reprojection RMS and its links' length spreads.

Where the session has truth, :func:`beside_truth` puts the truth's errors next to the
leave-one-out figures, per node and per camera, with their rank correlations.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from jaxpose.errors import JaxposeError
from jaxpose.experiment import leave_one_out as loo

KEYPOINTS, SKELETON, IMAGES = "keypoints", "skeleton", "images"


def session_kind(session) -> str:
    """Which evaluation a session gets: ``keypoints`` (a ``[keypoints]`` table), ``skeleton``
    (a skeleton from its pose files or ``[skeleton]``, no ``[keypoints]``), or ``images``."""
    if session.keypoints is not None:
        return KEYPOINTS
    from jaxpose.io.skeleton_files import session_skeleton

    if session_skeleton(session) is not None:
        return SKELETON
    return IMAGES


def _run_config(session, run_dir: Path):
    """The run's tracking settings (its config.toml), or the defaults where it has none; the
    compilation cache turned on as ``track`` turns it on (its compiled fits are reused)."""
    from jaxpose.experiment.config import resolve_config
    from jaxpose.fit.solve import enable_compilation_cache
    from jaxpose.track.config import tracking_config

    path = Path(run_dir) / "config.toml"
    cfg = tracking_config(resolve_config(path if path.is_file() else None, session.root))
    enable_compilation_cache(cfg.fit.compilation_cache_dir)
    return cfg


def _bounds(report, cfg, n_frames: int) -> list[tuple[int, int]]:
    first, end = report.frames if report.frames else (0, n_frames)
    chunk = cfg.track.chunk_size
    return [(a, min(a + chunk, end)) for a in range(first, end, chunk)]


def _loo_entry(result: loo.LeaveOneOut, in_sample, cameras, nodes, threshold, fit) -> dict:
    return {
        **loo.loo_summary(result.loo_px, in_sample, cameras, nodes),
        "confidence_threshold": threshold,
        "fit": fit,
        "seconds": dict(zip(cameras, result.seconds, strict=True)),
        "compiles_after_first": result.compiles_after_first,
        "failed": {cameras[c]: why for c, why in result.failed.items()},
    }


def keypoint_evaluation(session, run_dir, report, poses, rig) -> tuple[dict, loo.LeaveOneOut]:
    """A keypoint session's truth-free figures; and the left-out fits (for the truth)."""
    from jaxpose.track import adapters

    keypoints = adapters.load_keypoints(session, None, rig)
    if keypoints is None:
        raise JaxposeError(
            "has a [keypoints] table but no keypoint file: nothing to leave out.",
            file=session.root / "keypoints",
            fix="Add keypoints/<camera>.csv (or .h5, .slp) for each camera.",
        )
    n_frames, n_cams, n_legs, n_joints = keypoints.confidence.shape
    if n_cams < 3:
        raise JaxposeError(
            f"leaving a camera out needs three cameras or more; the session has {n_cams}.",
            file=session.toml_path,
            key="recording.cameras",
        )
    if poses.n_frames != n_frames:
        raise JaxposeError(
            f"the run holds {poses.n_frames} frames, the keypoint files {n_frames}.",
            file=session.root / "keypoints",
            fix=f"Track the session again: `jaxpose track {session.root} --force`.",
        )
    cfg = _run_config(session, run_dir)
    result = loo.keypoint_leave_one_out(
        session, rig, keypoints, cfg.fit, _bounds(report, cfg, n_frames)
    )
    nodes = poses.names.nodes
    run_points = poses.joints.reshape(n_frames, -1, 3)
    flat = keypoints.points.reshape(n_frames, n_cams, -1, 2)
    conf = keypoints.confidence.reshape(n_frames, n_cams, -1)
    in_sample = loo.in_sample_distances(rig, run_points, flat, conf)
    fit = "the run's [fit] from the keypoints alone (jaxpose track's keypoint road)"
    if adapters.has_videos(session):
        fit += "; the run itself also fitted the images"
    entry = _loo_entry(
        result, in_sample, session.cameras, nodes, session.keypoints.min_likelihood, fit
    )
    edges = loo.edge_spreads(run_points, loo.leg_edges(n_legs, n_joints), nodes)
    return {
        "kind": KEYPOINTS,
        "leave_one_out": entry,
        "edges": edges,
        "edges_from": "the run's poses",
    }, result


def skeleton_evaluation(session, run_dir, rig):
    """A skeleton session's truth-free figures, from its inputs.

    Returns:
        The figures, the left-out fits, the node names, and the points of the edges'
        spreads ``(frames, N, 3)`` (the run's where it has them, else the fit with every
        camera).
    """
    from jaxpose.experiment import loo_skeleton
    from jaxpose.io.skeleton_files import session_skeleton
    from jaxpose.record.poses import poses_path, read_poses

    skeleton = session_skeleton(session)
    _run_config(session, run_dir)
    detections = loo_skeleton.read_node_detections(session, skeleton)
    everyone, result = loo_skeleton.skeleton_leave_one_out(rig, detections, skeleton)
    uv, conf = detections.points, detections.confidence
    in_sample = loo.in_sample_distances(rig, everyone, uv, conf)
    nodes = tuple(skeleton.nodes)
    fit = "skeleton_start + fit_skeleton_run over every frame (in sample: with every camera)"
    entry = _loo_entry(result, in_sample, session.cameras, nodes, detections.min_likelihood, fit)
    points, source = everyone, "the fit with every camera (the run has no poses.npz)"
    if poses_path(run_dir).is_file():
        joints = read_poses(run_dir).joints
        if joints.shape[1] * joints.shape[2] == len(nodes) and len(joints) == len(everyone):
            points, source = joints.reshape(len(joints), -1, 3), "the run's poses"
        else:
            source = (
                f"the fit with every camera (the run's poses hold {joints.shape[1:3]} points, "
                f"not the skeleton's {len(nodes)})"
            )
    edges = loo.edge_spreads(points, loo_skeleton.skeleton_edges(skeleton), nodes)
    out = {"kind": SKELETON, "leave_one_out": entry, "edges": edges, "edges_from": source}
    return out, result, nodes, points


def image_evaluation(report, poses) -> dict:
    """An image session's truth-free figures: no leave-one-out (it needs detections)."""
    n = poses.n_frames
    rms = report.reprojection_rms_px or {}
    skeleton_rms = {k: v for k, v in rms.items() if k.startswith("skeleton_")}
    points = poses.joints.reshape(n, -1, 3)
    n_legs, n_joints = poses.joints.shape[1:3]
    return {
        "kind": IMAGES,
        "leave_one_out": None,
        "leave_one_out_note": (
            "not computed: leaving a camera out needs 2D detections to score the left-out "
            "camera against, and this session has images alone (no keypoints/ with a "
            "[keypoints] table or a skeleton). Shown instead: each camera's skeleton "
            "reprojection RMS of the run, and the links' length spreads."
        ),
        "camera_residuals_px": skeleton_rms,
        "edges": loo.edge_spreads(points, loo.leg_edges(n_legs, n_joints), poses.names.nodes),
        "edges_from": "the run's poses",
    }


def _rank_correlation(a, b) -> float | None:
    from scipy import stats

    a, b = np.asarray(a, float), np.asarray(b, float)
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 3 or np.ptp(a[ok]) == 0 or np.ptp(b[ok]) == 0:
        return None
    return float(stats.spearmanr(a[ok], b[ok]).statistic)


def _pearson(a, b) -> float | None:
    a, b = np.asarray(a, float), np.asarray(b, float)
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 3 or np.ptp(a[ok]) == 0 or np.ptp(b[ok]) == 0:
        return None
    return float(np.corrcoef(a[ok], b[ok])[0, 1])


def beside_truth(
    entry: dict, result: loo.LeaveOneOut, run_points, truth_points, similarity, cameras, nodes
) -> dict[str, Any]:
    """The truth's errors beside the leave-one-out figures.

    Args:
        entry: :func:`_loo_entry`'s figures.
        run_points: ``(frames, N, 3)`` the run's points (its frame); ``truth_points`` the
            truth's ``(frames, N, 3)``; ``similarity`` maps the run's frame into the truth's.

    Returns:
        ``per_node``: node -> the left-out median px, the run's mean truth error (mm), the
        left-out fits' mean truth error (mm); ``per_camera``: camera -> the left-out median px
        and the mean truth error of the fit without it; the Spearman and Pearson correlations
        across nodes and across cameras.
    """
    n = min(len(run_points), len(truth_points))
    truth = np.asarray(truth_points, float)[:n]
    run_err = np.linalg.norm(similarity.apply(np.asarray(run_points, float)[:n]) - truth, axis=-1)
    loo_err = np.linalg.norm(similarity.apply(result.points[:, :n]) - truth[None], axis=-1)
    per_node = {}
    for k, node in enumerate(nodes):
        per_node[node] = {
            "loo_px_median": entry["per_node"][node]["median"],
            "truth_mm_mean": float(np.nanmean(run_err[:, k])),
            "loo_truth_mm_mean": float(np.nanmean(loo_err[:, :, k])),
        }
    per_camera = {}
    for c, cam in enumerate(cameras):
        per_camera[cam] = {
            "loo_px_median": entry["per_camera"][cam]["median"],
            "loo_truth_mm_mean": float(np.nanmean(loo_err[c])),
        }
    px_n = [v["loo_px_median"] for v in per_node.values()]
    mm_n = [v["truth_mm_mean"] for v in per_node.values()]
    px_c = [v["loo_px_median"] for v in per_camera.values()]
    mm_c = [v["loo_truth_mm_mean"] for v in per_camera.values()]
    return {
        "per_node": per_node,
        "per_camera": per_camera,
        "truth_mm_mean": float(np.nanmean(run_err)),
        "spearman_nodes": _rank_correlation(px_n, mm_n),
        "pearson_nodes": _pearson(px_n, mm_n),
        "spearman_cameras": _rank_correlation(px_c, mm_c),
        "pearson_cameras": _pearson(px_c, mm_c),
    }
