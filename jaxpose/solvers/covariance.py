"""The Gauss–Newton covariance of a least-squares solution.

At a minimum ``x`` of ``½|r(x)|²`` the parameters' covariance is approximated by
``σ² (JᵀJ)⁻¹`` (the Gauss–Newton approximation of the Hessian; a robust loss applied as a
reweighting of ``r`` is part of ``J``). The residuals are weighted so that each is in units of
its own noise up to one common factor ``σ²``, which is estimated from the residuals themselves:
``σ² = |r|² / (m − n)``, where ``m`` counts the residuals that depend on ``x`` at all (a masked
view or an empty term adds neither information nor degrees of freedom).
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree
from jaxtyping import Array, Float, PyTree

from jaxpose.solvers.schur import StructuredProblem, eliminate_locals, normal_equations


class Covariance(eqx.Module):
    """The covariance of the flattened parameters and the noise estimate behind it.

    Attributes:
        cov: ``σ² (JᵀJ)⁻¹``, ``(n, n)`` in the order of ``ravel_pytree(params)``.
        sigma2: the residuals' common variance factor ``|r|² / dof``.
        dof: degrees of freedom ``m − n`` (at least 1).
    """

    cov: Float[Array, "n n"]
    sigma2: Float[Array, ""]
    dof: Float[Array, ""]


def gauss_newton_covariance(
    residuals: Callable[[PyTree, PyTree], Float[Array, " m"]],
    params: PyTree,
    args: PyTree = None,
    sigma2: Float[Array, ""] | float | None = None,
) -> Covariance:
    """``σ² (JᵀJ)⁻¹`` at ``params`` (unbatched; ``vmap`` over problems).

    Args:
        residuals: ``(params, args) -> (m,)``, as given to the solver.
        params: the solution.
        args: data passed through to ``residuals``.
        sigma2: the noise factor; None estimates it from the residuals (see the module).

    Returns:
        :class:`Covariance`; directions the residuals do not constrain get a large variance
        (the normal matrix is regularised by ``1e-12`` of its largest diagonal entry).
    """
    x, unravel = ravel_pytree(params)

    def fn(v):
        return residuals(unravel(v), args)

    jac, r = jax.jacfwd(lambda v: (fn(v), fn(v)), has_aux=True)(x)
    n = x.shape[0]
    h = jac.T @ jac
    h = h + jnp.eye(n) * (1e-12 * jnp.max(jnp.diag(h)) + 1e-30)
    used = jnp.sum(jnp.any(jac != 0, axis=1))
    dof = jnp.maximum(used - n, 1).astype(x.dtype)
    if sigma2 is None:
        sigma2 = jnp.sum(r * r) / dof
    cov = jnp.asarray(sigma2, x.dtype) * jnp.linalg.inv(h)
    return Covariance(0.5 * (cov + cov.T), jnp.asarray(sigma2, x.dtype), dof)


def structured_covariance(
    problem: StructuredProblem,
    g: Float[Array, "groups P"],
    loc: Float[Array, "locals Q"],
    sigma2: Float[Array, ""] | float | None = None,
) -> Covariance:
    """``σ² S⁻¹`` of the global parameters of a block-structured problem at a solution.

    ``S = U − W V⁻¹ Wᵀ`` is the normal matrix with the local blocks eliminated, so this is the
    globals' marginal covariance: the locals' own uncertainty is part of it. Robust losses enter
    as IRLS weights. ``σ²`` is the weighted ``|r|²`` over ``m − (free globals) − Q·(locals
    with residuals)``, where ``m`` counts the nonzero residuals (a masked residual is exactly 0).

    Args:
        problem: the problem as given to :class:`~jaxpose.solvers.schur.StructuredLM`.
        g, loc: the solution.
        sigma2: the noise factor; None estimates it (above).

    Returns:
        :class:`Covariance` with ``cov`` ``(groups·P, groups·P)`` in ``(group, parameter)``
        order; the rows and columns of fixed parameters are 0.
    """
    ne = normal_equations(problem, g, loc)
    r = problem.block_residuals(g, loc)
    n_blocks, k = r.shape[0], problem.group_size
    z = jnp.sum(r.reshape(n_blocks, -1, k) ** 2, axis=-1)
    weighted = jnp.sum(problem.loss.weight(z) * z)
    has = jnp.any(r != 0, axis=1).astype(r.dtype)
    seen = (jax.ops.segment_sum(has, problem.local, problem.n_locals) > 0).astype(r.dtype)
    q = loc.shape[1]
    # a local block with no residual has V = 0: held at 1 (it couples to nothing)
    v = ne.v + jnp.eye(q) * (1.0 - seen)[:, None, None]
    s, _, _ = eliminate_locals(ne.u, v, ne.w)
    free = problem.free.reshape(-1).astype(r.dtype)
    n = free.shape[0]
    dof = jnp.sum(r != 0) - jnp.sum(free) - q * jnp.sum(seen)
    dof = jnp.maximum(dof, 1).astype(r.dtype)
    if sigma2 is None:
        sigma2 = weighted / dof
    cov = jnp.asarray(sigma2, r.dtype) * _inverse_over_free(s.reshape(n, n), free)
    return Covariance(0.5 * (cov + cov.T), jnp.asarray(sigma2, r.dtype), dof)


def _inverse_over_free(m: Float[Array, "n n"], free: Float[Array, " n"]) -> Float[Array, "n n"]:
    """The inverse of ``m``'s block of the free entries (``free`` 1), 0 in the rows and
    columns of the others."""
    mask = free[:, None] * free[None, :]
    return mask * jnp.linalg.inv(mask * m + jnp.diag(1.0 - free))


def consider_covariance(
    information: Float[Array, "P P"],
    prior_information: Float[Array, "P P"],
    free: Float[Array, " P"],
) -> Float[Array, "P P"]:
    """The covariance of an estimate whose entries where ``free`` is 0 were held at the
    prior's values (Gauss–Newton at the solution).

    A held entry carries its error into the entries estimated with it (in the sequence solve, a
    coxa fitted between a hidden root and a femur of the clicks' length is off by what that
    length is off), so the
    held entries are *considered* parameters. With ``S = information`` of every entry
    (frames ``H`` plus prior ``Λ = prior_information``, the frames' poses eliminated), the
    estimated entries' error is ``S_ff⁻¹ (n_f + Λ_ff ε_f − H_fh ε_h)`` for the frames' noise
    ``n`` (covariance ``H``) and the prior's error ``ε`` (covariance ``Λ⁻¹``); its covariance
    and its correlation with the held entries' error ``ε_h`` follow, and the held entries
    keep the prior's. Every entry free: ``S⁻¹``; none: ``Λ⁻¹``. An estimated entry's variance
    may exceed the prior's: the frames then pulled it by a held entry's error further than
    they informed it.
    """
    held = 1.0 - free
    mask = free[:, None] * free[None, :]
    k = _inverse_over_free(information, free)  # S_ff⁻¹
    sigma = jnp.linalg.inv(prior_information)
    frames = information - prior_information
    # the estimated entries' error is K (n + A ε)
    a = free[:, None] * (prior_information * free[None, :] - frames * held[None, :])
    cov_f = k @ (mask * frames + a @ sigma @ a.T) @ k
    cross = (k @ a @ sigma) * held[None, :]
    return cov_f + cross + cross.T + held[:, None] * held[None, :] * sigma


def inherited_covariance(
    residuals: Callable[[PyTree, PyTree], Float[Array, " m"]],
    params: PyTree,
    inputs: Float[Array, " k"],
    inputs_cov: Float[Array, "k k"],
) -> Float[Array, "n n"]:
    """The covariance a solution inherits from inputs it was fitted to: ``M Σ Mᵀ``.

    ``M = ∂x*/∂θ = −(JᵀJ)⁻¹ Jᵀ ∂r/∂θ``, the solution's sensitivity to the inputs (implicit
    function theorem at the minimum, Gauss–Newton). For inputs that are themselves estimates
    held fixed in the fit (an anchor, a measured length), whose uncertainty ``σ²(JᵀJ)⁻¹``
    cannot see; add the two.

    Args:
        residuals: ``(params, inputs) -> (m,)``.
        params: the solution.
        inputs: the inputs' values, ``(k,)``.
        inputs_cov: their covariance, ``(k, k)``.

    Returns:
        ``(n, n)`` in the order of ``ravel_pytree(params)``.
    """
    x, unravel = ravel_pytree(params)

    def fn(v, theta):
        return residuals(unravel(v), theta)

    jx, jt = jax.jacfwd(fn, argnums=(0, 1))(x, inputs)
    n = x.shape[0]
    h = jx.T @ jx
    h = h + jnp.eye(n) * (1e-12 * jnp.max(jnp.diag(h)) + 1e-30)
    m = -jnp.linalg.solve(h, jx.T @ jt)
    cov = m @ inputs_cov @ m.T
    return 0.5 * (cov + cov.T)
