"""The animal model from init clicks, and the per-frame FrameFitter end to end."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from test_fit_scene import LEGS, frame, rest_model, start_from, world

from jaxpose.errors import JaxposeError
from jaxpose.fit import FitConfig, FrameFitter, load_model, make_frame_data, model_from_clicks
from jaxpose.fit.model import model_from_joints
from jaxpose.geometry import project_rig
from jaxpose.io.init_file import InitClicks, write_init
from jaxpose.io.session import parse_session


def clicks_of(rig, joints, reference):
    uv = np.array(project_rig(rig, jnp.asarray(joints)))
    ref = np.array(project_rig(rig, jnp.asarray(reference)))
    uv[0, 2, 1] = np.nan  # some joints unseen in some views
    uv[3, 5, :3] = np.nan
    return InitClicks(0, uv, ref)


def test_model_lengths_from_clicks():
    rig, motion = world()
    truth = motion.joints[0]
    model = model_from_clicks(clicks_of(rig, truth, motion.reference[0]), rig, LEGS)
    true_lengths = np.linalg.norm(np.diff(truth, axis=1), axis=-1)
    np.testing.assert_allclose(np.asarray(model.lengths), true_lengths, atol=1e-6)
    np.testing.assert_allclose(np.asarray(model.rest_joints), truth, atol=1e-6)
    assert model.legs == LEGS and model.n_joints == 5


def test_model_from_session_init_file(tmp_path):
    rig, motion = world()
    session = parse_session(
        {"recording": {"cameras": list(rig.names)}, "animal": {"legs": list(LEGS)}}, tmp_path
    )
    write_init(session.init_toml, clicks_of(rig, motion.joints[0], motion.reference[0]), session)
    model = load_model(session, rig)
    assert model.lengths.shape == (8, 4)
    with pytest.raises(JaxposeError, match="init.toml"):
        load_model(session, rig, init_path=tmp_path / "missing" / "init.toml")


def test_untriangulable_joint_is_an_error():
    rig, motion = world()
    clicks = clicks_of(rig, motion.joints[0], motion.reference[0])
    clicks.joints_2d[1:, 6, 3] = np.nan  # only one view left
    with pytest.raises(JaxposeError, match="R3 joint 3"):
        model_from_clicks(clicks, rig, LEGS)


@pytest.fixture(scope="module")
def fitted():
    rig, truth, _, _ = frame(3)
    rng = np.random.default_rng(7)
    # the previous pose: right root and tip, knees 1 mm off (FABRIK keeps such knees)
    prev = truth + rng.normal(0, 1.0, truth.shape) * np.array([0, 1, 1, 1, 0])[None, :, None]
    data = start_from(prev)
    fitter = FrameFitter(rest_model(), rig, FitConfig(compilation_cache_dir="", max_steps=10))
    return fitter, data, truth, fitter.fit(data)


@pytest.mark.slow
def test_paper_and_joint_move_toward_the_truth(fitted):
    _, _, truth, result = fitted
    err = {
        m: np.linalg.norm(np.asarray(j) - truth, axis=-1).mean()
        for m, j in result.by_method.items()
    }
    assert set(err) == {"fabrik", "paper", "joint"}
    assert err["paper"] < 0.6 * err["fabrik"], err
    assert err["joint"] < 0.1, err
    np.testing.assert_allclose(np.asarray(result.joints), np.asarray(result.by_method["joint"]))
    # the paper keeps the model's link lengths exactly
    lengths = np.linalg.norm(np.diff(np.asarray(result.by_method["paper"]), axis=1), axis=-1)
    np.testing.assert_allclose(lengths, np.asarray(fitted[0].model.lengths), atol=1e-9)
    assert result.status.shape == (8,) and result.status.dtype == jnp.int32


@pytest.mark.slow
def test_joint_covariances_are_proper(fitted):
    """Each joint's covariance from the joint solve: symmetric, positive definite, and the
    anchored root surer than the knees that only the images place."""
    _, _, _, result = fitted
    cov = np.asarray(result.joints_cov)
    assert cov.shape == (8, 5, 3, 3)
    np.testing.assert_allclose(cov, np.swapaxes(cov, -1, -2), atol=1e-12)
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    trace = np.trace(cov, axis1=-2, axis2=-1)
    assert np.all(trace[:, 0] < trace[:, 2])


def test_track_in_one_compiled_loop_equals_frame_by_frame():
    """2D keypoints only (no images): the scanned sequence gives the Python loop's poses."""
    import jax

    rig, motion = world()
    joints = motion.joints[:4]
    uv = np.asarray(project_rig(rig, jnp.asarray(joints)))  # cams, frames, legs, J, 2
    uv = uv + np.random.default_rng(2).normal(0, 0.5, uv.shape)
    uv[:, :, 3, 2] = np.nan  # one joint unseen in every view
    model = model_from_joints(joints[0], LEGS)
    terms = {"skeleton": 0.0, "silhouette": 0.0, "tip": 0.0, "root": 0.0, "keypoints": 1.0}
    config = FitConfig(methods=("joint",), terms=terms, compilation_cache_dir="")
    fitter = FrameFitter(model, rig, config)
    blank = np.zeros((rig.n_cams, 2, 2))
    start = joints[0] + 0.5
    frames = [make_frame_data(start, skeleton_dt=blank, keypoints_2d=uv[:, f]) for f in range(4)]
    batch = jax.tree.map(lambda *x: jnp.stack(x), *frames)
    tracked = fitter.track(batch, follow_roots=True)
    scanned = np.asarray(tracked.joints)
    prev, looped, covs = start, [], []
    for f in range(4):
        data = make_frame_data(prev, skeleton_dt=blank, roots=prev[:, 0], keypoints_2d=uv[:, f])
        res = fitter.fit(data)
        prev = np.asarray(res.joints)
        looped.append(prev)
        covs.append(np.asarray(res.joints_cov))
    np.testing.assert_allclose(scanned, np.stack(looped), atol=1e-9)
    # the loop's covariances, computed for all frames after it, are the frame-by-frame ones
    cov = np.asarray(tracked.joints_cov)
    assert np.all(np.isfinite(cov)) and np.all(np.trace(cov, axis1=-2, axis2=-1) > 0)
    np.testing.assert_allclose(cov, np.stack(covs), rtol=1e-6, atol=1e-12)
    assert np.linalg.norm(scanned - joints, axis=-1).mean() < 0.5  # and it tracks the truth


@pytest.mark.slow
def test_previous_pose_covariance_is_inherited_and_grows_where_the_leg_is_hidden():
    """With the previous pose's covariance, the joint solve's covariance adds M Σ Mᵀ, M the
    solution's sensitivity to the previous pose (through the smoothness prior, and a predicted
    tip that moves with the previous tip): against central differences of re-solved frames.
    A leg no view sees follows its previous pose: its uncertainty grows; a leg the views hold
    barely inherits."""
    rig, motion = world()
    truth = motion.joints[1]
    uv = np.array(project_rig(rig, jnp.asarray(truth)))  # cams, legs, J, 2
    hidden = 5
    uv[:, hidden] = np.nan  # this leg is seen by no camera
    model = model_from_joints(motion.joints[0], LEGS)
    terms = {"skeleton": 0.0, "silhouette": 0.0, "keypoints": 1.0}
    config = FitConfig(
        methods=("joint",), terms=terms, compilation_cache_dir="", rtol=1e-13, max_steps=200
    )
    fitter = FrameFitter(model, rig, config)
    blank = np.zeros((rig.n_cams, 2, 2))
    prev = motion.joints[0]
    predicted = np.zeros(len(LEGS))
    predicted[hidden] = 1.0
    sigma = np.broadcast_to(0.04 * np.eye(3), (*prev.shape, 3)).copy()

    def fit(prev_pose, cov=None, pred=predicted):
        tips = truth[:, -1].copy()
        tips[pred > 0] = prev_pose[pred > 0, -1]  # predicted: where the last frame left it
        data = make_frame_data(
            prev_pose,
            skeleton_dt=blank,
            tips=tips,
            tip_weight=np.where(pred > 0, 0.2, 1.0),
            roots=truth[:, 0],
            keypoints_2d=uv,
            prev_cov=cov,
            tip_predicted=pred,
        )
        return fitter.fit(data)

    with_prev = fit(prev, sigma)
    alone = fit(prev, None)
    np.testing.assert_allclose(np.asarray(with_prev.joints), np.asarray(alone.joints))
    added = np.asarray(with_prev.joints_cov) - np.asarray(alone.joints_cov)
    # the reference: d(solution)/d(previous pose) of the hidden leg by central differences
    eps = 1e-4
    cols = []
    for k in range(prev[hidden].size):
        step = np.zeros(prev.shape)
        step[hidden].flat[k] = eps
        up = np.asarray(fit(prev + step).joints)[hidden]
        down = np.asarray(fit(prev - step).joints)[hidden]
        cols.append(((up - down) / (2 * eps)).ravel())
    m = np.stack(cols, axis=1)
    ref = m @ np.kron(np.eye(prev.shape[1]), 0.04 * np.eye(3)) @ m.T
    blocks = np.stack([ref[3 * j : 3 * j + 3, 3 * j : 3 * j + 3] for j in range(prev.shape[1])])
    # (Gauss–Newton leaves out the residuals' curvature: 2% here)
    np.testing.assert_allclose(added[hidden], blocks, rtol=0.05, atol=5e-4)
    assert np.abs(added[hidden]).max() > 0.03
    # the hidden leg's tip, which only its last place holds, is at least as unsure as before
    trace = np.trace(np.asarray(with_prev.joints_cov), axis1=-2, axis2=-1)
    assert trace[hidden, -1] >= 0.9 * np.trace(sigma[hidden, -1])
    # a leg the views hold inherits little of it
    seen = [i for i in range(len(LEGS)) if i != hidden]
    share = np.trace(added[seen], axis1=-2, axis2=-1) / np.trace(sigma[seen], axis1=-2, axis2=-1)
    assert share.max() < 0.1, share
    # a leg the views see but whose tip was not found: its image evidence does not count in
    # its covariance (it may lie on another part's skeleton), only its priors and last pose
    also = predicted.copy()
    also[2] = 1.0
    doubted = np.trace(np.asarray(fit(prev, sigma, also).joints_cov), axis1=-2, axis2=-1)
    assert np.all(doubted[2, 1:] > 3 * trace[2, 1:]), (doubted[2], trace[2])
    np.testing.assert_allclose(doubted[seen[3:]], trace[seen[3:]], rtol=1e-6)
