"""Rotations: Rodrigues vectors, matrices, and rigid transforms (pure, jittable)."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

# below this squared angle the Taylor series are used; their error is O(theta^4) ~ 1e-16
_SMALL = 1e-8


def _skew(v: Float[Array, "3"]) -> Float[Array, "3 3"]:
    x, y, z = v[0], v[1], v[2]
    zero = jnp.zeros_like(x)
    return jnp.array([[zero, -z, y], [z, zero, -x], [-y, x, zero]])


def rodrigues(rvec: Float[Array, "3"]) -> Float[Array, "3 3"]:
    """Rotation matrix of a Rodrigues vector (axis * angle).

    Finite values and gradients at ``rvec = 0``: the angle is a safe norm and sin/cos
    factors switch to their Taylor series near zero.
    """
    theta2 = jnp.sum(rvec * rvec)
    small = theta2 < _SMALL
    # safe norm: sqrt has an infinite derivative at 0, so feed it a dummy there
    theta = jnp.sqrt(jnp.where(small, 1.0, theta2))
    a = jnp.where(small, 1.0 - theta2 / 6.0, jnp.sin(theta) / theta)
    b = jnp.where(
        small, 0.5 - theta2 / 24.0, (1.0 - jnp.cos(theta)) / jnp.where(small, 1.0, theta2)
    )
    k = _skew(rvec)
    return jnp.eye(3, dtype=rvec.dtype) + a * k + b * (k @ k)


def rotation_to_rvec(rot: Float[Array, "3 3"]) -> Float[Array, "3"]:
    """Rodrigues vector of a rotation matrix (the inverse of :func:`rodrigues`).

    Goes through a unit quaternion (Shepperd's choice of the largest component), so it
    is stable at 0 and at 180 degrees.
    """
    q = matrix_to_quaternion(rot)
    return quaternion_to_rvec(q)


def matrix_to_quaternion(rot: Float[Array, "3 3"]) -> Float[Array, "4"]:
    """Unit quaternion ``(w, x, y, z)`` with ``w >= 0`` of a rotation matrix."""
    m = rot
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    candidates = jnp.array(
        [
            [1.0 + tr, m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]],
            [
                m[2, 1] - m[1, 2],
                1.0 + m[0, 0] - m[1, 1] - m[2, 2],
                m[0, 1] + m[1, 0],
                m[0, 2] + m[2, 0],
            ],
            [
                m[0, 2] - m[2, 0],
                m[0, 1] + m[1, 0],
                1.0 - m[0, 0] + m[1, 1] - m[2, 2],
                m[1, 2] + m[2, 1],
            ],
            [
                m[1, 0] - m[0, 1],
                m[0, 2] + m[2, 0],
                m[1, 2] + m[2, 1],
                1.0 - m[0, 0] - m[1, 1] + m[2, 2],
            ],
        ]
    )
    i = jnp.argmax(jnp.array([tr, m[0, 0], m[1, 1], m[2, 2]]))
    q = candidates[i]
    q = q / jnp.linalg.norm(q)
    return jnp.where(q[0] < 0, -q, q)


def quaternion_to_rvec(q: Float[Array, "4"]) -> Float[Array, "3"]:
    """Rodrigues vector of a unit quaternion ``(w, x, y, z)``."""
    q = jnp.where(q[0] < 0, -q, q)
    w, v = q[0], q[1:]
    s2 = jnp.sum(v * v)
    small = s2 < _SMALL
    s = jnp.sqrt(jnp.where(small, 1.0, s2))
    angle = 2.0 * jnp.arctan2(s, w)
    # near identity angle/s -> 2/w (1 + s^2/(3 w^2) ...); first order is enough at s^2 < 1e-8
    factor = jnp.where(small, 2.0 / w, angle / s)
    return v * factor


def quaternion_to_matrix(q: Float[Array, "4"]) -> Float[Array, "3 3"]:
    """Rotation matrix of a unit quaternion ``(w, x, y, z)``."""
    w, x, y, z = q / jnp.linalg.norm(q)
    return jnp.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def compose(
    rvec_a: Float[Array, "3"],
    tvec_a: Float[Array, "3"],
    rvec_b: Float[Array, "3"],
    tvec_b: Float[Array, "3"],
) -> tuple[Float[Array, "3"], Float[Array, "3"]]:
    """Pose ``a ∘ b``: first apply ``b`` (X → R_b X + t_b), then ``a``."""
    ra, rb = rodrigues(rvec_a), rodrigues(rvec_b)
    return rotation_to_rvec(ra @ rb), ra @ tvec_b + tvec_a


def invert(
    rvec: Float[Array, "3"], tvec: Float[Array, "3"]
) -> tuple[Float[Array, "3"], Float[Array, "3"]]:
    """Inverse of the pose X → R X + t."""
    r = rodrigues(rvec)
    return -rvec, -r.T @ tvec


def rotation_angle_deg(rot_a: Float[Array, "3 3"], rot_b: Float[Array, "3 3"]) -> Float[Array, ""]:
    """Angle in degrees of the rotation taking ``rot_b`` to ``rot_a``."""
    cos = (jnp.trace(rot_a @ rot_b.T) - 1.0) / 2.0
    return jnp.degrees(jnp.arccos(jnp.clip(cos, -1.0, 1.0)))


def kabsch(source: Float[Array, "n 3"], target: Float[Array, "n 3"]) -> Float[Array, "3 3"]:
    """The rotation ``R`` minimising ``sum |(target - mean) - R (source - mean)|^2`` (Kabsch).

    Needs three points not on one line; a reflection is never returned.
    """
    a = source - jnp.mean(source, axis=0)
    b = target - jnp.mean(target, axis=0)
    u, _, vt = jnp.linalg.svd(b.T @ a)
    d = jnp.sign(jnp.linalg.det(u @ vt))
    return u @ jnp.diag(jnp.array([1.0, 1.0, 1.0]).at[2].set(d)) @ vt
