"""Levenberg–Marquardt on block-structured least squares, the local blocks eliminated by a
Schur complement.

The unknowns are a few *global* groups (cameras; an animal's anatomy) of ``P`` parameters each
and many *local* blocks (board poses; per-frame poses) of ``Q`` each. The residuals come in
blocks; block ``i`` depends on one global group ``group[i]`` and one local block ``local[i]``
only. Per-block Jacobians (``jacfwd`` under ``vmap``) are assembled into the normal equations

    [U  W] [dg]   [-gg]
    [Wᵀ V] [dl] = [-gl]      (U: groups PxP blocks, V: locals QxQ blocks, W: groups x locals),

the block-diagonal ``V`` is eliminated (``S = U - W V⁻¹ Wᵀ``), the small dense global system is
solved and the locals back-substituted: the cost is linear in the number of local blocks.
Robust losses enter as IRLS weights recomputed at every linearisation; steps are accepted or
rejected with Nielsen's damping update inside one ``lax.while_loop``.
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int, PyTree

from jaxpose.solvers.damping import damping_update, step_verdict
from jaxpose.solvers.robust import AbstractRobustLoss, Linear
from jaxpose.solvers.status import MAX_STEPS, SolveResult

Globals = Float[Array, "groups P"]
Locals = Float[Array, "locals Q"]


class AbstractBlockResidual(eqx.Module):
    """The residuals of one block: ``(global group (P,), local block (Q,), block data) -> (m,)``.

    Shared data (e.g. a board's corner layout) are fields of the Module; per-block data come in
    the third argument (one leading-axis slice of :attr:`StructuredProblem.data`).
    """

    @abc.abstractmethod
    def __call__(
        self, g: Float[Array, " P"], local: Float[Array, " Q"], block: PyTree
    ) -> Float[Array, " m"]:
        """The block's residual vector."""

    @abc.abstractmethod
    def jacobians(
        self, g: Float[Array, " P"], local: Float[Array, " Q"], block: PyTree
    ) -> tuple[Float[Array, " m"], Float[Array, "m P"], Float[Array, "m Q"]]:
        """The residuals and their Jacobians with respect to ``g`` and ``local``."""


class AbstractAutodiffBlockResidual(AbstractBlockResidual):
    """A block residual whose Jacobians are ``jax.jacfwd``'s of its residuals."""

    def jacobians(self, g, local, block):
        r = self(g, local, block)
        jg, jl = jax.jacfwd(self, argnums=(0, 1))(g, local, block)
        return r, jg, jl


class BlockNormal(eqx.Module):
    """One block's share of the normal equations: ``JgᵀJg``, ``JlᵀJl``, ``JgᵀJl``, ``Jgᵀr``,
    ``Jlᵀr`` (robust weights included)."""

    gg: Float[Array, "P P"]
    ll: Float[Array, "Q Q"]
    gl: Float[Array, "P Q"]
    rg: Float[Array, " P"]
    rl: Float[Array, " Q"]


class AbstractNormalBlockResidual(AbstractBlockResidual):
    """A block residual that forms its own share of the normal equations.

    For blocks whose Jacobians are sparse in a way the generic path cannot see (a frame of
    independent legs: each leg's residuals depend on its own joints and anatomy only), where
    forming the dense ``m x (P + Q)`` Jacobian and its products would cost far more than the
    small per-part products. Its problem's robust loss must be :class:`Linear` (robust terms
    live inside the residuals).
    """

    @abc.abstractmethod
    def normal_blocks(
        self, g: Float[Array, " P"], local: Float[Array, " Q"], block: PyTree
    ) -> BlockNormal:
        """The block's ``JᵀJ`` and ``Jᵀr`` pieces at ``(g, local)``."""

    def jacobians(self, g, local, block):
        r = self(g, local, block)
        jg, jl = jax.jacfwd(self, argnums=(0, 1))(g, local, block)
        return r, jg, jl


class StructuredProblem(eqx.Module):
    """A block-structured least-squares problem (see the module docstring).

    Attributes:
        residual: the per-block residual function.
        data: per-block data, leading axis ``blocks``.
        group: global group of each block, ``(blocks,)``.
        local: local block of each block, ``(blocks,)``.
        free: 1 where a global parameter is free, 0 where fixed, ``(groups, P)``.
        loss: robust loss on each residual group of ``group_size`` consecutive residuals.
        n_groups, n_locals: numbers of global groups and local blocks (static).
        group_size: residuals per robust group (2 for a pixel error).
    """

    residual: AbstractBlockResidual
    data: PyTree
    group: Int[Array, " blocks"]
    local: Int[Array, " blocks"]
    free: Float[Array, "groups P"]
    loss: AbstractRobustLoss = Linear()
    n_groups: int = eqx.field(static=True, default=1)
    n_locals: int = eqx.field(static=True, default=1)
    group_size: int = eqx.field(static=True, default=1)

    def block_residuals(self, g: Globals, loc: Locals) -> Float[Array, "blocks m"]:
        """Every block's residuals."""
        return jax.vmap(self.residual)(g[self.group], loc[self.local], self.data)

    def cost(self, g: Globals, loc: Locals) -> Float[Array, ""]:
        """``sum rho(|r_k|^2)`` over the residual groups."""
        r = self.block_residuals(g, loc)
        z = jnp.sum(r.reshape(r.shape[0], -1, self.group_size) ** 2, axis=-1)
        return jnp.sum(self.loss.cost(z))


class NormalEquations(eqx.Module):
    """Blocks of ``JᵀWJ`` and ``JᵀWr`` (fixed global columns zeroed)."""

    u: Float[Array, "groups P P"]
    v: Float[Array, "locals Q Q"]
    w: Float[Array, "groups locals P Q"]
    gg: Float[Array, "groups P"]
    gl: Float[Array, "locals Q"]


def normal_equations(problem: StructuredProblem, g: Globals, loc: Locals) -> NormalEquations:
    """The IRLS-weighted normal equations at ``(g, loc)`` from per-block Jacobians."""
    fn = problem.residual
    if isinstance(fn, AbstractNormalBlockResidual):
        return _own_normal_equations(problem, g, loc)
    r, jg, jl = jax.vmap(fn.jacobians)(g[problem.group], loc[problem.local], problem.data)
    n_blocks, k = r.shape[0], problem.group_size
    z = jnp.sum(r.reshape(n_blocks, -1, k) ** 2, axis=-1)
    sw = jnp.repeat(jnp.sqrt(problem.loss.weight(z)), k, axis=1)
    r = r * sw
    jg = jg * sw[..., None] * problem.free[problem.group][:, None, :]
    jl = jl * sw[..., None]
    seg = jax.ops.segment_sum
    n_g, n_l = problem.n_groups, problem.n_locals
    u = seg(jnp.einsum("vri,vrj->vij", jg, jg), problem.group, n_g)
    v = seg(jnp.einsum("vri,vrj->vij", jl, jl), problem.local, n_l)
    gg = seg(jnp.einsum("vri,vr->vi", jg, r), problem.group, n_g)
    gl = seg(jnp.einsum("vri,vr->vi", jl, r), problem.local, n_l)
    w = jnp.zeros((n_g, n_l, g.shape[1], loc.shape[1]), r.dtype)
    w = w.at[problem.group, problem.local].add(jnp.einsum("vri,vrj->vij", jg, jl))
    return NormalEquations(u, v, w, gg, gl)


def _own_normal_equations(problem: StructuredProblem, g: Globals, loc: Locals) -> NormalEquations:
    if not isinstance(problem.loss, Linear):
        raise ValueError("a residual that forms its own normal equations takes a Linear loss")
    fn = problem.residual
    b = jax.vmap(fn.normal_blocks)(g[problem.group], loc[problem.local], problem.data)
    free = problem.free[problem.group]  # (blocks, P): a fixed parameter's rows and columns 0
    seg = jax.ops.segment_sum
    n_g, n_l = problem.n_groups, problem.n_locals
    u = seg(b.gg * free[:, :, None] * free[:, None, :], problem.group, n_g)
    v = seg(b.ll, problem.local, n_l)
    gg = seg(b.rg * free, problem.group, n_g)
    gl = seg(b.rl, problem.local, n_l)
    w = jnp.zeros((n_g, n_l, g.shape[1], loc.shape[1]), u.dtype)
    w = w.at[problem.group, problem.local].add(b.gl * free[:, :, None])
    return NormalEquations(u, v, w, gg, gl)


def _diag(m: Float[Array, "... k k"]) -> Float[Array, "... k"]:
    return jnp.diagonal(m, axis1=-2, axis2=-1)


def eliminate_locals(
    u: Float[Array, "groups P P"],
    v: Float[Array, "locals Q Q"],
    w: Float[Array, "groups locals P Q"],
) -> tuple[
    Float[Array, "groups P groups P"], Float[Array, "groups locals P Q"], Float[Array, "locals Q Q"]
]:
    """The Schur complement ``S = U - W V⁻¹ Wᵀ`` (``U`` block-diagonal over the groups), with
    ``Y = W V⁻¹`` and ``V⁻¹`` for the back-substitution."""
    v_inv = jnp.linalg.inv(v)
    y = jnp.einsum("cbik,bkj->cbij", w, v_inv)
    s = -jnp.einsum("cbik,dbjk->cidj", y, w)
    idx = jnp.arange(u.shape[0])
    return s.at[idx, :, idx, :].add(u), y, v_inv


def damped_step(
    ne: NormalEquations, lam: Float[Array, ""], free: Float[Array, "groups P"]
) -> tuple[Globals, Locals]:
    """Solve ``(H + lam D) delta = -g`` by eliminating the locals (Schur complement).

    ``D`` is the clipped diagonal of ``H`` (Marquardt's scaling: the damping follows the
    curvature, which keeps px, mm and rad comparable); a fixed global parameter gets 1 on its
    diagonal and a zero step.
    """
    n_g, p = ne.gg.shape
    q = ne.gl.shape[1]
    dg = jnp.clip(_diag(ne.u), 1e-6, 1e32)
    dl = jnp.clip(_diag(ne.v), 1e-6, 1e32)
    u = ne.u + jnp.eye(p) * (lam * dg + (1.0 - free))[:, :, None]
    v = ne.v + jnp.eye(q) * (lam * dl)[:, :, None]
    s, y, v_inv = eliminate_locals(u, v, ne.w)
    rhs = -ne.gg + jnp.einsum("cbik,bk->ci", y, ne.gl)
    n = n_g * p
    delta_g = jnp.linalg.solve(s.reshape(n, n), rhs.reshape(n)).reshape(n_g, p)
    delta_g = delta_g * free
    rhs_l = -ne.gl - jnp.einsum("cbik,ci->bk", ne.w, delta_g)
    delta_l = jnp.einsum("bij,bj->bi", v_inv, rhs_l)
    return delta_g, delta_l


class _State(eqx.Module):
    g: Globals
    loc: Locals
    cost: Float[Array, ""]
    ne: NormalEquations
    fresh: Bool[Array, ""]
    lam: Float[Array, ""]
    nu: Float[Array, ""]
    steps: Int[Array, ""]
    accepted: Int[Array, ""]
    done: Bool[Array, ""]
    status: Int[Array, ""]


class StructuredLM(eqx.Module):
    """Levenberg–Marquardt with the local blocks eliminated by a Schur complement.

    Converged (status 0) once the relative cost decrease is below ``ftol``, the relative step
    below ``xtol`` or the largest gradient entry below ``gtol``; ``MAX_STEPS`` at the budget;
    ``DIVERGED`` when the damping blew up (no step lowers the cost).
    """

    max_steps: int = eqx.field(static=True, default=100)
    ftol: float = eqx.field(static=True, default=1e-12)
    xtol: float = eqx.field(static=True, default=1e-12)
    gtol: float = eqx.field(static=True, default=1e-10)
    lam0: float = eqx.field(static=True, default=1e-3)

    def solve(self, problem: StructuredProblem, params0: tuple[Globals, Locals]) -> SolveResult:
        """Minimise ``problem.cost`` from ``params0 = (globals, locals)``; the result's params
        are the ``(globals, locals)`` solution."""
        g0, loc0 = params0
        free = jnp.asarray(problem.free, g0.dtype)
        problem = eqx.tree_at(lambda p: p.free, problem, free)
        n_g, n_l = problem.n_groups, problem.n_locals
        p, q = g0.shape[1], loc0.shape[1]
        z = jnp.zeros
        dt = g0.dtype
        ne0 = NormalEquations(
            z((n_g, p, p), dt),
            z((n_l, q, q), dt),
            z((n_g, n_l, p, q), dt),
            z((n_g, p), dt),
            z((n_l, q), dt),
        )
        cost0 = problem.cost(g0, loc0)
        state = _State(
            g0,
            loc0,
            cost0,
            ne0,
            jnp.asarray(False),
            jnp.asarray(self.lam0),
            jnp.asarray(2.0),
            jnp.asarray(0),
            jnp.asarray(0),
            jnp.asarray(False),
            jnp.asarray(MAX_STEPS),
        )

        def cond(st: _State):
            return (~st.done) & (st.steps < self.max_steps)

        def body(st: _State):
            # one linearisation per accepted point: a rejected step only raises the damping
            ne = jax.lax.cond(
                st.fresh, lambda: st.ne, lambda: normal_equations(problem, st.g, st.loc)
            )
            dg, dl = damped_step(ne, st.lam, free)
            cand_g, cand_l = st.g + dg, st.loc + dl
            cost_new = problem.cost(cand_g, cand_l)
            # predicted decrease of the (IRLS-weighted) Gauss–Newton model: (lam D d - g).d / 2
            dgd = jnp.clip(_diag(ne.u), 1e-6, 1e32)
            dld = jnp.clip(_diag(ne.v), 1e-6, 1e32)
            pred = 0.5 * (
                jnp.sum(dg * (st.lam * dgd * dg - ne.gg))
                + jnp.sum(dl * (st.lam * dld * dl - ne.gl))
            )
            actual = st.cost - cost_new
            rho = actual / jnp.where(pred > 0, pred, 1.0)
            ok = jnp.isfinite(cost_new) & (actual > 0) & (pred > 0)
            g_new = jnp.where(ok, cand_g, st.g)
            l_new = jnp.where(ok, cand_l, st.loc)
            lam, nu = damping_update(st.lam, st.nu, rho, ok, 1e-15)
            x_norm = jnp.sqrt(jnp.sum(st.g**2) + jnp.sum(st.loc**2))
            step_norm = jnp.sqrt(jnp.sum(dg**2) + jnp.sum(dl**2))
            g_max = jnp.maximum(jnp.max(jnp.abs(ne.gg)), jnp.max(jnp.abs(ne.gl)))
            small_f = ok & (actual <= self.ftol * st.cost)
            small_x = step_norm <= self.xtol * (x_norm + self.xtol)
            small_g = g_max <= self.gtol
            status, done = step_verdict(small_f | small_x | small_g, lam)
            return _State(
                g_new,
                l_new,
                jnp.where(ok, cost_new, st.cost),
                ne,
                ~ok,
                lam,
                nu,
                st.steps + 1,
                st.accepted + ok.astype(int),
                done,
                status,
            )

        out = jax.lax.while_loop(cond, body, state)
        status = out.status.astype(jnp.int32)
        steps, accepted = out.steps.astype(jnp.int32), out.accepted.astype(jnp.int32)
        return SolveResult((out.g, out.loc), status, steps, accepted, out.cost, cost0)
