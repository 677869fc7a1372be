"""The solver family: robust losses (cost, IRLS weight and reweighting agree), the dense solvers
against scipy, the structured Schur LM against optimistix on a generic block problem, statuses."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest
from scipy.optimize import least_squares as scipy_lsq

from jaxpose.solvers import (
    MAX_STEPS,
    STATUS_NAMES,
    GaussNewton,
    OptimistixLM,
    StructuredLM,
    StructuredProblem,
    robust_loss,
    safe_norm,
    status_code,
)
from jaxpose.solvers.schur import AbstractAutodiffBlockResidual

LOSSES = ["linear", "huber", "soft_l1", "cauchy"]


@pytest.mark.parametrize("name", LOSSES)
def test_robust_loss_cost_weight_and_reweighting_agree(name):
    loss = robust_loss(name, 1.5)
    s = jnp.linspace(0.0, 8.0, 81)
    angle = 0.3 * jnp.arange(81)
    r = jnp.stack([s * jnp.cos(angle), s * jnp.sin(angle)], axis=-1)

    @jax.jit
    def figures(s, r):
        z = s * s
        # IRLS weight = rho'(s)/s, rho'(s) by autodiff of the cost
        drho = jax.vmap(jax.grad(lambda x: loss.cost(x * x)))(s)
        reweighted = jnp.sum(loss(r) ** 2, axis=-1)
        jac0 = jax.jacfwd(loss)(jnp.zeros((1, 2)))
        return z, loss.cost(z), loss.weight(z), drho, reweighted, jac0

    z, cost, weight, drho, reweighted, jac0 = map(np.asarray, figures(s, r))
    np.testing.assert_allclose(weight[1:] * np.asarray(s)[1:], drho[1:], rtol=1e-12)
    # reweighting: |r sqrt(ratio)|^2 = 2 rho for 2D residual groups of every direction
    np.testing.assert_allclose(reweighted, 2 * cost, atol=1e-12)
    # quadratic near 0, no more than quadratic far out, finite gradients at 0
    np.testing.assert_allclose(cost[:2], 0.5 * z[:2], rtol=1e-2, atol=1e-12)
    assert np.all(cost <= 0.5 * z + 1e-12)
    if name != "linear":
        assert cost[-1] < 0.5 * z[-1]
    assert np.all(np.isfinite(jac0))


def test_robust_loss_names_and_errors():
    assert robust_loss("none") == robust_loss("linear")
    assert robust_loss("cauchy", 2.0).scale == 2.0
    with pytest.raises(ValueError, match="soft_l1"):
        robust_loss("tukey")


def test_safe_norm_matches_numpy_with_finite_gradient_at_zero():
    v = np.random.default_rng(0).normal(size=(5, 3))
    v[2] = 0.0
    norm, grad = jax.jit(jax.value_and_grad(lambda x: jnp.sum(safe_norm(x))))(jnp.asarray(v))
    np.testing.assert_allclose(float(norm), np.linalg.norm(v, axis=-1).sum())
    assert np.all(np.isfinite(np.asarray(grad))) and np.all(np.asarray(grad[2]) == 0)


def test_status_codes_follow_optimistix_results():
    for i, name in enumerate(STATUS_NAMES):
        assert int(status_code(getattr(optx.RESULTS, name))) == i


def _exp_problem():
    rng = np.random.default_rng(1)
    t = np.linspace(0, 3, 40)
    y = 2.0 * np.exp(-1.3 * t) + 0.5 + rng.normal(0, 0.02, t.size)
    return t, y


def _exp_residuals(x, args):
    t, y = args
    return x["a"] * jnp.exp(-x["k"] * t) + x["c"] - y


@pytest.mark.parametrize("solver", [GaussNewton(max_steps=50), OptimistixLM(max_steps=50)])
def test_dense_solvers_reach_scipy_minimum(solver):
    t, y = _exp_problem()
    x0 = {"a": jnp.asarray(1.0), "k": jnp.asarray(0.5), "c": jnp.asarray(0.0)}
    sol = jax.jit(lambda x: solver.solve(_exp_residuals, x, (t, y)))(x0)
    ref = scipy_lsq(lambda p: p[0] * np.exp(-p[1] * t) + p[2] - y, [1.0, 0.5, 0.0], xtol=1e-14)
    got = [float(sol.params[k]) for k in ("a", "k", "c")]
    np.testing.assert_allclose(got, ref.x, rtol=1e-3, atol=1e-4)
    assert int(sol.status) == 0
    assert float(sol.cost) < float(sol.initial_cost)
    assert 0 < int(sol.accepted) <= int(sol.steps)


def test_gauss_newton_reports_the_budget():
    t, y = _exp_problem()
    x0 = {"a": jnp.asarray(1.0), "k": jnp.asarray(0.5), "c": jnp.asarray(0.0)}
    sol = jax.jit(lambda x: GaussNewton(max_steps=1).solve(_exp_residuals, x, (t, y)))(x0)
    assert int(sol.status) == MAX_STEPS and int(sol.steps) == 1


class _Decay(AbstractAutodiffBlockResidual):
    """Block residuals of a decay curve: global (amplitude, rate) per group, local (offset,
    slope) per series."""

    t: jax.Array

    def __call__(self, g, local, block):
        return g[0] * jnp.exp(-g[1] * self.t) + local[0] + local[1] * self.t - block


@pytest.fixture(scope="module")
def block_problem():
    rng = np.random.default_rng(2)
    n_groups, n_locals = 2, 7
    t = jnp.linspace(0.0, 2.0, 12)
    g_true = np.array([[2.0, 1.1], [1.0, 2.5]])
    l_true = rng.normal(0, 0.5, (n_locals, 2))
    group = np.repeat(np.arange(n_groups), n_locals)
    local = np.tile(np.arange(n_locals), n_groups)
    y = np.stack(
        [g_true[a, 0] * np.exp(-g_true[a, 1] * t) + l_true[b, 0] + l_true[b, 1] * t
         for a, b in zip(group, local, strict=True)]
    )  # fmt: skip
    y += rng.normal(0, 0.01, y.shape)
    y[3, 4] += 2.0  # one outlier
    free = np.ones((n_groups, 2))
    free[0, 0] = 0.0  # group 0's amplitude fixed at its start
    start = (jnp.asarray([[2.0, 0.6], [1.4, 1.5]]), jnp.zeros((n_locals, 2)))
    return _Decay(t), jnp.asarray(y), jnp.asarray(group), jnp.asarray(local), free, start


@pytest.mark.parametrize("loss", ["linear", "cauchy"])
def test_structured_lm_equals_dense_optimistix(block_problem, loss):
    residual, y, group, local, free, start = block_problem
    problem = StructuredProblem(
        residual, y, group, local, jnp.asarray(free), robust_loss(loss, 0.05), 2, 7, 1
    )
    sol = eqx.filter_jit(StructuredLM().solve)(problem, start)
    assert int(sol.status) == 0
    g, loc = sol.params
    np.testing.assert_array_equal(np.asarray(g[0, 0]), np.asarray(start[0][0, 0]))

    # reference: optimistix's dense LM on the reweighted residuals, fixed entry held out
    rl = robust_loss(loss, 0.05)
    mask = jnp.asarray(free)

    def fn(x, _):
        gx = start[0] + mask * (x[0] - start[0])
        r = jax.vmap(residual)(gx[group], x[1][local], y)
        return rl(r[..., None]).ravel()

    lm = optx.LevenbergMarquardt(rtol=1e-12, atol=1e-12)
    ref = optx.least_squares(fn, lm, start, max_steps=500, throw=False)
    g_ref = start[0] + mask * (ref.value[0] - start[0])
    np.testing.assert_allclose(np.asarray(g), np.asarray(g_ref), atol=1e-6)
    np.testing.assert_allclose(np.asarray(loc), np.asarray(ref.value[1]), atol=1e-6)
    np.testing.assert_allclose(
        float(sol.cost), 0.5 * float(jnp.sum(fn(ref.value, None) ** 2)), rtol=1e-9
    )
