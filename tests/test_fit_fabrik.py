"""FABRIK: against a plain numpy FABRIK, link lengths kept, targets reached, limits held."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpose.fit.fabrik import JointLimit, fabrik, hinge_normal


def numpy_fabrik(joints, lengths, root, target, tol, max_iter, stall_tol):
    """Aristidou & Lasenby's FABRIK, written from the paper (joints already on the root)."""
    p = np.array(joints, dtype=float)
    n = len(p)
    dist = np.linalg.norm(target - root)
    if dist >= lengths.sum():
        u = (target - root) / dist
        out = [root]
        for length in lengths:
            out.append(out[-1] + length * u)
        return np.array(out), 0
    err = np.linalg.norm(p[-1] - target)
    prev = np.inf
    it = 0
    while it < max_iter and err > tol and prev - err > stall_tol:
        p[-1] = target
        for i in range(n - 2, -1, -1):
            lam = lengths[i] / np.linalg.norm(p[i + 1] - p[i])
            p[i] = (1 - lam) * p[i + 1] + lam * p[i]
        p[0] = root
        for i in range(n - 1):
            lam = lengths[i] / np.linalg.norm(p[i + 1] - p[i])
            p[i + 1] = (1 - lam) * p[i] + lam * p[i + 1]
        prev, err = err, np.linalg.norm(p[-1] - target)
        it += 1
    return p, it


def random_leg(rng, n_joints=5):
    lengths = rng.uniform(3.0, 9.0, n_joints - 1)
    root = rng.normal(0, 5, 3)
    dirs = rng.normal(size=(n_joints - 1, 3)) + np.array([1.0, 0, 0.5])
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    joints = np.vstack([root, root + np.cumsum(lengths[:, None] * dirs, axis=0)])
    return joints, lengths, root


def link_lengths(p):
    return np.linalg.norm(np.diff(np.asarray(p), axis=0), axis=1)


@pytest.fixture(scope="module")
def cases():
    rng = np.random.default_rng(3)
    out = []
    for _ in range(24):
        joints, lengths, root = random_leg(rng)
        target = joints[-1] + rng.normal(0, 3.0, 3)
        out.append((joints, lengths, root, target))
    return out


@pytest.fixture(scope="module")
def batched():
    settings = dict(tol=1e-3, max_iter=40, stall_tol=1e-10)
    return jax.jit(jax.vmap(lambda j, n, r, t: fabrik(j, n, r, t, **settings))), settings


def test_matches_numpy_reference_and_keeps_lengths(cases, batched):
    fn, settings = batched
    stack = [np.stack(x) for x in zip(*cases, strict=True)]
    res = fn(*map(jnp.asarray, stack))
    for k, (joints, lengths, root, target) in enumerate(cases):
        ref, it = numpy_fabrik(joints, lengths, root, target, **settings)
        np.testing.assert_allclose(np.asarray(res.joints[k]), ref, atol=1e-9)
        assert int(res.iterations[k]) == it
        np.testing.assert_allclose(link_lengths(res.joints[k]), lengths, atol=1e-9)
        np.testing.assert_allclose(np.asarray(res.joints[k][0]), root, atol=1e-12)


def test_reachable_targets_reached(cases, batched):
    fn, settings = batched
    stack = [np.stack(x) for x in zip(*cases, strict=True)]
    res = fn(*map(jnp.asarray, stack))
    reachable = np.array([np.linalg.norm(t - r) < ln.sum() * 0.95 for _, ln, r, t in cases])
    assert reachable.sum() > 12
    assert np.all(np.asarray(res.error)[reachable] <= settings["tol"])


def test_unreachable_target_stretches_straight():
    rng = np.random.default_rng(0)
    joints, lengths, root = random_leg(rng)
    target = root + np.array([100.0, 20.0, -5.0])
    res = fabrik(jnp.asarray(joints), jnp.asarray(lengths), jnp.asarray(root), jnp.asarray(target))
    p = np.asarray(res.joints)
    u = (target - root) / np.linalg.norm(target - root)
    for i in range(1, len(p)):
        np.testing.assert_allclose((p[i] - root) / np.linalg.norm(p[i] - root), u, atol=1e-12)
    np.testing.assert_allclose(link_lengths(p), lengths, atol=1e-9)


def test_start_off_the_chain_is_repaired():
    rng = np.random.default_rng(1)
    joints, lengths, root = random_leg(rng)
    messy = joints + rng.normal(0, 1.0, joints.shape)
    res = fabrik(
        jnp.asarray(messy),
        jnp.asarray(lengths),
        jnp.asarray(root),
        jnp.asarray(joints[-1]),
        max_iter=0,
    )
    np.testing.assert_allclose(link_lengths(res.joints), lengths, atol=1e-9)
    np.testing.assert_allclose(np.asarray(res.joints[0]), root, atol=1e-12)


def test_cone_limit_holds_bend_angles(cases):
    max_bend = np.deg2rad(35.0)
    limit = JointLimit("cone", max_bend)
    fn = jax.jit(jax.vmap(lambda j, n, r, t: fabrik(j, n, r, t, max_iter=50, limit=limit)))
    stack = [np.stack(x) for x in zip(*cases, strict=True)]
    res = fn(*map(jnp.asarray, stack))
    for k, (_, lengths, root, _) in enumerate(cases):
        p = np.asarray(res.joints[k])
        d = np.diff(p, axis=0)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        bends = np.arccos(np.clip(np.sum(d[1:] * d[:-1], axis=1), -1, 1))
        assert np.all(bends <= max_bend + 1e-9)
        np.testing.assert_allclose(link_lengths(p), lengths, atol=1e-9)
        np.testing.assert_allclose(p[0], root, atol=1e-12)


def test_plane_limit_keeps_joints_in_hinge_plane(cases):
    joints, lengths, root, target = cases[0]
    normal = hinge_normal(jnp.asarray(joints))
    res = fabrik(
        jnp.asarray(joints),
        jnp.asarray(lengths),
        jnp.asarray(root),
        jnp.asarray(target),
        max_iter=50,
        limit=JointLimit("plane", normal=normal),
    )
    p = np.asarray(res.joints)
    u = (target - root) / np.linalg.norm(target - root)
    n = np.asarray(normal) - np.dot(np.asarray(normal), u) * u
    n /= np.linalg.norm(n)
    np.testing.assert_allclose((p - root) @ n, 0.0, atol=1e-9)
    np.testing.assert_allclose(link_lengths(p), lengths, atol=1e-9)
    # the in-plane part of the target is reachable, so it is reached
    t_in = target - np.dot(target - root, n) * n
    assert np.linalg.norm(p[-1] - t_in) < 1e-2
