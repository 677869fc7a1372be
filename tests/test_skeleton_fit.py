"""The skeleton fit over a run of frames: its blocks, its linear solve, and the truth."""

from __future__ import annotations

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpose.fit import skeleton_fit as sf
from jaxpose.fit.skeleton_init import constrained_pairs, skeleton_problem, skeleton_start
from jaxpose.geometry.camera import make_camera, project_rig
from jaxpose.skeleton import Skeleton

SKELETON = Skeleton(
    nodes=("nose", "earL", "earR", "neck", "hip", "tail"),
    edges=(
        ("nose", "earL"),
        ("nose", "earR"),
        ("earL", "neck"),
        ("neck", "hip"),
        ("hip", "tail"),
        ("earR", "neck"),
    ),  # fmt: skip
    rigid={"head": ("nose", "earL", "earR")},
)


def _rig(n_cams=3, scale=1.0):
    rvecs, tvecs = [], []
    for k in range(n_cams):
        a = 2 * np.pi * k / n_cams
        centre = scale * np.array([400.0 * np.cos(a), 400.0 * np.sin(a), 150.0])
        z = -centre / np.linalg.norm(centre)
        x = np.cross([0.0, 0.0, 1.0], z)
        x /= np.linalg.norm(x)
        rot = np.stack([x, np.cross(z, x), z])
        rvecs.append(cv2.Rodrigues(rot)[0].ravel())
        tvecs.append(-rot @ centre)
    dist = np.tile([0.05, -0.01, 0.0, 0.0, 0.0], (n_cams, 1))
    return make_camera(
        rvecs, tvecs, np.full((n_cams, 2), 800.0), np.full((n_cams, 2), [320.0, 240.0]), dist,
        names=tuple(f"cam{k}" for k in range(n_cams)), sizes=[(640, 480)] * n_cams,
    )  # fmt: skip


def _truth(n_frames=24, seed=0):
    """A rigid head and a bending body moving smoothly (mm)."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, n_frames)[:, None]
    base = np.array([[30, 0, 20], [22, 6, 24], [22, -6, 24], [10, 0, 20], [-15, 0, 18],
                     [-40, 0, 12]], float)  # fmt: skip
    drift = np.concatenate([40 * t, 10 * np.sin(3 * t), 0 * t], axis=1)[:, None, :]
    pts = base[None] + drift
    wag = 8 * np.sin(6 * t[:, 0])
    pts[:, 5, 1] += wag  # the tail swings (the hip-tail length nearly kept)
    pts[:, 5, 0] -= wag**2 / 50
    return pts + rng.normal(0, 0.01, pts.shape)


@pytest.fixture(scope="module")
def scene():
    rig = _rig()
    truth = _truth()
    rng = np.random.default_rng(1)
    clean = np.moveaxis(np.asarray(project_rig(rig, jnp.asarray(truth))), 0, 1)  # T C N 2
    uv = clean + rng.normal(0, 0.5, clean.shape)
    uv[5, 0, 4] += [60.0, -40.0]  # a confident wrong detection
    uv[10:14, :, 5] = np.nan  # the tail hidden in every view for 4 frames
    conf = np.where(np.isfinite(uv[..., 0]), 1.0, 0.0)
    start = skeleton_start(rig, uv, conf, SKELETON)
    problem = skeleton_problem(rig, uv, conf, start)
    return rig, truth, uv, start, problem


def test_structured_blocks_equal_the_dense_jacobians(scene):
    _, _, _, start, problem = scene
    x = jnp.asarray(start.points[5]) + 0.3
    args = (problem, x, problem.points_2d[5], problem.weights[5])
    c1, a1, g1 = jax.jit(sf._frame_terms)(*args)
    c2, a2, g2 = jax.jit(sf._frame_terms_dense)(*args)
    np.testing.assert_allclose(a1, a2, rtol=1e-9, atol=1e-9 * float(jnp.max(jnp.abs(a2))))
    np.testing.assert_allclose(g1, g2, rtol=1e-9, atol=1e-9 * float(jnp.max(jnp.abs(g2))))
    assert float(c1) == pytest.approx(float(c2), rel=1e-12)


def test_gradient_equals_finite_differences_of_the_cost(scene):
    _, _, _, start, problem = scene
    xs = jnp.asarray(start.points) + 0.2
    _, _, g, _ = jax.jit(sf._normal_equations)(problem, xs)
    cost = jax.jit(sf.total_cost)
    rng = np.random.default_rng(2)
    for _ in range(3):
        d = jnp.asarray(rng.normal(size=xs.shape))
        h = 1e-5
        fd = (cost(problem, xs + h * d) - cost(problem, xs - h * d)) / (2 * h)
        assert float(jnp.sum(g * d.reshape(g.shape))) == pytest.approx(float(fd), rel=1e-5)


def test_block_tridiagonal_solve_equals_a_dense_solve():
    rng = np.random.default_rng(3)
    t, n = 7, 6
    m = rng.normal(size=(t, n, n))
    off = rng.uniform(0.5, 2.0, n)
    a = m @ np.transpose(m, (0, 2, 1)) + (2 * off + 1.0) * np.eye(n)
    big = np.zeros((t * n, t * n))
    for k in range(t):
        big[k * n : (k + 1) * n, k * n : (k + 1) * n] = a[k]
        if k:
            big[k * n : (k + 1) * n, (k - 1) * n : k * n] = -np.diag(off)
            big[(k - 1) * n : k * n, k * n : (k + 1) * n] = -np.diag(off)
    b = rng.normal(size=(t, n))
    x = sf._block_tridiagonal_solve(jnp.asarray(a), jnp.asarray(off), jnp.asarray(b))
    np.testing.assert_allclose(np.asarray(x).ravel(), np.linalg.solve(big, b.ravel()), atol=1e-7)


def test_the_fit_beats_the_triangulation_and_places_every_node(scene):
    _, truth, _, start, problem = scene
    res = sf.fit_skeleton_run(problem, jnp.asarray(start.points))
    assert int(res.status) == 0
    xs = np.asarray(res.params)
    assert np.all(np.isfinite(xs))
    err = np.linalg.norm(xs - truth, axis=-1)
    tri = np.linalg.norm(start.points - truth, axis=-1)
    seen = start.triangulated
    # where the views saw the node, at least as good as the robust triangulation
    assert err[seen].mean() <= tri[seen].mean() * 1.02
    # the wrong detection does not pull the hip
    assert err[5, 4] < 0.5
    # the hidden tail is held by its length and its neighbours' frames
    assert not seen[10:14, 5].any()
    assert err[10:14, 5].max() < 3.0
    # the head stays rigid: its pair distances vary less than the triangulation's
    pairs = constrained_pairs(SKELETON)
    head = [k for k, (a, b) in enumerate(pairs) if a < 3 and b < 3]
    d_fit = np.linalg.norm(xs[:, pairs[head, 0]] - xs[:, pairs[head, 1]], axis=-1)
    d_tri = np.linalg.norm(
        start.points[:, pairs[head, 0]] - start.points[:, pairs[head, 1]], axis=-1
    )
    assert d_fit.std(axis=0).mean() < d_tri.std(axis=0).mean()


def test_noise_levels_are_measured_not_assumed(scene):
    _, truth, _, start, _ = scene
    # 0.5 px noise: the inliers' spread comes out near it (triangulation absorbs some)
    assert 0.25 < start.sigma_px < 0.6
    lengths = np.linalg.norm(truth[:, start.pairs[:, 0]] - truth[:, start.pairs[:, 1]], axis=-1)
    np.testing.assert_allclose(start.lengths, np.median(lengths, axis=0), rtol=0.02)


def test_the_same_rule_at_ten_times_the_scale():
    """Scale-free: the scene and the rig 10x larger give the same pixels, the same fit x10."""
    out = []
    for scale in (1.0, 10.0):
        rig = _rig(scale=scale)
        truth = _truth() * scale
        clean = np.moveaxis(np.asarray(project_rig(rig, jnp.asarray(truth))), 0, 1)
        uv = clean + np.random.default_rng(4).normal(0, 0.5, clean.shape)
        conf = np.ones(uv.shape[:-1])
        start = skeleton_start(rig, uv, conf, SKELETON)
        res = sf.fit_skeleton_run(skeleton_problem(rig, uv, conf, start), jnp.asarray(start.points))
        assert int(res.status) == 0
        out.append(np.linalg.norm(np.asarray(res.params) - truth, axis=-1).mean() / scale)
    assert out[0] < 0.5
    assert out[1] == pytest.approx(out[0], rel=1e-3)
