"""Truth-free accuracy: each camera left out of the fit, and its detections as the referee.

For each camera in turn the fit runs again with that camera's detections dropped (its points
NaN and its confidences 0: the camera count, and so the compiled fit, stay the same); the
points so fitted are projected into the left-out camera and compared with its own confident
detections (confidence at or above ``[keypoints] min_likelihood``, the reader's threshold).
A camera that the others contradict shows a large error; an error near the in-sample one
(the run's own points, fitted with every camera) says the views agree. Beside it, each
edge's length spread over frames: a rigid link whose length wanders is a sign of error
that needs no truth either.

This module holds the figures (numpy) and the keypoint sessions' refit (legs from a
``[keypoints]`` table, :meth:`jaxpose.fit.pipeline.FrameFitter.track` as ``jaxpose track``
runs it); :mod:`jaxpose.experiment.loo_skeleton` refits skeleton sessions.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np


def spread_stats(values: np.ndarray) -> dict[str, Any]:
    """Median, mean and p95 of the finite values (NaN where there are none), and their count."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"median": float("nan"), "mean": float("nan"), "p95": float("nan"), "n": 0}
    return {
        "median": float(np.median(v)),
        "mean": float(v.mean()),
        "p95": float(np.percentile(v, 95)),
        "n": int(v.size),
    }


def camera_distances(rig, points, detections, confidence, camera: int) -> np.ndarray:
    """Pixel distance of camera ``camera``'s detections from the projections of ``points``.

    Args:
        points: ``(frames, N, 3)`` mm (NaN = none).
        detections: ``(frames, cams, N, 2)`` px.
        confidence: ``(frames, cams, N)``; a detection counts where it is above 0.

    Returns:
        ``(frames, N)`` px, NaN where the point or the detection is missing.
    """
    from jaxpose.track.adapters import detection_distances

    cam = camera_rig(rig, camera)
    det = np.asarray(detections, float)[:, camera : camera + 1]
    conf = np.asarray(confidence, float)[:, camera : camera + 1]
    return detection_distances(cam, np.asarray(points, float), det, conf)[:, 0]


def camera_rig(rig, camera: int):
    """The rig of one camera (a leading camera axis of length 1)."""
    import jax

    return jax.tree.map(lambda x: x[camera : camera + 1], rig)


def edge_spreads(
    points: np.ndarray, edges: list[tuple[int, int]], names: tuple[str, ...]
) -> dict[str, dict[str, Any]]:
    """Each edge's length over frames: median (mm), std and the p5-p95 range (mm, and each
    over the median), and the frames where both ends have a point.

    Args:
        points: ``(frames, N, 3)`` mm, NaN where a node has no point.
        edges: node index pairs; ``names`` the nodes' names (an edge is ``a-b``).
    """
    out: dict[str, dict[str, Any]] = {}
    for a, b in edges:
        d = np.linalg.norm(points[:, a] - points[:, b], axis=-1)
        d = d[np.isfinite(d)]
        key = f"{names[a]}-{names[b]}"
        if d.size == 0:
            out[key] = {"median_mm": None, "std_mm": None, "p5_p95_mm": None, "n_frames": 0}
            continue
        med = float(np.median(d))
        std = float(d.std())
        rng = float(np.percentile(d, 95) - np.percentile(d, 5))
        rel = med if med > 0 else float("nan")
        out[key] = {
            "median_mm": med,
            "std_mm": std,
            "p5_p95_mm": rng,
            "std_rel": std / rel,
            "p5_p95_rel": rng / rel,
            "n_frames": int(d.size),
        }
    return out


def loo_summary(
    loo: np.ndarray, in_sample: np.ndarray, cameras: tuple[str, ...], nodes: tuple[str, ...]
) -> dict[str, Any]:
    """report.json's figures of the left-out cameras' reprojection errors (px).

    Args:
        loo: ``(cams, frames, N)`` px, each camera's detections against the points fitted
            without it (NaN where either is missing).
        in_sample: the same against the points fitted with every camera.

    Returns:
        ``overall`` and ``in_sample`` (median, mean, p95, n over every camera), ``per_camera``
        (camera -> those, and ``in_sample_median``), ``per_node`` (node -> those over the
        cameras, and ``in_sample_median``), ``per_camera_node`` (camera -> node -> median).
    """
    per_camera = {}
    for c, cam in enumerate(cameras):
        per_camera[cam] = {
            **spread_stats(loo[c]),
            "in_sample_median": spread_stats(in_sample[c])["median"],
        }
    per_node = {}
    for k, node in enumerate(nodes):
        per_node[node] = {
            **spread_stats(loo[:, :, k]),
            "in_sample_median": spread_stats(in_sample[:, :, k])["median"],
        }
    return {
        "overall": spread_stats(loo),
        "in_sample": spread_stats(in_sample),
        "per_camera": per_camera,
        "per_node": per_node,
        "per_camera_node": {
            cam: {node: spread_stats(loo[c, :, k])["median"] for k, node in enumerate(nodes)}
            for c, cam in enumerate(cameras)
        },
    }


class CompileCounter:
    """Counts XLA compilations while it is entered (JAX's monitoring events)."""

    EVENT = "backend_compile"

    def __init__(self) -> None:
        self.count = 0

    def _on(self, event: str, *_: Any, **__: Any) -> None:
        if self.EVENT in event:
            self.count += 1

    @contextlib.contextmanager
    def counting(self) -> Iterator[CompileCounter]:
        import jax.monitoring as monitoring

        monitoring.register_event_duration_secs_listener(self._on)
        try:
            yield self
        finally:
            monitoring.unregister_event_duration_listener(self._on)


@dataclass(frozen=True)
class LeaveOneOut:
    """Each camera's left-out fit.

    Attributes:
        points: ``(cams, frames, N, 3)`` mm, the points fitted without each camera (the run's
            frames; NaN elsewhere).
        loo_px: ``(cams, frames, N)`` px, each camera's detections against them.
        seconds: wall time of each camera's refit (the first one compiles).
        compiles_after_first: XLA compilations during every refit after the first camera's
            (0: its compiled fit and triangulation served them all).
        failed: camera index -> why its refit could not run (its figures are NaN).
    """

    points: np.ndarray
    loo_px: np.ndarray
    seconds: tuple[float, ...]
    compiles_after_first: int
    failed: dict[int, str] = field(default_factory=dict)


def without_camera(keypoints, camera: int):
    """The detections with one camera's dropped (as if it had no keypoint file)."""
    points = np.array(keypoints.points, float)
    conf = np.array(keypoints.confidence, float)
    points[:, camera] = np.nan
    conf[:, camera] = 0.0
    body = np.array(keypoints.body_points, float)
    body_conf = np.array(keypoints.body_confidence, float)
    body[:, camera] = np.nan
    body_conf[:, camera] = 0.0
    return dataclasses.replace(
        keypoints,
        points=points,
        confidence=conf,
        body_points=body,
        body_confidence=body_conf,
    )


def track_legs(session, rig, keypoints, fit_config, bounds: list[tuple[int, int]]) -> np.ndarray:
    """The legs of ``bounds``' frames fitted from ``keypoints`` as ``jaxpose track`` fits a
    session of keypoints alone: the model measured on these detections (or init.toml's
    clicks), the first pose triangulated, chunk after chunk in one compiled loop each, every
    chunk starting from the last pose. Returns ``(frames, legs, J, 3)`` over the whole
    recording (NaN outside ``bounds``)."""
    from jaxpose.fit.model import model_from_keypoints
    from jaxpose.track import adapters

    n_frames, _, n_legs, n_joints = keypoints.confidence.shape
    if session.init_toml.is_file() or adapters.has_videos(session):
        model, _, triangulated = adapters.load_model(session, rig, keypoints, fit_config)
    else:
        # adapters.load_model's measure on the detections, its search padded to every point
        # so that each left-out camera's triangulation reuses one compiled search
        model, triangulated = model_from_keypoints(
            keypoints.points,
            keypoints.confidence,
            rig,
            tuple(session.animal.legs),
            threshold_px=fit_config.keypoint_threshold_px,
            file=session.root / "keypoints",
            pad_to=n_frames * n_legs * n_joints,
        )
    start = bounds[0][0]
    prev = adapters.first_pose(model, triangulated, start)
    fitter = adapters.make_fitter(model, rig, fit_config)
    size = max(b - a for a, b in bounds)
    out = np.full((n_frames, *np.shape(prev)), np.nan)
    for a, b in bounds:
        final = adapters.track_keypoints(fitter, prev, keypoints, a, b, size)["joints"]
        out[a:b] = final
        ok = np.all(np.isfinite(final[-1]), axis=(-1, -2))
        prev = np.where(ok[:, None, None], final[-1], prev)
    return out


def keypoint_leave_one_out(
    session, rig, keypoints, fit_config, bounds: list[tuple[int, int]]
) -> LeaveOneOut:
    """Every camera left out of a keypoint session's fit in turn (:func:`track_legs`), its
    detections compared with the points fitted without it.

    ``fit_config``: the run's ``[fit]`` (made keypoints-only here, as ``track`` does for a
    session without videos); ``bounds``: the run's chunks ``(a, b)``.
    """
    fit_config = fit_config.for_keypoints_only()
    n_cams = keypoints.points.shape[1]
    n_frames = keypoints.n_frames
    flat = keypoints.points.reshape(n_frames, n_cams, -1, 2)
    conf = keypoints.confidence.reshape(n_frames, n_cams, -1)
    from jaxpose.errors import JaxposeError

    points, dists, seconds = [], [], []
    failed: dict[int, str] = {}
    counter = CompileCounter()
    for c in range(n_cams):
        t0 = time.perf_counter()
        ctx = counter.counting() if c > 0 else contextlib.nullcontext()
        try:
            with ctx:
                kp = without_camera(keypoints, c)
                joints = track_legs(session, rig, kp, fit_config, bounds)
        except JaxposeError as err:  # the other cameras alone cannot measure the animal
            failed[c] = err.problem
            joints = np.full((n_frames, n_legs_joints(keypoints), 3), np.nan)
        seconds.append(time.perf_counter() - t0)
        nodes = joints.reshape(n_frames, -1, 3)
        points.append(nodes)
        dists.append(camera_distances(rig, nodes, flat, conf, c))
    return LeaveOneOut(np.stack(points), np.stack(dists), tuple(seconds), counter.count, failed)


def n_legs_joints(keypoints) -> int:
    """The number of leg points of each frame."""
    return int(np.prod(keypoints.confidence.shape[2:]))


def in_sample_distances(rig, points, detections, confidence) -> np.ndarray:
    """``(cams, frames, N)`` px: every camera's detections against the same points (the
    run's, fitted with every camera)."""
    n_cams = np.shape(detections)[1]
    return np.stack(
        [camera_distances(rig, points, detections, confidence, c) for c in range(n_cams)]
    )


def leg_edges(n_legs: int, n_joints: int) -> list[tuple[int, int]]:
    """The links of legs of ``n_joints`` joints each, as flattened ``(legs, J)`` indices."""
    return [
        (li * n_joints + j, li * n_joints + j + 1)
        for li in range(n_legs)
        for j in range(n_joints - 1)
    ]
