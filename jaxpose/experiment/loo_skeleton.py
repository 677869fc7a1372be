"""Leave one camera out of a skeleton session's fit (nodes and edges from the pose files or
``[skeleton]``, no ``[keypoints]`` table).

The detections are read straight from the session's pose files
(:func:`jaxpose.io.keypoints.read_part_table`, each skeleton node's column), the fit is
:func:`jaxpose.fit.skeleton_init.skeleton_start` then
:func:`jaxpose.fit.skeleton_fit.fit_skeleton_run` over every frame at once, with every camera
(the in-sample points) and without each camera in turn: same shapes, one compilation.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from jaxpose.errors import JaxposeError
from jaxpose.experiment.leave_one_out import CompileCounter, LeaveOneOut, camera_distances


@dataclass(frozen=True)
class NodeDetections:
    """A skeleton session's detections: ``points`` ``(frames, cams, N, 2)`` px (NaN = none),
    ``confidence`` ``(frames, cams, N)`` (0 below ``min_likelihood`` or undetected)."""

    points: np.ndarray
    confidence: np.ndarray
    min_likelihood: float


def read_node_detections(session, skeleton) -> NodeDetections:
    """Every camera's detections of the skeleton's nodes, by name, from ``keypoints/``.

    Raises:
        JaxposeError: fewer than two cameras with a pose file, a node missing from a file,
            files of different frame counts.
    """
    from jaxpose.io.keypoints import keypoint_file, read_part_table
    from jaxpose.io.session import KeypointsSpec
    from jaxpose.io.skeleton_files import check_nodes_in_files

    spec = session.keypoints or KeypointsSpec()
    tables = {}
    for c, cam in enumerate(session.cameras):
        path = keypoint_file(session, cam)
        if path is not None:
            tables[c] = (path, read_part_table(path, spec.individual))
    if len(tables) < 3:
        raise JaxposeError(
            f"leaving a camera out needs pose files of three or more cameras; {len(tables)} found.",
            file=session.root / "keypoints",
            fix="Add keypoints/<camera>.slp (or .csv, .h5) for each camera.",
        )
    check_nodes_in_files(skeleton, {p: t.parts for p, t in tables.values()})
    counts = {p: t.values.shape[0] for p, t in tables.values()}
    if len(set(counts.values())) > 1:
        raise JaxposeError(
            "the pose files hold different frame counts: "
            + ", ".join(f"{p.name} {n}" for p, n in counts.items())
            + ".",
            file=session.root / "keypoints",
            fix="Give every camera's file the recording's frames.",
        )
    n_frames = next(iter(counts.values()))
    n_nodes = len(skeleton.nodes)
    points = np.full((n_frames, session.n_cams, n_nodes, 2), np.nan)
    conf = np.zeros((n_frames, session.n_cams, n_nodes))
    for c, (_, table) in tables.items():
        v = table.values[:, [table.parts.index(n) for n in skeleton.nodes]]
        like = np.nan_to_num(v[..., 2], nan=0.0)
        ok = np.all(np.isfinite(v[..., :2]), axis=-1) & (like >= spec.min_likelihood)
        points[:, c] = np.where(ok[..., None], v[..., :2], np.nan)
        conf[:, c] = np.where(ok, np.clip(like, 0.0, 1.0), 0.0)
    return NodeDetections(points, conf, spec.min_likelihood)


def fit_nodes(rig, points_2d, confidence, skeleton) -> np.ndarray:
    """Every node of every frame fitted from these detections: ``(frames, N, 3)`` mm."""
    from jaxpose.fit.skeleton_fit import fit_skeleton_run
    from jaxpose.fit.skeleton_init import skeleton_problem, skeleton_start

    n_frames, _, n_nodes = np.shape(confidence)
    # every version of the detections searched at one size: one compiled triangulation
    start = skeleton_start(rig, points_2d, confidence, skeleton, pad_to=n_frames * n_nodes)
    problem = skeleton_problem(rig, points_2d, confidence, start)
    res = fit_skeleton_run(problem, jnp.asarray(start.points))
    return np.asarray(res.params, float)


def skeleton_leave_one_out(
    rig, detections: NodeDetections, skeleton
) -> tuple[np.ndarray, LeaveOneOut]:
    """The in-sample fit (every camera) and each camera left out in turn.

    Returns:
        The in-sample points ``(frames, N, 3)``, and the left-out fits.
    """
    uv, conf = detections.points, detections.confidence
    everyone = fit_nodes(rig, uv, conf, skeleton)
    points, dists, seconds = [], [], []
    counter = CompileCounter()
    for c in range(uv.shape[1]):
        t0 = time.perf_counter()
        left = np.array(conf)
        left[:, c] = 0.0
        with counter.counting() if c > 0 else contextlib.nullcontext():
            nodes = fit_nodes(rig, np.where(left[..., None] > 0, uv, np.nan), left, skeleton)
        seconds.append(time.perf_counter() - t0)
        points.append(nodes)
        dists.append(camera_distances(rig, nodes, uv, conf, c))
    return everyone, LeaveOneOut(np.stack(points), np.stack(dists), tuple(seconds), counter.count)


def skeleton_edges(skeleton) -> list[tuple[int, int]]:
    """The skeleton's edges as node index pairs."""
    idx = {n: i for i, n in enumerate(skeleton.nodes)}
    return [(idx[a], idx[b]) for a, b in skeleton.edges]
