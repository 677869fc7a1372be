"""The front end on a synthetic session, against its truth: tips, roots, endpoints, bad views."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial import cKDTree

from jaxpose.errors import JaxposeError
from jaxpose.geometry.numpy_twin import RigArrays
from jaxpose.io.init_file import read_init
from jaxpose.io.rigfile import read_rig
from jaxpose.io.session import load_session
from jaxpose.synth.drawn_spider import add_hairs, boundary_noise
from jaxpose.vision.config import FrontendConfig, frontend_config, silhouette_config
from jaxpose.vision.frames import FrameReader
from jaxpose.vision.frontend import FrontEnd
from jaxpose.vision.skeleton import dce_skeleton, raw_skeleton, skeleton_graph_points


@pytest.fixture(scope="module")
def run(synth_session):
    """Every frame of the shared synthetic session through the front end (true rig)."""
    session = load_session(synth_session)
    rig, _ = read_rig(session.truth_dir / "calibration.toml")
    clicks = read_init(session.init_toml, session)
    truth = dict(np.load(session.truth_dir / "joints.npz"))
    front = FrontEnd(session, rig, FrontendConfig(), clicks)
    with FrameReader(session) as reader:
        frames = [reader[i] for i in range(len(reader))]
    obs = [front.process(i, images) for i, images in enumerate(frames)]
    front.close()
    return session, rig, clicks, truth, frames, obs


@pytest.mark.slow
def test_tips_are_within_a_millimetre_of_the_truth(run):
    _, _, _, truth, _, obs = run
    err = np.stack([np.linalg.norm(o.tips - truth["joints"][o.frame, :, -1], axis=1) for o in obs])
    found = np.stack([o.tip_found for o in obs])
    print(
        f"\n3D tips: {np.mean(err < 1.0):.1%} within 1 mm, median {np.median(err):.3f} mm, "
        f"found {found.mean():.1%}"
    )
    assert np.mean(err < 1.0) >= 0.95


def _other_extremities(truth, rig, frame, cam):
    """Projected pedipalp tips and abdomen end (both pitch signs): real ends that are no tips."""
    palps = truth["pedipalps"][frame, :, -1]
    rot, pos = truth["body_rotation"][frame], truth["body_position"][frame]
    p = np.deg2rad(8.0)
    ends = np.array([[-15.0 - 14.0 * np.cos(p), 0.0, 1.5 + s * 14.0 * np.sin(p)] for s in (1, -1)])
    return rig.project(cam, np.concatenate([palps, ends @ rot.T + pos]))


def _classify(ends, tips, extra, radius=3.0, extra_radius=12.0):
    """(tips found, spurious endpoints: neither a tip nor a pedipalp or the abdomen end)."""
    if len(ends) == 0 or len(tips) == 0:
        return 0, 0
    found = int((cKDTree(ends).query(tips)[0] <= radius).sum())
    not_tip = cKDTree(tips).query(ends)[0] > radius
    body = cKDTree(extra).query(ends)[0] <= extra_radius
    return found, int((not_tip & ~body).sum())


def _endpoint_stats(truth, rig, obs, endpoints_of):
    hit = seen = spurious = views = 0
    for o in obs:
        for c in range(o.view_ok.size):
            vis = truth["visible"][c, o.frame, :, -1]
            tips = truth["joints_2d"][c, o.frame, :, -1][vis]
            if not o.view_ok[c] or len(tips) == 0:
                continue
            f, s = _classify(endpoints_of(o, c), tips, _other_extremities(truth, rig, o.frame, c))
            hit, seen, spurious, views = hit + f, seen + len(tips), spurious + s, views + 1
    return hit / seen, spurious / views


def _dce_and_raw_stats(truth, rig, obs):
    """_endpoint_stats of the front end's pruned endpoints and of raw skeletons of its masks."""
    dce = _endpoint_stats(truth, rig, obs, lambda o, c: o.endpoints_2d[c])
    raw = _endpoint_stats(
        truth,
        rig,
        obs,
        lambda o, c: skeleton_graph_points(raw_skeleton(o.silhouettes[c]))[0].astype(float),
    )
    return dce, raw


@pytest.mark.slow
def test_pruned_endpoints_find_the_visible_tips(run):
    _, rig, _, truth, _, obs = run
    arrays = RigArrays.from_rig(rig)
    (found, spurious), (raw_found, raw_spurious) = _dce_and_raw_stats(truth, arrays, obs)
    print(
        f"\n2D: DCE {found:.1%} of visible tips within 3 px, {spurious:.2f} spurious endpoints"
        f"/view; raw skeletonize {raw_found:.1%}, {raw_spurious:.2f}"
    )
    assert found >= 0.9
    assert spurious <= 1.25


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["boundary", "hairs"])
def test_pruning_keeps_the_tips_of_noisy_silhouettes(run, kind):
    _, rig, _, truth, _, obs = run
    arrays = RigArrays.from_rig(rig)
    noisy = {}

    def noise(o, c):
        key = (o.frame, c)
        if key not in noisy:
            m = o.silhouettes[c]
            s = 7 * o.frame + c
            noisy[key] = (
                boundary_noise(m, 1.0, s) if kind == "boundary" else add_hairs(m, 300, seed=s)
            )
        return noisy[key]

    sample = obs[::4]
    found, spurious = _endpoint_stats(
        truth,
        arrays,
        sample,
        lambda o, c: dce_skeleton(noise(o, c), 32, vertex_open_px=1).endpoints,
    )
    raw_found, raw_spurious = _endpoint_stats(
        truth,
        arrays,
        sample,
        lambda o, c: skeleton_graph_points(raw_skeleton(noise(o, c)))[0].astype(float),
    )
    print(
        f"\n{kind} noise on the masks: DCE {found:.1%} tips, {spurious:.2f} spurious/view; "
        f"raw {raw_found:.1%}, {raw_spurious:.2f}"
    )
    # measured 84-88%: tips ~4 px wide break under +-1 px patches, hairs crowd them
    assert found >= 0.8
    assert raw_spurious >= 5 * max(spurious, 1.0)


@pytest.mark.slow
def test_roots_follow_the_body(run):
    _, _, _, truth, _, obs = run
    roots = np.stack([o.roots for o in obs])
    true = truth["joints"][: len(obs), :, 0]
    # the absolute error is set by the hand clicks of frame 0 (two views see the roots), and
    # that wrong offset is carried with the body: what the tracking adds is the change of the
    # error in the body frame
    rot = truth["body_rotation"][: len(obs)]
    body_err = np.einsum("fji,flj->fli", rot, roots - true)
    drift = np.linalg.norm(body_err - body_err[:1], axis=-1)
    absolute = np.linalg.norm(roots - true, axis=-1)
    print(
        f"\nroots: tracking drift median {np.median(drift):.3f} max {drift.max():.3f} mm; "
        f"absolute median {np.median(absolute):.3f} max {absolute.max():.3f} mm (init clicks)"
    )
    assert np.median(drift) < 0.3 and drift.max() < 0.5


@pytest.mark.slow
def test_observation_arrays_follow_the_contract(run):
    session, rig, _, _, _, obs = run
    o = obs[0]
    n_cams, n_legs = session.n_cams, len(session.animal.legs)
    H = max(s[1] for s in rig.sizes)
    W = max(s[0] for s in rig.sizes)
    assert o.skeleton_dt.shape == (n_cams, H, W) and o.skeleton_dt.dtype == np.float32
    assert o.silhouette_dt.shape == (n_cams, H, W) and o.silhouette_dt.dtype == np.float32
    assert o.skeleton_nearest is None  # only with [frontend] nearest_map = true
    assert o.view_ok.shape == (n_cams,) and o.view_ok.all()
    assert o.tips.shape == (n_legs, 3) and o.roots.shape == (n_legs, 3)
    assert o.reference.shape == (session.animal.reference_points, 3)
    for c in range(n_cams):
        # zero distance exactly on the skeleton
        assert (o.skeleton_dt[c] == 0).any()
        assert (o.silhouette_dt[c][o.silhouettes[c] > 0] == 0).all()


@pytest.mark.slow
def test_the_nearest_map_points_at_skeleton_pixels_when_asked_for(run):
    session, rig, clicks, _, frames, obs = run
    front = FrontEnd(session, rig, FrontendConfig(nearest_map=True), clicks)
    o = front.process(0, frames[0])
    front.close()
    n_cams, H, W = o.skeleton_dt.shape
    assert o.skeleton_nearest.shape == (n_cams, H, W, 2) and o.skeleton_nearest.dtype == np.int16
    # the same observations otherwise (OpenCV's threaded transform differs in the last bits)
    np.testing.assert_allclose(o.skeleton_dt, obs[0].skeleton_dt, atol=1e-3)
    np.testing.assert_allclose(o.tips, obs[0].tips, atol=1e-9)
    for c in range(n_cams):
        on = o.skeleton_dt[c] == 0
        near = o.skeleton_nearest[c]
        assert on[near[..., 1], near[..., 0]].all()


@pytest.mark.slow
def test_bad_views_degrade_the_frame_and_never_crash(run):
    session, rig, clicks, truth, frames, _ = run
    front = FrontEnd(session, rig, FrontendConfig(workers=2), clicks)
    frames = frames[:8]
    n = len(frames)
    errors = []
    for i, images in enumerate(frames):
        images = list(images)
        if 2 <= i < 5:
            images[3] = np.zeros_like(images[3])  # a black view
        if 4 <= i < 7:
            images[5] = None  # a missing view
        if i >= n - 2:
            # the animal partly out of a view: shift the image content
            shifted = np.roll(images[2], 250, axis=1)
            shifted[:, :250] = images[2][:, :1]
            images[2] = shifted
        o = front.process(i, images)
        if 2 <= i < 5:
            assert not o.view_ok[3] and any("cam3" in f and "black" in f for f in o.flags)
        if 4 <= i < 7:
            assert not o.view_ok[5] and any("cam5" in f for f in o.flags)
        if i >= n - 2:
            assert any("cam2" in f and "border" in f for f in o.flags)
        errors.append(np.linalg.norm(o.tips - truth["joints"][i, :, -1], axis=1))
    errors = np.stack(errors)
    print(f"\nwith bad views: {np.mean(errors < 1.0):.1%} of tips within 1 mm")
    assert np.mean(errors < 1.5) >= 0.9
    # a root view gone: the roots are kept and flagged
    images = list(frames[-1])
    images[0] = None
    o = front.process(n, images)
    assert any("roots kept" in f for f in o.flags)
    front.close()


def _through_npz(state):
    """The state as the tracking loop stores it: flat arrays, through an npz file and back."""
    import io

    from jaxpose.vision.frontend import FrontEndState

    buffer = io.BytesIO()
    np.savez_compressed(buffer, **state.to_arrays())
    buffer.seek(0)
    with np.load(buffer, allow_pickle=False) as z:
        return FrontEndState.from_arrays({k: z[k] for k in z.files})


@pytest.mark.slow
def test_frames_after_a_saved_state_equal_one_pass(run, split=4, until=9):
    """Frames split into two runs at ``split`` (the second a fresh front end made from the
    first's saved state) give exactly the one-pass observations; the state itself survives."""
    session, rig, clicks, _, frames, obs = run
    first = FrontEnd(session, rig, FrontendConfig(), clicks)
    for t in range(split):
        first.process(t, frames[t])
    state = first.state()
    first.close()
    restored = _through_npz(state)
    assert restored.last_frame == split - 1
    again = restored.to_arrays()
    for key, value in state.to_arrays().items():
        np.testing.assert_array_equal(again[key], value, err_msg=key)
    second = FrontEnd.from_state(restored, session, rig, FrontendConfig(), clicks)
    for t in range(split, until):
        o = second.process(t, frames[t])
        ref = obs[t]
        assert o.flags == ref.flags
        for key in ("tips", "tip_found", "tip_reacquired", "roots", "reference", "roots_2d"):
            np.testing.assert_array_equal(getattr(o, key), getattr(ref, key), err_msg=key)
        np.testing.assert_array_equal(o.skeleton_dt, ref.skeleton_dt)
    second.close()


def test_state_round_trip_keeps_missing_marks_and_backgrounds():
    from jaxpose.vision.frontend import FrontEndState
    from jaxpose.vision.roots import MarkTrackerState
    from jaxpose.vision.tips import TipTrackerState

    rng = np.random.default_rng(0)
    marks = MarkTrackerState(
        rng.normal(size=(2, 2)),
        rng.normal(size=(2, 12, 12)).astype(np.float32),
        rng.normal(size=(2, 12, 12)).astype(np.float32),
        rng.normal(size=(2, 2)),
        rng.normal(size=(2, 2)),
        rng.uniform(size=2),
    )
    tips = TipTrackerState(rng.normal(size=(8, 3)), rng.normal(size=(8, 3)), np.arange(8))
    background = rng.integers(0, 255, (5, 7, 3), dtype=np.uint8)
    state = FrontEndState(
        4, 5, rng.normal(size=(8, 3)), rng.normal(size=(2, 3)), rng.normal(size=(2, 8, 2)),
        rng.normal(size=(2, 2, 2)), tips, (None, marks), (background, None, background[:3]),
    )  # fmt: skip
    back = _through_npz(state)
    assert back.marks[0] is None and back.backgrounds[1] is None
    np.testing.assert_array_equal(back.marks[1].first, marks.first)
    assert back.marks[1].first.dtype == np.float32
    np.testing.assert_array_equal(back.backgrounds[2], background[:3])
    np.testing.assert_array_equal(back.tips.missed, np.arange(8))
    np.testing.assert_array_equal(back.tips.body_rotation, np.eye(3))
    assert _through_npz(dataclasses.replace(state, backgrounds=None)).backgrounds is None


def test_config_tables_reject_unknown_keys():
    assert silhouette_config({"method": "threshold", "threshold": 70}).threshold == 70.0
    with pytest.raises(JaxposeError, match="chroma_ration"):
        silhouette_config({"chroma_ration": 0.4})
    with pytest.raises(JaxposeError, match="method"):
        silhouette_config({"method": "magic"})
    with pytest.raises(JaxposeError, match="smooth_px"):
        silhouette_config({"smooth_px": -1.0})
    assert frontend_config({"dce_vertices": 20}).dce_vertices == 20
    with pytest.raises(JaxposeError, match="dce_vertex"):
        frontend_config({"dce_vertex": 20})
    with pytest.raises(JaxposeError, match="min_views"):
        frontend_config({"min_views": 1})


@pytest.fixture(scope="module", params=["rough", "smooth", "hairs"])
def noisy_run(request, tmp_path_factory):
    """A 6-frame session rendered with the generator's outline noise, through the front end."""
    from jaxpose.synth.writer import write_synthetic_session

    noise = {
        "rough": {"boundary_px": 1.0},  # neighbouring pixels move nearly independently
        "smooth": {"boundary_px": 1.0, "boundary_scale_px": 3.0},
        "hairs": {"hairs": 300},
    }[request.param]
    root = write_synthetic_session(
        tmp_path_factory.mktemp(f"noisy_{request.param}") / "session",
        frames=6,
        seed=0,
        overrides={"board": {"instants": 2}, "noise": noise},
    )
    session = load_session(root)
    rig, _ = read_rig(session.truth_dir / "calibration.toml")
    truth = dict(np.load(session.truth_dir / "joints.npz"))
    front = FrontEnd(session, rig, FrontendConfig(), read_init(session.init_toml, session))
    with FrameReader(session) as reader:
        obs = [front.process(i, reader[i]) for i in range(len(reader))]
    front.close()
    return request.param, RigArrays.from_rig(rig), truth, obs


@pytest.mark.slow
def test_generator_outline_noise_keeps_the_tips(noisy_run):
    """The generator's switches (rough, smooth 1 px outline jitter; 300 hairs), whole front end."""
    kind, arrays, truth, obs = noisy_run
    (found, spurious), (raw_found, raw_spurious) = _dce_and_raw_stats(truth, arrays, obs)
    print(
        f"\ngenerator {kind}: DCE {found:.1%} tips, {spurious:.2f} spurious/view; "
        f"raw {raw_found:.1%}, {raw_spurious:.2f}"
    )
    assert found >= 0.9
    if kind == "hairs":
        # the majority vote takes the 1-px hairs off; the 2-px ones stay as raw spurs
        assert raw_spurious >= 5 * max(spurious, 1.0)
    elif kind == "rough":
        # the vote heals the tears, the ragged outline still spurs the raw skeleton
        assert raw_spurious >= 2 * max(spurious, 1.0)
    else:
        # a smooth 1 px wobble after the cleanup spurs the raw skeleton only a little
        assert spurious <= raw_spurious
