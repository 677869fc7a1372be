"""Kill `jaxpose track` with SIGKILL mid-run; the rerun resumes and loses no finished frame."""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

CHUNK = 2
END = 4  # frames 0..3: two chunks
# FABRIK only: the loop's resume is under test, not the fit (and it compiles in a second)
EXPERIMENT = f"""
[track]
chunk_size = {CHUNK}
end_frame = {END}
progress = false

[fit]
methods = ["fabrik"]
"""


@pytest.fixture()
def session(tmp_path, request) -> Path:
    pytest.importorskip("jaxpose.track.pipeline", reason="the tracker is not there yet")
    pytest.importorskip("jaxpose.synth.writer", reason="the synthetic generator is not there yet")
    source = request.getfixturevalue("synth_session")
    out = tmp_path / "session"
    shutil.copytree(source, out, ignore=shutil.ignore_patterns("runs", "calibration"))
    if not (out / "calibration.toml").is_file():
        shutil.copy(out / "truth" / "calibration.toml", out / "calibration.toml")
    (tmp_path / "exp.toml").write_text(EXPERIMENT)
    return out


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.slow
def test_sigkill_then_resume(session: Path, tmp_path: Path):
    from jaxpose.track.store import chunk_path, load_chunk

    run_dir = session / "runs" / "r"
    first = chunk_path(run_dir, 0)
    last = chunk_path(run_dir, END // CHUNK - 1)
    cmd = [
        sys.executable,
        "-m",
        "jaxpose.cli",
        "track",
        str(session),
        "--run",
        "r",
        "--config",
        str(tmp_path / "exp.toml"),
    ]
    # the rerun reuses the first run's compiled functions (JAX's persistent cache)
    env = dict(
        os.environ,
        JAX_COMPILATION_CACHE_DIR=str(tmp_path / "jax-cache"),
        JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
    )
    log = open(tmp_path / "first.log", "w")  # noqa: SIM115 - the child writes into it
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)
    try:
        deadline = time.monotonic() + 300
        while not first.is_file():
            assert proc.poll() is None, (tmp_path / "first.log").read_text()
            assert time.monotonic() < deadline, "no chunk finished within 300 s"
            time.sleep(0.02)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        log.close()
    assert proc.returncode == -signal.SIGKILL
    assert not last.is_file(), "the run finished before it could be killed"
    assert not (run_dir / "poses.npz").exists()
    finished = sorted(run_dir.glob("chunks/chunk_*.npz"))
    before = {p.name: _digest(p) for p in finished}
    saved = {p.name: load_chunk(run_dir, int(p.stem.split("_")[1]))[0] for p in finished}

    rerun = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)
    assert rerun.returncode == 0, rerun.stdout + rerun.stderr

    import json

    report = json.loads((run_dir / "report.json").read_text())
    assert report["resumed"] is True
    assert report["chunks_finished_before_this_call"] == len(before)
    for name, digest in before.items():
        assert _digest(run_dir / "chunks" / name) == digest, f"{name} was recomputed"
    with np.load(run_dir / "poses.npz") as z:
        joints, status = z["joints"], z["status"]
    assert np.all(status[:END] != -1), "a frame was lost"
    for arrays in saved.values():
        np.testing.assert_array_equal(joints[arrays["frames"]], arrays["joints"])
