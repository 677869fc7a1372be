"""Robust losses as one Module family, and the safe norm.

A loss is a function ``rho`` of the squared norm ``z = |r|^2`` of a residual group (a scalar, a
2D pixel error), in the convention ``rho(z) = z/2`` near 0, so that a linear loss gives the
cost ½|r|². Each loss serves both ways a least-squares solver uses it:

- as IRLS weights ``w = rho'(s)/s = 2 drho/dz`` (the structured Levenberg–Marquardt), and
- as a residual reweighting ``r -> r sqrt(2 rho(z)/z)``, whose squared norm is ``2 rho(z)``, so
  the problem stays plain least squares (dense solvers, optimistix).
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

Z = Float[Array, "*n"]

# below this squared norm the ratio 2 rho(z)/z is taken as its limit 1 (0/0 otherwise)
_TINY = 1e-12


def safe_norm(v: Float[Array, "*n k"]) -> Float[Array, "*n"]:
    """Euclidean norm over the last axis whose gradient is 0 (not NaN) at ``v = 0``."""
    # safe norm: the gradient of |v| is NaN at 0 (masked residuals are exactly 0)
    n2 = jnp.sum(v * v, axis=-1)
    return jnp.where(n2 > 0, jnp.sqrt(jnp.where(n2 > 0, n2, 1.0)), 0.0)


class AbstractRobustLoss(eqx.Module):
    """A robust loss ``rho(z)`` of a residual group's squared norm ``z``."""

    @abc.abstractmethod
    def cost(self, z: Z) -> Z:
        """``rho(z)``; ``z/2`` near 0."""

    @abc.abstractmethod
    def weight(self, z: Z) -> Z:
        """IRLS weight ``rho'(s)/s = 2 drho/dz`` (1 near 0)."""

    @abc.abstractmethod
    def ratio(self, z: Z) -> Z:
        """``2 rho(z)/z``, smooth at ``z = 0`` where it is 1."""

    def __call__(self, r: Float[Array, "*n k"]) -> Float[Array, "*n k"]:
        """Reweighted residual groups (last axis): ``r sqrt(2 rho(z)/z)``, squared norm
        ``2 rho(z)``."""
        z = jnp.sum(r * r, axis=-1, keepdims=True)
        return r * jnp.sqrt(self.ratio(z))


class Linear(AbstractRobustLoss):
    """Plain least squares: ``rho(z) = z/2``."""

    def cost(self, z):
        return 0.5 * z

    def weight(self, z):
        return jnp.ones_like(z)

    def ratio(self, z):
        return jnp.ones_like(z)


class Huber(AbstractRobustLoss):
    """``z/2`` up to ``|r| = scale``, then linear in ``|r|``: ``scale |r| - scale^2/2``."""

    scale: float = eqx.field(static=True, default=1.0)

    def cost(self, z):
        c = self.scale
        return jnp.where(z <= c * c, 0.5 * z, c * jnp.sqrt(jnp.maximum(z, c * c)) - 0.5 * c * c)

    def weight(self, z):
        c = self.scale
        return jnp.where(z <= c * c, 1.0, c / jnp.sqrt(jnp.maximum(z, c * c)))

    def ratio(self, z):
        c = self.scale
        big = jnp.maximum(z, c * c)
        return jnp.where(z <= c * c, 1.0, (2.0 * c * jnp.sqrt(big) - c * c) / big)


class SoftL1(AbstractRobustLoss):
    """``scale^2 (sqrt(1 + z/scale^2) - 1)``: smooth, linear in ``|r|`` far out."""

    scale: float = eqx.field(static=True, default=1.0)

    def cost(self, z):
        c2 = self.scale**2
        return c2 * (jnp.sqrt(1.0 + z / c2) - 1.0)

    def weight(self, z):
        return 1.0 / jnp.sqrt(1.0 + z / self.scale**2)

    def ratio(self, z):
        # 2 c^2 (sqrt(1+x) - 1) / z with x = z/c^2, written without the cancellation
        return 2.0 / (jnp.sqrt(1.0 + z / self.scale**2) + 1.0)


class Cauchy(AbstractRobustLoss):
    """``scale^2/2 log(1 + z/scale^2)``: logarithmic far out (strong outlier rejection)."""

    scale: float = eqx.field(static=True, default=1.0)

    def cost(self, z):
        c2 = self.scale**2
        return 0.5 * c2 * jnp.log1p(z / c2)

    def weight(self, z):
        return 1.0 / (1.0 + z / self.scale**2)

    def ratio(self, z):
        c2 = self.scale**2
        zs = jnp.where(z > _TINY, z, 1.0)
        return jnp.where(z > _TINY, c2 * jnp.log1p(zs / c2) / zs, 1.0)


ROBUST_LOSSES = {
    "linear": Linear,
    "none": Linear,
    "huber": Huber,
    "soft_l1": SoftL1,
    "cauchy": Cauchy,
}
"""Config name → loss class (``none`` and ``linear`` are the same plain least squares)."""


def robust_loss(name: str, scale: float = 1.0) -> AbstractRobustLoss:
    """The loss called ``name`` in a config (``[fit] robust``, ``[calibration] loss``)."""
    if name not in ROBUST_LOSSES:
        raise ValueError(f"unknown robust loss {name!r}; choose from {sorted(ROBUST_LOSSES)}")
    cls = ROBUST_LOSSES[name]
    return cls() if cls is Linear else cls(float(scale))
