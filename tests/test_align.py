"""Similarity alignment: Umeyama against scipy, rig errors after a known change of frame."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial.transform import Rotation

from jaxpose.geometry.align import align_rig, rig_centres, umeyama
from jaxpose.geometry.camera import make_camera
from jaxpose.geometry.rotation import kabsch
from jaxpose.synth.board_corners import ring_rig


def _moved(rig, scale, rot, t):
    """The same physical rig described in the frame X' = s R X + t."""
    r_cam = Rotation.from_rotvec(np.array(rig.rvec)).as_matrix()
    r_new = r_cam @ rot.T
    centres = scale * rig_centres(rig) @ rot.T + t
    tvec = -np.einsum("cij,cj->ci", r_new, centres)
    return make_camera(
        Rotation.from_matrix(r_new).as_rotvec(),
        tvec,
        rig.focal,
        rig.center,
        rig.dist,
        rig.names,
        rig.sizes,
    )


def test_umeyama_recovers_similarity():
    rng = np.random.default_rng(0)
    src = rng.normal(0, 100, (20, 3))
    rot = Rotation.random(random_state=1).as_matrix()
    dst = 1.7 * src @ rot.T + np.array([10.0, -5.0, 3.0])
    sim = umeyama(src, dst)
    assert abs(sim.scale - 1.7) < 1e-12
    np.testing.assert_allclose(sim.rotation, rot, atol=1e-12)
    np.testing.assert_allclose(sim.apply(src), dst, atol=1e-9)


def test_umeyama_rigid_matches_scipy():
    rng = np.random.default_rng(2)
    src = rng.normal(0, 50, (30, 3))
    rot = Rotation.random(random_state=3).as_matrix()
    dst = src @ rot.T + rng.normal(0, 1.0, src.shape)
    sim = umeyama(src, dst, with_scale=False)
    ref, _ = Rotation.align_vectors(dst - dst.mean(0), src - src.mean(0))
    np.testing.assert_allclose(sim.rotation, ref.as_matrix(), atol=1e-9)
    assert sim.scale == 1.0


def test_align_rig_removes_a_change_of_frame():
    rig = ring_rig(6, seed=4)
    rot = Rotation.from_rotvec([0.3, -1.2, 0.5]).as_matrix()
    other = _moved(rig, 0.5, rot, np.array([100.0, 20.0, -40.0]))
    a = align_rig(other, rig)
    assert abs(a.similarity.scale - 2.0) < 1e-9
    assert a.centre_errors_mm.max() < 1e-9
    assert a.rotation_errors_deg.max() < 1e-6
    assert np.abs(a.focal_errors_pct).max() == 0.0


def test_align_rig_measures_errors():
    rig = ring_rig(6, seed=4)
    rot = Rotation.from_rotvec([0.1, 0.2, 0.3]).as_matrix()
    other = _moved(rig, 1.0, rot, np.array([5.0, 0.0, 0.0]))
    focal = np.array(other.focal)
    focal[2] *= 1.01
    center = np.array(other.center)
    center[3] += [3.0, 4.0]
    tvec = np.array(other.tvec)
    tvec[1] += [0.0, 0.0, 2.0]  # camera 1 moves 2 mm along its axis
    other = make_camera(other.rvec, tvec, focal, center, other.dist, other.names, other.sizes)
    a = align_rig(other, rig)
    np.testing.assert_allclose(a.focal_errors_pct[2], [1.0, 1.0], rtol=1e-9)
    assert abs(a.principal_point_errors_px[3] - 5.0) < 1e-9
    assert 1.0 < a.centre_errors_mm[1] < 2.0  # the fit spreads part of the 2 mm over the others
    assert np.argmax(a.centre_errors_mm) == 1


def test_align_two_cameras_uses_orientations():
    rig = ring_rig(6, seed=5)
    two = make_camera(
        rig.rvec[:2],
        rig.tvec[:2],
        rig.focal[:2],
        rig.center[:2],
        rig.dist[:2],
        rig.names[:2],
        rig.sizes[:2],
    )
    rot = Rotation.from_rotvec([0.0, 0.0, 2.0]).as_matrix()
    a = align_rig(_moved(two, 1.0, rot, np.zeros(3)), two)
    assert a.centre_errors_mm.max() < 1e-9
    assert a.rotation_errors_deg.max() < 1e-6


def test_kabsch_matches_scipy_and_never_reflects():
    rng = np.random.default_rng(4)
    src = rng.normal(size=(8, 3))
    rot = Rotation.random(random_state=5)
    dst = rot.apply(src) + rng.normal(0, 0.01, (8, 3)) + [3.0, -1.0, 2.0]
    ours = np.asarray(jax.jit(kabsch)(jnp.asarray(src), jnp.asarray(dst)))
    ref, _ = Rotation.align_vectors(dst - dst.mean(0), src - src.mean(0))
    np.testing.assert_allclose(ours, ref.as_matrix(), atol=1e-10)
    # a mirror image is matched by the best rotation, not by a reflection
    mirrored = src * [1.0, 1.0, -1.0]
    assert np.linalg.det(np.asarray(kabsch(jnp.asarray(src), jnp.asarray(mirrored)))) > 0
