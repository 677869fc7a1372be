"""Triangulation by direct linear transform, with per-view weights (pure, jittable)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from jaxpose.geometry.camera import (
    Camera,
    project,
    project_rig,
    projection_matrix,
    undistort_points,
)


def triangulate_dlt(
    proj: Float[Array, "cams 3 4"],
    points_2d: Float[Array, "cams 2"],
    weights: Float[Array, " cams"],
) -> Float[Array, "3"]:
    """One point from undistorted pixels and projection matrices ``K [R|t]``.

    The rows are those of ``cv2.triangulatePoints`` (``x P3 - P1``, ``y P3 - P2``), each view's
    pair scaled by its weight; a weight of 0 removes the view. Non-finite observations must
    carry weight 0 (they are zeroed here so they cannot poison the SVD).
    """
    ok = (weights > 0) & jnp.all(jnp.isfinite(points_2d), axis=-1)
    w = jnp.where(ok, weights, 0.0)
    xy = jnp.where(ok[:, None], points_2d, 0.0)
    rows_x = xy[:, 0:1] * proj[:, 2, :] - proj[:, 0, :]
    rows_y = xy[:, 1:2] * proj[:, 2, :] - proj[:, 1, :]
    a = jnp.concatenate([rows_x * w[:, None], rows_y * w[:, None]], axis=0)
    _, _, vt = jnp.linalg.svd(a, full_matrices=False)
    h = vt[-1]
    # safe divide: a point at infinity (or no views) gives NaN, never a silent wrong point
    return jnp.where(jnp.abs(h[3]) > 1e-300, h[:3] / h[3], jnp.nan)


def triangulate(
    rig: Camera,
    points_2d: Float[Array, "cams *n 2"],
    weights: Float[Array, " cams *n"] | None = None,
) -> Float[Array, "*n 3"]:
    """Triangulate points seen by a rig, batched over any number of points.

    Args:
        rig: cameras with a leading axis.
        points_2d: distorted pixel observations per camera; NaN where unseen.
        weights: per view and point; 0 (or a NaN observation) drops that view. Defaults to 1.

    Returns:
        World points; NaN where fewer than two views carry weight.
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
    points = jax.vmap(triangulate_dlt, in_axes=(None, 1, 1))(proj, flat_pts, flat_w)
    enough = jnp.sum(flat_w > 0, axis=0) >= 2
    points = jnp.where(enough[:, None], points, jnp.nan)
    return points.reshape(batch + (3,))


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
