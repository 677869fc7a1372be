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
from jaxpose.solvers.schur import AbstractBlockResidual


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


class _FrameResidual(AbstractBlockResidual):
    """One frame's residuals for an anatomy and the frame's joints.

    A leg's residuals depend on its own joints and its own anatomy only, so the Jacobians are
    taken per leg (``legs·J·3 + 7`` tangents become ``J·3 + 7`` per leg) and placed in the
    frame's block-diagonal structure.
    """

    model: AnimalModel
    rig: Camera
    loss: WeightedSum
    prior_sqrt_weight: Float[Array, ""]

    def _leg_inputs(self, block: FrameData):
        """The anatomy-free per-leg contexts, the frame's body rotation and the rest up axis."""
        ctx = leg_contexts(block, self.rig, self.model)
        # the body frame of this frame: rest roots -> tracked roots (data only, no parameter)
        rot = kabsch(self.model.rest_joints[:, 0], block.roots)
        return ctx, rot, body_up_axis(self.model.rest_joints)

    def _leg(self, lengths, offset, joints, ctx, rest, root, rot, up0):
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

    def jacobians(self, g, local, block: FrameData):
        n_legs, n_g = self.model.n_legs, g.shape[0]
        args, rest, rot, up0 = self._per_leg(g, local, block)

        def leg_jac(lengths, offset, joints, ctx, rest_j, root):
            def f(a, j):
                return self._leg(a[:-3], a[-3:], j, ctx, rest_j, root, rot, up0)

            a = jnp.concatenate([lengths, offset])
            r = f(a, joints)
            ja, jj = jax.jacfwd(f, argnums=(0, 1))(a, joints)
            return r, ja, jj

        leg = jax.vmap(leg_jac, in_axes=(0, 0, 0, leg_axes(), 0, 0))
        r, ja, jj = leg(*args, *rest)  # (legs, m), (legs, m, links + 3), (legs, m, J·3)
        m = r.shape[1]
        # each leg's anatomy entries in the anatomy vector: its lengths, then its offset
        n_links = ja.shape[2] - 3
        legs = jnp.arange(n_legs)[:, None]
        cols = jnp.concatenate(
            [legs * n_links + jnp.arange(n_links), n_legs * n_links + 3 * legs + jnp.arange(3)],
            axis=1,
        )
        jg = jnp.einsum("lmk,lkp->lmp", ja, jax.nn.one_hot(cols, n_g, dtype=ja.dtype))
        jl = jnp.einsum("lmq,lk->lmkq", jj, jnp.eye(n_legs, dtype=jj.dtype))
        prior = self._prior(g)
        jg = jnp.concatenate([jg.reshape(n_legs * m, n_g), jax.jacfwd(self._prior)(g)])
        jl = jnp.concatenate(
            [jl.reshape(n_legs * m, -1), jnp.zeros((n_g, jl.shape[2] * jl.shape[3]), jl.dtype)]
        )
        return jnp.concatenate([r.ravel(), prior]), jg, jl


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
    """
    n_frames = joints0.shape[0]
    g0 = anatomy_vector(Anatomy(model.lengths, jnp.zeros_like(model.rest_joints[:, 0])))
    residual = _FrameResidual(model, rig, loss, jnp.sqrt(prior_weight / n_frames))
    problem = StructuredProblem(
        residual,
        frames,
        jnp.zeros(n_frames, jnp.int32),
        jnp.arange(n_frames),
        jnp.ones((1, g0.shape[0])),
        n_groups=1,
        n_locals=n_frames,
    )
    solver = StructuredLM(max_steps=max_steps, ftol=1e-8, xtol=1e-8, gtol=1e-8)
    result = solver.solve(problem, (g0[None], joints0.reshape(n_frames, -1)))
    g, loc = result.params
    anatomy = anatomy_from_vector(g[0], model.n_legs)
    return SequenceResult(anatomy, loc.reshape(joints0.shape), result)
