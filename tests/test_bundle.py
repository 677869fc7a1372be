"""Bundle adjustment: residual vs OpenCV, Schur step vs dense normal equations, LM recovers the
truth, structured LM == optimistix, robust losses, outlier rejection, the cameras' standard
errors (against the dense covariance and against repeated noise)."""

from __future__ import annotations

import cv2
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpose.calib import bundle as B
from jaxpose.calib.config import CalibrationConfig
from jaxpose.calib.observations import pack_views
from jaxpose.calib.pipeline import bundle_adjust_views
from jaxpose.geometry.align import align_rig
from jaxpose.solvers import robust_loss
from jaxpose.solvers.schur import damped_step, normal_equations
from jaxpose.synth.board_corners import ring_rig, synthetic_boards


@pytest.fixture(scope="module")
def problem():
    """3 cameras, 16 boards, 0.2 px noise; truth and a perturbed start."""
    rig = ring_rig(3, seed=1)
    sb = synthetic_boards(rig, 16, noise_px=0.2, seed=2, all_visible=True)
    data, _, _ = pack_views(sb.corners, sb.board_points)
    truth = B.BundleParams(B.params_from_rig(rig), jnp.asarray(sb.board_poses))
    rng = np.random.default_rng(3)
    cams = np.array(truth.cams)
    cams[1:, :3] += rng.normal(0, 0.02, (2, 3))
    cams[1:, 3:6] += rng.normal(0, 8.0, (2, 3))
    cams[:, 6:8] *= 1.03
    cams[:, 8:10] += rng.normal(0, 6.0, (3, 2))
    cams[:, 10:] = 0.0
    boards = np.array(truth.boards) + np.r_[rng.normal(0, 0.02, 3), rng.normal(0, 4.0, 3)]
    start = B.BundleParams(jnp.asarray(cams), jnp.asarray(boards))
    free = np.ones((3, B.N_CAM))
    free[0, :6] = 0.0
    free[:, 14] = 0.0  # k3 fixed (truth has k3 = 0)
    return rig, sb, data, truth, start, free


@pytest.fixture(scope="module")
def structured(problem):
    _, _, data, _, start, free = problem
    return B.solve_structured(start, data, free)


def test_view_residual_matches_opencv(problem):
    rig, sb, data, truth, _, _ = problem
    r = np.asarray(jax.jit(B.residuals)(truth, data))
    k = int(np.nonzero(np.asarray(data.view_cam) == 1)[0][0])
    b = int(data.view_board[k])
    cam = rig[1]
    rot = cv2.Rodrigues(np.array(sb.board_poses[b, :3]))[0]
    world = sb.board_points @ rot.T + sb.board_poses[b, 3:]
    kmat = np.array([[cam.focal[0], 0, cam.center[0]], [0, cam.focal[1], cam.center[1]], [0, 0, 1]])
    proj, _ = cv2.projectPoints(
        world, np.array(cam.rvec), np.array(cam.tvec), kmat, np.array(cam.dist)
    )
    expected = proj.reshape(-1, 2) - np.asarray(data.corners[k])
    np.testing.assert_allclose(r[k], expected, atol=1e-9)


def test_view_jacobian_matches_finite_differences(problem):
    _, _, data, truth, _, _ = problem
    cam, board = truth.cams[0], truth.boards[int(data.view_board[0])]

    @jax.jit
    def f(x):
        return B.view_residual(
            x[:15], x[15:], data.board_points, data.corners[0], data.mask[0]
        ).ravel()

    x = jnp.concatenate([cam, board])
    jac = np.asarray(jax.jit(jax.jacfwd(f))(x))
    step = np.maximum(np.abs(np.asarray(x)) * 1e-7, 1e-8)
    fd = np.stack(
        [
            (np.asarray(f(x.at[i].add(h))) - np.asarray(f(x.at[i].add(-h)))) / (2 * h)
            for i, h in enumerate(step)
        ],
        axis=1,
    )
    np.testing.assert_allclose(jac, fd, rtol=1e-5, atol=1e-5 * np.abs(fd).max())


@pytest.mark.slow
def test_schur_step_equals_dense_solve(problem):
    """The eliminated step = the dense damped normal equations of the full Jacobian."""
    _, _, data, _, start, free = problem
    lam = 0.01

    @jax.jit
    def schur(start, data):
        problem = B.structured_problem(data, jnp.asarray(free))
        ne = normal_equations(problem, start.cams, start.boards)
        return damped_step(ne, jnp.asarray(lam), jnp.asarray(free))

    dc, db = schur(start, data)

    n_cam = start.cams.size

    def flat_res(x):
        p = B.BundleParams(
            x[:n_cam].reshape(start.cams.shape) * free.ravel().reshape(3, 15)
            + start.cams * (1 - free),
            x[n_cam:].reshape(start.boards.shape),
        )
        return B.residuals(p, data).ravel()

    x0 = jnp.concatenate([start.cams.ravel(), start.boards.ravel()])
    jac = np.asarray(jax.jit(jax.jacfwd(flat_res))(x0))
    r = np.asarray(jax.jit(flat_res)(x0))
    h = jac.T @ jac
    g = jac.T @ r
    d = np.clip(np.diag(h), 1e-6, 1e32)
    fixed = np.r_[1 - free.ravel(), np.zeros(start.boards.size)]
    a = h + np.diag(lam * d + fixed)
    dense = np.linalg.solve(a, -g)
    np.testing.assert_allclose(
        np.asarray(dc).ravel(), dense[:n_cam] * np.r_[free.ravel()], rtol=1e-6, atol=1e-9
    )
    np.testing.assert_allclose(np.asarray(db).ravel(), dense[n_cam:], rtol=1e-6, atol=1e-9)


def test_structured_lm_recovers_truth(problem, structured):
    rig, _, data, truth, start, free = problem
    out, info = structured
    assert int(info.status) == 0
    cost = jax.jit(B.total_cost)
    cost_truth = float(cost(truth, data))
    assert float(cost(start, data)) > 100 * cost_truth
    # the optimum fits the noise at least as well as the truth does
    assert float(info.cost) <= cost_truth
    # the reference camera's pose and the fixed k3 did not move
    np.testing.assert_array_equal(np.asarray(out.cams[0, :6]), np.asarray(start.cams[0, :6]))
    np.testing.assert_array_equal(np.asarray(out.cams[:, 14]), np.asarray(start.cams[:, 14]))
    # the same minimum as an LM started at the truth (the start is outside its basin of 1e-6)
    at_truth, _ = B.solve_structured(truth, data, free)
    np.testing.assert_allclose(
        np.asarray(out.cams), np.asarray(at_truth.cams), rtol=1e-6, atol=1e-6
    )
    err = align_rig(B.rig_from_params(out.cams, rig), rig)
    assert err.centre_errors_mm.max() < 2.0
    assert err.rotation_errors_deg.max() < 0.3
    assert np.abs(err.focal_errors_pct).max() < 0.5
    # gradient of the cost w.r.t. the free unknowns vanishes at the solution
    grad_fn = jax.jit(jax.grad(B.total_cost))
    grad, g0 = grad_fn(out, data), grad_fn(start, data)
    gc = np.abs(np.asarray(grad.cams) * free).max()
    assert gc < 1e-6 * np.abs(np.asarray(g0.cams) * free).max()


@pytest.mark.slow
def test_structured_equals_optimistix(problem, structured):
    _, _, data, _, start, free = problem
    out_s, info_s = structured
    out_o, info_o = B.solve_optimistix(start, data, free)
    cs, co = float(info_s.cost), float(info_o.cost)
    assert abs(cs - co) <= 1e-6 * co
    np.testing.assert_allclose(np.asarray(out_s.cams), np.asarray(out_o.cams), rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("loss", ["huber", "soft_l1"])
def test_robust_loss_terms(loss):
    s = jnp.linspace(0.0, 6.0, 61)
    scale = 1.5

    @jax.jit
    def terms(s):
        rl = robust_loss(loss, scale)
        rho = rl.cost(s * s)
        drho = jax.vmap(jax.grad(lambda x: rl.cost(x * x)))(s)
        return rho, drho, rl.weight(s * s), jnp.sqrt(rl.ratio(s * s))

    rho, drho, w, f = terms(s)
    np.testing.assert_allclose(np.asarray(w[1:] * s[1:]), np.asarray(drho[1:]), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(0.5 * (f * s) ** 2), np.asarray(rho), atol=1e-12)
    assert np.all(np.asarray(rho[s > 2 * scale]) < np.asarray(0.5 * s[s > 2 * scale] ** 2))


def test_robust_lm_reaches_a_stationary_point_and_resists_outliers(problem):
    rig, sb, _, _, start, free = problem
    corners = sb.corners.copy()
    rng = np.random.default_rng(5)
    bad = rng.choice(corners.shape[2], 4, replace=False)
    corners[1, 2, bad] += 15.0  # four corners off by 21 px in one view
    data, _, _ = pack_views(corners, sb.board_points)
    out, info = B.solve_structured(start, data, free, "huber", 1.0)
    assert int(info.status) == 0
    grad_fn = jax.jit(jax.grad(B.total_cost), static_argnums=(2, 3))
    g, g0 = grad_fn(out, data, "huber", 1.0), grad_fn(start, data, "huber", 1.0)
    assert np.abs(np.asarray(g.cams) * free).max() < 1e-6 * np.abs(np.asarray(g0.cams) * free).max()
    lin, _ = B.solve_structured(start, data, free)
    e_huber = align_rig(B.rig_from_params(out.cams, rig), rig).centre_errors_mm.mean()
    e_lin = align_rig(B.rig_from_params(lin.cams, rig), rig).centre_errors_mm.mean()
    assert e_huber < e_lin


def test_outlier_views_rejected(problem):
    rig, sb, _, _, start, free = problem
    corners = sb.corners.copy()
    corners[2, 4] += np.random.default_rng(6).normal(0, 4.0, corners[2, 4].shape)
    data, vcam, vinst = pack_views(corners, sb.board_points)
    cfg = CalibrationConfig(reject_view_factor=3.0, rejection_rounds=2)
    out, mask, figures = bundle_adjust_views(start, data, free, cfg)
    dropped = [(int(c), int(b)) for c, b, m in zip(vcam, vinst, mask.any(1), strict=False) if not m]
    assert dropped == [(2, 4)]
    err = align_rig(B.rig_from_params(out.cams, rig), rig)
    assert err.centre_errors_mm.max() < 2.0


def _free_vector(params, free):
    """The free unknowns flattened (free camera entries, then every board pose), and back."""
    idx = np.nonzero(np.asarray(free).ravel())[0]

    def unpack(x):
        cams = params.cams.ravel().at[idx].set(x[: len(idx)]).reshape(params.cams.shape)
        return B.BundleParams(cams, x[len(idx) :].reshape(params.boards.shape))

    return jnp.concatenate([params.cams.ravel()[idx], params.boards.ravel()]), unpack


def test_camera_precision_equals_the_dense_covariance(problem, structured):
    """Centre, focal and principal-point standard errors from the eliminated normal equations
    = those of the full Jacobian's σ²(JᵀJ)⁻¹ (numpy), σ² from the same residuals."""
    from jaxpose.calib.precision import _centre, camera_precision

    _, _, data, _, _, free = problem
    sol, _ = structured
    pr = camera_precision(sol, data, free)
    x0, unpack = _free_vector(sol, free)
    jac = np.asarray(jax.jit(jax.jacfwd(lambda x: B.residuals(unpack(x), data).ravel()))(x0))
    r = np.asarray(B.residuals(sol, data)).ravel()
    s2 = r @ r / (np.count_nonzero(r) - x0.size)
    cov = s2 * np.linalg.inv(jac.T @ jac)
    g = np.asarray(jax.jit(jax.jacfwd(lambda x: jax.vmap(_centre)(unpack(x).cams).ravel()))(x0))
    centre = g @ cov @ g.T
    want = np.sqrt([np.trace(centre[3 * c : 3 * c + 3, 3 * c : 3 * c + 3]) for c in range(3)])
    assert want[0] == 0 and want[1] > 0
    np.testing.assert_allclose(np.asarray(pr.centre_sd_mm), want, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(float(pr.sigma_px) ** 2, s2, rtol=1e-9)
    # focal of camera 1: its position among the free unknowns
    k = int(np.sum(np.asarray(free).ravel()[: 15 + 6]))
    np.testing.assert_allclose(float(pr.focal_sd_px[1, 0]), np.sqrt(cov[k, k]), rtol=1e-6)


def test_camera_precision_matches_repeated_noise(problem, structured):
    """The predicted centre standard errors = the spread of the solutions over 30 fresh draws
    of the corners' noise (same boards, same 0.2 px), within the draws' own uncertainty."""
    from jaxpose.calib.precision import _centre, camera_precision

    rig, _, data, truth, _, free = problem
    exact = np.asarray(data.corners) + np.asarray(B.residuals(truth, data))
    mask = np.asarray(data.mask)[..., None]
    rng = np.random.default_rng(11)
    centres = []
    for _ in range(30):
        noisy = (exact + rng.normal(0.0, 0.2, exact.shape)) * mask
        d = eqx.tree_at(lambda d: d.corners, data, jnp.asarray(noisy))
        sol, info = B.solve_structured(truth, d, free)
        assert int(info.status) == 0
        centres.append(np.asarray(jax.vmap(_centre)(sol.cams)))
    true_c = np.asarray(jax.vmap(_centre)(truth.cams))
    spread = np.sqrt(np.mean(np.sum((np.array(centres) - true_c) ** 2, -1), 0))
    predicted = np.asarray(camera_precision(structured[0], data, free).centre_sd_mm)
    print(f"centre sd mm: predicted {predicted[1:].round(4)}, over the draws {spread[1:].round(4)}")
    assert predicted[0] == 0 and spread[0] == 0  # the reference camera defines the frame
    # 30 draws x 3 axes: the spread's own relative error is about 1/sqrt(180) = 7.5%
    np.testing.assert_allclose(spread[1:], predicted[1:], rtol=0.25)
