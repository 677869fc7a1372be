"""Loss terms: small final Modules with one signature, ``term(joints, ctx) -> residuals``.

``joints`` is one leg's ``(J, 3)`` pose (mm), ``ctx`` its :class:`~jaxpose.fit.data.LegContext`.
Units do not depend on the scene's scale: image and keypoint terms are in px, every 3D term
(lengths, anchors, smoothness, the leg-shape priors) in fractions of the animal's mean link
length (``ctx.length_scale``), so one set of weights serves a spider at 3 px/mm and a fly at
100 px/mm. A term returns a flat residual vector whose squared sum is its cost; a
:class:`WeightedSum` is itself a term. Adding a term = one class here plus one entry in
:data:`REGISTRY`.
"""

from __future__ import annotations

import abc
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from jaxpose.fit.data import LegContext
from jaxpose.fit.sampling import distance_at_points, robust_reprojection
from jaxpose.geometry.camera import depth
from jaxpose.solvers.robust import AbstractRobustLoss, Linear, robust_loss
from jaxpose.solvers.robust import safe_norm as _safe_norm

Residuals = Float[Array, " n"]


class AbstractTerm(eqx.Module):
    """A residual function of one leg's joints."""

    @abc.abstractmethod
    def __call__(self, joints: Float[Array, "J 3"], ctx: LegContext) -> Residuals:
        """Residual vector (its squared sum is the term's cost)."""


def leg_points(joints: Float[Array, "J 3"], samples_per_link: int) -> Float[Array, "P 3"]:
    """The joints plus ``samples_per_link`` evenly spaced points inside every link."""
    if samples_per_link == 0:
        return joints
    t = jnp.arange(1, samples_per_link + 1, dtype=joints.dtype) / (samples_per_link + 1)
    a, b = joints[:-1], joints[1:]
    inner = a[:, None, :] + t[None, :, None] * (b - a)[:, None, :]
    return jnp.concatenate([joints, inner.reshape(-1, 3)], axis=0)


def _image_residuals(dts, joints, ctx: LegContext, term) -> Residuals:
    joints = joints[term.first_joint :]
    points = leg_points(joints, term.samples_per_link)
    d = distance_at_points(ctx.rig, dts, points, term.interpolation)
    front = jax.vmap(depth, in_axes=(0, None))(ctx.rig, points) > 0
    weight = jnp.sqrt(jnp.maximum(ctx.view_weight, 0.0))[:, None] * front
    # the points count as many as the joints, so samples_per_link does not change the weight
    scale = jnp.sqrt(joints.shape[0] / points.shape[0])
    return (term.robust(d[..., None])[..., 0] * weight * scale).ravel()


class SkeletonTerm(AbstractTerm):
    """Joints and link samples projected onto each view's skeleton distance transform (px).

    ``interpolation``: ``"linearized"`` (sub-pixel exact on straight skeletons) or
    ``"bilinear"``; see :mod:`jaxpose.fit.sampling`. ``first_joint``: the joints before it
    and their links are left out (1: the root and the coxa, hidden under the body, whose
    distance maps there are the body's).
    """

    samples_per_link: int = eqx.field(static=True, default=3)
    robust: AbstractRobustLoss = Linear()
    interpolation: str = eqx.field(static=True, default="linearized")
    first_joint: int = eqx.field(static=True, default=0)

    def __call__(self, joints, ctx):
        return _image_residuals(ctx.skeleton_dt, joints, ctx, self)


class SilhouetteTerm(AbstractTerm):
    """Joints and link samples inside each view's silhouette (distance to it, px; 0 inside);
    ``first_joint`` as :class:`SkeletonTerm`'s."""

    samples_per_link: int = eqx.field(static=True, default=3)
    robust: AbstractRobustLoss = Linear()
    interpolation: str = eqx.field(static=True, default="bilinear")
    first_joint: int = eqx.field(static=True, default=0)

    def __call__(self, joints, ctx):
        return _image_residuals(ctx.silhouette_dt, joints, ctx, self)


class LengthTerm(AbstractTerm):
    """Link lengths against the model's (fractions of a link)."""

    def __call__(self, joints, ctx):
        return (_safe_norm(joints[1:] - joints[:-1]) - ctx.lengths) / ctx.length_scale


class TipTerm(AbstractTerm):
    """The last joint on the tip target, scaled by the tip's weight (fractions of a link)."""

    def __call__(self, joints, ctx):
        w = jnp.sqrt(jnp.maximum(ctx.tip_weight, 0.0))
        return w * (joints[-1] - ctx.tip) / ctx.length_scale


class RootTerm(AbstractTerm):
    """The first joint on the root (fractions of a link)."""

    def __call__(self, joints, ctx):
        return (joints[0] - ctx.root) / ctx.length_scale


class SmoothTerm(AbstractTerm):
    """Temporal smoothness: every joint near the previous frame's (fractions of a link; NaN
    there = no prior)."""

    def __call__(self, joints, ctx):
        ok = jnp.all(jnp.isfinite(ctx.prev_joints), axis=-1, keepdims=True)
        step = jnp.where(ok, joints - jnp.where(ok, ctx.prev_joints, 0.0), 0.0)
        return step.ravel() / ctx.length_scale


class KeypointTerm(AbstractTerm):
    """Reprojection error of the joints against 2D detections, scaled by their confidence (px)."""

    robust: AbstractRobustLoss = Linear()

    def __call__(self, joints, ctx):
        kp = ctx.keypoints_2d
        ok = jnp.all(jnp.isfinite(kp), axis=-1) & (ctx.keypoint_conf > 0)
        view = jnp.maximum(ctx.view_weight, 0.0)[:, None]
        w = jnp.sqrt(jnp.where(ok, ctx.keypoint_conf, 0.0) * view)
        return robust_reprojection(self.robust, ctx.rig, joints, kp, w).ravel()


class AngleLimitTerm(AbstractTerm):
    """Penalty on bends between consecutive links beyond ``max_bend_deg`` (cosine units)."""

    max_bend_deg: float = eqx.field(static=True, default=150.0)

    def __call__(self, joints, ctx):
        d = joints[1:] - joints[:-1]
        n = _safe_norm(d)
        u = d / jnp.where(n > 0, n, 1.0)[:, None]
        cos = jnp.sum(u[1:] * u[:-1], axis=-1)
        return jnp.maximum(jnp.cos(jnp.deg2rad(self.max_bend_deg)) - cos, 0.0)


class PlaneTerm(AbstractTerm):
    """The leg's joints on one plane: distance (fractions of a link) of every joint from the
    plane through the root, the middle joint and the tip.

    An arthropod leg beyond its coxa bends at hinges whose axes are near parallel, so the leg
    lies close to a plane; the prior fixes the joints that the views see poorly (the first,
    under the body) by the ones they see well. A straight leg has no plane: its residuals
    vanish with the plane's area.
    """

    def __call__(self, joints, ctx):
        root, mid, tip = joints[0], joints[joints.shape[0] // 2], joints[-1]
        normal = jnp.cross(mid - root, tip - root)
        n = _safe_norm(normal)
        # the normal's length is an area (mm^2); scaled by the leg's span it is a length
        span = _safe_norm(tip - root) * _safe_norm(mid - root)
        unit = normal / jnp.maximum(n, 1e-3 * jnp.maximum(span, 1e-9))
        return (joints - root) @ unit / ctx.length_scale


class CoxaTerm(AbstractTerm):
    """The first link (the coxa) keeps its rest angle to the body's up axis (the offset at its
    end, in fractions of a link).

    The joint between body and coxa of a spider or insect swings the coxa mostly forward and
    back about a near-vertical axis; its elevation changes little. The views rarely see the
    coxa (it starts under the body), and its two ends lie nearly in line with the femur, so
    link lengths cannot place the coxa–femur joint: this prior does.
    """

    def __call__(self, joints, ctx):
        v = joints[1] - joints[0]
        cos_up = jnp.dot(v, ctx.body_up) / jnp.maximum(_safe_norm(v), 1e-9)
        return ctx.lengths[:1] / ctx.length_scale * (cos_up - ctx.rest_coxa_up)


class WeightedSum(AbstractTerm):
    """Terms concatenated with their residuals scaled by ``sqrt(weight)``: cost = Σ w_i c_i."""

    terms: tuple[AbstractTerm, ...]
    weights: Float[Array, " n_terms"]
    names: tuple[str, ...] = eqx.field(static=True, default=())

    def __call__(self, joints, ctx):
        return jnp.concatenate(
            [jnp.sqrt(self.weights[i]) * t(joints, ctx) for i, t in enumerate(self.terms)]
        )

    def costs(self, joints, ctx) -> dict[str, Float[Array, ""]]:
        """Each term's weighted cost (for reports)."""
        name = self.names or tuple(type(t).__name__ for t in self.terms)
        return {
            n: self.weights[i] * jnp.sum(t(joints, ctx) ** 2)
            for i, (n, t) in enumerate(zip(name, self.terms, strict=True))
        }


def _robust(config) -> AbstractRobustLoss:
    # a group of residuals (a scalar, a 2D keypoint error) r becomes r sqrt(2 rho(z)/z)
    return robust_loss(config.robust, float(config.robust_scale))


REGISTRY: dict[str, Callable[..., AbstractTerm]] = {
    "skeleton": lambda c: SkeletonTerm(
        c.samples_per_link, _robust(c), c.interpolation, c.image_first_joint
    ),
    "silhouette": lambda c: SilhouetteTerm(
        c.silhouette_samples_per_link, _robust(c), first_joint=c.image_first_joint
    ),
    "length": lambda c: LengthTerm(),
    "tip": lambda c: TipTerm(),
    "root": lambda c: RootTerm(),
    "smooth": lambda c: SmoothTerm(),
    "keypoints": lambda c: KeypointTerm(_robust(c)),
    "angle_limits": lambda c: AngleLimitTerm(float(c.max_bend_deg)),
    "plane": lambda c: PlaneTerm(),
    "coxa": lambda c: CoxaTerm(),
}
"""Term name (as in ``[fit.terms]``) → constructor taking the FitConfig."""


def build_loss(config) -> WeightedSum:
    """The weighted sum of the configured terms (weight 0 = left out)."""
    weights = config.term_weights()
    names = tuple(n for n, w in weights.items() if w > 0)
    if not names:
        raise ValueError("every loss term has weight 0")
    terms = tuple(REGISTRY[n](config) for n in names)
    return WeightedSum(terms, jnp.array([weights[n] for n in names], dtype=float), names)
