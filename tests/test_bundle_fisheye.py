"""Bundle adjustment with fisheye lenses: residuals vs cv2.fisheye, LM recovers the truth."""

from __future__ import annotations

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpose.calib import bundle as B
from jaxpose.calib.observations import pack_views, with_mask
from jaxpose.geometry import make_camera
from jaxpose.geometry.align import align_rig
from jaxpose.geometry.fisheye import fisheye_distort
from jaxpose.synth.board_corners import ring_rig, synthetic_boards


@pytest.fixture(scope="module")
def problem():
    """3 cameras (two fisheye, one pinhole), 16 boards, 0.2 px noise; truth, a perturbed start."""
    ring = ring_rig(3, size=(1280, 960), focal=420.0, seed=1)
    lenses = np.array([1.0, 1.0, 0.0])
    dist = np.array(ring.dist)
    dist[:2] = [[0.05, -0.02, 0.01, -0.004, 0.0], [-0.03, 0.01, 0.0, 0.002, 0.0]]
    rig = make_camera(
        ring.rvec, ring.tvec, ring.focal, ring.center, dist, ring.names, ring.sizes,
        fisheye=lenses,
    )  # fmt: skip
    sb = synthetic_boards(rig, 16, noise_px=0.2, seed=2, all_visible=True)
    data, _, _ = pack_views(sb.corners, sb.board_points, fisheye=rig.fisheye)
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
    free[:, 14] = 0.0  # a fisheye's unused fifth entry; the pinhole's k3 (truth 0)
    return rig, sb, data, truth, start, free


def test_view_residual_is_cv2_fisheye_minus_the_corners(problem):
    rig, sb, data, truth, _, _ = problem
    r = np.asarray(jax.jit(B.residuals)(truth, data))
    k = int(np.nonzero(np.asarray(data.view_cam) == 1)[0][0])
    b = int(data.view_board[k])
    rot = cv2.Rodrigues(np.array(sb.board_poses[b, :3]))[0]
    world = sb.board_points @ rot.T + sb.board_poses[b, 3:]
    cam = rig[1]
    kmat = np.array([[cam.focal[0], 0, cam.center[0]], [0, cam.focal[1], cam.center[1]], [0, 0, 1]])
    ref = cv2.fisheye.projectPoints(
        world[:, None], np.asarray(cam.rvec), np.asarray(cam.tvec), kmat, np.asarray(cam.dist)[:4]
    )[0][:, 0]
    np.testing.assert_allclose(r[k], ref - np.asarray(data.corners[k]), atol=1e-8)
    # the lens flags survive a new corner mask
    assert np.array_equal(np.asarray(with_mask(data, np.asarray(data.mask)).cam_fisheye), [1, 1, 0])


def test_structured_lm_recovers_a_fisheye_rig(problem):
    rig, _, data, truth, start, free = problem
    out, info = B.solve_structured(start, data, free)
    assert int(info.status) == 0
    cost = jax.jit(B.total_cost)
    assert float(cost(start, data)) > 100 * float(cost(truth, data))
    assert float(info.cost) <= float(cost(truth, data))
    # the same minimum as an LM started at the truth
    at_truth, _ = B.solve_structured(truth, data, free)
    np.testing.assert_allclose(
        np.asarray(out.cams), np.asarray(at_truth.cams), rtol=1e-5, atol=1e-5
    )
    fitted = B.rig_from_params(out.cams, rig)
    assert np.array_equal(np.asarray(fitted.fisheye), np.asarray(rig.fisheye))
    err = align_rig(fitted, rig)
    assert err.centre_errors_mm.max() < 2.0
    # f = 420 px: a pixel is twice the angle of test_bundle's 800 px lenses
    assert err.rotation_errors_deg.max() < 0.6
    assert np.abs(err.focal_errors_pct).max() < 0.5
    # k1..k4 one by one are ill-determined over a board's angles; the lens curve they draw
    # (the image radius, px, of a ray at angle theta) is what the corners fix
    view_cam, mask = np.asarray(data.view_cam), np.asarray(data.mask) > 0
    for c in (0, 1):
        seen = np.asarray(data.corners)[view_cam == c][mask[view_cam == c]]
        theta_max = np.max(np.linalg.norm((seen - rig.center[c]) / rig.focal[c], axis=1))
        ray = jnp.stack([jnp.tan(jnp.linspace(0.0, theta_max, 50)), jnp.zeros(50)], axis=1)
        radius = [
            float(f[c, 0]) * np.asarray(fisheye_distort(k[c, :4], ray))[:, 0]
            for f, k in ((rig.focal, rig.dist), (out.cams[:, 6:8], out.cams[:, 10:15]))
        ]
        assert np.max(np.abs(radius[1] - radius[0])) < 1.0
