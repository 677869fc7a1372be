"""The sequence solve: roots displaced as a careless click would displace them are found again
from the legs' motion over the frames."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_fit_scene import LEGS, render, world

from jaxpose.fit.config import FitConfig
from jaxpose.fit.data import make_frame_data
from jaxpose.fit.model import model_from_joints
from jaxpose.fit.sequence import fit_sequence, frames_share
from jaxpose.fit.terms import build_loss
from jaxpose.geometry.rotation import kabsch
from jaxpose.solvers import MAX_STEPS, SUCCESSFUL


@pytest.fixture(scope="module")
def sequence():
    """The walk's frames 1..5 rendered; the model's roots (and so the tracked roots, carried
    with the body) off by ~1 mm, as from clicks."""
    rig, motion = world()
    joints = np.asarray(motion.joints)
    delta = np.random.default_rng(0).normal(0, 0.6, (len(LEGS), 3))
    rest = joints[0].copy()
    rest[:, 0] += delta
    # the clicks' covariance: the roots 0.6 mm off per axis (as they are), the others 0.1 mm
    sd = np.where(np.arange(rest.shape[1]) == 0, 0.6, 0.1)
    cov = np.einsum("j,ik->jik", sd**2, np.eye(3))
    model = model_from_joints(rest, LEGS, cov=np.broadcast_to(cov, (*rest.shape[:2], 3, 3)))
    frames = []
    for t in range(1, joints.shape[0]):
        skel, sil = render(rig, joints[t])
        rot = np.asarray(kabsch(jnp.asarray(joints[0, :, 0]), jnp.asarray(joints[t, :, 0])))
        frames.append(
            make_frame_data(
                joints[t - 1],
                skeleton_dt=skel,
                silhouette_dt=sil,
                tips=joints[t, :, -1],
                roots=joints[t, :, 0] + delta @ rot.T,
            )
        )
    batch = jax.tree.map(lambda *x: jnp.stack(x), *frames)
    # the start: what a per-frame fit gives, the truth with each root on its displaced anchor
    start = joints[1:].copy()
    start[:, :, 0] = np.asarray(batch.roots)
    return rig, model, build_loss(FitConfig()), batch, jnp.asarray(start), joints[1:], delta


@pytest.fixture(scope="module")
def free_fit(sequence):
    """The sequence solved with every component free (one compile for the tests that read it)."""
    rig, model, loss, batch, start, _, _ = sequence
    return eqx.filter_jit(fit_sequence)(model, rig, loss, batch, start, roots="all", lengths="all")


@pytest.mark.slow
def test_sequence_solve_finds_displaced_roots(sequence, free_fit):
    rig, model, loss, batch, start, truth, delta = sequence
    # clean renders: every component free (the default keeps the roots' height, see below)
    seq = free_fit
    err_frame = np.linalg.norm(np.asarray(start) - truth, axis=-1)
    err_seq = np.linalg.norm(np.asarray(seq.joints) - truth, axis=-1)
    assert int(seq.solve.status) in (SUCCESSFUL, MAX_STEPS)  # the budget is a safeguard
    assert float(seq.solve.cost) < float(seq.solve.initial_cost)
    # a per-frame fit keeps the clicks' root error; the sequence finds the roots again
    assert err_frame[..., 0].mean() > 0.6
    assert err_seq[..., 0].mean() < 0.5 * err_frame[..., 0].mean()
    assert err_seq[..., 1:].mean() < 0.25
    # the estimated offsets undo the displacement
    off = np.asarray(seq.anatomy.root_offsets)
    assert np.linalg.norm(off + delta, axis=-1).mean() < 0.5 * np.linalg.norm(delta, axis=-1).mean()


@pytest.mark.slow
def _residual(model, rig, loss):
    """A frame residual with a dense prior factor and unequal leg scales."""
    from jaxpose.fit.sequence import _FrameResidual

    n_g = model.lengths.size + 3 * model.n_legs
    w = jnp.asarray(np.triu(np.random.default_rng(7).normal(size=(n_g, n_g))) * 0.3)
    return _FrameResidual(model, rig, loss, w)


def _block(batch, t):
    from jaxpose.fit.sequence import SequenceBlock

    frame = jax.tree.map(lambda x: x[t], batch)
    return SequenceBlock(frame, jnp.linspace(0.5, 2.0, frame.roots.shape[0]))


@pytest.mark.slow
def test_per_leg_jacobians_equal_autodiff_of_the_frame(sequence):
    from jaxpose.fit.sequence import Anatomy, anatomy_vector

    rig, model, loss, batch, start, _, delta = sequence
    residual = _residual(model, rig, loss)
    g = anatomy_vector(Anatomy(model.lengths * 1.01, jnp.asarray(-0.5 * delta)))
    frame = _block(batch, 2)
    local = start[2].ravel() + 0.05

    rng = np.random.default_rng(4)
    vg, vl = jnp.asarray(rng.normal(size=g.shape)), jnp.asarray(rng.normal(size=local.shape))

    @jax.jit
    def both(g, local):
        r, jg, jl = residual.jacobians(g, local, frame)
        # autodiff's directional derivative of the whole frame (one tangent: cheap to compile)
        r_ref, dr = jax.jvp(lambda a, b: residual(a, b, frame), (g, local), (vg, vl))
        return r, r_ref, jg @ vg + jl @ vl, dr

    r, r_ref, d, d_ref = map(np.asarray, both(g, local))
    np.testing.assert_allclose(r, r_ref, atol=1e-12)
    np.testing.assert_allclose(d, d_ref, atol=1e-9 * (1 + np.abs(d_ref).max()))
    assert np.abs(d_ref).max() > 1e-3


@pytest.mark.slow
def test_per_leg_normal_equations_equal_the_dense_products(sequence):
    """The frame's own JᵀJ and Jᵀr pieces (per leg, placed block-diagonally) equal the dense
    products of its Jacobians."""
    from jaxpose.fit.sequence import Anatomy, anatomy_vector

    rig, model, loss, batch, start, _, delta = sequence
    residual = _residual(model, rig, loss)
    g = anatomy_vector(Anatomy(model.lengths * 0.99, jnp.asarray(0.5 * delta)))
    frame = _block(batch, 1)
    local = start[1].ravel() - 0.03

    @jax.jit
    def both(g, local):
        return residual.normal_blocks(g, local, frame), residual.jacobians(g, local, frame)

    blocks, (r, jg, jl) = both(g, local)
    r, jg, jl = map(np.asarray, (r, jg, jl))
    for got, want in [
        (blocks.gg, jg.T @ jg),
        (blocks.ll, jl.T @ jl),
        (blocks.gl, jg.T @ jl),
        (blocks.rg, jg.T @ r),
        (blocks.rl, jl.T @ r),
    ]:
        want = np.asarray(want)
        np.testing.assert_allclose(np.asarray(got), want, atol=1e-9 * (1 + np.abs(want).max()))
    assert np.abs(jl.T @ jl).max() > 1.0


@pytest.mark.slow
def test_horizontal_sequence_keeps_the_roots_height_and_the_seen_links(sequence):
    """``roots="horizontal"`` moves the roots in the body's plane only, and by default only
    the coxa's length changes (the other links are measured between seen joints)."""
    from jaxpose.fit.sequence import body_basis

    rig, model, loss, batch, start, _, delta = sequence
    seq = eqx.filter_jit(fit_sequence)(
        model, rig, loss, batch, start, max_steps=5, roots="horizontal"
    )
    off = np.asarray(seq.anatomy.root_offsets)
    up = np.asarray(body_basis(model.rest_joints))[:, 2]
    assert np.abs(off).max() > 0.05
    np.testing.assert_allclose(off @ up, 0.0, atol=1e-12)
    np.testing.assert_array_equal(np.asarray(seq.anatomy.lengths)[:, 1:], model.lengths[:, 1:])
    assert np.abs(np.asarray(seq.anatomy.lengths)[:, 0] - model.lengths[:, 0]).max() > 1e-4
    basis = np.asarray(body_basis(model.rest_joints))
    np.testing.assert_allclose(basis.T @ basis, np.eye(3), atol=1e-12)
    assert np.linalg.det(basis) > 0
    # the height, held, keeps the clicks' variance (0.6² mm²) along the body's up axis
    cov = np.asarray(seq.anatomy_cov)
    np.testing.assert_allclose(np.einsum("i,lij,j->l", up, cov[:, :3, :3], up), 0.36, rtol=1e-6)
    # so the frames' share of it is nil, as it is of the links held; not of the coxa's
    share = np.asarray(frames_share(seq.prior_cov, seq.anatomy_cov, seq.body_axes))
    np.testing.assert_allclose(share[:, 2], 0.0, atol=1e-6)
    np.testing.assert_allclose(share[:, 4:], 0.0, atol=1e-6)
    # the coxa, estimated with the height held, is known otherwise than the clicks knew it
    assert np.abs(share[:, 3]).min() > 0.01 and share[:, :2].max() > 0.1
    assert share.max() <= 1.0


@pytest.mark.slow
def test_anatomy_covariance_is_the_inverse_of_the_dense_normal_matrix(sequence, free_fit):
    """Every entry free: each leg's anatomy covariance equals the anatomy block of the inverse
    of the whole problem's dense JᵀJ (all frames' Jacobians stacked, the prior once),
    mapped to world axes; the frames then know the roots better than the clicks."""
    from jaxpose.fit.sequence import (
        SequenceBlock,
        _FrameResidual,
        _leg_blocks,
        _leg_transform,
        anatomy_information,
        anatomy_vector,
        body_basis,
        leg_noise,
    )

    rig, model, loss, batch, start, _, _ = sequence
    seq = free_fit  # the identity holds wherever the solve stopped
    n_frames = start.shape[0]
    basis = body_basis(model.rest_joints)
    info = anatomy_information(model, basis)
    w = jnp.linalg.cholesky(info).T / np.sqrt(n_frames)
    residual = _FrameResidual(model, rig, loss, w, basis)
    off = seq.anatomy.root_offsets @ basis  # back along the body's axes
    g = anatomy_vector(seq.anatomy.__class__(seq.anatomy.lengths, off))
    loc = seq.joints.reshape(n_frames, -1)
    # the leg scales as fit_sequence sets them: at the start, the clicks' anatomy
    g0 = anatomy_vector(seq.anatomy.__class__(model.lengths, jnp.zeros_like(off)))
    sigma2 = jax.vmap(leg_noise, in_axes=(None, None, 0, 0))(
        residual, g0, start.reshape(n_frames, -1), batch
    )
    blocks = SequenceBlock(batch, 1.0 / jnp.sqrt(sigma2))
    _, jg, jl = jax.jit(jax.vmap(residual.jacobians, in_axes=(None, 0, 0)))(g, loc, blocks)
    jg, jl = np.asarray(jg), np.asarray(jl)
    m, q = jl.shape[1], jl.shape[2]
    dense = np.zeros((n_frames * m, g.shape[0] + n_frames * q))
    for t in range(n_frames):
        dense[t * m : (t + 1) * m, : g.shape[0]] = jg[t]
        dense[t * m : (t + 1) * m, g.shape[0] + t * q : g.shape[0] + (t + 1) * q] = jl[t]
    cov_g = np.linalg.inv(dense.T @ dense)[: g.shape[0], : g.shape[0]]
    idx = np.asarray(_leg_blocks(model))
    t_leg = np.asarray(_leg_transform(basis, model.lengths.shape[1]))
    want = np.einsum("ij,ljk,mk->lim", t_leg, cov_g[idx[:, :, None], idx[:, None, :]], t_leg)
    got = np.asarray(seq.anatomy_cov)
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-12)
    # the clicks said 0.6 mm a root axis; the frames say much less
    root_var = np.diagonal(got[:, :3, :3], axis1=1, axis2=2)
    assert root_var.max() < 0.5 * 0.36
    # the prior is the clicks' as given; the frames' share of the roots is over half
    prior_root = np.asarray(seq.prior_cov)[:, :3, :3]
    np.testing.assert_allclose(
        prior_root, np.broadcast_to(0.36 * np.eye(3), prior_root.shape), atol=1e-12
    )
    share = np.asarray(frames_share(seq.prior_cov, seq.anatomy_cov, seq.body_axes))
    axes = np.asarray(seq.body_axes)
    var_body = np.einsum("ia,lij,ja->la", axes, got[:, :3, :3], axes)
    np.testing.assert_allclose(share[:, :3], 1.0 - var_body / 0.36, rtol=1e-9)
    assert share[:, :3].min() > 0.5


def test_consider_covariance_is_the_spread_of_estimates_with_entries_held():
    """A linear Gaussian problem: frames' information ``H``, a prior with correlated entries;
    the estimate with the held entries at the prior's values, over 20000 draws of the prior's
    error and the frames' noise, spreads as :func:`consider_covariance` says (and its
    correlation with the held entries' error too); every entry free, it is ``S⁻¹``."""
    from jaxpose.solvers import consider_covariance

    rng = np.random.default_rng(5)
    n = 5
    j = rng.normal(size=(8, n))
    frames = j.T @ j  # the frames' information
    c = rng.normal(size=(n, n))
    prior_cov = c @ c.T / n + 0.2 * np.eye(n)
    prior = np.linalg.inv(prior_cov)
    free = np.array([1.0, 1.0, 0.0, 1.0, 0.0])
    f, h = free > 0, free == 0
    truth = rng.normal(size=n)
    draws = 20000
    eps = rng.multivariate_normal(np.zeros(n), prior_cov, draws)  # prior mean = truth + eps
    noise = rng.multivariate_normal(np.zeros(8), np.eye(8), draws)
    y = truth @ j.T + noise  # the frames' data: y = J x + noise
    g0 = truth + eps
    # minimise |y - J x|² + (x - g0)ᵀ Λ (x - g0) over x_f with x_h = g0_h
    s_ff = frames[np.ix_(f, f)] + prior[np.ix_(f, f)]
    rhs = (y - g0[:, h] @ j[:, h].T) @ j[:, f] + g0[:, f] @ prior[np.ix_(f, f)]
    est = np.array(g0)
    est[:, f] = np.linalg.solve(s_ff, rhs.T).T
    err = est - truth
    want = np.cov(err.T)
    got = np.asarray(
        consider_covariance(jnp.asarray(frames + prior), jnp.asarray(prior), jnp.asarray(free))
    )
    np.testing.assert_allclose(got, want, atol=0.03 * np.abs(want).max())
    np.testing.assert_allclose(got[np.ix_(h, h)], prior_cov[np.ix_(h, h)], rtol=1e-9)
    # the naive covariance (held entries independent of the estimated ones) is another
    naive = np.linalg.inv(s_ff)
    assert np.abs(naive - want[np.ix_(f, f)]).max() > 0.1 * np.abs(want).max()
    every = np.asarray(
        consider_covariance(jnp.asarray(frames + prior), jnp.asarray(prior), jnp.ones(n))
    )
    np.testing.assert_allclose(every, np.linalg.inv(frames + prior), rtol=1e-9, atol=1e-12)


def test_sequence_solve_refuses_a_model_without_covariance():
    from jaxpose.fit.model import model_from_joints

    joints = np.random.default_rng(0).normal(size=(3, 4, 3))
    model = model_from_joints(joints, ("a", "b", "c"))
    with pytest.raises(ValueError, match="covariance"):
        fit_sequence(model, None, None, None, jnp.asarray(joints[None]))
