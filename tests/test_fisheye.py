"""The fisheye lens (Kannala–Brandt) in the camera core: against cv2.fisheye, finite differences."""

from __future__ import annotations

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpose.geometry import (
    distort,
    distortion_jacobian,
    intrinsic_matrix,
    make_camera,
    project,
    project_rig,
    stack_cameras,
    triangulate,
    undistort_points,
)
from jaxpose.geometry.numpy_twin import RigArrays

_CRIT = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-15)
_project = jax.jit(project)
_undistort = jax.jit(undistort_points)


def fisheye_camera(rng: np.random.Generator, skew: float = 0.0):
    """A wide lens looking at the origin from ~1 m: f ~ 300 px on a 1280x960 image."""
    rvec = rng.normal(size=3) * 0.3
    tvec = np.array([rng.normal() * 20, rng.normal() * 20, 1000.0])
    f = rng.uniform(280, 340)
    k = [rng.uniform(-0.1, 0.1), rng.uniform(-0.05, 0.05), rng.uniform(-0.02, 0.02), 0.0]
    k[3] = rng.uniform(-0.01, 0.01)
    return make_camera(
        rvec,
        tvec,
        [f, f * rng.uniform(0.99, 1.01)],
        np.array([639.5, 479.5]) + rng.normal(size=2) * 5,
        k + [0.0],
        skew=skew,
        fisheye=True,
    )


def points_in_wide_view(rng, cam, n=200, max_angle=1.2):
    """World points whose rays leave camera ``cam`` at up to ``max_angle`` rad off its axis."""
    theta = rng.uniform(0.0, max_angle, n)
    phi = rng.uniform(0.0, 2 * np.pi, n)
    ray = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], 1)
    in_cam = ray * rng.uniform(300, 1500, (n, 1))
    r = cv2.Rodrigues(np.asarray(cam.rvec))[0]
    return (in_cam - np.asarray(cam.tvec)) @ r  # R^T (x - t)


def _cv2_fisheye(cam):
    k = np.asarray(intrinsic_matrix(cam))
    return k, np.asarray(cam.dist)[:4]


@pytest.mark.parametrize("seed", range(4))
def test_projection_equals_cv2_fisheye(seed):
    rng = np.random.default_rng(seed)
    cam = fisheye_camera(rng, skew=rng.normal() * 2 if seed % 2 else 0.0)
    pts = points_in_wide_view(rng, cam)
    ours = np.asarray(_project(cam, jnp.asarray(pts)))
    k, d = _cv2_fisheye(cam)
    ref = cv2.fisheye.projectPoints(
        pts[:, None], np.asarray(cam.rvec), np.asarray(cam.tvec), k, d, alpha=k[0, 1] / k[0, 0]
    )[0][:, 0]
    np.testing.assert_allclose(ours, ref, atol=1e-8)
    # the pinhole model of the same numbers is something else (the test can fail)
    pinhole = make_camera(cam.rvec, cam.tvec, cam.focal, cam.center, cam.dist, skew=cam.skew)
    assert np.max(np.abs(np.asarray(_project(pinhole, jnp.asarray(pts))) - ref)) > 50.0


@pytest.mark.parametrize("seed", range(3))
def test_undistortion_equals_cv2_fisheye_and_inverts_projection(seed):
    rng = np.random.default_rng(10 + seed)
    cam = fisheye_camera(rng)
    pts = points_in_wide_view(rng, cam, max_angle=1.1)
    uv = np.asarray(_project(cam, jnp.asarray(pts)))
    und = np.asarray(_undistort(cam, jnp.asarray(uv)))
    k, d = _cv2_fisheye(cam)
    ref = cv2.fisheye.undistortPoints(uv[:, None], k, d, P=k, criteria=_CRIT)[:, 0]
    np.testing.assert_allclose(und, ref, atol=1e-6)
    # the ideal pinhole image of the same rays
    ideal = np.asarray(_project(make_camera(cam.rvec, cam.tvec, cam.focal, cam.center), pts))
    np.testing.assert_allclose(und, ideal, atol=1e-6)


def test_jacobians_equal_finite_differences_and_autodiff():
    rng = np.random.default_rng(20)
    cam = fisheye_camera(rng, skew=1.5)
    pts = jnp.asarray(points_in_wide_view(rng, cam, n=6))

    @jax.jit
    def f(params):
        c = make_camera(
            params[0:3], params[3:6], params[6:8], params[8:10], params[10:15],
            skew=params[15], fisheye=True,
        )  # fmt: skip
        return project(c, pts).ravel()

    x0 = jnp.concatenate([cam.rvec, cam.tvec, cam.focal, cam.center, cam.dist, cam.skew[None]])
    jac = np.asarray(jax.jacfwd(f)(x0))
    eps = 1e-6
    fd = np.stack(
        [(np.asarray(f(x0.at[i].add(eps))) - np.asarray(f(x0.at[i].add(-eps)))) / (2 * eps)
         for i in range(x0.size)],
        axis=1,
    )  # fmt: skip
    assert np.max(np.abs(jac - fd) / np.maximum(np.abs(fd), 1.0)) < 1e-5
    assert np.all(jac[:, 14] == 0.0)  # the fifth distortion entry is not a fisheye parameter
    np.testing.assert_allclose(np.asarray(jax.jacrev(f)(x0)), jac, rtol=1e-10, atol=1e-8)
    # the closed-form distortion Jacobian, including the optical axis itself
    xy = jnp.concatenate([jnp.asarray(rng.uniform(-1.2, 1.2, (40, 2))), jnp.zeros((1, 2))])
    auto = jax.vmap(jax.jacfwd(lambda v: distort(cam, v)))(xy)
    np.testing.assert_allclose(np.asarray(distortion_jacobian(cam, xy)), auto, atol=1e-12)
    assert np.all(np.isfinite(np.asarray(auto)))


def test_gradients_finite_on_the_axis_and_in_a_mixed_rig():
    """Neither lens' formula may leak a NaN gradient through the other's cameras."""
    rng = np.random.default_rng(30)
    fish = fisheye_camera(rng)
    pin = make_camera(fish.rvec, fish.tvec, [800.0, 800.0], fish.center, [-0.3, 0.1, 0, 0, 0])
    rig = stack_cameras([fish, pin])
    r = cv2.Rodrigues(np.asarray(fish.rvec))[0]
    on_axis = jnp.asarray(r.T @ (np.array([0.0, 0.0, 500.0]) - np.asarray(fish.tvec)))
    pts = jnp.stack([on_axis, on_axis + 1e-3, on_axis + jnp.array([200.0, 0.0, 0.0])])

    def loss(r, p):
        return jnp.sum(project_rig(r, p) ** 2) + jnp.sum(
            jax.vmap(undistort_points)(r, project_rig(r, p))
        )

    g_rig, g_pts = jax.jit(jax.grad(loss, argnums=(0, 1)))(rig, pts)
    for leaf in jax.tree.leaves((g_rig, g_pts)):
        assert np.all(np.isfinite(np.asarray(leaf)))


def test_mixed_rig_projects_and_triangulates_per_camera():
    rng = np.random.default_rng(40)
    fish = [fisheye_camera(rng) for _ in range(2)]
    pins = [
        make_camera(rng.normal(size=3) * 0.2, [5.0, -3.0, 1000.0], [900.0, 905.0], [640, 480],
                    [-0.2, 0.08, 1e-3, -1e-3, 0.0], skew=0.7)
        for _ in range(2)
    ]  # fmt: skip
    rig = stack_cameras([fish[0], pins[0], fish[1], pins[1]])
    assert np.array_equal(np.asarray(rig.fisheye), [1.0, 0.0, 1.0, 0.0])
    pts = rng.normal(size=(30, 3)) * 60
    uv = np.asarray(jax.jit(project_rig)(rig, jnp.asarray(pts)))
    for i, cam in enumerate([fish[0], pins[0], fish[1], pins[1]]):
        np.testing.assert_allclose(uv[i], np.asarray(_project(cam, jnp.asarray(pts))), atol=1e-10)
    np.testing.assert_allclose(np.asarray(triangulate(rig, jnp.asarray(uv))), pts, atol=1e-6)
    # the numpy twin on the same rig: its projections and triangulation agree with the core's
    arrays = RigArrays.from_rig(rig)
    twin = np.stack([arrays.project(c, pts) for c in range(4)])
    np.testing.assert_allclose(twin, uv, atol=1e-8)
    noisy = uv + rng.normal(size=uv.shape)
    core = np.asarray(jax.jit(jax.vmap(undistort_points))(rig, jnp.asarray(noisy)))
    twin = np.stack([arrays.undistort(c, noisy[c]) for c in range(4)])
    np.testing.assert_allclose(twin, core, atol=1e-8)
    np.testing.assert_allclose(arrays.triangulate(uv), pts, atol=1e-6)
