"""The front end split in two: views computed anywhere (other processes, in chunks), then
associated in frame order, equal the one-process ``FrontEnd.process`` exactly."""

from __future__ import annotations

import dataclasses
import io
import multiprocessing
import pickle
import shutil
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from jaxpose.errors import JaxposeError
from jaxpose.io.init_file import read_init
from jaxpose.io.rigfile import read_rig
from jaxpose.io.session import load_session
from jaxpose.track.views import (
    RootFrames,
    compute_views,
    compute_views_and_problems,
    shared_backgrounds,
)
from jaxpose.vision.config import FrontendConfig
from jaxpose.vision.frames import FrameReader
from jaxpose.vision.frontend import FrameObservations, FrameViews, FrontEnd

CONFIG = FrontendConfig(workers=1)


@pytest.fixture(scope="module")
def setup(synth_session):
    session = load_session(synth_session)
    rig, _ = read_rig(session.truth_dir / "calibration.toml")
    clicks = read_init(session.init_toml, session)
    with FrameReader(session) as reader:
        frames = [reader[i] for i in range(6)]
    return session, rig, clicks, frames


def assert_observations_equal(a: FrameObservations, b: FrameObservations) -> None:
    """Every array bit for bit, the flags and endpoints too (the timings aside)."""
    for f in dataclasses.fields(FrameObservations):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if f.name == "timings_ms":
            assert set(x) == set(y)
        elif f.name == "endpoints_2d":
            assert len(x) == len(y)
            for u, v in zip(x, y, strict=True):
                np.testing.assert_array_equal(u, v, err_msg=f.name)
                assert u.dtype == v.dtype
        elif isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            np.testing.assert_array_equal(x, y, err_msg=f"frame {a.frame}: {f.name}")
            assert x.dtype == y.dtype, f.name
        else:
            assert x == y, f.name


def assert_views_equal(a: FrameViews, b: FrameViews) -> None:
    assert a.frame == b.frame and a.reasons == b.reasons
    assert a.view_timings_ms == b.view_timings_ms and a.timings_ms == b.timings_ms
    assert len(a.endpoints) == len(b.endpoints)
    for u, v in zip(a.endpoints, b.endpoints, strict=True):
        np.testing.assert_array_equal(u, v)
        assert u.dtype == v.dtype
    assert a.width == b.width
    for name in ("view_ok", "view_shapes", "silhouette_bits", "skeleton_bits"):
        x, y = getattr(a, name), getattr(b, name)
        np.testing.assert_array_equal(x, y, err_msg=name)
        assert x.dtype == y.dtype, name
    for f in dataclasses.fields(a.candidates):
        x, y = getattr(a.candidates, f.name), getattr(b.candidates, f.name)
        np.testing.assert_array_equal(x, y, err_msg=f.name)
        assert x.dtype == y.dtype, f.name


def _states_equal(a, b) -> None:
    x, y = a.to_arrays(), b.to_arrays()
    assert x.keys() == y.keys()
    for key in x:
        np.testing.assert_array_equal(x[key], y[key], err_msg=key)


@pytest.mark.parametrize(
    "config", [CONFIG, FrontendConfig(nearest_map=True)], ids=["one-thread", "nearest-2-threads"]
)
def test_process_is_associate_of_observe_views(setup, config):
    session, rig, clicks, frames = setup
    one = FrontEnd(session, rig, config, clicks)
    split = FrontEnd(session, rig, config, clicks)
    observer = FrontEnd(session, rig, config)  # no clicks: the views need none
    roots = set(split.root_cams)
    for t, images in enumerate(frames[:2]):
        views = observer.observe_views(t, images)
        only_roots = [im if c in roots else None for c, im in enumerate(images)]
        assert_observations_equal(split.associate(t, only_roots, views), one.process(t, images))
    _states_equal(split.state(), one.state())
    with pytest.raises(JaxposeError, match="for frame 2 are of frame 1"):
        split.associate(2, frames[1], views)
    for front in (one, split, observer):
        front.close()


def test_observe_views_leaves_the_state_unchanged(setup):
    session, rig, clicks, frames = setup
    front = FrontEnd(session, rig, CONFIG, clicks)
    front.process(0, frames[0])
    before = front.state()
    front.observe_views(1, frames[1])
    front.observe_views(4, frames[4])  # any frame, in any order
    _states_equal(front.state(), before)
    front.close()


def test_frame_views_round_trip_exactly(setup):
    session, rig, _, frames = setup
    front = FrontEnd(session, rig, CONFIG)
    images = list(frames[1])
    images[3] = None  # a view without an image: no endpoints, stages not reached, a reason
    views = front.observe_views(1, images)
    front.close()
    assert views.reasons[3] and not views.view_ok[3] and len(views.endpoints[3]) == 0
    assert "skeleton" not in views.view_timings_ms[3] and len(views.candidates.points)
    assert views.silhouettes().shape == (session.n_cams, *views.shape)
    assert not views.skeletons()[3].any() and views.skeletons()[0].any()

    buffer = io.BytesIO()
    np.savez(buffer, **views.to_arrays())
    buffer.seek(0)
    with np.load(buffer, allow_pickle=False) as z:
        again = FrameViews.from_arrays(z)
    assert_views_equal(again, views)
    assert_views_equal(FrameViews.from_arrays(views.to_arrays()), views)
    assert_views_equal(pickle.loads(pickle.dumps(views)), views)
    arrays, back = views.to_arrays(), again.to_arrays()
    assert arrays.keys() == back.keys()
    for key in arrays:
        np.testing.assert_array_equal(back[key], arrays[key], err_msg=key)


@pytest.mark.slow
def test_views_from_worker_processes_equal_one_process(setup, synth_session):
    """Frames 0-5 in three chunks on two spawned worker processes, associated in order."""
    session, rig, clicks, frames = setup
    one = FrontEnd(session, rig, CONFIG, clicks)
    expected = [one.process(t, images) for t, images in enumerate(frames)]
    one.close()

    split = FrontEnd(session, rig, CONFIG, clicks)
    with FrameReader(session) as reader:
        backgrounds = shared_backgrounds(split, reader)
    chunks = [range(0, 2), range(2, 4), range(4, 6)]
    calibration = session.truth_dir / "calibration.toml"
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(2, mp_context=context) as pool:
        # the rig as a value for one chunk, as its file for the others
        futures = [
            pool.submit(
                compute_views, synth_session, rig if k == 0 else calibration, CONFIG, r, backgrounds
            )
            for k, r in enumerate(chunks)
        ]
        views = [v for f in futures for v in f.result()]
    assert [v.frame for v in views] == list(range(6))
    with RootFrames(session) as roots:
        got = [split.associate(v.frame, roots.read(v.frame)[0], v) for v in views]
    for a, b in zip(got, expected, strict=True):
        assert_observations_equal(a, b)
    _states_equal(split.state(), one.state())
    split.close()


def test_the_reader_problems_come_with_the_views(setup, synth_session, tmp_path):
    """In a worker the reader's problems of a frame travel with its views."""
    session, rig, _, _ = setup
    copy = tmp_path / "session"
    shutil.copytree(synth_session, copy, ignore=shutil.ignore_patterns("runs"))
    (copy / "videos" / "cam3" / "000001.png").unlink()
    ((views, problems),) = compute_views_and_problems(copy, rig, CONFIG, range(1, 2), None)
    assert views.frame == 1 and not views.view_ok[3] and views.reasons[3] == "cam3: no image"
    assert len(problems) == 1 and problems[0].startswith("cam3:")
    swapped = dataclasses.replace(rig, names=tuple(reversed(rig.names)))
    with pytest.raises(JaxposeError, match="differ from session.toml"):
        compute_views(copy, swapped, CONFIG, range(1), None)


@pytest.mark.slow
def test_a_run_with_its_views_on_two_processes_equals_a_one_process_run(
    synth_session, tmp_path, monkeypatch
):
    """``[track] frontend_workers = 2``: the tracking loop's views computed ahead on two
    processes give the one-process run's poses, covariances and flags exactly; the setting is
    not part of what the run computes (a run resumes across it)."""
    import json

    from jaxpose.experiment.config import resolve_config
    from jaxpose.record.chunks import load_chunk
    from jaxpose.track.pipeline import track_session

    session = tmp_path / "session"
    shutil.copytree(synth_session, session, ignore=shutil.ignore_patterns("runs", "calibration"))
    if not (session / "calibration.toml").is_file():
        shutil.copy(session / "truth" / "calibration.toml", session / "calibration.toml")
    here: list[int] = []  # views computed in this process (the workers are spawned: not here)
    observe = FrontEnd.observe_views

    def counted(self, t, images):
        here.append(int(t))
        return observe(self, t, images)

    monkeypatch.setattr(FrontEnd, "observe_views", counted)
    runs, calls = {}, {}
    for workers in (1, 2):
        here.clear()
        exp = tmp_path / f"w{workers}.toml"
        exp.write_text(
            "[track]\nchunk_size = 3\nend_frame = 6\nprogress = false\n"
            f"frontend_workers = {workers}\n"
        )
        runs[workers] = track_session(session, resolve_config(exp, session), f"w{workers}")
        calls[workers] = list(here)
    assert calls == {1: list(range(6)), 2: []}
    with np.load(runs[1] / "poses.npz") as a, np.load(runs[2] / "poses.npz") as b:
        assert set(a.files) == set(b.files)
        for key in a.files:
            if not key.startswith("time_"):
                np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    for k in range(2):
        assert load_chunk(runs[1], k)[1]["flags"] == load_chunk(runs[2], k)[1]["flags"]
    m1, m2 = (json.loads((r / "chunks" / "manifest.json").read_text()) for r in runs.values())
    assert m1["config"] == m2["config"]
