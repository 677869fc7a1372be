"""The Levenberg–Marquardt damping rule and stopping verdict the structured solvers share."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from jaxpose.solvers.status import DIVERGED, MAX_STEPS, SUCCESSFUL

BLOWN = 1e16
"""A damping past this means no step lowers the cost: the solve has diverged."""


def damping_update(
    lam: Float[Array, ""],
    nu: Float[Array, ""],
    rho: Float[Array, ""],
    ok: Bool[Array, ""],
    floor: float,
) -> tuple[Float[Array, ""], Float[Array, ""]]:
    """Nielsen's rule: after an accepted step (``ok``) scale the damping by
    ``max(1/3, 1 - (2 rho - 1)^3)`` (``rho``: actual over predicted decrease, at least
    ``floor``); after a rejected one multiply it by ``nu``, which doubles each time."""
    lam_ok = lam * jnp.maximum(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
    return (
        jnp.where(ok, jnp.maximum(lam_ok, floor), lam * nu),
        jnp.where(ok, 2.0, nu * 2.0),
    )


def step_verdict(
    converged: Bool[Array, ""], lam: Float[Array, ""]
) -> tuple[Int[Array, ""], Bool[Array, ""]]:
    """The status after a step and whether the solve stops: converged, diverged (the damping
    blew up) or still at the budget's mercy."""
    blown = lam > BLOWN
    status = jnp.where(converged, SUCCESSFUL, jnp.where(blown, DIVERGED, MAX_STEPS))
    return status, converged | blown
