"""A resumed tracking run starts its front end from the state saved with the last chunk: no
finished frame goes through the front end again, and the poses equal an uninterrupted run's."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from test_resume import CHUNK, END, EXPERIMENT  # the same two-chunk FABRIK-only run


@pytest.fixture()
def session(tmp_path, synth_session) -> Path:
    out = tmp_path / "session"
    shutil.copytree(synth_session, out, ignore=shutil.ignore_patterns("runs", "calibration"))
    if not (out / "calibration.toml").is_file():
        shutil.copy(out / "truth" / "calibration.toml", out / "calibration.toml")
    (tmp_path / "exp.toml").write_text(EXPERIMENT)
    return out


@pytest.fixture()
def frontend_calls(monkeypatch) -> list[int]:
    """The frame index of every FrontEnd.process call, in order."""
    from jaxpose.vision.frontend import FrontEnd

    calls: list[int] = []
    process = FrontEnd.process

    def counted(self, frame_index, images):
        calls.append(int(frame_index))
        return process(self, frame_index, images)

    monkeypatch.setattr(FrontEnd, "process", counted)
    return calls


@pytest.mark.slow
def test_resume_makes_no_frontend_call_for_finished_frames(session, tmp_path, frontend_calls):
    from jaxpose.experiment.config import resolve_config
    from jaxpose.record.chunks import load_chunk
    from jaxpose.track.pipeline import track_session

    config = resolve_config(tmp_path / "exp.toml", session)
    track_session(session, config, run_name="whole")
    assert frontend_calls == list(range(END))
    frontend_calls.clear()

    run_dir = track_session(session, config, run_name="cut", max_chunks=1)
    assert frontend_calls == list(range(CHUNK))
    assert not (run_dir / "poses.npz").exists()
    saved, _ = load_chunk(run_dir, 0)
    assert int(saved["frontend_last_frame"]) == CHUNK - 1
    frontend_calls.clear()

    track_session(session, config, run_name="cut")
    assert frontend_calls == list(range(CHUNK, END)), "finished frames went through again"

    with np.load(session / "runs" / "whole" / "poses.npz") as a:
        whole = {k: a[k] for k in a.files}
    with np.load(run_dir / "poses.npz") as b:
        cut = {k: b[k] for k in b.files}
    assert np.isfinite(whole["joints"][:END]).any()
    np.testing.assert_allclose(cut["joints"], whole["joints"], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(cut["status"], whole["status"])
    # the saved states themselves: the resumed run's last chunk carries the same state
    for k in range(END // CHUNK):
        a, _ = load_chunk(session / "runs" / "whole", k)
        b, _ = load_chunk(run_dir, k)
        for key in (key for key in a if key.startswith("frontend_")):
            np.testing.assert_array_equal(b[key], a[key], err_msg=f"chunk {k}: {key}")


def test_a_chunk_without_a_state_is_replayed(session, tmp_path, frontend_calls):
    """A chunk saved before the state was (an older run) resumes by replaying its frames."""
    from jaxpose.errors import JaxposeError
    from jaxpose.io.session import load_session
    from jaxpose.track import adapters
    from jaxpose.track.pipeline import load_rig_for
    from jaxpose.vision.config import FrontendConfig

    s = load_session(session)
    rig, _ = load_rig_for(s)
    clicks = adapters.load_model(s, rig)[1]
    frames = adapters.open_frames(s)
    try:
        front = adapters.make_frontend(s, rig, clicks, FrontendConfig(), frames, ({}, 0, 1, None))
        assert frontend_calls == [0, 1]
        state = adapters.frontend_state(front)
        front.close()
        frontend_calls.clear()
        again = adapters.make_frontend(
            s, rig, clicks, FrontendConfig(), frames, (state, 0, 1, None)
        )
        assert frontend_calls == []
        for key, value in adapters.frontend_state(again).items():
            np.testing.assert_array_equal(value, state[key], err_msg=key)
        again.close()
        with pytest.raises(JaxposeError, match="ending at frame 3 is of frame 1"):
            adapters.make_frontend(s, rig, clicks, FrontendConfig(), frames, (state, 0, 3, None))
    finally:
        frames.close()
