"""One status vocabulary and one result type for every solver of the package."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import optimistix as optx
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
"""Status code → name; 0 = solved. Codes match ``optimistix.RESULTS``'s order."""
SUCCESSFUL = 0
MAX_STEPS = STATUS_NAMES.index("nonlinear_max_steps_reached")
DIVERGED = STATUS_NAMES.index("nonlinear_divergence")
"""No step lowers the cost any more while the convergence tests fail (the damping blew up)."""
NONFINITE = STATUS_NAMES.index("nonfinite")


class SolveResult(eqx.Module):
    """What a solve gives back (unbatched; ``vmap`` adds leading axes).

    Attributes:
        params: the solution (same pytree structure as the start).
        status: int32 code of :data:`STATUS_NAMES` (0 = converged); never raised.
        steps: iterations run (accepted and rejected steps).
        accepted: steps that lowered the cost.
        cost: final cost (½|r|², or Σρ for a robust loss).
        initial_cost: the cost at the start.
    """

    params: PyTree
    status: Int[Array, ""]
    steps: Int[Array, ""]
    accepted: Int[Array, ""]
    cost: Float[Array, ""]
    initial_cost: Float[Array, ""]


def status_code(result: optx.RESULTS) -> Int[Array, ""]:
    """An ``optimistix.RESULTS`` value as an int32 code of :data:`STATUS_NAMES`."""
    code = jnp.array(0, jnp.int32)
    for i, name in enumerate(STATUS_NAMES):
        code = jnp.where(result == getattr(optx.RESULTS, name), i, code)
    return code
