"""The sequence solve: the animal's anatomy estimated from every frame's evidence at once.

One frame cannot place a hidden root (its height and the coxa's length trade off), but a
sequence can: a root is the point about which its coxa swings. The unknowns are one global
group, the anatomy (per leg its link lengths and its root's offset in the body frame), and
one local block per frame, every leg's joints. Each frame's residuals are the per-frame loss
(:mod:`jaxpose.fit.terms`) with the anatomy's lengths and shifted roots, plus a weak prior
that keeps the anatomy near the clicks' (spread over the frames). The frame blocks are
eliminated by the Schur complement of :class:`jaxpose.solvers.StructuredLM`, so a step costs
one small dense anatomy system plus one ``legs·J·3`` system per frame.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from jaxpose.fit.data import FrameData, body_up_axis, leg_axes, leg_contexts
from jaxpose.fit.model import AnimalModel
from jaxpose.fit.terms import WeightedSum
from jaxpose.geometry.camera import Camera
from jaxpose.geometry.rotation import kabsch
from jaxpose.solvers import SolveResult, StructuredLM, StructuredProblem
from jaxpose.solvers.schur import AbstractNormalBlockResidual, BlockNormal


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


class _FrameResidual(AbstractNormalBlockResidual):
    """One frame's residuals for an anatomy and the frame's joints.

    A leg's residuals depend on its own joints and its own anatomy only, so the Jacobians are
    taken per leg (``legs·J·3 + 7`` tangents become ``J·3 + 7`` per leg) and the normal
    equations formed per leg and placed in the frame's block-diagonal structure
    (:meth:`normal_blocks`): ``legs`` products of ``m x (J·3 + 7)`` instead of one of
    ``legs·m x legs·(J·3 + 7)``.
    """

    model: AnimalModel
    rig: Camera
    loss: WeightedSum
    prior_sqrt_weight: Float[Array, ""]
    basis: Float[Array, "3 3"] | None = None
    """Columns: the axes the root offsets are given in (default: the world's)."""

    def _leg_inputs(self, block: FrameData):
        """The anatomy-free per-leg contexts, the frame's body rotation and the rest up axis."""
        ctx = leg_contexts(block, self.rig, self.model)
        # the body frame of this frame: rest roots -> tracked roots (data only, no parameter)
        rot = kabsch(self.model.rest_joints[:, 0], block.roots)
        return ctx, rot, body_up_axis(self.model.rest_joints)

    def _leg(self, lengths, offset, joints, ctx, rest, root, rot, up0):
        if self.basis is not None:
            offset = self.basis @ offset
        coxa = rest[1] - (rest[0] + offset)
        rest_up = jnp.dot(coxa, up0) / jnp.linalg.norm(coxa)
        ctx = eqx.tree_at(
            lambda c: (c.root, c.lengths, c.rest_coxa_up),
            ctx,
            (root + rot @ offset, lengths, rest_up),
        )
        return self.loss(joints.reshape(rest.shape), ctx)

    def _prior(self, g):
        model = self.model
        g0 = anatomy_vector(Anatomy(model.lengths, jnp.zeros_like(model.rest_joints[:, 0])))
        return self.prior_sqrt_weight * (g - g0) / jnp.mean(model.lengths)

    def _per_leg(self, g, local, block):
        n_legs = self.model.n_legs
        anatomy = anatomy_from_vector(g, n_legs)
        ctx, rot, up0 = self._leg_inputs(block)
        args = (anatomy.lengths, anatomy.root_offsets, local.reshape(n_legs, -1), ctx)
        rest = (self.model.rest_joints, block.roots)
        return args, rest, rot, up0

    def __call__(self, g, local, block: FrameData):
        args, rest, rot, up0 = self._per_leg(g, local, block)
        leg = jax.vmap(self._leg, in_axes=(0, 0, 0, leg_axes(), 0, 0, None, None))
        r = leg(*args, *rest, rot, up0).ravel()
        return jnp.concatenate([r, self._prior(g)])

    def _leg_jacobians(self, g, local, block: FrameData):
        """Per leg: residuals ``(legs, m)``, Jacobians in the leg's anatomy ``(legs, m,
        links + 3)`` and joints ``(legs, m, J·3)``, and each leg's anatomy entries in the
        anatomy vector ``(legs, links + 3)``."""
        n_legs = self.model.n_legs
        args, rest, rot, up0 = self._per_leg(g, local, block)

        def leg_jac(lengths, offset, joints, ctx, rest_j, root):
            def f(a, j):
                return self._leg(a[:-3], a[-3:], j, ctx, rest_j, root, rot, up0)

            a = jnp.concatenate([lengths, offset])
            r = f(a, joints)
            ja, jj = jax.jacfwd(f, argnums=(0, 1))(a, joints)
            return r, ja, jj

        leg = jax.vmap(leg_jac, in_axes=(0, 0, 0, leg_axes(), 0, 0))
        r, ja, jj = leg(*args, *rest)
        # each leg's anatomy entries in the anatomy vector: its lengths, then its offset
        n_links = ja.shape[2] - 3
        legs = jnp.arange(n_legs)[:, None]
        cols = jnp.concatenate(
            [legs * n_links + jnp.arange(n_links), n_legs * n_links + 3 * legs + jnp.arange(3)],
            axis=1,
        )
        return r, ja, jj, cols

    def normal_blocks(self, g, local, block: FrameData) -> BlockNormal:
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
        # the prior is (g - g0) times one scale: its Jacobian is that scale times the identity
        scale = self.prior_sqrt_weight / jnp.mean(self.model.lengths)
        gg = gg + scale**2 * jnp.eye(n_g, dtype=r.dtype)
        rg = rg + scale * self._prior(g)
        return BlockNormal(gg, ll, gl, rg, rl)

    def jacobians(self, g, local, block: FrameData):
        n_legs, n_g = self.model.n_legs, g.shape[0]
        r, ja, jj, cols = self._leg_jacobians(g, local, block)
        m = r.shape[1]
        jg = jnp.einsum("lmk,lkp->lmp", ja, jax.nn.one_hot(cols, n_g, dtype=ja.dtype))
        jl = jnp.einsum("lmq,lk->lmkq", jj, jnp.eye(n_legs, dtype=jj.dtype))
        prior = self._prior(g)
        jg = jnp.concatenate([jg.reshape(n_legs * m, n_g), jax.jacfwd(self._prior)(g)])
        jl = jnp.concatenate(
            [jl.reshape(n_legs * m, -1), jnp.zeros((n_g, jl.shape[2] * jl.shape[3]), jl.dtype)]
        )
        return jnp.concatenate([r.ravel(), prior]), jg, jl


def sequence_loss(config, first_joint: int | None = None) -> WeightedSum:
    """The per-frame loss as the sequence solve takes it (``config``: a FitConfig).

    Two changes: no smoothness term (the solve's frames may lie far apart: no previous frame
    of theirs is in the problem), and the image terms from joint ``first_joint`` on (default:
    ``config.image_first_joint``, at least 1), so without the root and the coxa. A root
    sits under the body, where each view's skeleton is the body's: per frame the root term
    holds it on its anchor, but in the sequence solve the anchor itself moves, and those
    distances would pull every root toward the body's axis. The coxa's swing about its root
    (the next joint seen, the link lengths, the coxa and plane priors) places it instead.
    """
    import dataclasses

    from jaxpose.fit.terms import SilhouetteTerm, SkeletonTerm, build_loss

    if first_joint is None:
        first_joint = max(1, config.image_first_joint)
    loss = build_loss(dataclasses.replace(config, terms={**config.terms, "smooth": 0.0}))
    terms = tuple(
        dataclasses.replace(t, first_joint=first_joint)
        if isinstance(t, (SkeletonTerm, SilhouetteTerm))
        else t
        for t in loss.terms
    )
    return eqx.tree_at(lambda w: w.terms, loss, terms)


class SequenceResult(eqx.Module):
    """The anatomy, every frame's joints ``(frames, legs, J, 3)`` and the solve's result."""

    anatomy: Anatomy
    joints: Float[Array, "frames legs J 3"]
    solve: SolveResult


def fit_sequence(
    model: AnimalModel,
    rig: Camera,
    loss: WeightedSum,
    frames: FrameData,
    joints0: Float[Array, "frames legs J 3"],
    prior_weight: float = 100.0,
    max_steps: int = 30,
    lengths: str = "coxa",
    roots: str = "horizontal",
) -> SequenceResult:
    """Anatomy and poses of a sequence, jointly (pure; jit it with ``eqx.filter_jit``).

    Args:
        model: the clicks' animal (its lengths and rest roots are the anatomy's start and
            prior).
        rig: the cameras.
        loss: the per-frame loss (:func:`jaxpose.fit.terms.build_loss`).
        frames: every frame's FrameData, a leading frame axis (``prev_joints``: the pose the
            smoothness term compares with, e.g. the per-frame fit's previous frame).
        joints0: the start, e.g. the per-frame fit's poses.
        prior_weight: the anatomy prior's weight over the whole sequence, on offsets and
            length changes in fractions of the mean link (100: 10% of a link costs as much as
            one px² of the image terms).
        max_steps: the solver's budget.
        lengths: which link lengths are estimated: ``"coxa"`` (the first link's, whose end
            at the root is hidden; the others stay the clicks', measured between joints
            seen: freed, the joint between two nearly collinear links slides along them, the
            split of their lengths unseen), ``"all"`` or ``"none"`` (the roots alone).
        roots: which components of the roots' offsets are estimated: ``"horizontal"`` (in
            the body's plane, the height kept: a coxa that swings about an axis near the
            body's up axis traces a circle whose centre places its root in that plane, but
            every point on the axis is as far from the circle, so the root's height trades
            with the coxa's length and its rest elevation, and a solve set free along it
            drifts by as much as the coxa's length error magnified), ``"all"``, or
            ``"none"``.
    """
    if lengths not in ("coxa", "all", "none"):
        raise ValueError(f"lengths must be 'coxa', 'all' or 'none', got {lengths!r}")
    if roots not in ("horizontal", "all", "none"):
        raise ValueError(f"roots must be 'horizontal', 'all' or 'none', got {roots!r}")
    n_frames = joints0.shape[0]
    g0 = anatomy_vector(Anatomy(model.lengths, jnp.zeros_like(model.rest_joints[:, 0])))
    basis = body_basis(model.rest_joints)
    residual = _FrameResidual(model, rig, loss, jnp.sqrt(prior_weight / n_frames), basis)
    free_root = {"horizontal": (1.0, 1.0, 0.0), "all": (1.0, 1.0, 1.0), "none": (0.0,) * 3}
    free_off = jnp.broadcast_to(jnp.asarray(free_root[roots]), model.rest_joints[:, 0].shape)
    free_len = jnp.zeros_like(model.lengths)
    if lengths == "all":
        free_len = jnp.ones_like(model.lengths)
    elif lengths == "coxa":
        free_len = free_len.at[:, 0].set(1.0)
    problem = StructuredProblem(
        residual,
        frames,
        jnp.zeros(n_frames, jnp.int32),
        jnp.arange(n_frames),
        anatomy_vector(Anatomy(free_len, free_off))[None],
        n_groups=1,
        n_locals=n_frames,
    )
    solver = StructuredLM(max_steps=max_steps, ftol=1e-8, xtol=1e-8, gtol=1e-8)
    result = solver.solve(problem, (g0[None], joints0.reshape(n_frames, -1)))
    g, loc = result.params
    anatomy = anatomy_from_vector(g[0], model.n_legs)
    # the offsets as the world's vectors (the solve's are along the body's axes)
    anatomy = Anatomy(anatomy.lengths, anatomy.root_offsets @ basis.T)
    return SequenceResult(anatomy, loc.reshape(joints0.shape), result)


def body_basis(rest_joints: Float[Array, "legs J 3"]) -> Float[Array, "3 3"]:
    """Columns: two axes in the body's plane, then its up axis (rest pose,
    :func:`jaxpose.fit.data.body_up_axis`); orthonormal, right-handed."""
    up = body_up_axis(rest_joints)
    # the world axis least aligned with up, made orthogonal to it
    seed = jnp.eye(3)[jnp.argmin(jnp.abs(up))]
    e1 = seed - jnp.dot(seed, up) * up
    e1 = e1 / jnp.linalg.norm(e1)
    return jnp.stack([e1, jnp.cross(up, e1), up], axis=1)
