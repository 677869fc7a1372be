"""FABRIK (forward and backward reaching inverse kinematics) for one leg, in JAX.

Unbatched: one chain of ``J`` joints root→tip; callers ``vmap`` over legs and frames. The
root stays fixed, the tip reaches for a target, link lengths are kept exactly. Stops when the
tip is within ``tol``, when it stops moving (stagnation), or after ``max_iter`` iterations
(under ``vmap`` the loop runs until the slowest leg stops; finished legs no longer change).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

NO_LIMIT, CONE, PLANE = "none", "cone", "plane"


class JointLimit(eqx.Module):
    """Optional joint limits applied while placing each joint.

    Attributes:
        kind: ``"none"``, ``"cone"`` (each link within ``max_bend`` of the previous link's
            direction) or ``"plane"`` (every joint in the leg's hinge plane through the root).
        max_bend: cone half-angle in radians (``"cone"``).
        normal: ``(3,)`` hinge-plane normal (``"plane"``); re-orthogonalized to contain the
            root→target direction so the target stays reachable.
    """

    kind: str = eqx.field(static=True, default=NO_LIMIT)
    max_bend: Float[Array, ""] | float = 3.141592653589793
    normal: Float[Array, " 3"] | None = None


class FabrikResult(eqx.Module):
    """Joints ``(J, 3)``, iterations used, and the final tip-to-target distance."""

    joints: Float[Array, "J 3"]
    iterations: Int[Array, ""]
    error: Float[Array, ""]


def _normalize(v: Float[Array, " 3"], fallback: Float[Array, " 3"]) -> Float[Array, " 3"]:
    # safe norm: a zero-length direction (coincident joints) takes the fallback direction
    n2 = jnp.sum(v * v)
    ok = n2 > 1e-30
    return jnp.where(ok, v / jnp.sqrt(jnp.where(ok, n2, 1.0)), fallback)


def _cone(d: Float[Array, " 3"], axis: Float[Array, " 3"], max_bend) -> Float[Array, " 3"]:
    """Unit direction ``d`` rotated toward ``axis`` until their angle is at most ``max_bend``."""
    c = jnp.dot(d, axis)
    cos_max = jnp.cos(max_bend)
    ortho = d - c * axis
    perp = _normalize(ortho, _any_perpendicular(axis))
    limited = cos_max * axis + jnp.sin(max_bend) * perp
    return jnp.where(c >= cos_max, d, limited)


def _any_perpendicular(a: Float[Array, " 3"]) -> Float[Array, " 3"]:
    helper = jnp.where(jnp.abs(a[0]) < 0.9, jnp.array([1.0, 0.0, 0.0]), jnp.array([0.0, 1.0, 0.0]))
    v = jnp.cross(a, helper)
    return v / jnp.linalg.norm(v)


def _limit(d, prev_dir, normal, limit: JointLimit):
    if limit.kind == CONE:
        return _cone(d, prev_dir, limit.max_bend)
    if limit.kind == PLANE:
        return _normalize(d - jnp.dot(d, normal) * normal, prev_dir)
    return d


def _forward(p, target, lengths, normal, limit):
    """Tip pinned on the target, joints placed back toward the root."""
    n = p.shape[0]
    pts = [None] * n
    pts[n - 1] = target
    next_dir = None  # direction of the link beyond the joint being placed (root→tip sense)
    for i in range(n - 2, -1, -1):
        d = _normalize(pts[i + 1] - p[i], _normalize(pts[i + 1] - p[0], jnp.array([0.0, 0, 1])))
        if next_dir is not None and limit.kind != NO_LIMIT:
            d = _limit(d, next_dir, normal, limit)
        elif limit.kind == PLANE:
            d = _limit(d, d, normal, limit)
        pts[i] = pts[i + 1] - lengths[i] * d
        next_dir = d
    return jnp.stack(pts)


def _backward(p, root, lengths, normal, limit):
    """Root pinned, joints placed out toward the tip."""
    n = p.shape[0]
    pts = [None] * n
    pts[0] = root
    prev_dir = None
    for i in range(1, n):
        d = _normalize(p[i] - pts[i - 1], _normalize(p[-1] - root, jnp.array([0.0, 0, 1])))
        if prev_dir is not None and limit.kind != NO_LIMIT:
            d = _limit(d, prev_dir, normal, limit)
        elif limit.kind == PLANE:
            d = _limit(d, d, normal, limit)
        pts[i] = pts[i - 1] + lengths[i - 1] * d
        prev_dir = d
    return jnp.stack(pts)


def fabrik(
    joints0: Float[Array, "J 3"],
    lengths: Float[Array, " links"],
    root: Float[Array, " 3"],
    target: Float[Array, " 3"],
    *,
    tol: float = 1e-2,
    max_iter: int = 30,
    stall_tol: float = 1e-9,
    limit: JointLimit = JointLimit(),
) -> FabrikResult:
    """Solve one leg's chain so its tip reaches ``target``, started from ``joints0``.

    Args:
        joints0: the start pose (usually the previous frame's), root→tip.
        lengths: the ``J - 1`` link lengths (mm).
        root: where the root joint is pinned.
        target: the tip target. Beyond reach, the chain is stretched straight toward it.
        tol: stop when the tip is this close to the target (mm).
        max_iter: iteration cap (one iteration = a forward and a backward pass).
        stall_tol: stop when the tip-target distance improves by less than this.
        limit: optional joint limits (cone or hinge plane).

    Returns:
        FabrikResult with the joints (the root exactly at ``root``, all link lengths kept).
    """
    dtype = jnp.result_type(joints0, lengths, root, target, float)
    joints0, lengths = joints0.astype(dtype), lengths.astype(dtype)
    root, target = root.astype(dtype), target.astype(dtype)
    reach = jnp.sum(lengths)
    to_target = target - root
    dist = jnp.linalg.norm(to_target)
    u = _normalize(to_target, _normalize(joints0[-1] - joints0[0], jnp.array([0.0, 0, 1])))

    normal = jnp.zeros(3, dtype)
    if limit.kind == PLANE:
        n0 = _normalize(limit.normal.astype(dtype), _any_perpendicular(u))
        normal = _normalize(n0 - jnp.dot(n0, u) * u, _any_perpendicular(u))
        target = root + jnp.where(dist > 0, to_target - jnp.dot(to_target, normal) * normal, 0.0)
        to_target = target - root
        dist = jnp.linalg.norm(to_target)

    cum = jnp.concatenate([jnp.zeros(1, dtype), jnp.cumsum(lengths)])
    straight = root + cum[:, None] * u
    unreachable = dist >= reach

    def error(p):
        return jnp.linalg.norm(p[-1] - target)

    def cond(state):
        p, it, err, prev_err = state
        return (it < max_iter) & (err > tol) & (prev_err - err > stall_tol) & ~unreachable

    def body(state):
        p, it, err, _ = state
        p = _backward(_forward(p, target, lengths, normal, limit), root, lengths, normal, limit)
        return p, it + 1, error(p), err

    # the start is put on the root with lengths restored, so even 0 iterations give a valid chain
    start = _backward(joints0, root, lengths, normal, limit)
    init = (start, jnp.array(0), error(start), jnp.array(jnp.inf, dtype))
    p, it, err, _ = jax.lax.while_loop(cond, body, init)
    p = jnp.where(unreachable, straight, p)
    err = jnp.where(unreachable, dist - reach, err)
    return FabrikResult(p, it, err)


def hinge_normal(joints: Float[Array, "J 3"]) -> Float[Array, " 3"]:
    """Normal of the plane that best fits a leg's joints (through their mean), unit length."""
    centered = joints - jnp.mean(joints, axis=0)
    _, _, vt = jnp.linalg.svd(centered, full_matrices=False)
    return vt[-1]
