"""Differentiable image sampling: bilinear lookups in distance transforms, and snapping."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax.custom_derivatives import SymbolicZero
from jaxtyping import Array, Float, Int

from jaxpose.geometry.camera import Camera, project, project_rig


@jax.custom_jvp
def bilinear(image: Float[Array, "H W"], xy: Float[Array, "*n 2"]) -> Float[Array, "*n"]:
    """Bilinear interpolation at pixel coordinates ``(x, y)`` (pixel centres at integers).

    Coordinates outside the image are clamped to its border (like scipy's
    ``map_coordinates(order=1, mode="nearest")``). Non-finite coordinates read the corner
    pixel; mask them in the caller. Differentiable in ``xy`` (not in ``image``): the derivative
    is the interpolation's own piecewise-linear gradient, from the same four pixels.
    """
    return _bilinear(image, xy)[0]


def _bilinear(image, xy):
    h, w = image.shape
    x = jnp.clip(jnp.nan_to_num(xy[..., 0]), 0.0, w - 1.0)
    y = jnp.clip(jnp.nan_to_num(xy[..., 1]), 0.0, h - 1.0)
    x0 = jnp.clip(jnp.floor(x), 0, w - 2).astype(jnp.int32)
    y0 = jnp.clip(jnp.floor(y), 0, h - 2).astype(jnp.int32)
    fx = x - x0
    fy = y - y0
    # one gather of the four corners from the flat image; cast after it (not the whole image)
    flat = image.reshape(-1)
    base = y0 * w + x0
    idx = jnp.stack([base, base + 1, base + w, base + w + 1], axis=-1)
    v = flat[idx].astype(xy.dtype)
    v00, v01, v10, v11 = v[..., 0], v[..., 1], v[..., 2], v[..., 3]
    top = v00 + fx * (v01 - v00)
    bottom = v10 + fx * (v11 - v10)
    value = top + fy * (bottom - top)
    # clamped coordinates do not move the sample: zero derivative there
    inside_x = (xy[..., 0] >= 0.0) & (xy[..., 0] <= w - 1.0)
    inside_y = (xy[..., 1] >= 0.0) & (xy[..., 1] <= h - 1.0)
    gx = jnp.where(inside_x, (v01 - v00) + fy * (v11 - v10 - v01 + v00), 0.0)
    gy = jnp.where(inside_y, bottom - top, 0.0)
    return value, jnp.stack([gx, gy], axis=-1)


@bilinear.defjvp
def _bilinear_jvp(primals, tangents):
    image, xy = primals
    _, dxy = tangents
    value, grad = _bilinear(image, xy)
    return value, jnp.sum(grad * dxy, axis=-1)


def sample_distance(dt: Float[Array, "H W"], xy: Float[Array, "*n 2"]) -> Float[Array, "*n"]:
    """A distance transform read at ``xy``, continued outside the image.

    Outside, the value at the clamped border point plus the distance to the border, so a
    point that left the image is still pulled back (the gradient does not vanish there).
    """
    h, w = dt.shape
    lo = jnp.zeros(2, xy.dtype)
    hi = jnp.array([w - 1.0, h - 1.0], xy.dtype)
    clamped = jnp.clip(xy, lo, hi)
    out = xy - clamped
    # safe norm: zero outside-distance inside the image must keep a finite gradient
    o2 = jnp.sum(out * out, axis=-1)
    outside = jnp.sqrt(jnp.where(o2 > 0, o2, 1.0))
    return bilinear(dt, clamped) + jnp.where(o2 > 0, outside, 0.0)


def snap_by_nearest(nearest: Int[Array, "H W 2"], xy: Float[Array, "*n 2"]) -> Float[Array, "*n 2"]:
    """The nearest skeleton pixel ``(x, y)`` of the pixel containing ``xy`` (lookup)."""
    h, w = nearest.shape[:2]
    xi = jnp.clip(jnp.round(jnp.nan_to_num(xy[..., 0])), 0, w - 1).astype(jnp.int32)
    yi = jnp.clip(jnp.round(jnp.nan_to_num(xy[..., 1])), 0, h - 1).astype(jnp.int32)
    return nearest[yi, xi].astype(xy.dtype)


def snap_by_gradient(
    dt: Float[Array, "H W"], xy: Float[Array, "*n 2"], steps: int = 3
) -> Float[Array, "*n 2"]:
    """Walk down a distance transform to its zero set: ``p ← p − d(p) ∇d/|∇d|``.

    Exact in one step for a true Euclidean distance transform away from its ridges; a few
    steps absorb the bilinear interpolation's error.
    """
    grad = jax.grad(lambda p: bilinear(dt, p))
    flat = xy.reshape(-1, 2)

    def one(p):
        for _ in range(steps):
            g = grad(p)
            n2 = jnp.sum(g * g)
            ok = n2 > 1e-12
            unit = jnp.where(ok, g / jnp.sqrt(jnp.where(ok, n2, 1.0)), 0.0)
            p = p - bilinear(dt, p) * unit
        return p

    return jax.vmap(one)(flat).reshape(xy.shape)


def robust_reprojection(
    robust,
    rig: Camera,
    points: Float[Array, "n 3"],
    observed: Float[Array, "cams n 2"],
    weight: Float[Array, "cams n"],
) -> Float[Array, "cams n 2"]:
    """Robust reprojection residuals ``robust(project(point) - observed) * weight``, each
    camera's 2D error one group of ``robust``; 0 where ``weight`` is 0 (``observed`` is then
    not read, so it may be NaN there).

    Differentiable in ``points`` only (the cameras, observations and weights are the fit's
    data; a derivative in them is an error), with the structure made explicit: every group
    depends on one point, so its 2x3 Jacobian is formed once (3 tangents per point) and a
    ``jacfwd`` over a leg's 15 coordinates costs a 2x3 product per tangent instead of 15 passes
    through the distortion model and the robust loss (the keypoint term's Jacobian of 800 legs
    in 6 views: 5.5 ms instead of 11.3, measured on the keypoint benchmark's session).
    """
    ok = weight > 0
    safe = jnp.where(ok[..., None], observed, 0.0)
    return _robust_reprojection(robust, rig, points, safe, jnp.where(ok, weight, 0.0))


def _reprojection_group(robust, camera, point, observed, weight):
    diff = jnp.where(weight > 0, project(camera, point) - observed, 0.0)
    return robust(diff) * weight


def _over_groups(fn):
    # cameras (rig, observed, weight lead with them) x points
    return jax.vmap(jax.vmap(fn, in_axes=(None, 0, 0, 0)), in_axes=(0, None, 0, 0))


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _robust_reprojection(robust, rig, points, observed, weight):
    return _over_groups(functools.partial(_reprojection_group, robust))(
        rig, points, observed, weight
    )


def _robust_reprojection_jvp(robust, primals, tangents):
    rig, points, observed, weight = primals
    others = (tangents[0], *tangents[2:])
    for name, t in zip(("cameras", "observations", "weights"), others, strict=True):
        leaves = jax.tree.leaves(t, is_leaf=lambda x: isinstance(x, SymbolicZero))
        if not all(isinstance(x, SymbolicZero) for x in leaves):
            raise NotImplementedError(f"robust_reprojection is not differentiable in its {name}")

    def value_and_jacobian(camera, point, obs, w):
        group = functools.partial(_reprojection_group, robust, camera)
        return group(point, obs, w), jax.jacfwd(group)(point, obs, w)

    value, jac = _over_groups(value_and_jacobian)(rig, points, observed, weight)
    dpoints = tangents[1]
    if isinstance(dpoints, SymbolicZero):
        return value, jnp.zeros_like(value)
    return value, jnp.einsum("cnij,nj->cni", jac, dpoints)


_robust_reprojection.defjvp(_robust_reprojection_jvp, symbolic_zeros=True)


def linearized_distance(dt: Float[Array, "H W"], xy: Float[Array, "*n 2"]) -> Float[Array, "*n"]:
    """A distance transform read at ``xy`` by blending first-order extrapolations.

    Each of the four surrounding pixel centres ``c`` predicts ``|d(c) + ∇d(c)·(xy − c)|``
    (central-difference gradient); the predictions are blended bilinearly. Across a thin
    skeleton the distance is V-shaped, which plain bilinear interpolation cannot represent
    (its minimum snaps to a pixel centre, up to 0.5 px off); the extrapolations are exact for a
    straight skeleton. Clamped at the border like :func:`bilinear`; not differentiable in ``dt``.
    """
    h, w = dt.shape
    x = jnp.clip(jnp.nan_to_num(xy[..., 0]), 1.0, w - 2.0)
    y = jnp.clip(jnp.nan_to_num(xy[..., 1]), 1.0, h - 2.0)
    x0 = jnp.clip(jnp.floor(x), 1, w - 3).astype(jnp.int32)
    y0 = jnp.clip(jnp.floor(y), 1, h - 3).astype(jnp.int32)
    fx, fy = x - x0, y - y0
    flat = dt.reshape(-1)
    base = y0 * w + x0
    # the 4 corners and their 4-neighbours: one gather of 16 pixels
    offsets = []
    for dy, dx in ((0, 0), (0, 1), (1, 0), (1, 1)):
        c = dy * w + dx
        offsets += [c, c - 1, c + 1, c - w, c + w]
    v = flat[base[..., None] + jnp.array(offsets)].astype(xy.dtype)
    total = jnp.zeros_like(x)
    for k, (dy, dx) in enumerate(((0, 0), (0, 1), (1, 0), (1, 1))):
        d0, dl, dr, du, dd = (v[..., 5 * k + i] for i in range(5))
        gx, gy = (dr - dl) / 2.0, (dd - du) / 2.0
        pred = d0 + gx * (fx - dx) + gy * (fy - dy)
        weight = (fx if dx else 1.0 - fx) * (fy if dy else 1.0 - fy)
        # safe abs: |.| has no derivative at 0; sqrt(p^2 + eps) keeps the Jacobian finite
        total = total + weight * jnp.sqrt(pred * pred + 1e-12)
    return total


def distance_at_points(
    rig: Camera,
    dts: Float[Array, "cams H W"],
    points: Float[Array, "n 3"],
    interpolation: str = "linearized",
) -> Float[Array, "cams n"]:
    """Each view's distance transform read at the projections of world points.

    Equal to sampling ``dts`` at ``project_rig(rig, points)`` (``interpolation`` =
    ``"linearized"``, see :func:`linearized_distance`, or ``"bilinear"``), continued outside
    the image by the distance to its border. The derivative in ``points`` is formed once per
    point (image gradient times the projection's 2x3 Jacobian), so forward-mode Jacobians over
    many parameters stay cheap. Cameras and images are held constant.
    """
    return _distance_at_points(interpolation, rig, dts, points)


def _outside(xy, h, w):
    lo = jnp.zeros(2, xy.dtype)
    hi = jnp.array([w - 1.0, h - 1.0], xy.dtype)
    clamped = jnp.clip(xy, lo, hi)
    out = xy - clamped
    o2 = jnp.sum(out * out, axis=-1)
    # safe norm: zero outside-distance inside the image must keep a finite gradient
    return clamped, jnp.where(o2 > 0, jnp.sqrt(jnp.where(o2 > 0, o2, 1.0)), 0.0)


def _sample(interpolation, dt, xy):
    h, w = dt.shape
    clamped, outside = _outside(xy, h, w)
    if interpolation == "bilinear":
        return bilinear(dt, clamped) + outside
    if interpolation == "linearized":
        return linearized_distance(dt, clamped) + outside
    raise ValueError(f"unknown interpolation {interpolation!r}")


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _distance_at_points(interpolation, rig, dts, points):
    uv = project_rig(rig, points)
    return jax.vmap(functools.partial(_sample, interpolation))(dts, uv)


@_distance_at_points.defjvp
def _distance_at_points_jvp(interpolation, primals, tangents):
    rig, dts, points = primals
    dpoints = tangents[2]

    def one(camera, p):
        return jax.jacfwd(lambda q: project(camera, q))(p)

    jac = jax.vmap(jax.vmap(one, in_axes=(None, 0)), in_axes=(0, None))(rig, points)
    uv = project_rig(rig, points)

    def value_and_grad(dt, xy):
        f = functools.partial(_sample, interpolation, dt)
        return jax.vmap(jax.value_and_grad(f))(xy)

    value, grad_uv = jax.vmap(value_and_grad)(dts, uv)
    grad = jnp.einsum("cni,cnij->cnj", grad_uv, jac)
    return value, jnp.einsum("cnj,nj->cn", grad, dpoints)
