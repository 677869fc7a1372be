"""Triangulation against OpenCV and scipy, noise-free recovery, its spread under click noise,
and the robust form against outlier views."""

from __future__ import annotations

import cv2
import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import least_squares

from jaxpose.geometry import (
    intrinsic_matrix,
    make_camera,
    project_rig,
    projection_matrix,
    stack_cameras,
    triangulate,
    triangulate_robust,
    triangulate_robust_many,
    triangulation_spread,
    view_subsets,
)

# one compile per argument shape for the whole file (eager dispatch is slower than compiling)
_tri = jax.jit(triangulate)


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


def _cv2_undistort(rig, uv):
    """Undistorted pixels of every view by OpenCV (converged: the default 5 steps are not)."""
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15)
    out = []
    for i in range(rig.n_cams):
        k = np.asarray(intrinsic_matrix(rig[i]))
        dist = np.asarray(rig[i].dist)
        out.append(cv2.undistortPoints(uv[i][:, None], k, dist, P=k, criteria=crit)[:, 0])
    return np.stack(out)


def _cv2_camera(cam):
    """rvec, tvec, K, dist of one camera for OpenCV."""
    k = np.asarray(intrinsic_matrix(cam))
    return np.asarray(cam.rvec), np.asarray(cam.tvec), k, np.asarray(cam.dist)


def _ml_reference(rig, und, weights, start):
    """The least-squares point of weighted undistorted-pixel residuals, by scipy + OpenCV."""
    ks = [np.asarray(intrinsic_matrix(rig[i])) for i in range(rig.n_cams)]
    out = []
    for n in range(und.shape[1]):

        def residuals(x, n=n):
            r = []
            for c in range(rig.n_cams):
                uv, _ = cv2.projectPoints(
                    x[None], np.asarray(rig.rvec[c]), np.asarray(rig.tvec[c]), ks[c], None
                )
                r.append((uv.ravel() - und[c, n]) * weights[c, n])
            return np.concatenate(r)

        fit = least_squares(residuals, start[n], xtol=1e-15, ftol=1e-15, gtol=1e-15)
        out.append(fit.x)
    return np.array(out)


def test_two_view_noise_free_equals_cv2_triangulate_points():
    rig = ring_rig(2, distortion=False)
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(50, 3)) * 30
    uv = np.asarray(project_rig(rig, jnp.asarray(pts)))
    ours = np.asarray(_tri(rig, jnp.asarray(uv)))
    p0, p1 = (np.asarray(projection_matrix(rig[i])) for i in range(2))
    h = cv2.triangulatePoints(p0, p1, uv[0].T, uv[1].T)
    np.testing.assert_allclose(ours, (h[:3] / h[3]).T, atol=1e-9)


def test_noisy_points_minimize_the_reprojection_error_unlike_cv2():
    """On 1 px noise: the scipy least-squares point (OpenCV's model), not the algebraic DLT."""
    rig = ring_rig(3, seed=3)
    rng = np.random.default_rng(2)
    pts = rng.normal(size=(30, 3)) * 30
    uv = np.asarray(project_rig(rig, jnp.asarray(pts))) + rng.normal(size=(3, 30, 2))
    weights = rng.uniform(0.3, 1.0, (3, 30))
    ours = np.asarray(_tri(rig, jnp.asarray(uv), jnp.asarray(weights)))
    und = _cv2_undistort(rig, uv)
    ref = _ml_reference(rig, und, weights, pts)
    np.testing.assert_allclose(ours, ref, atol=1e-6)
    # OpenCV's DLT on two views: a different point, with a larger reprojection error
    h = cv2.triangulatePoints(
        *(np.asarray(projection_matrix(rig[i])) for i in range(2)), und[0].T, und[1].T
    )
    dlt = (h[:3] / h[3]).T
    pair = jnp.asarray(np.repeat([[1.0], [1.0], [0.0]], 30, axis=1))
    two = np.asarray(_tri(rig, jnp.asarray(uv), pair))
    assert np.mean(np.linalg.norm(dlt - two, axis=1)) > 1e-3

    def cost(x):
        proj = np.stack([cv2.projectPoints(x, *_cv2_camera(rig[i]))[0][:, 0] for i in range(2)])
        return np.sum((proj - uv[:2]) ** 2, axis=(0, 2))

    assert np.all(cost(two) <= cost(dlt) + 1e-9)


def test_the_point_does_not_depend_on_the_world_frame():
    """Move the world origin to camera 0 (as a calibrated rig has it): the same point."""
    rig = ring_rig(2, seed=5)
    rng = np.random.default_rng(6)
    pts = rng.normal(size=(40, 3)) * 30
    uv = np.asarray(project_rig(rig, jnp.asarray(pts))) + rng.normal(size=(2, 40, 2))
    r0 = cv2.Rodrigues(np.asarray(rig.rvec[0]))[0]
    t0 = np.asarray(rig.tvec[0])
    moved = []
    for i in range(2):
        r = cv2.Rodrigues(np.asarray(rig.rvec[i]))[0]
        # x_cam = R X + t = R r0^T (Y - t0) + t, with Y = r0 X + t0 the new world point
        r_new = r @ r0.T
        moved.append(
            make_camera(
                cv2.Rodrigues(r_new)[0][:, 0],
                np.asarray(rig.tvec[i]) - r_new @ t0,
                rig.focal[i],
                rig.center[i],
                rig.dist[i],
            )
        )
    moved = stack_cameras(moved)
    here = np.asarray(_tri(rig, jnp.asarray(uv)))
    there = np.asarray(_tri(moved, jnp.asarray(uv)))
    np.testing.assert_allclose(there, here @ r0.T + t0, atol=1e-5)  # 1e-8 of the depth
    # OpenCV's algebraic DLT weighs each view by its depth in the world frame: it moves
    und = _cv2_undistort(rig, uv)
    dlt = []
    for r in (rig, moved):
        h = cv2.triangulatePoints(
            *(np.asarray(projection_matrix(r[i])) for i in range(2)), und[0].T, und[1].T
        )
        dlt.append((h[:3] / h[3]).T)
    assert np.mean(np.linalg.norm(dlt[1] - (dlt[0] @ r0.T + t0), axis=1)) > 1e-3


def test_noise_free_n_view_recovers_points_batched_and_jitted():
    rig = ring_rig(6)
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(4, 25, 3)) * 30
    uv = project_rig(rig, jnp.asarray(pts))
    out = np.asarray(_tri(rig, uv))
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
    out = np.asarray(_tri(rig, jnp.asarray(uv_bad), jnp.asarray(w)))
    np.testing.assert_allclose(out, pts, atol=1e-8)
    # without the mask the corrupted view pulls the point away
    uv_one_bad = uv.copy()
    uv_one_bad[1] += 80.0
    assert np.max(np.abs(np.asarray(_tri(rig, jnp.asarray(uv_one_bad))) - pts)) > 1.0


def test_fewer_than_two_views_gives_nan():
    rig = ring_rig(3)
    uv = np.array(project_rig(rig, jnp.zeros((1, 3))))
    uv[1:] = np.nan
    assert np.all(np.isnan(np.asarray(_tri(rig, jnp.asarray(uv)))))


def test_triangulation_spread_matches_the_scatter_of_noisy_triangulations():
    rig = ring_rig(6)
    point = jnp.array([5.0, -3.0, 10.0])
    uv = np.asarray(project_rig(rig, point))
    rng = np.random.default_rng(5)
    tri = _tri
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


# threshold and min_views traced, weights always given, one rig and shape: one compile
_robust_jit = jax.jit(triangulate_robust)


def _robust(rig, uv, weights=None, threshold_px=3.0, min_views=2):
    weights = jnp.ones(uv.shape[:2]) if weights is None else weights
    return _robust_jit(rig, uv, weights, threshold_px=threshold_px, min_views=min_views)


def _robust_case(seed=7, n=12, noise=0.3):
    rig = ring_rig(5, seed=7)
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(n, 3)) * 30
    uv = np.asarray(project_rig(rig, jnp.asarray(pts))) + rng.normal(size=(5, n, 2)) * noise
    return rig, pts, uv, rng


def test_view_subsets_are_all_leave_one_out_and_pairs():
    masks = np.asarray(view_subsets(4))
    assert masks.shape == (1 + 4 + 6, 4)
    assert masks[0].all() and np.all(masks[1:5].sum(1) == 3) and np.all(masks[5:].sum(1) == 2)
    assert len({tuple(m) for m in masks}) == len(masks)
    assert np.asarray(view_subsets(3)).shape == (1 + 3, 3)  # leave-one-out = the pairs


def test_robust_rejects_outlier_views_and_matches_opencv_on_the_rest():
    rig, pts, uv, rng = _robust_case()
    bad = uv.copy()
    wrong = rng.integers(0, 5, len(pts))  # one wrong detection per point, 30-60 px off
    bad[wrong, np.arange(len(pts))] += rng.uniform(30, 60, (len(pts), 2))
    bad[(wrong[:3] + 2) % 5, np.arange(3)] = np.nan  # and a missing view for a few
    out = _robust(rig, jnp.asarray(bad), threshold_px=3.0)
    used = np.asarray(out.used)
    assert not np.any(used[wrong, np.arange(len(pts))])
    expected = np.isfinite(bad[..., 0])
    expected[wrong, np.arange(len(pts))] = False
    np.testing.assert_array_equal(used, expected)
    # the point is the plain triangulation of the views it kept
    plain = np.asarray(_tri(rig, jnp.asarray(bad), jnp.asarray(used, float)))
    np.testing.assert_allclose(np.asarray(out.points), plain, atol=1e-9)
    assert np.max(np.linalg.norm(np.asarray(out.points) - pts, axis=1)) < 1.0
    # its errors are OpenCV's reprojection of the point; the mean over the used views
    for c in range(5):
        proj = cv2.projectPoints(np.asarray(out.points), *_cv2_camera(rig[c]))[0][:, 0]
        err = np.linalg.norm(proj - bad[c], axis=1)
        np.testing.assert_allclose(np.asarray(out.errors[c]), err, atol=1e-6, equal_nan=True)
    mean = np.nanmean(np.where(used, np.asarray(out.errors), np.nan), axis=0)
    np.testing.assert_allclose(np.asarray(out.error), mean, atol=1e-12)
    assert np.all(np.asarray(out.error) < 3.0)


def test_robust_without_outliers_is_the_plain_triangulation():
    rig, pts, uv, rng = _robust_case(seed=8)
    weights = rng.uniform(0.5, 1.0, uv.shape[:2])
    out = _robust(rig, jnp.asarray(uv), jnp.asarray(weights), threshold_px=3.0)
    assert np.all(np.asarray(out.used))
    plain = np.asarray(_tri(rig, jnp.asarray(uv), jnp.asarray(weights)))
    np.testing.assert_allclose(np.asarray(out.points), plain, atol=1e-9)
    # two views, noise free: OpenCV's DLT
    two = uv.copy()
    two[2:] = np.nan
    exact = np.asarray(project_rig(rig, jnp.asarray(pts)))[:2]
    two[:2] = exact
    out = _robust(rig, jnp.asarray(two), threshold_px=3.0)
    und = _cv2_undistort(stack_cameras([rig[0], rig[1]]), exact)
    h = cv2.triangulatePoints(
        *(np.asarray(projection_matrix(rig[i])) for i in range(2)), und[0].T, und[1].T
    )
    np.testing.assert_allclose(np.asarray(out.points), (h[:3] / h[3]).T, atol=1e-6)


def test_robust_gives_nan_when_no_views_agree():
    rig, pts, uv, rng = _robust_case(seed=9)
    bad = np.full_like(uv, np.nan)
    bad[0] = uv[0]
    bad[1] = uv[1] + 80.0  # two views that disagree, the rest unseen
    out = _robust(rig, jnp.asarray(bad), threshold_px=3.0)
    assert np.all(np.isnan(np.asarray(out.points)))
    assert not np.any(np.asarray(out.used))
    assert np.all(np.isnan(np.asarray(out.error)))
    # three agreeing views of five, but four asked for
    bad = uv.copy()
    bad[3:] += 80.0
    out = _robust(rig, jnp.asarray(bad), threshold_px=3.0, min_views=4)
    assert np.all(np.isnan(np.asarray(out.points)))


def test_two_pass_robust_triangulation_equals_the_full_search():
    rig, pts, uv, rng = _robust_case(seed=3, n=40)
    bad = uv.copy()
    cols = np.arange(0, 40, 3)
    bad[rng.integers(0, 5, cols.size), cols] += rng.uniform(20, 60, (cols.size, 2))  # outliers
    bad[:4, 1] = np.nan  # one view left: never a point
    bad[:, 2] = np.nan  # unseen
    bad[(0, 3), 4] = np.nan  # missing views, the rest clean
    weights = jnp.asarray(rng.uniform(0.3, 1.0, bad.shape[:2]))
    full = _robust(rig, jnp.asarray(bad), weights, threshold_px=3.0)
    fast = triangulate_robust_many(rig, bad, weights, threshold_px=3.0)
    assert 10 <= np.sum(~np.all(np.asarray(full.used) == np.isfinite(bad[..., 0]), 0)) < 40
    np.testing.assert_array_equal(fast.used, full.used)
    for a, b in zip(fast, full, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
    assert np.isnan(fast.points[1]).all() and np.isnan(fast.points[2]).all()
    # the search padded to a fixed size (one compile for many versions of the data): the same
    padded = triangulate_robust_many(rig, bad, weights, threshold_px=3.0, pad_to=100)
    for a, b in zip(padded, full, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
