"""Triangulation against OpenCV, noise-free recovery, and its spread under click noise."""

from __future__ import annotations

import cv2
import jax
import jax.numpy as jnp
import numpy as np

from jaxpose.geometry import (
    intrinsic_matrix,
    make_camera,
    project_rig,
    projection_matrix,
    stack_cameras,
    triangulate,
    triangulation_spread,
)


def ring_rig(n_cams=6, seed=0, distortion=True):
    rng = np.random.default_rng(seed)
    cams = []
    for i in range(n_cams):
        angle = 2 * np.pi * i / n_cams
        centre = np.array([250 * np.cos(angle), 250 * np.sin(angle), 80.0 + 20 * rng.normal()])
        forward = -centre / np.linalg.norm(centre)
        right = np.cross(forward, [0, 0, 1.0])
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        rot = np.stack([right, down, forward])
        rvec = cv2.Rodrigues(rot)[0][:, 0]
        tvec = -rot @ centre
        fx = rng.uniform(700, 900)
        dist = (
            [rng.uniform(-0.2, -0.1), rng.uniform(0.05, 0.1), 0.0005, -0.0003, 0.0]
            if distortion
            else None
        )
        cams.append(
            make_camera(
                rvec, tvec, [fx, fx * 1.004], [330 + rng.normal() * 5, 245 + rng.normal() * 5], dist
            )
        )
    return stack_cameras(cams)


def test_two_view_equals_cv2_triangulate_points():
    rig = ring_rig(2, distortion=False)
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(50, 3)) * 30
    uv = np.asarray(project_rig(rig, jnp.asarray(pts))) + rng.normal(size=(2, 50, 2)) * 0.5
    ours = np.asarray(triangulate(rig, jnp.asarray(uv)))
    p0, p1 = (np.asarray(projection_matrix(rig[i])) for i in range(2))
    h = cv2.triangulatePoints(p0, p1, uv[0].T, uv[1].T)
    ref = (h[:3] / h[3]).T
    np.testing.assert_allclose(ours, ref, atol=1e-7)


def test_two_view_with_distortion_equals_cv2_on_undistorted_points():
    rig = ring_rig(2, seed=3)
    rng = np.random.default_rng(2)
    pts = rng.normal(size=(30, 3)) * 30
    uv = np.asarray(project_rig(rig, jnp.asarray(pts))) + rng.normal(size=(2, 30, 2)) * 0.3
    und = []
    for i in range(2):
        k = np.asarray(intrinsic_matrix(rig[i]))
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15)
        und.append(
            cv2.undistortPoints(uv[i][:, None], k, np.asarray(rig[i].dist), P=k, criteria=crit)[
                :, 0
            ]
        )
    h = cv2.triangulatePoints(
        np.asarray(projection_matrix(rig[0])),
        np.asarray(projection_matrix(rig[1])),
        und[0].T,
        und[1].T,
    )
    ref = (h[:3] / h[3]).T
    np.testing.assert_allclose(np.asarray(triangulate(rig, jnp.asarray(uv))), ref, atol=1e-5)


def test_noise_free_n_view_recovers_points_batched_and_jitted():
    rig = ring_rig(6)
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(4, 25, 3)) * 30
    uv = project_rig(rig, jnp.asarray(pts))
    out = np.asarray(jax.jit(triangulate)(rig, uv))
    assert out.shape == (4, 25, 3)
    np.testing.assert_allclose(out, pts, atol=1e-8)


def test_masked_views_are_ignored():
    rig = ring_rig(6)
    rng = np.random.default_rng(4)
    pts = rng.normal(size=(20, 3)) * 30
    uv = np.array(project_rig(rig, jnp.asarray(pts)))
    # corrupt two views badly, then mask them by weight and by NaN
    uv_bad = uv.copy()
    uv_bad[1] += 80.0
    uv_bad[4] -= 50.0
    w = np.ones((6, 20))
    w[1] = 0.0
    uv_bad[4] = np.nan
    out = np.asarray(triangulate(rig, jnp.asarray(uv_bad), jnp.asarray(w)))
    np.testing.assert_allclose(out, pts, atol=1e-8)
    # without the mask the corrupted view pulls the point away
    uv_one_bad = uv.copy()
    uv_one_bad[1] += 80.0
    assert np.max(np.abs(np.asarray(triangulate(rig, jnp.asarray(uv_one_bad))) - pts)) > 1.0


def test_fewer_than_two_views_gives_nan():
    rig = ring_rig(3)
    uv = np.array(project_rig(rig, jnp.zeros((1, 3))))
    uv[1:] = np.nan
    assert np.all(np.isnan(np.asarray(triangulate(rig, jnp.asarray(uv)))))


def test_triangulation_spread_matches_the_scatter_of_noisy_triangulations():
    rig = ring_rig(6)
    point = jnp.array([5.0, -3.0, 10.0])
    uv = np.asarray(project_rig(rig, point))
    rng = np.random.default_rng(5)
    tri = jax.jit(triangulate)
    for views in ([1, 1, 0, 0, 0, 0], [1, 0, 0, 1, 0, 0], [1] * 6):
        w = jnp.asarray(views, float)
        noisy = uv[:, None] + rng.normal(0.0, 1.0, (6, 4000, 2))
        pts = np.asarray(tri(rig, jnp.asarray(noisy), jnp.broadcast_to(w[:, None], (6, 4000))))
        eig = np.sqrt(np.linalg.eigvalsh(np.cov(pts.T)))
        predicted = np.array(triangulation_spread(rig, point, w), float)
        np.testing.assert_allclose(predicted, [eig[-1], eig[0]], rtol=0.1, err_msg=str(views))
    # more views narrow it; one view gives no depth at all
    two = float(triangulation_spread(rig, point, jnp.asarray([1.0, 1, 0, 0, 0, 0]))[0])
    assert two > 1.5 * float(triangulation_spread(rig, point, jnp.ones(6))[0])
    one = triangulation_spread(rig, point, jnp.asarray([1.0, 0, 0, 0, 0, 0]))
    assert np.all(np.isinf(np.asarray(one)))
