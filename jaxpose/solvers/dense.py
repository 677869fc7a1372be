"""Dense least-squares solvers for small problems (one leg, one frame), unbatched: ``vmap`` them.

Both minimise ``½|residuals(params, args)|²`` (a robust loss enters the residuals as a
reweighting, :class:`jaxpose.solvers.robust.AbstractRobustLoss`), never raise, and return a
:class:`~jaxpose.solvers.status.SolveResult`.
"""

from __future__ import annotations

import abc
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import optimistix as optx
from jax.flatten_util import ravel_pytree
from jaxtyping import Array, Float, PyTree

from jaxpose.solvers.status import MAX_STEPS, NONFINITE, SUCCESSFUL, SolveResult, status_code

Residuals = Callable[[PyTree, PyTree], Float[Array, " m"]]


class AbstractDenseSolver(eqx.Module):
    """A least-squares solver holding its budget and tolerances."""

    @abc.abstractmethod
    def solve(self, residuals: Residuals, params0: PyTree, args: PyTree = None) -> SolveResult:
        """Minimise ``½|residuals(params, args)|²`` from ``params0``."""


class GaussNewton(AbstractDenseSolver):
    """Damped Gauss–Newton (Levenberg–Marquardt with Marquardt's diagonal scaling).

    Every step solves ``(JᵀJ + λ diag(JᵀJ)) δ = −Jᵀr`` by Cholesky; a step that lowers the cost
    is taken and λ shrinks by ``down``, otherwise λ grows by ``up``. Converged once the cost
    decrease or the step is below tolerance (relative ``rtol``, absolute ``atol``). A while
    loop: under ``vmap`` it runs until the slowest problem of the batch has converged (or the
    budget is spent), and converged ones are left unchanged.
    """

    max_steps: int = eqx.field(static=True, default=8)
    rtol: float = eqx.field(static=True, default=1e-3)
    atol: float = eqx.field(static=True, default=1e-4)
    lam0: float = eqx.field(static=True, default=1.0)
    up: float = eqx.field(static=True, default=10.0)
    down: float = eqx.field(static=True, default=10.0)

    def solve(self, residuals, params0, args=None):
        x0, unravel = ravel_pytree(params0)
        rtol, atol = self.rtol, self.atol

        def fn(x):
            return residuals(unravel(x), args)

        def lin(x):
            jac, r = jax.jacfwd(lambda v: (fn(v), fn(v)), has_aux=True)(x)
            return r, jac

        def step(state):
            x, lam, cost, done, steps, accepted = state
            r, jac = lin(x)
            g = jac.T @ r
            h = jac.T @ jac
            diag = jnp.diag(h)
            a = h + lam * jnp.diag(diag + 1e-9 * (1.0 + jnp.max(diag)))
            chol = jax.scipy.linalg.cho_factor(a)
            dx = -jax.scipy.linalg.cho_solve(chol, g)
            x_new = x + dx
            r_new = fn(x_new)
            cost_new = 0.5 * jnp.sum(r_new * r_new)
            ok = jnp.isfinite(cost_new) & jnp.all(jnp.isfinite(dx))
            accept = ok & (cost_new < cost) & ~done
            small_step = jnp.max(jnp.abs(dx)) <= atol + rtol * jnp.max(jnp.abs(x))
            small_gain = accept & (cost - cost_new <= atol * atol + rtol * cost)
            x = jnp.where(accept, x_new, x)
            steps = steps + jnp.where(done, 0, 1)
            accepted = accepted + accept.astype(jnp.int32)
            cost = jnp.where(accept, cost_new, cost)
            lam = jnp.where(
                accept, jnp.maximum(lam / self.down, 1e-9), jnp.minimum(lam * self.up, 1e9)
            )
            done = done | small_gain | (ok & small_step)
            return x, lam, cost, done, steps, accepted

        def more(state):
            done, steps = state[3], state[4]
            return ~done & (steps < self.max_steps)

        r0 = fn(x0)
        cost0 = 0.5 * jnp.sum(r0 * r0)
        zero = jnp.array(0, jnp.int32)
        init = (x0, jnp.asarray(self.lam0, x0.dtype), cost0, jnp.asarray(False), zero, zero)
        x, _, cost, done, steps, accepted = jax.lax.while_loop(more, step, init)
        status = jnp.where(done, SUCCESSFUL, MAX_STEPS)
        status = jnp.where(jnp.isfinite(cost) & jnp.all(jnp.isfinite(x)), status, NONFINITE)
        return SolveResult(unravel(x), status.astype(jnp.int32), steps, accepted, cost, cost0)


class OptimistixLM(AbstractDenseSolver):
    """``optimistix.LevenbergMarquardt`` (the reference path); ``cholesky`` solves the normal
    equations by Cholesky (fast for small problems), otherwise optimistix's default QR."""

    max_steps: int = eqx.field(static=True, default=8)
    rtol: float = eqx.field(static=True, default=1e-3)
    atol: float = eqx.field(static=True, default=1e-4)
    cholesky: bool = eqx.field(static=True, default=True)

    def solve(self, residuals, params0, args=None):
        if self.cholesky:
            linear = lx.Normal(lx.Cholesky())
            lm = optx.LevenbergMarquardt(rtol=self.rtol, atol=self.atol, linear_solver=linear)
        else:
            lm = optx.LevenbergMarquardt(rtol=self.rtol, atol=self.atol)
        sol = optx.least_squares(
            residuals, lm, params0, args, max_steps=self.max_steps, throw=False
        )
        r0 = residuals(params0, args)
        r = residuals(sol.value, args)
        cost = 0.5 * jnp.sum(r * r)
        status = jnp.where(jnp.isfinite(cost), status_code(sol.result), NONFINITE)
        steps = jnp.asarray(sol.stats["num_steps"], jnp.int32)
        return SolveResult(sol.value, status, steps, steps, cost, 0.5 * jnp.sum(r0 * r0))
