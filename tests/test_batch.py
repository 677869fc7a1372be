"""Batches on Dask: many sessions, one task graph; a failed session and a killed worker."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from jaxpose.errors import JaxposeError

CONFIG = """
[experiment]
name = "b"
sessions = ["s-*", "s-a"]
calibrate = "existing"
run = "r"
output = "out"

[track]
chunk_size = 2
end_frame = 6
progress = false
frontend_workers = 2  # the views as tasks of their own on the cluster

[fit]
methods = ["fabrik"]
"""


def _copy(source: Path, out: Path, calibrated: bool = True) -> Path:
    shutil.copytree(source, out, ignore=shutil.ignore_patterns("runs", "calibration"))
    if calibrated:
        shutil.copy(out / "truth" / "calibration.toml", out / "calibration.toml")
    else:
        (out / "calibration.toml").unlink(missing_ok=True)
    # no truth: the chain is under test here, not the evaluation (the benchmark evaluates)
    (out / "truth" / "joints.npz").unlink()
    return out


@pytest.fixture()
def batch_dir(tmp_path, synth_session) -> Path:
    _copy(synth_session, tmp_path / "s-a")
    _copy(synth_session, tmp_path / "s-c", calibrated=False)  # fails: no calibration.toml
    _copy(synth_session, tmp_path / "serial")
    (tmp_path / "batch.toml").write_text(CONFIG)
    return tmp_path


def test_batch_config_lists_sessions_by_pattern(batch_dir):
    from jaxpose.experiment.batch import is_batch, load_batch

    config = batch_dir / "batch.toml"
    assert is_batch(config)
    batch = load_batch(config)
    names = [c.experiment.session.name for c in batch.sessions]
    assert names == ["s-a", "s-c"]  # the glob, sorted; s-a listed twice runs once
    assert batch.output == batch_dir / "out"
    assert all(c.track.chunk_size == 2 and c.experiment.run == "r" for c in batch.sessions)
    (batch_dir / "bad.toml").write_text(CONFIG.replace('"s-*", "s-a"', '"nothing-*"'))
    with pytest.raises(JaxposeError, match="nothing-") as e:
        load_batch(batch_dir / "bad.toml")
    assert e.value.key == "experiment.sessions[0]"
    (batch_dir / "both.toml").write_text(CONFIG.replace('name = "b"', 'session = "s-a"'))
    with pytest.raises(JaxposeError, match="takes no 'session'"):
        load_batch(batch_dir / "both.toml")


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.slow
def test_batch_equals_serial_survives_a_killed_worker_and_reports_a_failure(batch_dir):
    from distributed import Client, LocalCluster, get_task_stream

    from jaxpose.experiment.batch import load_batch, run_batch
    from jaxpose.track.pipeline import track_session

    config = batch_dir / "batch.toml"
    first = batch_dir / "s-a" / "runs" / "r" / "chunks" / "chunk_000000.npz"
    last = first.with_name("chunk_000002.npz")
    killed: dict = {}

    def kill_the_worker_tracking_a(client):
        deadline = time.monotonic() + 600
        while not first.is_file() and time.monotonic() < deadline:
            time.sleep(0.02)
        if client.status != "running":
            return
        processing = client.processing()
        pids = client.run(os.getpid)
        for address, keys in processing.items():
            if any(str(k).startswith("track-0-") for k in keys):
                killed["finished"] = last.is_file()
                killed["digest"] = _digest(first)
                os.kill(pids[address], signal.SIGKILL)
                killed["pid"] = pids[address]
                return

    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster, Client(cluster) as client:  # fmt: skip
        watcher = threading.Thread(target=kill_the_worker_tracking_a, args=(client,), daemon=True)
        watcher.start()
        with get_task_stream(client) as stream:
            out, results = run_batch(config, client=client, progress=False)
        watcher.join(timeout=5)
    views = [t for t in stream.data if str(t["key"]).startswith("compute_views_and_problems")]
    # the views on both workers (and on the one started in place of the killed one)
    assert len({t["worker"] for t in views}) >= 2

    assert "pid" in killed, "the session's track task was not found running"
    assert not killed["finished"], "the run finished before its worker could be killed"
    by_name = {Path(r.session).name: r for r in results}
    assert by_name["s-a"].ok, results
    c = by_name["s-c"]
    assert not c.ok and c.step == "calibrate" and "calibration.toml" in c.message
    summary = (out / "batch.md").read_text()
    assert "failed (calibrate)" in summary and "| s-a | ok |" in summary
    assert len(json.loads((out / "batch.json").read_text())["sessions"]) == 2

    # nothing computed twice: the chunk saved before the kill is the same file, and the
    # restarted task resumed after it
    assert _digest(first) == killed["digest"]
    report = json.loads((batch_dir / "s-a" / "runs" / "r" / "report.json").read_text())
    assert report["resumed"] and report["chunks_finished_before_this_call"] >= 1

    # the same poses as a serial run (its views in this process)
    cfg = load_batch(config).sessions[0]
    assert cfg.track.frontend_workers == 2
    cfg = dataclasses.replace(cfg, track=dataclasses.replace(cfg.track, frontend_workers=1))
    serial = track_session(batch_dir / "serial", cfg, "r", progress=False)
    with np.load(serial / "poses.npz") as z:
        want = {k: z[k] for k in z.files}
    with np.load(batch_dir / "s-a" / "runs" / "r" / "poses.npz") as z:
        for k in want:
            np.testing.assert_allclose(z[k], want[k], rtol=0, atol=1e-9, err_msg=k)


@pytest.mark.slow
def test_run_cli_reports_every_failed_session_and_exits_non_zero(tmp_path):
    from typer.testing import CliRunner

    from jaxpose.cli import app

    for name in ("s-1", "s-2"):  # sessions without calibration.toml: calibrate fails
        (tmp_path / name).mkdir()
        (tmp_path / name / "session.toml").write_text('[recording]\ncameras = ["a", "b"]\n')
    (tmp_path / "batch.toml").write_text(CONFIG.replace('"s-*", "s-a"', '"s-*"'))
    result = CliRunner().invoke(app, ["run", str(tmp_path / "batch.toml"), "--workers", "1"])
    assert result.exit_code == 1, result.output
    assert "0 of 2 sessions" in result.output and "(calibrate)" in result.output
    summary = (tmp_path / "out" / "batch.md").read_text()
    assert summary.count("calibration.toml is missing") == 2
