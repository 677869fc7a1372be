"""The least-squares wrapper: recovers a leg pose from rendered skeletons, reports status."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_fit_scene import frame, rest_model, start_from, world

from jaxpose.fit.config import FitConfig
from jaxpose.fit.data import leg_axes, leg_contexts
from jaxpose.fit.solve import MAX_STEPS, NONFINITE, STATUS_NAMES, least_squares
from jaxpose.fit.terms import build_loss
from jaxpose.geometry import project_rig


@pytest.fixture(scope="module")
def problem():
    rig, truth, _, _ = frame(3)
    rng = np.random.default_rng(5)
    # a perturbed start: middle joints off by ~0.8 mm, root and tip anchored near the truth
    start = truth + rng.normal(0, 0.8, truth.shape) * np.array([0, 1, 1, 1, 0])[None, :, None]
    return rig, truth, jnp.asarray(start), leg_contexts(start_from(start), rig, rest_model())


@pytest.mark.slow
@pytest.mark.parametrize("solver", ["gauss_newton", "optimistix_lm"])
def test_recovers_leg_pose_from_rendered_skeletons(problem, solver):
    rig, truth, start, ctx = problem
    loss = build_loss(FitConfig(terms={"smooth": 0.0}))
    steps = 30 if solver == "optimistix_lm" else 10
    solve = jax.jit(
        jax.vmap(
            lambda j, c: least_squares(
                loss, j, c, solver=solver, max_steps=steps, rtol=1e-6, atol=1e-6
            ),
            in_axes=(0, leg_axes()),
        )
    )
    sol = solve(start, ctx)
    err0 = np.linalg.norm(np.asarray(start) - truth, axis=-1).mean()
    err = np.linalg.norm(np.asarray(sol.params) - truth, axis=-1)
    assert err0 > 0.5
    assert err.mean() < 0.1, err
    assert np.all(
        np.asarray(sol.cost)
        < np.asarray(
            jax.vmap(lambda j, c: 0.5 * jnp.sum(loss(j, c) ** 2), in_axes=(0, leg_axes()))(
                start, ctx
            )
        )
    )
    assert sol.status.shape == (8,) and sol.steps.shape == (8,)


def test_solvers_agree_on_a_smooth_problem():
    """Keypoint reprojection with exact detections: both land on the same (true) point."""
    rig, motion = world()
    truth = jnp.asarray(motion.joints[0, 0])
    observed = project_rig(rig, truth)

    def residuals(p, obs):
        return (project_rig(rig, p) - obs).ravel()

    start = truth + 1.5
    outs = {
        s: jax.jit(
            lambda p, o, s=s: least_squares(
                residuals, p, o, solver=s, max_steps=30, rtol=1e-10, atol=1e-10
            )
        )(start, observed)
        for s in ("gauss_newton", "optimistix_lm")
    }
    for sol in outs.values():
        assert int(sol.status) == 0
        np.testing.assert_allclose(np.asarray(sol.params), np.asarray(truth), atol=1e-7)


def test_status_returned_without_raising_under_vmap():
    def residuals(x, a):
        # a = 0: a fine problem; a = 1: NaN residuals; a = 2: a valley too long for 8 steps
        rosen = jnp.array([100 * (x[1] - x[0] ** 2), 1 - x[0]])
        nan = jnp.full(2, jnp.nan) * x[0]
        fine = x - 3.0
        return jnp.where(a == 0, fine, jnp.where(a == 1, nan, rosen))

    args = jnp.array([0, 1, 2])
    x0 = jnp.tile(jnp.array([-1.2, 1.0]), (3, 1))
    for solver in ("gauss_newton", "optimistix_lm"):
        solve = jax.jit(
            jax.vmap(lambda x, a, s=solver: least_squares(residuals, x, a, solver=s, max_steps=8))
        )
        sol = solve(x0, args)
        status = np.asarray(sol.status)
        assert status[0] == 0, solver
        assert status[1] != 0 and status[2] != 0, (solver, status)
        assert all(0 <= s < len(STATUS_NAMES) for s in status)
    gn = jax.jit(jax.vmap(lambda x, a: least_squares(residuals, x, a, max_steps=8)))(x0, args)
    assert int(gn.status[1]) == NONFINITE and int(gn.status[2]) == MAX_STEPS


def test_gauss_newton_covariance_matches_the_linearised_reference_and_covers():
    """A joint triangulated from noisy keypoints: the covariance is σ̂²(JᵀJ)⁻¹ of a numpy
    reference, and its 90% ellipsoid holds the truth as often as the F distribution says (σ²
    estimated from the residuals)."""
    from scipy import stats

    from jaxpose.solvers import GaussNewton, gauss_newton_covariance

    rig, motion = world()
    truth = jnp.asarray(motion.joints[0, 0, 2])  # one joint: a knee
    clean = project_rig(rig, truth)
    n_draws, noise = 400, 0.5
    observed = clean + noise * jax.random.normal(jax.random.PRNGKey(0), (n_draws, *clean.shape))

    def residuals(p, obs):
        return (project_rig(rig, p) - obs).ravel()

    solver = GaussNewton(max_steps=20, rtol=1e-10, atol=1e-10)

    @jax.jit
    @jax.vmap
    def fit(obs):
        sol = solver.solve(residuals, truth + 0.5, obs)
        cov = gauss_newton_covariance(residuals, sol.params, obs)
        return sol.params, cov.cov, cov.sigma2, cov.dof

    est, cov, sigma2, dof = map(np.asarray, fit(observed))
    # numpy reference for the first draw: finite-difference Jacobian, RSS / (m - n)
    r = lambda p: np.asarray(residuals(jnp.asarray(p), observed[0]))  # noqa: E731
    jac = np.stack([(r(est[0] + h) - r(est[0] - h)) / 2e-6 for h in 1e-6 * np.eye(3)], axis=1)
    m = jac.shape[0]
    s2 = np.sum(r(est[0]) ** 2) / (m - 3)
    np.testing.assert_allclose(cov[0], s2 * np.linalg.inv(jac.T @ jac), rtol=1e-5)
    assert dof[0] == m - 3
    assert abs(np.sqrt(np.median(sigma2)) - noise) < 0.1
    e = est - np.asarray(truth)
    d2 = np.einsum("ni,nij,nj->n", e, np.linalg.inv(cov), e)
    expected = stats.f.cdf(stats.chi2.ppf(0.9, 3) / 3, 3, m - 3)
    assert abs(np.mean(d2 <= stats.chi2.ppf(0.9, 3)) - expected) < 0.05
