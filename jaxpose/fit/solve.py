"""The fit's one least-squares wrapper over :mod:`jaxpose.solvers`: damped Gauss–Newton or
optimistix's Levenberg–Marquardt, chosen by name (``[fit] solver``).

Both are unbatched (``vmap`` over legs and frames), never raise, and report a status code per
problem drawn from :data:`STATUS_NAMES` (the order of ``optimistix.RESULTS``).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

from jaxtyping import Array, Float, PyTree

from jaxpose import compile_cache
from jaxpose.solvers import (
    MAX_STEPS,
    NONFINITE,
    STATUS_NAMES,
    SUCCESSFUL,
    AbstractDenseSolver,
    GaussNewton,
    OptimistixLM,
    SolveResult,
    status_code,
)

__all__ = [
    "MAX_STEPS",
    "NONFINITE",
    "SOLVERS",
    "STATUS_NAMES",
    "SUCCESSFUL",
    "SolveResult",
    "dense_solver",
    "enable_compilation_cache",
    "least_squares",
    "status_code",
]

SOLVERS = {"gauss_newton": GaussNewton, "optimistix_lm": OptimistixLM}
"""``[fit] solver`` name → solver class."""


def dense_solver(
    solver: str = "gauss_newton",
    max_steps: int = 8,
    rtol: float = 1e-3,
    atol: float = 1e-4,
    damping: float = 1.0,
) -> AbstractDenseSolver:
    """The solver called ``solver`` with its budget, tolerances and (``gauss_newton``) its
    starting damping."""
    if solver not in SOLVERS:
        raise ValueError(f"unknown solver {solver!r}; choose from {tuple(SOLVERS)}")
    options = dict(max_steps=max_steps, rtol=rtol, atol=atol)
    if SOLVERS[solver] is GaussNewton:  # optimistix's LM keeps its own damping
        options["lam0"] = damping
    return SOLVERS[solver](**options)


def least_squares(
    residuals: Callable[[PyTree, PyTree], Float[Array, " m"]],
    params0: PyTree,
    args: PyTree = None,
    *,
    solver: str = "gauss_newton",
    max_steps: int = 8,
    rtol: float = 1e-3,
    atol: float = 1e-4,
    damping: float = 1.0,
) -> SolveResult:
    """Minimize ``½|residuals(params, args)|²`` from ``params0``.

    Args:
        residuals: ``(params, args) -> (m,)``.
        params0: the start (any pytree of float arrays).
        args: data passed through to ``residuals``.
        solver: ``"gauss_newton"`` (:class:`jaxpose.solvers.GaussNewton`: damped Gauss–Newton
            steps up to ``max_steps``, stopping once converged; fast under ``vmap``) or
            ``"optimistix_lm"`` (:class:`jaxpose.solvers.OptimistixLM`:
            ``optimistix.LevenbergMarquardt`` with a Cholesky solve of the normal equations).
        max_steps: step budget.
        rtol, atol: convergence tolerances (relative / absolute, on cost decrease and step).
        damping: ``gauss_newton``'s starting damping λ (``optimistix_lm`` keeps its own).

    Returns:
        SolveResult; a failed problem returns its status (never raises, also under vmap).
    """
    return dense_solver(solver, max_steps, rtol, atol, damping).solve(residuals, params0, args)


def enable_compilation_cache(directory: str | os.PathLike | None) -> Path | None:
    """Turn on JAX's persistent compilation cache: :func:`jaxpose.compile_cache.enable`."""
    return compile_cache.enable(directory)
