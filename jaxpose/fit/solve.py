"""The fit's one least-squares wrapper over :mod:`jaxpose.solvers`: damped Gauss–Newton or
optimistix's Levenberg–Marquardt, chosen by name (``[fit] solver``).

Both are unbatched (``vmap`` over legs and frames), never raise, and report a status code per
problem drawn from :data:`STATUS_NAMES` (the order of ``optimistix.RESULTS``).
"""

from __future__ import annotations

import os
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path

import jax
from jaxtyping import Array, Float, PyTree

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
