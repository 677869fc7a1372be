"""FrameFitter compiles once per shape: a second fitter of the same shapes and settings
reuses the first one's compiled code, and sequences of other lengths share one bucketed loop."""

from __future__ import annotations

import contextlib

import jax
import jax.monitoring
import numpy as np
from toy_scene import toy_keypoints, toy_model, toy_rig, toy_walk

from jaxpose.fit import FitConfig, FrameFitter, make_frame_data
from jaxpose.fit.buckets import frame_bucket

TRACE_EVENT = "/jax/core/compile/jaxpr_trace_duration"


@contextlib.contextmanager
def count_traces():
    """The number of jit traces inside the block (jax's own trace event: one per function
    traced, whichever wrapper traced it)."""
    seen: list[str] = []

    def listener(event, _duration, **_kwargs):
        if event == TRACE_EVENT:
            seen.append(event)

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        yield seen
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)


def keypoint_fitter():
    terms = {"skeleton": 0.0, "silhouette": 0.0, "tip": 0.0, "root": 0.0, "keypoints": 1.0}
    config = FitConfig(methods=("joint",), terms=terms, compilation_cache_dir="")
    return FrameFitter(toy_model(), toy_rig(), config)


def frames(n_frames: int):
    """A keypoint-only sequence as host arrays (nothing compiled to build it)."""
    joints = toy_walk(n_frames)
    uv = toy_keypoints(joints, noise_px=0.3, seed=n_frames)
    blank = np.zeros((2, 2, 2))
    start = joints[0] + 0.05
    per_frame = [
        make_frame_data(start, skeleton_dt=blank, keypoints_2d=uv[t]) for t in range(n_frames)
    ]
    return jax.tree.map(lambda *x: np.stack([np.asarray(v) for v in x]), *per_frame), joints


def test_frame_bucket_is_a_short_ladder():
    """Every length maps to a bucket that holds it, wastes at most half of it, and the
    tracking loop's default chunk, shorter sessions and chunk remainders share one."""
    sizes = [frame_bucket(n) for n in range(1, 3000)]
    assert all(s >= n for n, s in enumerate(sizes, start=1))
    assert all(s <= max(25, 1.5 * n) for n, s in enumerate(sizes, start=1))
    assert {frame_bucket(n) for n in (1, 15, 20, 24, 25)} == {25}
    assert len(set(sizes)) <= 2 * np.log2(3000 / 25) + 2


def test_a_second_fitter_and_other_lengths_do_not_retrace():
    """Two FrameFitters of the same shapes and config share the compiled per-frame fit and
    tracking loop; tracks of 15, 20 and 25 frames run the one bucketed loop; the bucketed
    poses equal the unpadded loop's (1e-12)."""
    batch15, joints = frames(15)
    batch20, _ = frames(20)
    batch25, _ = frames(25)
    one = jax.tree.map(lambda x: x[3], batch20)
    first, second = keypoint_fitter(), keypoint_fitter()
    with count_traces() as compiled:  # the counter sees a trace where there is one
        plain = first.track(batch15, follow_roots=True, bucket=False)
    assert len(compiled) >= 1
    padded = first.track(batch15, follow_roots=True)
    fit_first = first.fit(one)
    with count_traces() as traces:
        fit_second = second.fit(one)
        res20 = second.track(batch20, follow_roots=True)
        res25 = second.track(batch25, follow_roots=True)
        first.track(batch20, follow_roots=True)
    assert traces == [], f"{len(traces)} retraces"
    # what the bucketed loop returns: the unpadded loop's poses, covariances and status
    for got, want in [
        (padded.joints, plain.joints),
        (padded.joints_cov, plain.joints_cov),
        (padded.cost, plain.cost),
    ]:
        assert np.shape(got) == np.shape(want)
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(np.asarray(padded.status), np.asarray(plain.status))
    np.testing.assert_array_equal(np.asarray(padded.steps), np.asarray(plain.steps))
    assert res20.joints.shape[0] == 20 and res25.joints.shape[0] == 25
    np.testing.assert_allclose(np.asarray(fit_second.joints), np.asarray(fit_first.joints), atol=0)
    # and the loop tracks the truth
    err = np.linalg.norm(np.asarray(res20.joints) - toy_walk(20), axis=-1).mean()
    held = np.linalg.norm(toy_walk(20)[:1] - toy_walk(20), axis=-1).mean()
    assert err < 0.2 and err < 0.1 * held, (err, held)
    assert np.abs(np.asarray(plain.joints) - joints).max() > 0  # noise: a real fit
