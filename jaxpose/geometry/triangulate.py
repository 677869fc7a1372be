"""Triangulation: the point that best explains the pixels, and its robust multi-view form.

The one definition used everywhere (fit, front end, annotation page, checks): the point that
minimizes the weighted sum of squared reprojection errors in undistorted pixels,
``Σ_v w_v² |x_v - π(P_v X)|²`` over the views with ``w_v > 0`` — the maximum-likelihood point
under independent pixel noise of ``1 / w_v`` px. It is reached from a linear start by a few
Gauss–Newton steps. The linear DLT alone (``cv2.triangulatePoints``) minimizes an algebraic
error instead, whose rows scale with each view's depth and with where the world origin lies:
on two narrow views with 1 px of noise it is tenths of a mm from the point above.

:mod:`jaxpose.geometry.numpy_twin` computes the same points in NumPy for the front end.
"""

from __future__ import annotations

import itertools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from jaxpose.geometry.camera import (
    Camera,
    project,
    project_rig,
    projection_matrix,
    undistort_points,
)

# Gauss–Newton steps from the linear start: with 1 px of noise the fifth step moves a point by
# ~1e-13 mm (six views, weights 0.2-1); the numpy twin uses the same count.
TRIANGULATE_ITERATIONS = 6

# the candidate view sets of the robust triangulation only sort views into inliers and outliers:
# after two steps from the linear start they sort them as converged candidates (6 steps) do on
# every one of the 4 x 4000 points of the keypoint benchmark's sessions (0 steps: 1 point
# differs per session); the winner is then triangulated from its inliers with all the steps
CANDIDATE_ITERATIONS = 2


def _solve3(m: Float[Array, "3 3"], v: Float[Array, " 3"]) -> Float[Array, " 3"]:
    """``m⁻¹ v`` for a symmetric ``m`` by the adjugate (batched LAPACK calls are slow on CPU)."""
    c0 = jnp.cross(m[1], m[2])
    c1 = jnp.cross(m[2], m[0])
    c2 = jnp.cross(m[0], m[1])
    det = jnp.dot(m[0], c0)
    det = jnp.where(jnp.abs(det) > 1e-300, det, jnp.nan)
    # m symmetric: the adjugate's rows are the cross products
    return jnp.stack([c0, c1, c2]).T @ v / det


def _linear_start(
    proj: Float[Array, "cams 3 4"], xy: Float[Array, "cams 2"], w: Float[Array, " cams"]
) -> Float[Array, " 3"]:
    """The DLT's rows (``x P3 - P1``, ``y P3 - P2``) scaled to unit direction, last coordinate 1.

    A 3x3 solve instead of an SVD; only the start of the Gauss–Newton steps.
    """
    rows = jnp.concatenate(
        [xy[:, 0:1] * proj[:, 2, :] - proj[:, 0, :], xy[:, 1:2] * proj[:, 2, :] - proj[:, 1, :]]
    )
    norm = jnp.linalg.norm(rows[:, :3], axis=1, keepdims=True)
    rows = rows / jnp.where(norm > 0, norm, 1.0) * jnp.concatenate([w, w])[:, None]
    a, b = rows[:, :3], -rows[:, 3]
    return _solve3(a.T @ a, a.T @ b)


def _cost_and_step(
    proj: Float[Array, "cams 3 4"],
    xy: Float[Array, "cams 2"],
    w: Float[Array, " cams"],
    point: Float[Array, " 3"],
) -> tuple[Float[Array, ""], Float[Array, " 3"]]:
    """Weighted squared reprojection error at ``point`` and its Gauss–Newton step."""
    h = proj[:, :, :3] @ point + proj[:, :, 3]
    z = h[:, 2]
    # safe divide: a view at zero depth (weight 0 or not) must not poison the sums
    z = jnp.where(jnp.abs(z) > 1e-12, z, 1e-12)
    uv = h[:, :2] / z[:, None]
    r = (xy - uv) * w[:, None]
    # d uv / d X = (P_12 - uv P_3) / z, row by row
    jac = (proj[:, :2, :3] - uv[:, :, None] * proj[:, 2:3, :3]) / z[:, None, None]
    jac = jac * w[:, None, None]
    normal = jnp.einsum("cki,ckj->ij", jac, jac)
    grad = jnp.einsum("cki,ck->i", jac, r)
    return jnp.sum(r * r), _solve3(normal, grad)


def triangulate_point(
    proj: Float[Array, "cams 3 4"],
    points_2d: Float[Array, "cams 2"],
    weights: Float[Array, " cams"],
    iterations: int = TRIANGULATE_ITERATIONS,
) -> Float[Array, " 3"]:
    """One point from undistorted pixels and projection matrices ``K [R|t]``.

    Args:
        proj: ``K [R|t]`` per view.
        points_2d: undistorted pixels per view (see :func:`~jaxpose.geometry.undistort_points`).
        weights: each view's pixel residual is scaled by its weight (``1 / σ`` in 1/px; a
            detector's confidence serves); 0, or a non-finite observation, drops the view.
        iterations: Gauss–Newton steps from the linear start.

    Returns:
        The point minimizing ``Σ w² |x - π(P X)|²``; NaN with fewer than two views.
    """
    ok = (weights > 0) & jnp.all(jnp.isfinite(points_2d), axis=-1)
    w = jnp.where(ok, weights, 0.0)
    xy = jnp.where(ok[:, None], points_2d, 0.0)
    start = _linear_start(proj, xy, w)

    def step(point, _):
        _, delta = _cost_and_step(proj, xy, w, point)
        return point + delta, None

    point, _ = jax.lax.scan(step, start, None, length=iterations)
    # steps that raised the error (never from a sane start) fall back to the linear start;
    # a test per step instead would stall on rounding near the minimum
    start_cost, _ = _cost_and_step(proj, xy, w, start)
    cost, _ = _cost_and_step(proj, xy, w, point)
    point = jnp.where(jnp.isfinite(cost) & (cost <= start_cost), point, start)
    return jnp.where(jnp.sum(ok) >= 2, point, jnp.nan)


def triangulate(
    rig: Camera,
    points_2d: Float[Array, "cams *n 2"],
    weights: Float[Array, " cams *n"] | None = None,
    iterations: int = TRIANGULATE_ITERATIONS,
) -> Float[Array, "*n 3"]:
    """Triangulate points seen by a rig, batched over any number of points.

    Args:
        rig: cameras with a leading axis.
        points_2d: distorted pixel observations per camera; NaN where unseen.
        weights: per view and point, scaling that view's pixel residual; 0 (or a NaN
            observation) drops that view. Defaults to 1.
        iterations: Gauss–Newton steps (see :func:`triangulate_point`).

    Returns:
        World points minimizing the weighted squared reprojection error in undistorted pixels;
        NaN where fewer than two views carry weight.
    """
    n_cams = points_2d.shape[0]
    batch = points_2d.shape[1:-1]
    if weights is None:
        weights = jnp.ones(points_2d.shape[:-1])
    finite = jnp.all(jnp.isfinite(points_2d), axis=-1)
    weights = jnp.where(finite, weights, 0.0)
    undist = jax.vmap(undistort_points)(rig, jnp.where(finite[..., None], points_2d, 0.0))
    proj = jax.vmap(projection_matrix)(rig)
    flat_pts = undist.reshape(n_cams, -1, 2)
    flat_w = weights.reshape(n_cams, -1)
    points = jax.vmap(triangulate_point, in_axes=(None, 1, 1, None))(
        proj, flat_pts, flat_w, iterations
    )
    return points.reshape(batch + (3,))


class RobustTriangulation(NamedTuple):
    """The result of :func:`triangulate_robust`.

    Attributes:
        points: ``(*n, 3)`` world points; NaN where no set of views agrees.
        used: ``(cams, *n)`` the views the point was triangulated from.
        errors: ``(cams, *n)`` reprojection error (px) of every seen view; NaN where unseen.
        error: ``(*n,)`` mean reprojection error over the used views (px); NaN without a point.
    """

    points: Float[Array, "*n 3"]
    used: Bool[Array, " cams *n"]
    errors: Float[Array, " cams *n"]
    error: Float[Array, " *n"]


def view_subsets(n_cams: int) -> Bool[Array, "subsets cams"]:
    """The candidate view sets of :func:`triangulate_robust`: all, each leave-one-out, pairs."""
    sets = [tuple(range(n_cams))]
    if n_cams > 3:
        sets += [tuple(c for c in range(n_cams) if c != out) for out in range(n_cams)]
    sets += list(itertools.combinations(range(n_cams), 2))
    masks = [[c in s for c in range(n_cams)] for s in dict.fromkeys(sets)]
    return jnp.asarray(masks, dtype=bool)


def triangulate_robust(
    rig: Camera,
    points_2d: Float[Array, "cams *n 2"],
    weights: Float[Array, " cams *n"] | None = None,
    *,
    threshold_px: float,
    min_views: int = 2,
    iterations: int = TRIANGULATE_ITERATIONS,
    subsets: Bool[Array, "subsets cams"] | None = None,
    candidate_iterations: int = CANDIDATE_ITERATIONS,
) -> RobustTriangulation:
    """Triangulate points whose views may hold outliers (a wrong detection in one view).

    Per point, every candidate view set (all views, each leave-one-out, every pair; see
    :func:`view_subsets`) is triangulated, and the views whose reprojection error is below
    ``threshold_px`` are its inliers. The set with the most inliers wins (ties: the lower mean
    inlier error), and the point is triangulated again from its inliers (as aniposelib's
    ``triangulate_ransac`` does, exhaustively: the sets are few). Jittable; vectorized over
    points.

    Args:
        rig: cameras with a leading axis.
        points_2d: distorted pixels per camera; NaN where unseen.
        weights: per view and point (confidences), as in :func:`triangulate`; 0 = missing.
        threshold_px: the largest reprojection error (px, distorted) of a view that agrees.
        min_views: fewer agreeing views than this give NaN.
        iterations: Gauss–Newton steps of each triangulation.
        subsets: the candidate view sets (default :func:`view_subsets`).
        candidate_iterations: Gauss–Newton steps of each candidate's triangulation (it only
            sorts the views; the final point takes ``iterations``).

    Returns:
        A :class:`RobustTriangulation` (points, used views, per-view errors, mean error).
        For many points, :func:`triangulate_robust_many` gives the same faster.
    """
    n_cams = points_2d.shape[0]
    batch = points_2d.shape[1:-1]
    if weights is None:
        weights = jnp.ones(points_2d.shape[:-1])
    finite = jnp.all(jnp.isfinite(points_2d), axis=-1)
    weights = jnp.where(finite & (weights > 0), weights, 0.0)
    safe = jnp.where(finite[..., None], points_2d, 0.0)
    undist = jax.vmap(undistort_points)(rig, safe)
    proj = jax.vmap(projection_matrix)(rig)
    subsets = (view_subsets(n_cams) if subsets is None else jnp.asarray(subsets)).astype(float)

    def one(distorted, xy, w):
        seen = w > 0

        def errors_at(point):
            uv = project_rig(rig, point)
            return jnp.where(seen, jnp.linalg.norm(uv - distorted, axis=-1), jnp.nan)

        def candidate(mask):
            point = triangulate_point(proj, xy, w * mask, candidate_iterations)
            err = errors_at(point)
            inlier = seen & (err < threshold_px)  # NaN compares False
            count = jnp.sum(inlier)
            mean = jnp.sum(jnp.where(inlier, err, 0.0)) / jnp.maximum(count, 1)
            return inlier, count, mean

        inliers, counts, means = jax.vmap(candidate)(subsets)
        # most inliers first; the mean inlier error (< threshold) only breaks ties
        best = jnp.argmax(counts - means / (2.0 * threshold_px + 1e-300))
        used = inliers[best] & (counts[best] >= min_views)
        point = triangulate_point(proj, xy, w * used, iterations)
        err = errors_at(point)
        ok = jnp.sum(used) >= min_views
        point = jnp.where(ok, point, jnp.nan)
        mean = jnp.sum(jnp.where(used, err, 0.0)) / jnp.maximum(jnp.sum(used), 1)
        return point, used, err, jnp.where(ok, mean, jnp.nan)

    flat = (
        safe.reshape(n_cams, -1, 2),
        undist.reshape(n_cams, -1, 2),
        weights.reshape(n_cams, -1),
    )
    points, used, errors, error = jax.vmap(one, in_axes=(1, 1, 1), out_axes=(0, 1, 1, 0))(*flat)
    return RobustTriangulation(
        points.reshape(batch + (3,)),
        used.reshape((n_cams,) + batch),
        errors.reshape((n_cams,) + batch),
        error.reshape(batch),
    )


def triangulation_spread(
    rig: Camera, point: Float[Array, "3"], views: Float[Array, " cams"]
) -> tuple[Float[Array, ""], Float[Array, ""]]:
    """How far a triangulated point moves per pixel of click error: (worst, best) mm/px.

    The point's covariance under 1 px of independent noise per coordinate in each view that
    ``views`` marks (> 0) is ``(Σ Jᵀ J)⁻¹``, ``J`` the 2x3 Jacobian of the view's projection;
    the square roots of its largest and smallest eigenvalues are returned. Views whose rays
    meet at a narrow angle make the first (along the rays) many times the second; both are inf
    with fewer than two views.
    """
    jac = jax.vmap(jax.jacfwd(project, argnums=1), in_axes=(0, None))(rig, point)  # (cams, 2, 3)
    w = jnp.where(views > 0, 1.0, 0.0)
    info = jnp.einsum("c,cij,cik->jk", w, jac, jac)
    lam = jnp.linalg.eigvalsh(info)
    ok = (jnp.sum(w) >= 2) & (lam[0] > 0)
    worst = jnp.where(ok, 1.0 / jnp.sqrt(jnp.where(ok, lam[0], 1.0)), jnp.inf)
    best = jnp.where(ok, 1.0 / jnp.sqrt(jnp.where(ok, lam[2], 1.0)), jnp.inf)
    return worst, best


def reprojection_errors(
    rig: Camera, points_3d: Float[Array, "*n 3"], points_2d: Float[Array, "cams *n 2"]
) -> Float[Array, " cams *n"]:
    """Pixel distance between observations and the projection of 3D points (NaN if unseen)."""
    proj = project_rig(rig, points_3d)
    return jnp.linalg.norm(proj - points_2d, axis=-1)


_robust_jit = jax.jit(
    triangulate_robust,
    static_argnames=("threshold_px", "min_views", "iterations", "candidate_iterations"),
)


ROBUST_BLOCK = 4096
"""Points per compiled call of :func:`triangulate_robust_many`: its memory is that of one
block whatever the number of points (a 10,000-frame session's 400,000 joints), and every
count of points reuses the calls of a few block sizes."""


def _padded_size(n: int) -> int:
    """``n`` rounded up to one of four sizes per octave (at least 64, at most a block)."""
    return min(ROBUST_BLOCK, max(64, int(np.ceil(2 ** (np.ceil(4 * np.log2(max(n, 1))) / 4)))))


def _robust_blocks(rig, uv, w, index, opts, subsets=None, pad_to: int = 0):
    """:func:`triangulate_robust` of the points ``index`` (``uv`` ``(cams, n, 2)``), a block
    of :data:`ROBUST_BLOCK` at a time, padded with the block's first point to
    :func:`_padded_size` (fewer points than a block) or to a whole block (each point is
    triangulated on its own: the padding changes none)."""
    parts = []
    for lo in range(0, index.size, ROBUST_BLOCK):
        block = index[lo : lo + ROBUST_BLOCK]
        # many points: every block full, so that long sessions share one compiled call
        size = ROBUST_BLOCK if index.size > ROBUST_BLOCK else _padded_size(block.size)
        size = max(size, min(pad_to, ROBUST_BLOCK))
        pick = np.concatenate([block, np.full(size - block.size, block[0])])
        kw = {} if subsets is None else {"subsets": subsets}
        got = _robust_jit(rig, uv[:, pick], w[:, pick], **kw, **opts)
        k = block.size
        parts.append(
            (
                np.asarray(got.points)[:k],
                np.asarray(got.used)[:, :k],
                np.asarray(got.errors)[:, :k],
                np.asarray(got.error)[:k],
            )
        )
    return [np.concatenate([p[i] for p in parts], axis=1 if i in (1, 2) else 0) for i in range(4)]


def triangulate_robust_many(
    rig: Camera,
    points_2d,
    weights=None,
    *,
    threshold_px: float,
    min_views: int = 2,
    iterations: int = TRIANGULATE_ITERATIONS,
    pad_to: int | None = None,
) -> RobustTriangulation:
    """:func:`triangulate_robust` of ``(cams, n, 2)`` points, the same result in two passes.

    First every point is triangulated from all its views; where every seen view agrees (and
    there are ``min_views``), that is already the subset search's answer (no set of views can
    have more inliers, and the final triangulation from the inliers is this one). Only the
    other points (a view that disagrees, too few views) go through the search over every
    candidate set. On 100 frames of 40 joints in 6 views with a network's errors, 16% of the
    points need the search (experiments/bench_keypoint_sessions.py). Both passes run in blocks
    of :data:`ROBUST_BLOCK` points padded to one of four sizes per octave, so memory does not
    grow with the points and runs of similar sizes share a compile. Not jittable (the second
    pass's size depends on the data); NumPy arrays out.

    ``pad_to``: the second pass padded to at least this many points (at most a block). A
    caller that triangulates several versions of one data set (each camera left out in turn)
    passes the point count, so that every version runs one compiled search.
    """
    uv = np.asarray(points_2d, float)
    n_cams, n = uv.shape[0], uv.shape[1]
    w = np.ones(uv.shape[:-1]) if weights is None else np.asarray(weights, float)
    opts = dict(threshold_px=float(threshold_px), min_views=min_views, iterations=iterations)
    if n == 0:
        return RobustTriangulation(
            np.zeros((0, 3)), np.zeros((n_cams, 0), bool), np.zeros((n_cams, 0)), np.zeros(0)
        )
    every = jnp.ones((1, n_cams), bool)
    out = _robust_blocks(rig, uv, w, np.arange(n), opts, subsets=every)
    seen = np.all(np.isfinite(uv), axis=-1) & (w > 0)
    settled = np.all(out[1] == seen, axis=0) & (seen.sum(axis=0) >= min_views)
    todo = np.flatnonzero(~settled)
    if todo.size:
        again = _robust_blocks(rig, uv, w, todo, opts, pad_to=pad_to or 0)
        out[0][todo] = again[0]
        out[1][:, todo] = again[1]
        out[2][:, todo] = again[2]
        out[3][todo] = again[3]
    return RobustTriangulation(*out)
