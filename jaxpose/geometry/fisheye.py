"""OpenCV's fisheye lens (``cv2.fisheye``, Kannala–Brandt with k1..k4) on normalized coordinates.

A ray at angle ``theta = atan(r)`` from the optical axis (``r = |(x, y)|``, ``(x, y) = X/Z``)
lands at the distorted radius ``theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 +
k4 theta^8)`` in the same direction. Pure functions of the four coefficients, jittable and
differentiable everywhere (the optical axis included): :mod:`jaxpose.geometry.camera` picks
them or the pinhole ones per camera.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

# Below this squared radius the distortion is the identity to ~1e-20: the exact formulas'
# 0/0 (and their NaN gradients) are replaced by the limit.
_SMALL_R2 = 1e-20


def _poly(k: Float[Array, "4"], t2):
    """``theta_d / theta`` and ``d theta_d / d theta`` as polynomials in ``theta^2``."""
    k1, k2, k3, k4 = k[0], k[1], k[2], k[3]
    ratio = 1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))
    slope = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)))
    return ratio, slope


def _radius(xy):
    r2 = xy[..., 0] ** 2 + xy[..., 1] ** 2
    small = r2 < _SMALL_R2
    # safe sqrt: the gradient of |x| is NaN at 0
    return r2, small, jnp.sqrt(jnp.where(small, 1.0, r2))


def fisheye_distort(k: Float[Array, "4"], xy: Float[Array, "*n 2"]) -> Float[Array, "*n 2"]:
    """Undistorted normalized points → distorted normalized points (``cv2.fisheye``)."""
    r2, small, r = _radius(xy)
    theta = jnp.arctan(r)
    ratio, _ = _poly(k, theta * theta)
    scale = jnp.where(small, 1.0, theta * ratio / r)
    return xy * scale[..., None]


def fisheye_jacobian(k: Float[Array, "4"], xy: Float[Array, "*n 2"]) -> Float[Array, "*n 2 2"]:
    """Jacobian of :func:`fisheye_distort` with respect to the point (closed form).

    With ``s(r) = theta_d / r`` the map is ``s(r) (x, y)``, so ``J = s I + (s'(r) / r) p p^T``.
    """
    r2, small, r = _radius(xy)
    theta = jnp.arctan(r)
    ratio, slope = _poly(k, theta * theta)
    s = theta * ratio / r
    # d theta_d / d r = slope / (1 + r^2); s'/r -> 2 (k1 - 1/3) on the axis
    g = jnp.where(
        small, 2.0 * (k[0] - 1.0 / 3.0), (slope / (1.0 + r2) - s) / jnp.where(small, 1.0, r2)
    )
    s = jnp.where(small, 1.0, s)
    x, y = xy[..., 0], xy[..., 1]
    a, b, d = s + g * x * x, g * x * y, s + g * y * y
    return jnp.stack([jnp.stack([a, b], axis=-1), jnp.stack([b, d], axis=-1)], axis=-2)


def fisheye_undistort(
    k: Float[Array, "4"], xy_d: Float[Array, "*n 2"], iterations: int
) -> Float[Array, "*n 2"]:
    """Distorted normalized points → undistorted ones (inverse of :func:`fisheye_distort`).

    Newton on the scalar ``theta_d(theta) = |xy_d|`` from ``theta = theta_d``, as
    ``cv2.fisheye.undistortPoints`` does, with a fixed number of steps (quadratic convergence:
    a few reach 1e-15 within the lens' field of view).
    """
    r2, small, theta_d = _radius(xy_d)

    def step(theta, _):
        ratio, slope = _poly(k, theta * theta)
        return theta - (theta * ratio - theta_d) / slope, None

    theta, _ = jax.lax.scan(step, theta_d, None, length=iterations)
    scale = jnp.where(small, 1.0, jnp.tan(theta) / theta_d)
    return xy_d * scale[..., None]


__all__ = ["fisheye_distort", "fisheye_jacobian", "fisheye_undistort"]
