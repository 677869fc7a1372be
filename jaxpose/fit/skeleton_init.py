"""The start and the noise levels of a skeleton fit, measured on the detections themselves.

Every node is triangulated robustly in every frame (view subsets gated by reprojection
error); the constrained pairs' lengths are the medians of their triangulated distances, and
each noise level is the spread the data show: the inliers' reprojection error (px), each
pair's distance over frames (mm), each node's step from frame to frame (mm). Nothing is in
units of one scene: the same rule holds for a 2 mm fly leg and a 30 cm cheetah's.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from jaxpose.fit.skeleton_fit import SkeletonProblem
from jaxpose.geometry.camera import Camera
from jaxpose.geometry.triangulate import triangulate_robust_many
from jaxpose.skeleton import Skeleton, layout

MAD = 1.4826
"""The median absolute deviation's factor to a Gaussian's standard deviation."""


@dataclass(frozen=True)
class SkeletonStart:
    """What :func:`skeleton_start` measured.

    Attributes:
        points: ``(T, N, 3)`` mm, the robust triangulation, gaps filled (see ``filled``).
        triangulated: ``(T, N)`` where the triangulation found a point.
        pairs: ``(P, 2)`` constrained node pairs; ``lengths``, ``sigma_len`` ``(P,)`` mm.
        sigma_px: the inliers' reprojection noise (px).
        sigma_step: ``(N,)`` mm, each node's step spread between frames.
        threshold_px: the outlier gate used (px).
    """

    points: np.ndarray
    triangulated: np.ndarray
    pairs: np.ndarray
    lengths: np.ndarray
    sigma_len: np.ndarray
    sigma_px: float
    sigma_step: np.ndarray
    threshold_px: float


def constrained_pairs(skeleton: Skeleton) -> np.ndarray:
    """Node index pairs held at a length: every edge and every pair inside a rigid group."""
    idx = {n: i for i, n in enumerate(skeleton.nodes)}
    pairs: dict[frozenset, tuple[int, int]] = {}
    for a, b in skeleton.edges:
        pairs.setdefault(frozenset((a, b)), (idx[a], idx[b]))
    for members in skeleton.rigid.values():
        for i, a in enumerate(members):
            for b in members[i + 1 :]:
                pairs.setdefault(frozenset((a, b)), (idx[a], idx[b]))
    return np.array(list(pairs.values()), int).reshape(-1, 2)


def _fill_gaps(points: np.ndarray, found: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """Linear interpolation over frames per node (held at the ends); a node never found sits
    at its parent's place, or at the mean of what was found."""
    out = points.copy()
    t = np.arange(points.shape[0])
    for n in range(points.shape[1]):
        ok = found[:, n]
        if ok.any():
            for k in range(3):
                out[:, n, k] = np.interp(t, t[ok], points[ok, n, k])
    lay = layout(skeleton)
    names = {name: i for i, name in enumerate(skeleton.nodes)}
    never = [n for n in range(points.shape[1]) if not found[:, n].any()]
    centre = np.nanmean(np.where(found[..., None], points, np.nan), axis=1)
    centre = np.where(np.isfinite(centre), centre, 0.0)
    for _ in range(len(never)):  # parents first, however deep
        for n in never:
            parent = lay.parent.get(skeleton.nodes[n])
            p = names[parent] if parent is not None else None
            if p is not None and (found[:, p].any() or p not in never):
                out[:, n] = out[:, p]
            else:
                out[:, n] = centre
    return out


def skeleton_start(
    rig: Camera,
    points_2d: np.ndarray,
    confidence: np.ndarray,
    skeleton: Skeleton,
    *,
    threshold_px: float | None = None,
    pad_to: int | None = None,
) -> SkeletonStart:
    """Triangulate every node of every frame robustly and measure the noise levels.

    Args:
        points_2d: ``(T, cams, N, 2)`` px, NaN where not detected.
        confidence: ``(T, cams, N)`` in [0, 1], 0 where not detected.
        threshold_px: the outlier gate; by default 1.5% of the largest image diagonal.
        pad_to: :func:`~jaxpose.geometry.triangulate.triangulate_robust_many`'s.
    """
    uv = np.asarray(points_2d, float)
    w = np.where(np.all(np.isfinite(uv), axis=-1), np.asarray(confidence, float), 0.0)
    n_frames, n_cams, n_nodes = w.shape
    if threshold_px is None:
        diag = max((np.hypot(*s) for s in rig.sizes), default=1000.0)
        threshold_px = 0.015 * float(diag)
    flat_uv = np.moveaxis(uv, 1, 0).reshape(n_cams, -1, 2)
    flat_w = np.moveaxis(w, 1, 0).reshape(n_cams, -1)
    tri = triangulate_robust_many(rig, flat_uv, flat_w, threshold_px=threshold_px, pad_to=pad_to)
    pts = np.asarray(tri.points).reshape(n_frames, n_nodes, 3)
    found = np.all(np.isfinite(pts), axis=-1)
    errs = np.asarray(tri.errors)[np.asarray(tri.used)]
    errs = errs[np.isfinite(errs)]
    # the inliers' spread per coordinate: the mean error of a 2D Gaussian is sigma sqrt(pi/2)
    sigma_px = float(np.median(errs) / np.sqrt(np.log(4.0))) if errs.size else 1.0
    sigma_px = max(sigma_px, 0.05)

    pairs = constrained_pairs(skeleton)
    lengths = np.zeros(len(pairs))
    sigma_len = np.full(len(pairs), np.inf)
    for k, (a, b) in enumerate(pairs):
        both = found[:, a] & found[:, b]
        if both.sum() >= 2:
            d = np.linalg.norm(pts[both, a] - pts[both, b], axis=-1)
            lengths[k] = np.median(d)
            sigma_len[k] = max(MAD * np.median(np.abs(d - lengths[k])), 0.01 * lengths[k])
    typical = np.median(lengths[np.isfinite(sigma_len)]) if np.isfinite(sigma_len).any() else 1.0

    filled = _fill_gaps(pts, found, skeleton)
    sigma_step = np.full(n_nodes, np.inf)
    if n_frames > 1:
        both = found[1:] & found[:-1]
        steps = np.linalg.norm(pts[1:] - pts[:-1], axis=-1)
        pooled = steps[both]
        pooled_sd = MAD * np.median(pooled) if pooled.size else typical
        for n in range(n_nodes):
            s = steps[both[:, n], n]
            sigma_step[n] = MAD * np.median(s) if s.size >= 3 else pooled_sd
        sigma_step = np.maximum(sigma_step, 1e-3 * typical)
    return SkeletonStart(
        filled, found, pairs, lengths, sigma_len, sigma_px, sigma_step, float(threshold_px)
    )


def skeleton_problem(
    rig: Camera, points_2d: np.ndarray, confidence: np.ndarray, start: SkeletonStart
) -> SkeletonProblem:
    """The fit's problem from the detections and what :func:`skeleton_start` measured."""
    uv = np.asarray(points_2d, float)
    w = np.where(np.all(np.isfinite(uv), axis=-1), np.asarray(confidence, float), 0.0)
    uv = np.where(np.isfinite(uv), uv, 0.0)
    inv_len = np.where(np.isfinite(start.sigma_len), 1.0 / start.sigma_len, 0.0)
    inv_step = np.where(np.isfinite(start.sigma_step), 1.0 / start.sigma_step, 0.0)
    return SkeletonProblem(
        rig,
        jnp.asarray(uv),
        jnp.asarray(w),
        jnp.asarray(start.pairs),
        jnp.asarray(start.lengths),
        jnp.asarray(inv_len),
        jnp.asarray(inv_step),
        jnp.asarray(start.sigma_px),
    )
