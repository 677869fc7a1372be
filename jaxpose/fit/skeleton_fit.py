"""Any skeleton's nodes over a run of frames from 2D detections: one joint least-squares solve.

Unknowns: every node's 3D point in every frame, ``(T, N, 3)`` mm; each node once, whatever the
number of edges through it. Residuals, each in units of its own noise:

- reprojection of each node into each view that saw it (px / ``sigma_px``, Cauchy: a
  confident wrong detection loses its pull; weighted by the detector's confidence);
- each constrained pair's distance against its length (mm / ``sigma_len``): the skeleton's
  edges, the edges that close a cycle, and every pair inside a rigid group, which holds it
  rigid;
- each node's step from one frame to the next (mm / ``sigma_step``), the smoothness prior.

The normal equations are block tridiagonal in time (the steps couple neighbouring frames only,
with a diagonal block), so each Levenberg–Marquardt step is a batched Cholesky of the frames'
blocks and a few conjugate-gradient sweeps: ``O(T (3N)^3)``. Pure and jittable; the noise
levels and lengths come from the data
(:func:`jaxpose.fit.skeleton_init`).
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from jaxpose.geometry.camera import Camera, project, project_rig
from jaxpose.solvers.damping import damping_update, step_verdict
from jaxpose.solvers.robust import Cauchy, safe_norm
from jaxpose.solvers.status import MAX_STEPS, SolveResult


class SkeletonProblem(eqx.Module):
    """One run of frames to fit.

    Attributes:
        rig: the cameras.
        points_2d: ``(T, cams, N, 2)`` px; anything where ``weights`` is 0.
        weights: ``(T, cams, N)`` the detector's confidence, 0 where unseen.
        pairs: ``(P, 2)`` node indices of the constrained pairs.
        lengths: ``(P,)`` mm.
        inv_sigma_len: ``(P,)`` 1/mm; 0 drops a pair.
        inv_sigma_step: ``(N,)`` 1/mm, each node's frame-to-frame step prior.
        sigma_px: the detections' noise (px); the Cauchy loss turns at ``loss_scale`` of it.
    """

    rig: Camera
    points_2d: Float[Array, "T cams N 2"]
    weights: Float[Array, "T cams N"]
    pairs: Int[Array, "P 2"]
    lengths: Float[Array, " P"]
    inv_sigma_len: Float[Array, " P"]
    inv_sigma_step: Float[Array, " N"]
    sigma_px: Float[Array, ""]
    loss_scale: float = eqx.field(static=True, default=3.0)


def _frame_residuals(problem: SkeletonProblem, x: Float[Array, "N 3"], uv, w) -> Float[Array, " m"]:
    """One frame's residuals: the reprojection errors (px / sigma, weighted by confidence;
    ``cams x N`` groups of 2) and the pairs' length errors, raw (the robust loss comes after)."""
    proj = project_rig(problem.rig, x)  # (cams, N, 2)
    ok = w > 0
    err = jnp.where(ok[..., None], (proj - jnp.where(ok[..., None], uv, 0.0)), 0.0)
    err = err * (jnp.sqrt(jnp.clip(w, 0.0, 1.0)) / problem.sigma_px)[..., None]
    a, b = problem.pairs[:, 0], problem.pairs[:, 1]
    dist = safe_norm(x[a] - x[b])
    lengths = (dist - problem.lengths) * problem.inv_sigma_len
    return jnp.concatenate([err.ravel(), lengths])


def _split(problem: SkeletonProblem, r):
    n_rep = problem.weights.shape[1] * problem.weights.shape[2] * 2
    return r[:n_rep].reshape(-1, 2), r[n_rep:]


def _frame_cost(problem: SkeletonProblem, r):
    rep, lengths = _split(problem, r)
    loss = Cauchy(problem.loss_scale)
    return jnp.sum(loss.cost(jnp.sum(rep * rep, axis=-1))) + 0.5 * jnp.sum(lengths * lengths)


def _frame_terms(problem: SkeletonProblem, x, uv, w):
    """One frame's cost, and its IRLS-weighted Gauss–Newton blocks ``JᵀWJ``, ``JᵀWr``.

    Assembled from the structure instead of a dense Jacobian: a reprojection error depends on
    its own node only (a 2x3 block per view and node), a length error on its pair's two nodes
    along their direction (``±s u``). Equal to the dense ``jacfwd`` blocks (a test holds them).
    """
    n = x.shape[0]
    r = _frame_residuals(problem, x, uv, w)
    rep, res = _split(problem, r)
    err = rep.reshape(w.shape + (2,))  # (cams, N, 2), already scaled
    rig = problem.rig
    scale = jnp.sqrt(jnp.clip(w, 0.0, 1.0)) / problem.sigma_px  # (cams, N)
    # d(projection)/d(point) per camera and node: (cams, N, 2, 3)
    jac = jax.vmap(lambda cam: jax.vmap(jax.jacfwd(lambda p: project(cam, p)))(x))(rig)
    jac = jac * scale[..., None, None]
    weight = Cauchy(problem.loss_scale).weight(jnp.sum(err * err, axis=-1))  # (cams, N)
    a_node = jnp.einsum("cn,cnki,cnkj->nij", weight, jac, jac)
    g_node = jnp.einsum("cn,cnki,cnk->ni", weight, jac, err)
    ia, ib = problem.pairs[:, 0], problem.pairs[:, 1]
    d = x[ia] - x[ib]
    dist = safe_norm(d)
    u = d / jnp.where(dist > 0, dist, 1.0)[:, None]
    s = problem.inv_sigma_len
    uu = (s * s)[:, None, None] * u[:, :, None] * u[:, None, :]
    big = jnp.zeros((n, n, 3, 3), x.dtype)
    big = big.at[jnp.arange(n), jnp.arange(n)].add(a_node)
    big = big.at[ia, ia].add(uu).at[ib, ib].add(uu).at[ia, ib].add(-uu).at[ib, ia].add(-uu)
    gl = (res * s)[:, None] * u
    g = g_node.at[ia].add(gl).at[ib].add(-gl)
    a = jnp.transpose(big, (0, 2, 1, 3)).reshape(3 * n, 3 * n)
    return _frame_cost(problem, r), a, g.ravel()


def _frame_terms_dense(problem: SkeletonProblem, x, uv, w):
    """:func:`_frame_terms` through a dense ``jacfwd`` (the reference the test compares to)."""
    r = _frame_residuals(problem, x, uv, w)
    jac = jax.jacfwd(lambda p: _frame_residuals(problem, p.reshape(x.shape), uv, w))(x.ravel())
    rep, lengths = _split(problem, r)
    weight = Cauchy(problem.loss_scale).weight(jnp.sum(rep * rep, axis=-1))
    wr = jnp.concatenate([jnp.repeat(weight, 2), jnp.ones_like(lengths)])
    return _frame_cost(problem, r), jac.T @ (wr[:, None] * jac), jac.T @ (wr * r)


def _step_cost(problem: SkeletonProblem, xs):
    steps = (xs[1:] - xs[:-1]) * problem.inv_sigma_step[None, :, None]
    return 0.5 * jnp.sum(steps * steps)


def total_cost(problem: SkeletonProblem, xs: Float[Array, "T N 3"]) -> Float[Array, ""]:
    """The objective: the robust reprojection cost, ½ the squared length and step errors."""
    costs = jax.vmap(lambda x, uv, w: _frame_cost(problem, _frame_residuals(problem, x, uv, w)))(
        xs, problem.points_2d, problem.weights
    )
    return jnp.sum(costs) + _step_cost(problem, xs)


def _normal_equations(problem: SkeletonProblem, xs):
    cost, a, g = jax.vmap(lambda x, uv, w: _frame_terms(problem, x, uv, w))(
        xs, problem.points_2d, problem.weights
    )
    s2 = jnp.repeat(problem.inv_sigma_step**2, 3)  # (3N,) per coordinate
    diff = (xs[1:] - xs[:-1]).reshape(xs.shape[0] - 1, -1) * s2
    # each step term adds s² to both frames' diagonal and -s² between them
    n_in = jnp.concatenate([jnp.zeros((1,)), jnp.ones((xs.shape[0] - 1,))])[:, None]
    n_out = jnp.concatenate([jnp.ones((xs.shape[0] - 1,)), jnp.zeros((1,))])[:, None]
    a = a + jax.vmap(jnp.diag)((n_in + n_out) * s2[None, :])
    g = (
        g
        + jnp.concatenate([jnp.zeros_like(diff[:1]), diff])
        - jnp.concatenate([diff, jnp.zeros_like(diff[:1])])
    )
    return jnp.sum(cost) + _step_cost(problem, xs), a, g, s2


def _block_tridiagonal_solve(a, off, b, *, tol: float = 1e-8, max_iter: int = 200):
    """Solve the symmetric positive definite block tridiagonal system with diagonal blocks
    ``a`` ``(T, n, n)`` and off-diagonal blocks ``-diag(off)`` between neighbouring frames.

    Conjugate gradients preconditioned by the diagonal blocks (a batched Cholesky): the
    frames couple only through the step prior, so a few iterations do; a sequential block
    elimination would need each block's inverse, whose matrix triangular solves XLA runs far
    slower than batched vector solves on the CPU.
    """
    chol = jnp.linalg.cholesky(a)
    solve = jax.vmap(lambda c, v: jax.scipy.linalg.cho_solve((c, True), v))

    def matvec(x):
        ax = jnp.einsum("tij,tj->ti", a, x)
        up = jnp.concatenate([x[1:], jnp.zeros_like(x[:1])])
        down = jnp.concatenate([jnp.zeros_like(x[:1]), x[:-1]])
        return ax - off * (up + down)

    x0 = solve(chol, b)
    r0 = b - matvec(x0)
    z0 = solve(chol, r0)
    b2 = jnp.sum(b * b)

    def cond(st):
        _, r, _, _, k = st
        return (jnp.sum(r * r) > tol**2 * b2) & (k < max_iter)

    def body(st):
        x, r, z, p, k = st
        ap = matvec(p)
        rz = jnp.sum(r * z)
        alpha = rz / jnp.sum(p * ap)
        x = x + alpha * p
        r = r - alpha * ap
        z_new = solve(chol, r)
        beta = jnp.sum(r * z_new) / rz
        return x, r, z_new, z_new + beta * p, k + 1

    x, *_ = jax.lax.while_loop(cond, body, (x0, r0, z0, z0, jnp.asarray(0)))
    return x


class _State(NamedTuple):
    xs: Float[Array, "T N 3"]
    cost: Float[Array, ""]
    a: Float[Array, "T n n"]
    g: Float[Array, "T n"]
    lam: Float[Array, ""]
    nu: Float[Array, ""]
    done: Bool[Array, ""]
    steps: Int[Array, ""]
    accepted: Int[Array, ""]
    status: Int[Array, ""]


class SkeletonLM(eqx.Module):
    """Levenberg–Marquardt over a run of frames (block tridiagonal normal equations, IRLS
    weights for the robust loss, as :class:`jaxpose.solvers.StructuredLM`)."""

    max_steps: int = eqx.field(static=True, default=60)
    # a relative decrease of 1e-4 moves the nodes by far less than their noise (measured on
    # the DANNCE mouse: 0.1603 mm mean error after 1 step, 0.1599 after 32)
    ftol: float = eqx.field(static=True, default=1e-4)
    xtol: float = eqx.field(static=True, default=1e-10)
    lam0: float = eqx.field(static=True, default=1e-3)
    # the step's linear solve to a relative residual of 1e-5 (an inexact Gauss-Newton step;
    # the damping's gain ratio judges the step it gets): ~5 CG sweeps instead of ~9 for 1e-8,
    # each a batched triangular solve that XLA runs slowly on the CPU
    cg_tol: float = eqx.field(static=True, default=1e-5)

    def solve(self, problem: SkeletonProblem, xs0: Float[Array, "T N 3"]) -> SolveResult:
        """Minimise :func:`total_cost` from ``xs0``; the result's params are ``(T, N, 3)``."""
        shape = xs0.shape
        cost0, a0, g0, s2 = _normal_equations(problem, xs0)

        def body(st: _State) -> _State:
            d = jnp.diagonal(st.a, axis1=1, axis2=2)
            floor = 1e-9 * jnp.maximum(jnp.mean(d), 1e-12)
            damped = st.a + jax.vmap(jnp.diag)(st.lam * (d + floor) + floor)
            flat = _block_tridiagonal_solve(damped, s2, -st.g, tol=self.cg_tol)
            cand = st.xs + flat.reshape(shape)
            cost_new = total_cost(problem, cand)
            quad = jnp.sum(flat * jnp.einsum("tij,tj->ti", st.a, flat)) - 2.0 * jnp.sum(
                flat[:-1] * s2 * flat[1:]
            )
            pred = -jnp.sum(st.g * flat) - 0.5 * quad
            ok = jnp.isfinite(cost_new) & (cost_new < st.cost)
            actual = st.cost - cost_new
            rho = actual / jnp.where(pred > 0, pred, 1.0)
            cost, a, g, _ = jax.lax.cond(
                ok, lambda: _normal_equations(problem, cand), lambda: (st.cost, st.a, st.g, s2)
            )
            lam, nu = damping_update(st.lam, st.nu, rho, ok, 1e-12)
            small_f = ok & (actual <= self.ftol * st.cost)
            small_x = jnp.sqrt(jnp.sum(flat**2)) <= self.xtol * (
                jnp.sqrt(jnp.sum(st.xs**2)) + self.xtol
            )
            status, done = step_verdict(small_f | small_x, lam)
            return _State(
                jnp.where(ok, cand, st.xs), cost, a, g, lam, nu, done, st.steps + 1,
                st.accepted + ok.astype(int), status,
            )  # fmt: skip

        state = _State(
            xs0, cost0, a0, g0, jnp.asarray(self.lam0), jnp.asarray(2.0), jnp.asarray(False),
            jnp.asarray(0), jnp.asarray(0), jnp.asarray(MAX_STEPS),
        )  # fmt: skip
        out = jax.lax.while_loop(lambda st: ~st.done & (st.steps < self.max_steps), body, state)
        i32 = jnp.int32
        return SolveResult(
            out.xs, out.status.astype(i32), out.steps.astype(i32), out.accepted.astype(i32),
            out.cost, cost0,
        )  # fmt: skip


@eqx.filter_jit
def fit_skeleton_run(
    problem: SkeletonProblem, xs0: Float[Array, "T N 3"], solver: SkeletonLM = SkeletonLM()
) -> SolveResult:
    """Fit every node of every frame of ``problem`` from the start ``xs0`` (jitted)."""
    return solver.solve(problem, xs0)
