"""`jaxpose track` stopped by SIGTERM says the run can be resumed, and with which command."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from jaxpose.stopping import Terminated, command_line, sigterm_as_interrupt
from jaxpose.synth.writer import write_synthetic_session

REPO = Path(__file__).resolve().parents[1]
KEYPOINTS_ONLY = {"output": {"videos": False, "boards": False, "init": False, "keypoints": True}}


def test_sigterm_raises_as_an_interrupt_within_and_not_after():
    with pytest.raises(KeyboardInterrupt) as err, sigterm_as_interrupt():
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)  # the handler interrupts this
    assert isinstance(err.value, Terminated)
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL


def test_the_resume_line_quotes_its_words():
    line = command_line(
        "jaxpose", "track", "my session", options=[("--config", None), ("--run", "a")]
    )
    assert line == "jaxpose track 'my session' --run a"


def test_sigterm_during_track_says_how_to_resume(tmp_path):
    root = tmp_path / "session"
    write_synthetic_session(root, frames=60, seed=3, overrides=KEYPOINTS_ONLY)
    config = tmp_path / "track.toml"
    config.write_text("[track]\nchunk_size = 10\nprogress = false\n")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    cmd = [sys.executable, "-m", "jaxpose", "track", str(root), "--config", str(config)]
    proc = subprocess.Popen([*cmd, "--run", "r"], env=env, stderr=subprocess.PIPE, text=True)
    # the run folder appears once the session is checked and the run locked: tracking is
    # under way (the model, the compiled fits, the chunks), SIGTERM is in hand
    run = root / "runs" / "r"
    deadline = time.monotonic() + 120
    while not run.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert proc.poll() is None, proc.stderr.read()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    err = " ".join(err.split())
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "got SIGTERM" in err and "can be resumed" in err
    assert f"jaxpose track {root} --config {config} --run r" in err
    assert not (run / "poses.npz").exists()
