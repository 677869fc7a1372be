"""3D tips from per-view endpoints: pairing, support, clustering, assignment over frames."""

from __future__ import annotations

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpose.geometry import make_camera, project_rig, triangulate, undistort_points
from jaxpose.geometry.numpy_twin import RigArrays, triangulate_views
from jaxpose.vision.tips import TipTracker, tip_candidates


def _look_at(center, target=(0.0, 0.0, 10.0)):
    z = np.asarray(target) - center
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-6:
        x = np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return cv2.Rodrigues(R)[0].ravel(), -R @ center


def make_ring_rig(n=6, seed=0):
    """Two cameras below the floor, four around and above, with distortion."""
    rng = np.random.default_rng(seed)
    centers = [np.array([45.0, 0, -280]), np.array([-45.0, 10, -280])]
    for k in range(n - 2):
        a = np.deg2rad(35 + 90 * k)
        centers.append(np.array([220 * np.cos(a), 220 * np.sin(a), 120.0]))
    rv, tv = zip(*[_look_at(c) for c in centers], strict=True)
    f = rng.uniform(700, 900, n)
    return make_camera(
        np.array(rv),
        np.array(tv),
        np.stack([f, f * 1.002], 1),
        np.tile([329.0, 247.0], (n, 1)) + rng.uniform(-5, 5, (n, 2)),
        np.stack([rng.uniform(-0.25, -0.1, n), rng.uniform(0.05, 0.1, n), *np.zeros((3, n))], 1),
        names=tuple(f"cam{i}" for i in range(n)),
        sizes=((659, 494),) * n,
    )


@pytest.fixture(scope="module")
def rig():
    return make_ring_rig()


def _tips(rng, n=8):
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False) + 0.2
    r = rng.uniform(40, 50, n)
    return np.stack([r * np.cos(ang), r * np.sin(ang), rng.uniform(0, 4, n)], 1)


@pytest.mark.slow
def test_numpy_rig_matches_the_geometry_core(rig):
    arrays = RigArrays.from_rig(rig)
    rng = np.random.default_rng(1)
    pts = rng.uniform(-40, 40, (20, 3)) + [0, 0, 10]
    ref = np.asarray(jax.jit(project_rig)(rig, jnp.asarray(pts)))
    ours = np.stack([arrays.project(c, pts) for c in range(rig.n_cams)])
    np.testing.assert_allclose(ours, ref, atol=1e-6)
    und_ref = np.asarray(jax.jit(jax.vmap(undistort_points))(rig, jnp.asarray(ref)))
    und = np.stack([arrays.undistort(c, ref[c]) for c in range(rig.n_cams)])
    np.testing.assert_allclose(und, und_ref, atol=1e-6)
    P = np.broadcast_to(arrays.P, (len(pts), rig.n_cams, 3, 4))
    tri = triangulate_views(P, und.transpose(1, 0, 2))
    np.testing.assert_allclose(
        tri, np.asarray(jax.jit(triangulate)(rig, jnp.asarray(ref))), atol=1e-6
    )
    np.testing.assert_allclose(tri, pts, atol=1e-6)


def _views(arrays, points, rng, noise_px=0.4, clutter=4, drop=()):
    """Endpoints per view: projections with noise, some dropped, plus random clutter."""
    out = []
    for c in range(arrays.n_cams):
        p = arrays.project(c, points) + rng.normal(0, noise_px, (len(points), 2))
        keep = np.ones(len(points), bool)
        for cc, i in drop:
            if cc == c:
                keep[i] = False
        junk = rng.uniform([0, 0], [659, 494], (clutter, 2))
        e = np.concatenate([p[keep], junk])
        out.append(e[rng.permutation(len(e))])
    return out


def test_candidates_recover_the_tips_and_reject_clutter(rig):
    arrays = RigArrays.from_rig(rig)
    rng = np.random.default_rng(2)
    errors, extra = [], 0
    for _ in range(5):
        tips = _tips(rng)
        abdomen = np.array([[-25.0, 0.0, 12.0]])  # a real extremity that is no tip
        drop = [(int(rng.integers(6)), int(rng.integers(8))) for _ in range(4)]
        eps = _views(arrays, np.concatenate([tips, abdomen]), rng, drop=drop)
        cands = tip_candidates(arrays, eps, np.ones(6, bool))
        d = np.linalg.norm(cands.points[:, None] - tips[None], axis=-1)
        errors.append(d.min(axis=0))
        extra += int((d.min(axis=1) > 2.0).sum())
    errors = np.concatenate(errors)
    med, worst = np.median(errors), errors.max()
    print(f"\ncandidate error: median {med:.3f} mm, max {worst:.3f}; extra {extra}")
    assert errors.max() < 0.5
    # only the abdomen end (supported by every view) remains beside the tips
    assert extra <= 5


def test_a_view_marked_bad_is_not_used(rig):
    arrays = RigArrays.from_rig(rig)
    rng = np.random.default_rng(3)
    tips = _tips(rng)
    eps = _views(arrays, tips, rng, clutter=0)
    eps[2] = eps[2] + 40.0  # garbage in a view the caller marked bad
    ok = np.ones(6, bool)
    ok[2] = False
    cands = tip_candidates(arrays, eps, ok)
    assert np.all(cands.members[:, 2] == -1)
    d = np.linalg.norm(cands.points[:, None] - tips[None], axis=-1).min(axis=0)
    assert d.max() < 0.5


def test_tracker_follows_moving_tips_flags_hidden_ones_and_rejects_spurious(rig):
    arrays = RigArrays.from_rig(rig)
    rng = np.random.default_rng(4)
    tips0 = _tips(rng)
    tracker = TipTracker(tips0 + rng.normal(0, 0.3, tips0.shape), max_motion_mm=6.0)
    vel = rng.normal(0, 1.0, tips0.shape)
    palp = np.array([[30.0, 0.0, 5.0]])
    for f in range(1, 25):
        tips = tips0 + vel * f
        hidden = 3 if 8 <= f < 12 else -1  # leg 3 unseen in every view for 4 frames
        shown = np.delete(tips, hidden, axis=0) if hidden >= 0 else tips
        eps = _views(arrays, np.concatenate([shown, palp]), rng)
        cands = tip_candidates(arrays, eps, np.ones(6, bool))
        est, found, used = tracker.update(cands.points)
        for leg in range(8):
            if leg == hidden:
                assert not found[leg]
                # constant-velocity prediction (its velocity comes from noisy positions)
                assert np.linalg.norm(est[leg] - tips[leg]) < 2.0
            else:
                assert found[leg], (f, leg)
                assert np.linalg.norm(est[leg] - tips[leg]) < 0.75
        # the pedipalp candidate was never given to a leg
        far = np.linalg.norm(cands.points - palp, axis=1) < 1.0
        assert not used[far].any()


def _rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_tracker_finds_a_leg_again_after_an_occlusion_in_its_own_sector(rig):
    """The body turns and walks while leg 2 is hidden for 15 frames; the leg re-appears 20 mm
    from where it was last seen (twice the motion gate) and is taken back at once, while an
    abdomen-like candidate behind the body and a pedipalp-like one near the roots never are."""
    arrays = RigArrays.from_rig(rig)
    rng = np.random.default_rng(7)
    ang = np.radians([40, 75, 105, 140, -40, -75, -105, -140])
    roots0 = np.stack([8 * np.cos(ang), 8 * np.sin(ang), np.full(8, 10.0)], 1)
    tips0 = np.stack([45 * np.cos(ang), 45 * np.sin(ang), np.zeros(8)], 1)
    reach = np.full(8, 55.0)
    tracker = TipTracker(tips0, max_motion_mm=10.0, roots=roots0, reach=reach)
    plain = TipTracker(tips0, max_motion_mm=10.0)  # no roots: no re-acquisition
    hidden, first_back = 2, 21
    for f in range(1, 30):
        rot, shift = _rot_z(np.radians(1.2 * f)), np.array([3.0 * f, 1.0 * f, 0.0])
        roots = roots0 @ rot.T + shift
        tips = tips0 @ rot.T + shift
        # the hidden leg stepped while unseen: it comes back 12 degrees further round
        tips[hidden] = (tips0[hidden] @ _rot_z(np.radians(12)).T) @ rot.T + shift
        abdomen = np.array([-30.0, 0.0, 8.0]) @ rot.T + shift
        palp = np.array([14.0, 3.0, 6.0]) @ rot.T + shift
        shown = tips if f >= first_back or f < 6 else np.delete(tips, hidden, axis=0)
        if 6 <= f < first_back:
            tips[hidden] = np.nan
        eps = _views(arrays, np.concatenate([shown, [abdomen, palp]]), rng)
        cands = tip_candidates(arrays, eps, np.ones(6, bool))
        est, found, used = tracker.update(cands.points, roots)
        _, found_plain, _ = plain.update(cands.points)
        for leg in range(8):
            if 6 <= f < first_back and leg == hidden:
                assert not found[leg]
            else:
                assert found[leg], (f, leg)
                assert np.linalg.norm(est[leg] - tips[leg]) < 0.75, (f, leg)
        for spurious in (abdomen, palp):
            assert not used[np.linalg.norm(cands.points - spurious, axis=1) < 1.0].any(), f
        if f >= first_back:
            assert not found_plain[hidden]  # the jump is beyond the motion gate


def test_tracker_with_roots_needs_the_reach():
    with pytest.raises(ValueError, match="reach"):
        TipTracker(np.zeros((8, 3)), roots=np.random.default_rng(0).normal(size=(8, 3)))
