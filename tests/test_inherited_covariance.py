"""The uncertainty a fit inherits from the inputs it holds fixed (the clicked roots and link
lengths): the sensitivity formula against numpy on a linear problem and against re-solving on a
nonlinear one; the clicks' triangulation covariance against Monte Carlo."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import least_squares

from jaxpose.solvers import inherited_covariance


def test_linear_problem_matches_numpy():
    rng = np.random.default_rng(0)
    a, b, bt = rng.normal(size=(12, 4)), rng.normal(size=12), rng.normal(size=(12, 3))
    theta = rng.normal(size=3)
    q = rng.normal(size=(3, 3))
    sigma = q @ q.T + 0.1 * np.eye(3)

    def res(x, t):
        return jnp.asarray(a) @ x - (jnp.asarray(b) + jnp.asarray(bt) @ t)

    x = np.linalg.lstsq(a, b + bt @ theta, rcond=None)[0]
    got = np.asarray(inherited_covariance(res, jnp.asarray(x), jnp.asarray(theta), sigma))
    m = np.linalg.solve(a.T @ a, a.T @ bt)  # dx*/dθ
    np.testing.assert_allclose(got, m @ sigma @ m.T, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("noise, rtol", [(0.0, 1e-6), (0.05, 0.05)])
def test_nonlinear_sensitivity_matches_resolving(noise, rtol):
    """A point fitted to ranges from fixed anchors: moving an anchor moves the solution as the
    sensitivity says (central differences of scipy's own solutions). Exact where the fit's
    residuals vanish; with residuals, the Gauss–Newton sensitivity leaves out their curvature
    (here 4% at 1% range noise)."""
    rng = np.random.default_rng(1)
    anchors0 = rng.normal(0, 5, (5, 2))
    point = np.array([0.7, -0.3])
    ranges = np.linalg.norm(anchors0 - point, axis=1) + rng.normal(0, 1.0, 5) * noise

    def res_np(x, theta):
        return np.linalg.norm(theta.reshape(5, 2) - x, axis=1) - ranges

    def solve(theta):
        return least_squares(res_np, point, args=(theta,), xtol=1e-15, ftol=1e-15).x

    theta0 = anchors0.ravel()
    x0 = solve(theta0)
    eps = 1e-5
    fd = np.stack(
        [(solve(theta0 + eps * e) - solve(theta0 - eps * e)) / (2 * eps) for e in np.eye(10)], 1
    )

    def res(x, theta):
        return jnp.linalg.norm(theta.reshape(5, 2) - x, axis=1) - jnp.asarray(ranges)

    sigma = np.diag(rng.uniform(0.01, 0.1, 10))
    got = np.asarray(inherited_covariance(res, jnp.asarray(x0), jnp.asarray(theta0), sigma))
    np.testing.assert_allclose(got, fd @ sigma @ fd.T, rtol=rtol, atol=1e-12)


@pytest.mark.slow
def test_click_covariance_matches_monte_carlo():
    """Clicks with per-view noise of 1 px (seen) and 2 px (guessed): the triangulated points'
    scatter over many annotators matches the covariance each one's own clicks give."""
    from jaxpose.fit.model import click_covariance
    from jaxpose.geometry import project_rig, triangulate
    from jaxpose.synth.config import load_config
    from jaxpose.synth.rig import make_rig

    cfg = load_config()
    rig = make_rig(cfg, 0)
    rng = np.random.default_rng(2)
    points = rng.normal(0, 8, (8, 5, 3)) + np.array([0.0, 0.0, 10.0])
    uv = np.asarray(project_rig(rig, jnp.asarray(points)))  # cams, legs, J, 2
    noise = np.where(rng.random(uv.shape[:-1]) < 0.5, 1.0, 2.0)[..., None]
    tri = jax.jit(triangulate)
    estimates, predicted = [], []
    for _ in range(200):
        clicks = uv + rng.normal(size=uv.shape) * noise
        x = np.asarray(tri(rig, jnp.asarray(clicks)))
        estimates.append(x)
        predicted.append(click_covariance(rig, clicks, x))
    err = np.stack(estimates) - points
    empirical = np.einsum("tlji,tljk->ljik", err, err) / len(err)
    predicted = np.mean(predicted, axis=0)
    ratio = np.trace(predicted, axis1=-2, axis2=-1) / np.trace(empirical, axis1=-2, axis2=-1)
    # pooled per joint index, one noise scale for the mixed 1 and 2 px views: right on average
    assert 0.8 < np.median(ratio) < 1.25
    assert np.all((ratio > 0.4) & (ratio < 2.5))
    # a point clicked in one view only has no covariance
    one = uv.copy()
    one[1:, 0, 0] = np.nan
    cov = click_covariance(rig, one, points)
    assert np.all(np.isnan(cov[0, 0])) and np.all(np.isfinite(cov[1:, :]))


@pytest.mark.slow
def test_click_noise_per_camera_covers_the_truth():
    """Two cameras click at 0.7 px, the others guess at 2.5 px (a joint seen from below and
    hidden from above): each joint index's 90% ellipsoids hold the truth 0.86-0.94 of the
    time over many annotators (one noise per joint index: 0.83-0.85), and the cameras'
    noise is told apart."""
    from jaxpose.fit.model import _click_noise, click_covariance
    from jaxpose.geometry import project_rig, triangulate
    from jaxpose.synth.config import load_config
    from jaxpose.synth.rig import make_rig

    rig = make_rig(load_config(), 0)
    rng = np.random.default_rng(3)
    points = rng.normal(0, 8, (8, 5, 3)) + np.array([0.0, 0.0, 10.0])
    uv = np.asarray(project_rig(rig, jnp.asarray(points)))
    sd = np.where(np.arange(uv.shape[0]) < 2, 0.7, 2.5)
    tri = jax.jit(triangulate)
    inside, first = [], None
    for _ in range(200):
        clicks = uv + rng.normal(size=uv.shape) * sd[:, None, None, None]
        x = np.asarray(tri(rig, jnp.asarray(clicks)))
        e = x - points
        cov = click_covariance(rig, clicks, x)
        inside.append(np.einsum("lji,ljik,ljk->lj", e, np.linalg.inv(cov), e) < 6.2514)
        first = (clicks, x) if first is None else first
    per_joint = np.mean(inside, axis=(0, 1))
    assert np.all((per_joint > 0.86) & (per_joint < 0.94)), per_joint
    # one annotator's estimate of the cameras' noise, per joint index
    clicks, x = first
    seen = np.ones(uv.shape[:-1], bool)
    jac = np.moveaxis(
        np.asarray(jax.vmap(jax.vmap(jax.jacfwd(lambda p: project_rig(rig, p))))(x)), 2, 0
    )
    info = np.einsum("cljai,cljak->ljik", jac, jac)
    r2 = np.sum((clicks - np.asarray(project_rig(rig, jnp.asarray(x)))) ** 2, -1)
    noise = np.sqrt(_click_noise(jac, np.linalg.inv(info), r2, seen, seen[0]))
    assert np.median(noise[:2]) < 1.2 and np.median(noise[2:]) > 1.8, noise


def test_anchor_inputs_match_autodiff_propagation():
    """The covariance of the held-fixed inputs (each root carried onto the frame, each link
    length) equals J Σ Jᵀ with J the autodiff Jacobian of (R a_0, |a_1 - a_0|, ...) in the
    clicked joints: the root's cross-covariance with the coxa length included."""
    from jaxpose.fit.model import AnimalModel, anchor_covariance
    from jaxpose.geometry.rotation import kabsch

    rng = np.random.default_rng(5)
    legs, n_joints = 4, 4
    rest = rng.normal(0, 5, (legs, n_joints, 3))
    a = rng.normal(size=(legs, n_joints, 3, 3))
    cov = np.einsum("ljik,ljmk->ljim", a, a) * 0.01 + np.eye(3) * 1e-3
    lengths = np.linalg.norm(np.diff(rest, axis=1), axis=-1)
    model = AnimalModel(
        jnp.asarray(lengths),
        jnp.asarray(rest),
        jnp.zeros((0, 3)),
        ("a", "b", "c", "d"),
        jnp.asarray(cov),
    )
    turn = _turn_about_z(0.4)
    roots = rest[:, 0] @ turn.T + np.array([1.0, 2.0, 0.5])
    got = np.asarray(anchor_covariance(model, jnp.asarray(roots)))
    rot = np.asarray(kabsch(jnp.asarray(rest[:, 0]), jnp.asarray(roots)))
    np.testing.assert_allclose(rot, turn, atol=1e-9)

    def inputs(joints):  # one leg's clicked joints -> (root on this frame, link lengths)
        return jnp.concatenate(
            [rot @ joints[0], jnp.linalg.norm(joints[1:] - joints[:-1], axis=-1)]
        )

    for leg in range(legs):
        jac = np.asarray(jax.jacfwd(inputs)(jnp.asarray(rest[leg]))).reshape(-1, n_joints * 3)
        sigma = np.zeros((n_joints * 3, n_joints * 3))
        for j in range(n_joints):
            sigma[3 * j : 3 * j + 3, 3 * j : 3 * j + 3] = cov[leg, j]
        np.testing.assert_allclose(got[leg], jac @ sigma @ jac.T, rtol=1e-9, atol=1e-12)


def test_an_estimated_anatomy_covariance_turns_with_the_body():
    """A model carrying its anatomy's covariance (the sequence solve's) gives, on turned
    roots, the same inputs' covariance as the clicks' derivation when that anatomy
    covariance is the clicks' own at rest: the root block and its cross terms turned."""
    import equinox as eqx

    from jaxpose.fit.model import AnimalModel, anchor_covariance

    rng = np.random.default_rng(9)
    rest = rng.normal(0, 5, (4, 4, 3))
    a = rng.normal(size=(4, 4, 3, 3))
    cov = np.einsum("ljik,ljmk->ljim", a, a) * 0.01 + np.eye(3) * 1e-3
    lengths = np.linalg.norm(np.diff(rest, axis=1), axis=-1)
    model = AnimalModel(
        jnp.asarray(lengths), jnp.asarray(rest), jnp.zeros((0, 3)), tuple("abcd"), jnp.asarray(cov)
    )
    at_rest = anchor_covariance(model, model.rest_joints[:, 0])
    carried = eqx.tree_at(lambda m: m.anchor_cov, model, at_rest, is_leaf=lambda x: x is None)
    turn = _turn_about_z(0.7)
    roots = rest[:, 0] @ turn.T + 3.0
    want = np.asarray(anchor_covariance(model, jnp.asarray(roots)))
    got = np.asarray(anchor_covariance(carried, jnp.asarray(roots)))
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
    assert np.abs(got[:, :3, 3:]).max() > 1e-4  # the root-coxa cross terms are there


def _turn_about_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
