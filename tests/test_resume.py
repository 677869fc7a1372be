"""Kill `jaxpose track` with SIGKILL mid-run; the rerun resumes and loses no finished frame."""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import sys
import time
import warnings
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


def _config(tmp_path: Path, session: Path):
    from jaxpose.experiment.config import resolve_config

    return resolve_config(tmp_path / "exp.toml", session)


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.slow
def test_sigkill_then_resume(session: Path, tmp_path: Path):
    from jaxpose.record.chunks import chunk_path, load_chunk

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


# -- one run per run folder; a setup the run cannot write --------------------------------------


def test_a_second_run_of_a_name_is_refused_while_the_first_runs(session: Path, tmp_path: Path):
    from jaxpose.errors import JaxposeError
    from jaxpose.track.pipeline import track_session
    from jaxpose.track.store import run_lock

    run_dir = session / "runs" / "r"
    (run_dir / "chunks").mkdir(parents=True)
    (run_dir / "report.md").write_text("the first run's report")
    with run_lock(run_dir):  # the first run, still going
        for force in (False, True):
            with pytest.raises(JaxposeError, match="another `jaxpose track`") as e:
                track_session(session, _config(tmp_path, session), run_name="r", force=force)
            assert "--run" in str(e.value) and str(run_dir) in str(e.value)
    assert (run_dir / "report.md").read_text() == "the first run's report"
    assert sorted(p.name for p in run_dir.iterdir()) == [".lock", "chunks", "report.md"]


def test_a_refused_lock_leaves_no_folder(tmp_path: Path):
    from jaxpose.errors import JaxposeError
    from jaxpose.track.store import run_lock

    run_dir = tmp_path / "runs" / "r"
    with pytest.raises(RuntimeError):
        with run_lock(run_dir):
            raise RuntimeError("the run failed before writing anything")
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "runs").write_text("a file where the runs folder goes")
    with pytest.raises(JaxposeError, match="cannot be written") as e:
        with run_lock(run_dir):
            pass
    assert "runs" in str(e.value) and "writable" in str(e.value)


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_session_is_named(session: Path, tmp_path: Path):
    from jaxpose.errors import JaxposeError
    from jaxpose.track.pipeline import track_session

    session.chmod(0o555)
    try:
        with pytest.raises(JaxposeError, match="cannot be written") as e:
            track_session(session, _config(tmp_path, session), run_name="r")
    finally:
        session.chmod(0o755)
    assert str(session / "runs") in str(e.value)
    assert not (session / "runs").exists()


def test_compilation_cache_falls_back_then_turns_off_once(tmp_path: Path, monkeypatch):
    import jax

    from jaxpose.fit import solve

    updates = {}
    monkeypatch.setattr(jax.config, "update", lambda k, v: updates.__setitem__(k, v))
    blocker = tmp_path / "a-file"
    blocker.write_text("")  # nothing can be made below a file, not even by root
    monkeypatch.setenv("HOME", str(blocker / "home"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.delenv("JAXPOSE_CACHE_DIR", raising=False)  # the tests' own folder
    assert solve.enable_compilation_cache("~/.cache/jaxpose/jax") == tmp_path / "xdg/jaxpose/jax"
    assert updates["jax_compilation_cache_dir"] == str(tmp_path / "xdg/jaxpose/jax")
    updates.clear()
    monkeypatch.setenv("XDG_CACHE_HOME", str(blocker / "xdg"))
    with pytest.warns(UserWarning, match="compilation cache is off") as record:
        assert solve.enable_compilation_cache("~/.cache/jaxpose/jax") is None
    assert str(blocker / "home") in str(record[0].message)
    assert str(blocker / "xdg") in str(record[0].message)
    assert updates == {}
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a second call does not warn again
        assert solve.enable_compilation_cache("~/.cache/jaxpose/jax") is None


def test_a_run_made_before_a_setting_existed_resumes_at_its_default(tmp_path):
    import json

    from jaxpose.errors import JaxposeError
    from jaxpose.track.store import prepare_run

    run = tmp_path / "run"
    old = {"config": {"fit": {"rtol": 0.001}}, "inputs": {"session.toml": "abc"}}
    assert prepare_run(run, old) is False  # a fresh run, made before 'damping' existed
    defaults = {"config": {"fit": {"rtol": 0.001, "damping": 1.0}}}
    new = {"config": {"fit": {"rtol": 0.001, "damping": 1.0}}, "inputs": {"session.toml": "abc"}}
    assert prepare_run(run, new, defaults=defaults) is True  # the new setting at its default
    assert json.loads((run / "chunks" / "manifest.json").read_text()) == new  # now recorded
    prepare_run(run, old, force=True)
    inputs = {"session.toml": "abc"}
    changed = {"config": {"fit": {"rtol": 0.001, "damping": 0.5}}, "inputs": inputs}
    with pytest.raises(JaxposeError, match="config.fit.damping"):
        prepare_run(run, changed, defaults=defaults)  # not its default: another computation
    other = {"config": {"fit": {"rtol": 0.01, "damping": 1.0}}, "inputs": {"session.toml": "abc"}}
    with pytest.raises(JaxposeError, match="config.fit.rtol"):
        prepare_run(run, other, defaults=defaults)


def test_a_fresh_start_leaves_nothing_of_the_old_run(tmp_path):
    """A restart (--force) removes every stage's chunks (the sequence method's anatomy too),
    the run's outputs and what was made from them (plots, overlays, exports); a resume keeps
    them and only sweeps the temporaries of killed writes, in every stage's folder."""
    from jaxpose.track.store import RUN_FOLDERS, RUN_OUTPUTS, prepare_run

    run = tmp_path / "run"
    manifest = {"config": {"fit": {"rtol": 0.001}}, "inputs": {}}
    prepare_run(run, manifest)
    old = [
        run / "chunks" / "chunk_000000.npz",
        run / "chunks" / "sequence" / "anatomy.npz",
        run / "chunks" / "sequence" / "chunk_000000.npz",
        *(run / name for name in RUN_OUTPUTS),
        *(run / name / "figure.png" for name in RUN_FOLDERS),
    ]
    temporaries = [
        run / "chunks" / ".chunk_000001.npz.ab12.tmp",
        run / "chunks" / "sequence" / ".anatomy.npz.cd34.tmp",
    ]
    for p in [*old, *temporaries]:
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(b"x")
    assert prepare_run(run, manifest) is True
    assert all(p.is_file() for p in old)
    assert not any(p.exists() for p in temporaries)
    assert prepare_run(run, manifest, restart=True) is False
    assert not any(p.exists() for p in old)
    assert (run / "chunks" / "manifest.json").is_file()
