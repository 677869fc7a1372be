"""One least-squares wrapper: optimistix's Levenberg–Marquardt or a damped Gauss–Newton.

Both are unbatched (``vmap`` over legs and frames), never raise, and report a status code per
problem drawn from :data:`STATUS_NAMES` (the order of ``optimistix.RESULTS``).
"""

from __future__ import annotations

import os
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import optimistix as optx
from jax.flatten_util import ravel_pytree
from jaxtyping import Array, Float, Int, PyTree

STATUS_NAMES = (
    "successful",
    "max_steps_reached",
    "singular",
    "breakdown",
    "stagnation",
    "conlim",
    "nonfinite_input",
    "nonlinear_max_steps_reached",
    "nonlinear_divergence",
    "nonfinite",
)
"""Status code → name; 0 = solved. Codes match ``optimistix.RESULTS``."""
SUCCESSFUL = 0
MAX_STEPS = STATUS_NAMES.index("nonlinear_max_steps_reached")
NONFINITE = STATUS_NAMES.index("nonfinite")

SOLVERS = ("gauss_newton", "optimistix_lm")


class SolveResult(eqx.Module):
    """The solution, its status code (0 = solved), the steps taken and the final cost ½|r|²."""

    params: PyTree
    status: Int[Array, ""]
    steps: Int[Array, ""]
    cost: Float[Array, ""]


def status_code(result: optx.RESULTS) -> Int[Array, ""]:
    """An ``optimistix.RESULTS`` value as an int32 code of :data:`STATUS_NAMES`."""
    code = jnp.array(0, jnp.int32)
    for i, name in enumerate(STATUS_NAMES):
        code = jnp.where(result == getattr(optx.RESULTS, name), i, code)
    return code


def least_squares(
    residuals: Callable[[PyTree, PyTree], Float[Array, " m"]],
    params0: PyTree,
    args: PyTree = None,
    *,
    solver: str = "gauss_newton",
    max_steps: int = 8,
    rtol: float = 1e-3,
    atol: float = 1e-4,
) -> SolveResult:
    """Minimize ``½|residuals(params, args)|²`` from ``params0``.

    Args:
        residuals: ``(params, args) -> (m,)``.
        params0: the start (any pytree of float arrays).
        args: data passed through to ``residuals``.
        solver: ``"gauss_newton"`` (damped Gauss–Newton steps up to ``max_steps``, stopping
            once converged; fast under ``vmap``) or ``"optimistix_lm"``
            (``optimistix.LevenbergMarquardt`` with a Cholesky solve of the normal equations).
        max_steps: step budget.
        rtol, atol: convergence tolerances (relative / absolute, on cost decrease and step).

    Returns:
        SolveResult; a failed problem returns its status (never raises, also under vmap).
    """
    if solver == "optimistix_lm":
        return _optimistix_lm(residuals, params0, args, max_steps, rtol, atol)
    if solver == "gauss_newton":
        return _gauss_newton(residuals, params0, args, max_steps, rtol, atol)
    raise ValueError(f"unknown solver {solver!r}; choose from {SOLVERS}")


def _optimistix_lm(residuals, params0, args, max_steps, rtol, atol) -> SolveResult:
    lm = optx.LevenbergMarquardt(rtol=rtol, atol=atol, linear_solver=lx.Normal(lx.Cholesky()))
    sol = optx.least_squares(residuals, lm, params0, args, max_steps=max_steps, throw=False)
    r = residuals(sol.value, args)
    cost = 0.5 * jnp.sum(r * r)
    status = status_code(sol.result)
    status = jnp.where(jnp.isfinite(cost), status, NONFINITE)
    return SolveResult(sol.value, status, jnp.asarray(sol.stats["num_steps"], jnp.int32), cost)


def _gauss_newton(
    residuals, params0, args, max_steps, rtol, atol, lam0=1.0, up=10.0, down=10.0
) -> SolveResult:
    """Damped Gauss–Newton (Levenberg–Marquardt with Marquardt's diagonal scaling).

    Every step solves ``(JᵀJ + λ diag(JᵀJ)) δ = −Jᵀr`` by Cholesky; a step that lowers the cost
    is taken and λ shrinks, otherwise λ grows. Converged once the cost decrease or the step is
    below tolerance. A while loop: under ``vmap`` it runs until the slowest problem of the
    batch has converged (or the budget is spent), and converged ones are left unchanged.
    """
    x0, unravel = ravel_pytree(params0)

    def fn(x):
        return residuals(unravel(x), args)

    def lin(x):
        jac, r = jax.jacfwd(lambda v: (fn(v), fn(v)), has_aux=True)(x)
        return r, jac

    def step(state):
        x, lam, cost, done, steps = state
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
        cost = jnp.where(accept, cost_new, cost)
        lam = jnp.where(accept, jnp.maximum(lam / down, 1e-9), jnp.minimum(lam * up, 1e9))
        done = done | small_gain | (ok & small_step)
        return x, lam, cost, done, steps

    def more(state):
        *_, done, steps = state
        return ~done & (steps < max_steps)

    r0 = fn(x0)
    cost0 = 0.5 * jnp.sum(r0 * r0)
    init = (x0, jnp.asarray(lam0, x0.dtype), cost0, jnp.asarray(False), jnp.array(0, jnp.int32))
    x, _, cost, done, steps = jax.lax.while_loop(more, step, init)
    status = jnp.where(done, SUCCESSFUL, MAX_STEPS)
    status = jnp.where(jnp.isfinite(cost) & jnp.all(jnp.isfinite(x)), status, NONFINITE)
    return SolveResult(unravel(x), status.astype(jnp.int32), steps, cost)


_CACHE_WARNED: set[tuple[str, ...]] = set()


def _writable_folder(path: Path) -> bool:
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError:
        return False
    return True


def enable_compilation_cache(directory: str | os.PathLike | None) -> Path | None:
    """Turn on JAX's persistent compilation cache (``~`` expanded; "" = off).

    Later processes reuse the compiled fit instead of recompiling it. Process-wide state: the
    entry points call it (``track_session``, benchmarks), not the objects that compile. Where
    ``directory`` cannot be written (an unwritable HOME on a cluster or in a container) the
    cache goes to ``$XDG_CACHE_HOME/jaxpose/jax``; where that cannot be written either, the
    cache is off, with one warning naming the folders.

    Returns:
        The folder in use, or None (off).
    """
    if not directory:
        return None
    tried: list[Path] = []
    candidates = [Path(os.path.expanduser(str(directory)))]
    if os.environ.get("XDG_CACHE_HOME"):
        candidates.append(Path(os.environ["XDG_CACHE_HOME"]) / "jaxpose" / "jax")
    for path in candidates:
        if path in tried:
            continue
        tried.append(path)
        if _writable_folder(path):
            jax.config.update("jax_compilation_cache_dir", str(path))
            jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
            return path
    key = tuple(str(p) for p in tried)
    if key not in _CACHE_WARNED:
        _CACHE_WARNED.add(key)
        warnings.warn(
            f"JAX's compilation cache is off: cannot write {' or '.join(key)}; every run "
            "compiles the fit afresh. Set [fit] compilation_cache_dir (or XDG_CACHE_HOME) to "
            'a writable folder, or compilation_cache_dir = "" to silence this.',
            stacklevel=2,
        )
    return None
