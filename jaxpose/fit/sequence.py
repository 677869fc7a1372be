"""The sequence solve: the animal's anatomy estimated from every frame's evidence at once.

One frame cannot place a hidden root (its height and the coxa's length trade off), but a
sequence can: a root is the point about which its coxa swings. The unknowns are one global
group, the anatomy (per leg its link lengths and its root's offset in the body frame), and
one local block per frame, every leg's joints. Each frame's residuals are the per-frame loss
(:mod:`jaxpose.fit.terms`) with the anatomy's lengths and shifted roots, each leg's in units
of its own noise (the per-frame fit's ``σ``, estimated from its residuals at the start, as
the per-frame covariance does), plus the clicks as a prior on the anatomy: the Gaussian of
their own covariance (:func:`jaxpose.fit.model.anchor_covariance`). Where the frames say
little (a coxa that swings through a few degrees places its root poorly along the coxa) the
clicks win; where they say more, the frames. The frame blocks are eliminated by the Schur
complement of :class:`jaxpose.solvers.StructuredLM`, so a step costs one small dense anatomy
system plus one ``legs·J·3`` system per frame; at the solution the same elimination gives
the anatomy's covariance, which the frames tracked with it inherit.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from jaxpose.fit.data import FrameData, body_up_axis, leg_axes, leg_contexts
from jaxpose.fit.model import AnimalModel, anchor_covariance
from jaxpose.fit.terms import WeightedSum
from jaxpose.geometry.camera import Camera
from jaxpose.geometry.rotation import kabsch
from jaxpose.solvers import SolveResult, StructuredLM, StructuredProblem, consider_covariance
from jaxpose.solvers.schur import (
    AbstractNormalBlockResidual,
    BlockNormal,
    eliminate_locals,
    normal_equations,
)


class Anatomy(eqx.Module):
    """Per leg: link lengths (mm) and the root's offset from the model's root in the body
    frame (mm; the body frame turns with the roots since the model's rest pose)."""

    lengths: Float[Array, "legs links"]
    root_offsets: Float[Array, "legs 3"]


def anatomy_vector(anatomy: Anatomy) -> Float[Array, " P"]:
    return jnp.concatenate([anatomy.lengths.ravel(), anatomy.root_offsets.ravel()])


def anatomy_from_vector(g: Float[Array, " P"], n_legs: int) -> Anatomy:
    n_len = g.shape[0] - 3 * n_legs
    return Anatomy(g[:n_len].reshape(n_legs, -1), g[n_len:].reshape(n_legs, 3))


class SequenceBlock(eqx.Module):
    """One frame of the sequence solve: its observations, and each leg's residual scale
    ``1/σ`` (its residuals in units of their noise)."""

    frame: FrameData
    leg_scale: Float[Array, " legs"]


class _FrameResidual(AbstractNormalBlockResidual):
    """One frame's residuals for an anatomy and the frame's joints, then the prior's share.

    A leg's residuals depend on its own joints and its own anatomy only, so the Jacobians are
    taken per leg (``legs·J·3 + 7`` tangents become ``J·3 + 7`` per leg) and the normal
    equations formed per leg and placed in the frame's block-diagonal structure
    (:meth:`normal_blocks`): ``legs`` products of ``m x (J·3 + 7)`` instead of one of
    ``legs·m x legs·(J·3 + 7)``.
    """

    model: AnimalModel
    rig: Camera
    loss: WeightedSum
    prior_sqrt_info: Float[Array, "P P"]
    """``W`` with ``|W (g - g0)|²`` this frame's share of the prior's cost (``WᵀW``: the
    prior's information over the frames)."""
    basis: Float[Array, "3 3"] | None = None
    """Columns: the axes the root offsets are given in (default: the world's)."""

    def _leg_inputs(self, frame: FrameData):
        """The anatomy-free per-leg contexts, the frame's body rotation and the rest up axis."""
        ctx = leg_contexts(frame, self.rig, self.model)
        # the body frame of this frame: rest roots -> tracked roots (data only, no parameter)
        rot = kabsch(self.model.rest_joints[:, 0], frame.roots)
        return ctx, rot, body_up_axis(self.model.rest_joints)

    def _leg(self, lengths, offset, joints, ctx, rest, root, scale, rot, up0):
        if self.basis is not None:
            offset = self.basis @ offset
        coxa = rest[1] - (rest[0] + offset)
        rest_up = jnp.dot(coxa, up0) / jnp.linalg.norm(coxa)
        ctx = eqx.tree_at(
            lambda c: (c.root, c.lengths, c.rest_coxa_up),
            ctx,
            (root + rot @ offset, lengths, rest_up),
        )
        return scale * self.loss(joints.reshape(rest.shape), ctx)

    def _prior(self, g):
        return self.prior_sqrt_info @ (g - _start(self.model))

    def _per_leg(self, g, local, block: SequenceBlock):
        n_legs = self.model.n_legs
        anatomy = anatomy_from_vector(g, n_legs)
        ctx, rot, up0 = self._leg_inputs(block.frame)
        args = (anatomy.lengths, anatomy.root_offsets, local.reshape(n_legs, -1), ctx)
        rest = (self.model.rest_joints, block.frame.roots, block.leg_scale)
        return args, rest, rot, up0

    def leg_residuals(self, g, local, block: SequenceBlock) -> Float[Array, "legs m"]:
        """Each leg's residuals (without the prior)."""
        args, rest, rot, up0 = self._per_leg(g, local, block)
        leg = jax.vmap(self._leg, in_axes=(0, 0, 0, leg_axes(), 0, 0, 0, None, None))
        return leg(*args, *rest, rot, up0)

    def __call__(self, g, local, block: SequenceBlock):
        r = self.leg_residuals(g, local, block).ravel()
        return jnp.concatenate([r, self._prior(g)])

    def _leg_jacobians(self, g, local, block: SequenceBlock):
        """Per leg: residuals ``(legs, m)``, Jacobians in the leg's anatomy ``(legs, m,
        links + 3)`` and joints ``(legs, m, J·3)``, and each leg's anatomy entries in the
        anatomy vector ``(legs, links + 3)``."""
        n_legs = self.model.n_legs
        args, rest, rot, up0 = self._per_leg(g, local, block)

        def leg_jac(lengths, offset, joints, ctx, rest_j, root, scale):
            def f(a, j):
                return self._leg(a[:-3], a[-3:], j, ctx, rest_j, root, scale, rot, up0)

            a = jnp.concatenate([lengths, offset])
            r = f(a, joints)
            ja, jj = jax.jacfwd(f, argnums=(0, 1))(a, joints)
            return r, ja, jj

        leg = jax.vmap(leg_jac, in_axes=(0, 0, 0, leg_axes(), 0, 0, 0))
        r, ja, jj = leg(*args, *rest)
        # each leg's anatomy entries in the anatomy vector: its lengths, then its offset
        n_links = ja.shape[2] - 3
        legs = jnp.arange(n_legs)[:, None]
        cols = jnp.concatenate(
            [legs * n_links + jnp.arange(n_links), n_legs * n_links + 3 * legs + jnp.arange(3)],
            axis=1,
        )
        return r, ja, jj, cols

    def normal_blocks(self, g, local, block: SequenceBlock) -> BlockNormal:
        r, ja, jj, cols = self._leg_jacobians(g, local, block)
        n_legs, n_g, q = ja.shape[0], g.shape[0], jj.shape[2]
        rows = jnp.arange(n_legs)[:, None] * q + jnp.arange(q)  # each leg's joints in the frame
        gg = jnp.zeros((n_g, n_g), r.dtype)
        gg = gg.at[cols[:, :, None], cols[:, None, :]].add(jnp.einsum("lma,lmb->lab", ja, ja))
        ll = jnp.zeros((n_legs * q, n_legs * q), r.dtype)
        ll = ll.at[rows[:, :, None], rows[:, None, :]].add(jnp.einsum("lmi,lmj->lij", jj, jj))
        gl = jnp.zeros((n_g, n_legs * q), r.dtype)
        gl = gl.at[cols[:, :, None], rows[:, None, :]].add(jnp.einsum("lma,lmj->laj", ja, jj))
        rg = jnp.zeros(n_g, r.dtype).at[cols].add(jnp.einsum("lma,lm->la", ja, r))
        rl = jnp.einsum("lmj,lm->lj", jj, r).ravel()
        # the prior is W (g - g0): its Jacobian is W
        w = self.prior_sqrt_info
        return BlockNormal(gg + w.T @ w, ll, gl, rg + w.T @ self._prior(g), rl)

    def jacobians(self, g, local, block: SequenceBlock):
        n_legs, n_g = self.model.n_legs, g.shape[0]
        r, ja, jj, cols = self._leg_jacobians(g, local, block)
        m = r.shape[1]
        jg = jnp.einsum("lmk,lkp->lmp", ja, jax.nn.one_hot(cols, n_g, dtype=ja.dtype))
        jl = jnp.einsum("lmq,lk->lmkq", jj, jnp.eye(n_legs, dtype=jj.dtype))
        prior = self._prior(g)
        jg = jnp.concatenate([jg.reshape(n_legs * m, n_g), self.prior_sqrt_info])
        jl = jnp.concatenate(
            [jl.reshape(n_legs * m, -1), jnp.zeros((n_g, jl.shape[2] * jl.shape[3]), jl.dtype)]
        )
        return jnp.concatenate([r.ravel(), prior]), jg, jl


def _start(model: AnimalModel) -> Float[Array, " P"]:
    """The clicks' anatomy: their lengths, no offsets."""
    return anatomy_vector(Anatomy(model.lengths, jnp.zeros_like(model.rest_joints[:, 0])))


def _leg_blocks(model: AnimalModel) -> Int[Array, "legs k"]:
    """Per leg its entries in the anatomy vector in the order ``(root offset, lengths)`` of
    :func:`jaxpose.fit.model.anchor_covariance`."""
    n_legs, n_links = model.lengths.shape
    legs = jnp.arange(n_legs)[:, None]
    return jnp.concatenate(
        [n_legs * n_links + 3 * legs + jnp.arange(3), legs * n_links + jnp.arange(n_links)],
        axis=1,
    )


def _leg_transform(basis: Float[Array, "3 3"], n_links: int) -> Float[Array, "k k"]:
    """``(world root, lengths) = T (body-axes offset, lengths)``."""
    return jax.scipy.linalg.block_diag(basis, jnp.eye(n_links, dtype=basis.dtype))


def anatomy_information(model: AnimalModel, basis: Float[Array, "3 3"]) -> Float[Array, "P P"]:
    """The clicks' information on the anatomy vector (offsets along ``basis``): per leg the
    inverse of their covariance of the root and the link lengths
    (:func:`jaxpose.fit.model.anchor_covariance`, root–coxa correlation included)."""
    cov = anchor_covariance(model, model.rest_joints[:, 0])
    t = _leg_transform(basis, model.lengths.shape[1])
    cov = jnp.einsum("ji,ljk,km->lim", t, cov, t)  # the offsets along the basis
    info = jnp.linalg.inv(cov)
    idx = _leg_blocks(model)
    n_g = model.lengths.size + 3 * model.n_legs
    out = jnp.zeros((n_g, n_g), info.dtype)
    return out.at[idx[:, :, None], idx[:, None, :]].add(info)


def leg_noise(residual: _FrameResidual, g, local, frame: FrameData) -> Float[Array, " legs"]:
    """Each leg's noise factor ``σ² = |r|² / (m − n)`` at ``(g, local)`` (``m``: its nonzero
    residuals, ``n``: its joints' coordinates), as the per-frame covariance estimates it."""
    block = SequenceBlock(frame, jnp.ones(residual.model.n_legs, local.dtype))
    r = residual.leg_residuals(g, local, block)
    n = local.shape[0] // residual.model.n_legs
    dof = jnp.maximum(jnp.sum(r != 0, axis=1) - n, 1)
    return jnp.sum(r * r, axis=1) / dof


def sequence_loss(config, first_joint: int | None = None) -> WeightedSum:
    """The per-frame loss as the sequence solve takes it (``config``: a FitConfig).

    Two changes: no smoothness term (the solve's frames may lie far apart: no previous frame
    of theirs is in the problem), and the image terms from joint ``first_joint`` on (default:
    ``config.image_first_joint``, at least 2), so without the root, the coxa, the joint
    between coxa and femur, and the femur. They all sit by the body, where each view's
    skeleton bends into the body's: per frame the root term holds the leg's first joints on
    their anchor, but in the sequence solve the anchor moves, and those distances pull the
    root inward along the coxa while the coxa grows. Measured on the default synthetic
    session, started from the true roots with an almost flat prior: from joint 1 on the roots
    went 0.5–5.9 mm (mean 1.9) from the truth and every coxa grew; from joint 2 on they
    stayed within 0.35 mm (mean 0.18). The coxa's swing about its root (the leg's plane, the
    link lengths, the coxa and plane priors) places it instead.
    """
    import dataclasses

    from jaxpose.fit.terms import SilhouetteTerm, SkeletonTerm, build_loss

    if first_joint is None:
        first_joint = max(2, config.image_first_joint)
    loss = build_loss(dataclasses.replace(config, terms={**config.terms, "smooth": 0.0}))
    terms = tuple(
        dataclasses.replace(t, first_joint=first_joint)
        if isinstance(t, (SkeletonTerm, SilhouetteTerm))
        else t
        for t in loss.terms
    )
    return eqx.tree_at(lambda w: w.terms, loss, terms)


class SequenceResult(eqx.Module):
    """The anatomy, its covariance, every frame's joints ``(frames, legs, J, 3)`` and the
    solve's result.

    ``anatomy_cov``: per leg ``(legs, 3 + links, 3 + links)`` mm², the covariance of its root
    (the clicked root moved by its offset, world axes) and its link lengths, in the layout of
    :attr:`jaxpose.fit.model.AnimalModel.anchor_cov`: from the anatomy's normal matrix with
    the frames eliminated (Gauss–Newton, the prior included); with entries held at the
    clicks' values, those keep the clicks' uncertainty and carry it into the entries
    estimated with them (:func:`jaxpose.solvers.consider_covariance`).
    ``prior_cov``: the same for the prior alone (the clicks' covariance over
    ``prior_weight``); ``body_axes``: columns, the body's two horizontal axes and its up
    axis (:func:`body_basis`). :func:`frames_share` compares the two.
    """

    anatomy: Anatomy
    anatomy_cov: Float[Array, "legs k k"]
    joints: Float[Array, "frames legs J 3"]
    solve: SolveResult
    prior_cov: Float[Array, "legs k k"]
    body_axes: Float[Array, "3 3"]


def frames_share(
    prior_cov: Float[Array, "legs k k"],
    anatomy_cov: Float[Array, "legs k k"],
    body_axes: Float[Array, "3 3"],
) -> Float[Array, "legs k"]:
    """Per leg, how much of what is known of each anatomy entry the frames said: the root
    along each of ``body_axes``' columns (two horizontal, then up), then each link length,
    as ``1 − var_after / var_prior``: 0 where the clicks alone place it (an entry held fixed
    included), near 1 where the frames do; below 0 where entries held at the clicks' values
    pulled it further than the frames informed it (:func:`jaxpose.solvers.consider_covariance`).

    A coxa that swings about an axis near the body's up axis says little of its root's
    height (every point on the axis is as far from the circle its end traces): that share
    stays near 0, and so the roots' heights are as good as the clicks'.
    """

    def variances(cov):
        root = jnp.einsum("ia,lij,ja->la", body_axes, cov[:, :3, :3], body_axes)
        return jnp.concatenate([root, jnp.diagonal(cov[:, 3:, 3:], axis1=1, axis2=2)], axis=1)

    return 1.0 - variances(anatomy_cov) / variances(prior_cov)


def fit_sequence(
    model: AnimalModel,
    rig: Camera,
    loss: WeightedSum,
    frames: FrameData,
    joints0: Float[Array, "frames legs J 3"],
    prior_weight: float = 1.0,
    max_steps: int = 60,
    lengths: str = "coxa",
    roots: str = "all",
) -> SequenceResult:
    """Anatomy and poses of a sequence, jointly (pure; jit it with ``eqx.filter_jit``).

    Args:
        model: the clicks' animal: its lengths and rest roots are the anatomy's start, and
            with their covariance (``anchor_cov``, else derived from ``rest_cov``) its prior.
        rig: the cameras.
        loss: the per-frame loss (:func:`jaxpose.fit.terms.build_loss`).
        frames: every frame's FrameData, a leading frame axis (``prev_joints``: the pose the
            smoothness term compares with, e.g. the per-frame fit's previous frame).
        joints0: the start, e.g. the per-frame fit's poses; each leg's noise factor is
            estimated there.
        prior_weight: the prior's information is the clicks' times this (1: as their
            covariance says; higher trusts the clicks more, e.g. where the frames' errors
            are correlated from frame to frame and say less than they seem to).
        max_steps: the solver's budget.
        lengths: which link lengths are estimated: ``"coxa"`` (the first link's, whose end
            at the root is hidden; the others stay the clicks', measured between joints
            seen: freed, the joint between two nearly collinear links slides along them, the
            split of their lengths unseen), ``"all"`` or ``"none"`` (the roots alone).
        roots: which components of the roots' offsets are estimated: ``"all"``,
            ``"horizontal"`` (in the body's plane, the height kept: a coxa that swings about
            an axis near the body's up axis traces a circle whose centre places its root in
            that plane, but every point on the axis is as far from the circle, so the
            root's height trades with the coxa's length and its rest elevation, and the
            clicks' prior is nearly all that places it), or ``"none"``.

    Raises:
        ValueError: a bad ``lengths`` or ``roots``, or a model without a covariance.
    """
    if lengths not in ("coxa", "all", "none"):
        raise ValueError(f"lengths must be 'coxa', 'all' or 'none', got {lengths!r}")
    if roots not in ("horizontal", "all", "none"):
        raise ValueError(f"roots must be 'horizontal', 'all' or 'none', got {roots!r}")
    if model.rest_cov is None and model.anchor_cov is None:
        raise ValueError(
            "the sequence solve's prior is the clicks' covariance: give the model one "
            "(model_from_clicks measures it; model_from_joints(..., cov=...))"
        )
    n_frames = joints0.shape[0]
    g0 = _start(model)
    basis = body_basis(model.rest_joints)
    info = prior_weight * anatomy_information(model, basis)
    # a tiny ridge keeps the Cholesky factor defined should the clicks' information be singular
    ridge = 1e-12 * jnp.max(jnp.diag(info)) * jnp.eye(info.shape[0], dtype=info.dtype)
    # each frame carries 1/n of the prior: W with Wᵀ W = info / n
    w = jnp.linalg.cholesky(info + ridge).T / jnp.sqrt(n_frames)
    residual = _FrameResidual(model, rig, loss, w, basis)
    free_root = {"horizontal": (1.0, 1.0, 0.0), "all": (1.0, 1.0, 1.0), "none": (0.0,) * 3}
    free_off = jnp.broadcast_to(jnp.asarray(free_root[roots]), model.rest_joints[:, 0].shape)
    free_len = jnp.zeros_like(model.lengths)
    if lengths == "all":
        free_len = jnp.ones_like(model.lengths)
    elif lengths == "coxa":
        free_len = free_len.at[:, 0].set(1.0)
    free = anatomy_vector(Anatomy(free_len, free_off))
    loc0 = joints0.reshape(n_frames, -1)
    sigma2 = jax.vmap(leg_noise, in_axes=(None, None, 0, 0))(residual, g0, loc0, frames)
    tiny = 1e-12 * jnp.maximum(jnp.max(sigma2), 1e-300)
    blocks = SequenceBlock(frames, 1.0 / jnp.sqrt(jnp.maximum(sigma2, tiny)))
    problem = StructuredProblem(
        residual,
        blocks,
        jnp.zeros(n_frames, jnp.int32),
        jnp.arange(n_frames),
        free[None],
        n_groups=1,
        n_locals=n_frames,
    )
    solver = StructuredLM(max_steps=max_steps, ftol=1e-8, xtol=1e-8, gtol=1e-8)
    result = solver.solve(problem, (g0[None], loc0))
    g, loc = result.params
    cov = _anatomy_covariance(problem, g, loc, info, free, model, basis)
    anatomy = anatomy_from_vector(g[0], model.n_legs)
    # the offsets as the world's vectors (the solve's are along the body's axes)
    anatomy = Anatomy(anatomy.lengths, anatomy.root_offsets @ basis.T)
    prior_cov = anchor_covariance(model, model.rest_joints[:, 0]) / prior_weight
    return SequenceResult(anatomy, cov, loc.reshape(joints0.shape), result, prior_cov, basis)


def _anatomy_covariance(problem, g, loc, info, free, model, basis):
    """Per leg the anatomy's covariance at the solution (see :class:`SequenceResult`): the
    entries held at the clicks' values considered (:func:`jaxpose.solvers.consider_covariance`)."""
    every = eqx.tree_at(lambda p: p.free, problem, jnp.ones_like(problem.free))
    ne = normal_equations(every, g, loc)
    schur = eliminate_locals(ne.u, ne.v, ne.w)[0][0, :, 0, :]
    cov = consider_covariance(schur, info, free)
    idx = _leg_blocks(model)
    legs = cov[idx[:, :, None], idx[:, None, :]]
    t = _leg_transform(basis, model.lengths.shape[1])
    legs = jnp.einsum("ij,ljk,mk->lim", t, legs, t)
    return 0.5 * (legs + jnp.swapaxes(legs, 1, 2))


def body_basis(rest_joints: Float[Array, "legs J 3"]) -> Float[Array, "3 3"]:
    """Columns: two axes in the body's plane, then its up axis (rest pose,
    :func:`jaxpose.fit.data.body_up_axis`); orthonormal, right-handed."""
    up = body_up_axis(rest_joints)
    # the world axis least aligned with up, made orthogonal to it
    seed = jnp.eye(3)[jnp.argmin(jnp.abs(up))]
    e1 = seed - jnp.dot(seed, up) * up
    e1 = e1 / jnp.linalg.norm(e1)
    return jnp.stack([e1, jnp.cross(up, e1), up], axis=1)
