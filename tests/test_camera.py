"""Camera model against OpenCV (the independent reference) and finite differences."""

from __future__ import annotations

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpose.geometry import (
    camera_center,
    intrinsic_matrix,
    make_camera,
    project,
    project_rig,
    rodrigues,
    rotation_to_rvec,
    stack_cameras,
    undistort_points,
)


def random_camera(rng: np.random.Generator):
    rvec = rng.normal(size=3) * 0.6
    tvec = np.array([rng.normal() * 20, rng.normal() * 20, 250 + rng.normal() * 10])
    fx = rng.uniform(700, 900)
    focal = np.array([fx, fx * rng.uniform(0.99, 1.01)])
    center = np.array([329.5, 247.0]) + rng.normal(size=2) * 6
    dist = np.array(
        [
            rng.uniform(-0.25, -0.1),
            rng.uniform(0.05, 0.15),
            rng.normal() * 1e-3,
            rng.normal() * 1e-3,
            rng.normal() * 0.01,
        ]
    )
    return make_camera(rvec, tvec, focal, center, dist)


def points_in_view(rng, n=200):
    return rng.normal(size=(n, 3)) * np.array([40.0, 40.0, 20.0])


@pytest.mark.parametrize("seed", range(5))
def test_project_equals_opencv(seed):
    rng = np.random.default_rng(seed)
    cam = random_camera(rng)
    pts = points_in_view(rng)
    ours = np.asarray(jax.jit(project)(cam, jnp.asarray(pts)))
    ref, _ = cv2.projectPoints(
        pts,
        np.asarray(cam.rvec),
        np.asarray(cam.tvec),
        np.asarray(intrinsic_matrix(cam)),
        np.asarray(cam.dist),
    )
    assert np.max(np.abs(ours - ref[:, 0])) < 1e-9


def test_rodrigues_equals_opencv_and_inverts():
    rng = np.random.default_rng(1)
    for _ in range(20):
        r = rng.normal(size=3) * rng.uniform(0, 3)
        ours = np.asarray(rodrigues(jnp.asarray(r)))
        np.testing.assert_allclose(ours, cv2.Rodrigues(r)[0], atol=1e-12)
        back = np.asarray(rotation_to_rvec(jnp.asarray(ours)))
        np.testing.assert_allclose(back, cv2.Rodrigues(ours)[0][:, 0], atol=1e-9)
    # near 180 degrees and at 0
    for r in [np.array([np.pi - 1e-9, 0, 0]), np.zeros(3), np.array([1e-7, -2e-7, 0])]:
        back = np.asarray(rotation_to_rvec(rodrigues(jnp.asarray(r))))
        np.testing.assert_allclose(cv2.Rodrigues(back)[0], cv2.Rodrigues(r)[0], atol=1e-9)


def test_rodrigues_gradient_finite_at_zero():
    jac = jax.jacfwd(rodrigues)(jnp.zeros(3))
    assert np.all(np.isfinite(np.asarray(jac)))
    # d R / d r_z at 0 is the generator of rotations about z
    np.testing.assert_allclose(
        np.asarray(jac[:, :, 2]), [[0, -1, 0], [1, 0, 0], [0, 0, 0]], atol=1e-12
    )
    grad = jax.grad(lambda r: jnp.sum(rodrigues(r) ** 3))(jnp.zeros(3))
    assert np.all(np.isfinite(np.asarray(grad)))


def test_undistort_inverts_projection_and_matches_opencv():
    rng = np.random.default_rng(2)
    cam = random_camera(rng)
    pts = points_in_view(rng, 100)
    uv = np.asarray(project(cam, jnp.asarray(pts)))
    und = np.asarray(undistort_points(cam, jnp.asarray(uv)))
    k = np.asarray(intrinsic_matrix(cam))
    ref = cv2.undistortPoints(
        uv[:, None],
        k,
        np.asarray(cam.dist),
        P=k,
        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15),
    )[:, 0]
    np.testing.assert_allclose(und, ref, atol=1e-6)
    # against the ideal pinhole projection (no distortion)
    ideal = np.asarray(
        project(make_camera(cam.rvec, cam.tvec, cam.focal, cam.center), jnp.asarray(pts))
    )
    np.testing.assert_allclose(und, ideal, atol=1e-8)


def test_jacobian_matches_finite_differences():
    rng = np.random.default_rng(3)
    cam = random_camera(rng)
    pts = jnp.asarray(points_in_view(rng, 5))

    def f(params):
        c = make_camera(params[0:3], params[3:6], params[6:8], params[8:10], params[10:15])
        return project(c, pts).ravel()

    x0 = jnp.concatenate([cam.rvec, cam.tvec, cam.focal, cam.center, cam.dist])
    jac = np.asarray(jax.jacfwd(f)(x0))
    eps = 1e-6
    fd = np.stack(
        [
            (np.asarray(f(x0.at[i].add(eps))) - np.asarray(f(x0.at[i].add(-eps)))) / (2 * eps)
            for i in range(x0.size)
        ],
        axis=1,
    )
    scale = np.maximum(np.abs(fd), 1.0)
    assert np.max(np.abs(jac - fd) / scale) < 1e-5
    # reverse mode agrees with forward mode
    np.testing.assert_allclose(np.asarray(jax.jacrev(f)(x0)), jac, rtol=1e-10, atol=1e-8)


def test_rig_vmap_and_centre():
    rng = np.random.default_rng(4)
    cams = [random_camera(rng) for _ in range(3)]
    rig = stack_cameras(cams)
    pts = jnp.asarray(points_in_view(rng, 7))
    uv = np.asarray(project_rig(rig, pts))
    assert uv.shape == (3, 7, 2)
    for i, c in enumerate(cams):
        np.testing.assert_allclose(uv[i], np.asarray(project(c, pts)), atol=1e-12)
        r = cv2.Rodrigues(np.asarray(c.rvec))[0]
        np.testing.assert_allclose(
            np.asarray(camera_center(rig[i])), -r.T @ np.asarray(c.tvec), atol=1e-10
        )


def test_distortion_jacobian_equals_autodiff():
    """The closed-form Jacobian that the undistortion's Gauss-Newton steps use."""
    from jaxpose.geometry import distort, distortion_jacobian

    rng = np.random.default_rng(5)
    cam = random_camera(rng)
    xy = jnp.asarray(rng.uniform(-0.45, 0.45, (50, 2)))
    auto = jax.vmap(jax.jacfwd(lambda v: distort(cam, v)))(xy)
    np.testing.assert_allclose(np.asarray(distortion_jacobian(cam, xy)), auto, atol=1e-13)
