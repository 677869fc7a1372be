"""The seed paper's correction ("paper" method): snap FABRIK's joints onto the skeletons.

For one leg: project the middle joints into every view, snap each projection to the nearest
skeleton pixel, triangulate every pair of views from the snapped points and take the centroid of
those pairwise points, and repeat a few times; then run FABRIK again from the corrected pose
(the new middle joints guide its passes) so the link lengths are exactly the model's again.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from jaxpose.fit.data import LegContext
from jaxpose.fit.fabrik import JointLimit, fabrik
from jaxpose.fit.sampling import snap_by_gradient, snap_by_nearest
from jaxpose.geometry.camera import depth, project_rig, projection_matrix, undistort_points
from jaxpose.geometry.triangulate import triangulate, triangulate_point


def pairwise_centroid(
    proj: Float[Array, "cams 3 4"],
    points_2d: Float[Array, "cams n 2"],
    weights: Float[Array, "cams n"],
) -> Float[Array, "n 3"]:
    """Triangulate each pair of views, then the weighted centroid of the pairwise points.

    ``points_2d`` are undistorted pixels; a pair counts with weight ``w_a * w_b``. NaN where no
    pair has weight.
    """
    n_cams = proj.shape[0]
    pairs = list(itertools.combinations(range(n_cams), 2))
    ia = jnp.array([a for a, _ in pairs])
    ib = jnp.array([b for _, b in pairs])

    def one_point(xy, w):
        def one_pair(a, b):
            p = jnp.stack([proj[a], proj[b]])
            q = jnp.stack([xy[a], xy[b]])
            return triangulate_point(p, q, jnp.ones(2)), w[a] * w[b]

        pts, pw = jax.vmap(one_pair)(ia, ib)
        pw = jnp.where(jnp.all(jnp.isfinite(pts), axis=-1), pw, 0.0)
        total = jnp.sum(pw)
        centroid = jnp.sum(jnp.where(pw[:, None] > 0, pts, 0.0) * pw[:, None], axis=0)
        return jnp.where(total > 0, centroid / jnp.where(total > 0, total, 1.0), jnp.nan)

    return jax.vmap(one_point, in_axes=(1, 1))(points_2d, weights)


def snap_views(
    ctx: LegContext,
    points: Float[Array, "n 3"],
    nearest: Int[Array, "cams H W 2"] | None,
    max_snap_px: float,
) -> tuple[Float[Array, "cams n 2"], Float[Array, "cams n"]]:
    """Snapped skeleton pixels of the points in every view, and each view's weight for them."""
    uv = project_rig(ctx.rig, points)
    if nearest is None:
        snapped = jax.vmap(snap_by_gradient)(ctx.skeleton_dt, uv)
    else:
        snapped = jax.vmap(snap_by_nearest)(nearest, uv)
    h, w = ctx.skeleton_dt.shape[1:]
    inside = (uv[..., 0] >= 0) & (uv[..., 0] <= w - 1) & (uv[..., 1] >= 0) & (uv[..., 1] <= h - 1)
    front = jax.vmap(depth, in_axes=(0, None))(ctx.rig, points) > 0
    near = jnp.linalg.norm(snapped - uv, axis=-1) <= max_snap_px
    # a nearest pixel of -1: the view has no skeleton (unusable)
    ok = inside & front & near & jnp.all(jnp.isfinite(snapped) & (snapped >= 0), axis=-1)
    weight = jnp.where(ok, jnp.maximum(ctx.view_weight, 0.0)[:, None], 0.0)
    return snapped, weight


def paper_correct(
    joints: Float[Array, "J 3"],
    ctx: LegContext,
    nearest: Int[Array, "cams H W 2"] | None = None,
    *,
    iterations: int = 3,
    max_snap_px: float = 15.0,
    fabrik_tol: float = 1e-2,
    fabrik_max_iter: int = 30,
    limit: JointLimit = JointLimit(),
) -> Float[Array, "J 3"]:
    """Correct one leg's FABRIK pose with the skeletons of every view.

    Args:
        joints: the FABRIK pose ``(J, 3)``, root→tip.
        ctx: the leg's context (rig, skeleton distance transforms, view weights, root, tip,
            link lengths).
        nearest: ``(cams, H, W, 2)`` nearest skeleton pixel per pixel; None = snap along the
            distance transform's gradient instead.
        iterations: snapping rounds.
        max_snap_px: a view whose snap is longer than this is ignored for that joint.
        fabrik_tol, fabrik_max_iter, limit: the final FABRIK that restores the link lengths.

    Returns:
        The corrected joints with the root on ``ctx.root`` and the model's link lengths.
    """
    proj = jax.vmap(projection_matrix)(ctx.rig)

    def one_round(joints, _):
        middle = joints[1:-1]
        snapped, weight = snap_views(ctx, middle, nearest, max_snap_px)
        undist = jax.vmap(undistort_points)(ctx.rig, snapped)
        new = pairwise_centroid(proj, undist, weight)
        ok = jnp.all(jnp.isfinite(new), axis=-1, keepdims=True)
        return joints.at[1:-1].set(jnp.where(ok, new, middle)), None

    if iterations > 0:
        joints, _ = jax.lax.scan(one_round, joints, None, length=iterations)
    target = jnp.where(ctx.tip_weight > 0, ctx.tip, joints[-1])
    out = fabrik(
        joints, ctx.lengths, ctx.root, target, tol=fabrik_tol, max_iter=fabrik_max_iter, limit=limit
    )
    return out.joints


# the keypoint benchmark's old name for the core's triangulation (experiments/bench_keypoints.py)
triangulate_ls = triangulate
