"""The geometry's NumPy twin against the JAX core on noisy pixels, and against OpenCV."""

from __future__ import annotations

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_triangulate import _cv2_camera, _cv2_undistort, ring_rig

from jaxpose.geometry import project_rig, stack_cameras, triangulate, undistort_points
from jaxpose.geometry.numpy_twin import RigArrays, triangulate_views, undistort_normalized

_tri = jax.jit(triangulate)


def _narrow_pair_and_ring():
    """Six ring cameras, the first two replaced by a pair whose rays meet at ~18 deg."""
    ring = ring_rig(6, seed=11)
    near = ring_rig(20, seed=11)  # neighbours 18 deg apart on the ring
    return stack_cameras([near[0], near[1]] + [ring[i] for i in range(2, 6)])


@pytest.fixture(scope="module")
def case():
    rig = _narrow_pair_and_ring()
    rng = np.random.default_rng(12)
    pts = rng.normal(size=(40, 3)) * 25
    uv = np.asarray(project_rig(rig, jnp.asarray(pts))) + rng.normal(size=(6, 40, 2))  # 1 px
    weights = rng.uniform(0.2, 1.0, (6, 40))
    uv[3, :10] = np.nan  # unseen
    weights[4, 10:20] = 0.0  # dropped
    weights[2:, 20:30] = 0.0  # only the narrow pair, as the roots' clicks
    return rig, RigArrays.from_rig(rig), pts, uv, weights


def test_projection_and_undistortion_match_the_core_and_opencv(case):
    rig, arrays, pts, uv, _ = case
    core = np.asarray(jax.jit(project_rig)(rig, jnp.asarray(pts)))
    twin = np.stack([arrays.project(c, pts) for c in range(rig.n_cams)])
    np.testing.assert_allclose(twin, core, atol=1e-9)
    ref = np.stack([cv2.projectPoints(pts, *_cv2_camera(rig[c]))[0][:, 0] for c in range(6)])
    np.testing.assert_allclose(twin, ref, atol=1e-9)
    noisy = np.nan_to_num(uv)
    core = np.asarray(jax.jit(jax.vmap(undistort_points))(rig, jnp.asarray(noisy)))
    twin = np.stack([arrays.undistort(c, noisy[c]) for c in range(rig.n_cams)])
    np.testing.assert_allclose(twin, core, atol=1e-9)
    np.testing.assert_allclose(twin, _cv2_undistort(rig, noisy), atol=1e-6)


def test_triangulation_matches_the_core_on_noisy_pixels(case):
    rig, arrays, pts, uv, weights = case
    core = np.asarray(_tri(rig, jnp.asarray(uv), jnp.asarray(weights)))
    twin = arrays.triangulate(uv, weights)
    assert np.all(np.isfinite(core))
    np.testing.assert_allclose(twin, core, atol=1e-6)
    # the narrow pair alone is where linear methods differ most: 1 px moves a point ~1 mm
    assert np.mean(np.linalg.norm(core[20:30] - pts[20:30], axis=1)) > 0.1
    # the front end's form: each point with its own views
    und = np.stack([arrays.undistort(c, np.nan_to_num(uv[c])) for c in range(6)])
    views = np.array([0, 1, 5])
    P = np.broadcast_to(arrays.P[views], (40, 3, 3, 4))
    own = triangulate_views(P, und[views].transpose(1, 0, 2), weights[views].T)
    only = np.zeros_like(weights)
    only[views] = weights[views]
    np.testing.assert_allclose(own, np.asarray(_tri(rig, jnp.asarray(uv), only)), atol=1e-6)


def test_triangulation_edge_cases(case):
    rig, arrays, pts, uv, weights = case
    one_view = uv.copy()
    one_view[1:] = np.nan
    assert np.all(np.isnan(arrays.triangulate(one_view)))
    assert triangulate_views(np.zeros((0, 2, 3, 4)), np.zeros((0, 2, 2))).shape == (0, 3)
    exact = np.asarray(project_rig(rig, jnp.asarray(pts)))
    np.testing.assert_allclose(arrays.triangulate(exact), pts, atol=1e-8)
    # two views of exact pixels: OpenCV's DLT, on OpenCV's undistortion
    und = _cv2_undistort(stack_cameras([rig[0], rig[2]]), exact[[0, 2]])
    h = cv2.triangulatePoints(arrays.P[0], arrays.P[2], und[0].T, und[1].T)
    P = np.broadcast_to(arrays.P[[0, 2]], (len(pts), 2, 3, 4))
    np.testing.assert_allclose(
        triangulate_views(P, und.transpose(1, 0, 2)), (h[:3] / h[3]).T, atol=1e-6
    )


def test_undistort_normalized_inverts_the_distortion_of_any_shape():
    dist = np.array([-0.25, 0.12, 1e-3, -1e-3, 0.01])
    x, y = np.meshgrid(np.linspace(-0.45, 0.45, 7), np.linspace(-0.35, 0.35, 5))
    cam = np.eye(3)
    pts = np.stack([x.ravel(), y.ravel(), np.ones(x.size)], axis=1)
    distorted = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), cam, dist)[0][:, 0]
    ux, uy = undistort_normalized(
        distorted[:, 0].reshape(x.shape), distorted[:, 1].reshape(x.shape), dist
    )
    np.testing.assert_allclose(ux, x, atol=1e-12)
    np.testing.assert_allclose(uy, y, atol=1e-12)
