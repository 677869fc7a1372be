"""JAX's persistent compilation cache: where it lives, what turns it off, and that a second
process reuses what the first compiled."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from jaxpose import compile_cache

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def settings(monkeypatch):
    """The JAX settings enable() makes, recorded instead of applied (they are process-wide)."""
    made: dict = {}
    monkeypatch.setattr(compile_cache, "_set", lambda k, v: made.__setitem__(k, v))
    monkeypatch.delenv(compile_cache.ENV_OFF, raising=False)
    return made


def test_the_folder_is_the_users_unless_moved(tmp_path, monkeypatch):
    monkeypatch.delenv(compile_cache.ENV_DIR, raising=False)
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    if sys.platform.startswith("linux"):
        assert compile_cache.default_cache_dir() == tmp_path / "home/.cache/jaxpose/jax"
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert compile_cache.default_cache_dir() == tmp_path / "xdg/jaxpose/jax"
    monkeypatch.setenv(compile_cache.ENV_DIR, str(tmp_path / "moved"))
    assert compile_cache.default_cache_dir() == tmp_path / "moved"


def test_enable_caches_every_compile_in_the_moved_folder(tmp_path, monkeypatch, settings):
    monkeypatch.setenv(compile_cache.ENV_DIR, str(tmp_path / "moved"))
    # the configs' default stands for the per-user folder, which JAXPOSE_CACHE_DIR moves
    assert compile_cache.enable(compile_cache.CONFIG_DEFAULT) == tmp_path / "moved"
    assert settings == {
        "jax_compilation_cache_dir": str(tmp_path / "moved"),
        "jax_persistent_cache_min_compile_time_secs": 0.0,
        "jax_persistent_cache_min_entry_size_bytes": -1,
    }
    settings.clear()
    # a config naming its own folder keeps it
    assert compile_cache.enable(tmp_path / "own") == tmp_path / "own"
    assert settings["jax_compilation_cache_dir"] == str(tmp_path / "own")


def test_off_by_config_or_by_no_cache(tmp_path, monkeypatch, settings):
    monkeypatch.setenv(compile_cache.ENV_DIR, str(tmp_path / "moved"))
    assert compile_cache.enable("") is None
    monkeypatch.setenv(compile_cache.ENV_OFF, "1")
    assert compile_cache.enable() is None
    assert compile_cache.enable(tmp_path / "own") is None
    assert settings == {}
    assert not (tmp_path / "moved").exists()


def test_no_cache_option_turns_it_off(tmp_path, monkeypatch, settings):
    from typer.testing import CliRunner

    from jaxpose.cli import app

    monkeypatch.setenv(compile_cache.ENV_DIR, str(tmp_path / "moved"))
    monkeypatch.setenv(compile_cache.ENV_OFF, "0")  # restored after the test: --no-cache sets it
    result = CliRunner().invoke(app, ["--no-cache", "check", str(tmp_path / "missing")])
    assert result.exit_code == 2, result.output
    assert settings == {"jax_enable_compilation_cache": False}
    assert os.environ[compile_cache.ENV_OFF] == "1"  # the processes it starts compile too
    assert compile_cache.enable() is None
    settings.clear()
    monkeypatch.setenv(compile_cache.ENV_OFF, "0")
    result = CliRunner().invoke(app, ["check", str(tmp_path / "missing")])
    assert settings["jax_compilation_cache_dir"] == str(tmp_path / "moved")


def test_an_unwritable_folder_falls_back_then_turns_off_once(tmp_path, monkeypatch, settings):
    blocker = tmp_path / "a-file"
    blocker.write_text("")  # nothing can be made below a file, not even by root
    monkeypatch.delenv(compile_cache.ENV_DIR, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert compile_cache.enable(blocker / "own") == tmp_path / "xdg/jaxpose/jax"
    settings.clear()
    monkeypatch.setenv("XDG_CACHE_HOME", str(blocker / "xdg"))
    monkeypatch.setenv("HOME", str(blocker / "home"))
    with pytest.warns(UserWarning, match="compilation cache is off") as record:
        assert compile_cache.enable() is None
    assert str(blocker / "xdg") in str(record[0].message)
    assert str(blocker / "home") in str(record[0].message)
    assert settings == {}


def test_first_run_says_it_compiles_then_never_again(tmp_path, monkeypatch):
    import jax
    import jax.numpy as jnp

    monkeypatch.delenv(compile_cache.ENV_OFF, raising=False)
    said: list[str] = []
    with compile_cache.compile_notice("track", tmp_path, said.append):
        jax.jit(lambda x: jnp.sin(x) * 3.0)(jnp.arange(3.0)).block_until_ready()
    assert len(said) == 2, said
    assert "compiling" in said[0] and str(tmp_path) in said[0]
    assert said[1].startswith("compiled in ")
    seconds = float(said[1].split()[2])
    assert seconds > 0.0  # the jit above was traced and compiled inside
    said.clear()
    with compile_cache.compile_notice("track", tmp_path, said.append):
        pass
    assert said == []  # the marker of this jaxpose, jax and jaxlib is there
    with compile_cache.compile_notice("calibrate", None, said.append):
        pass
    assert said == []  # cache off: every run compiles, nothing to announce


CHILD = """
import sys
from jaxpose import compile_cache
compile_cache.enable()
assert "jax" not in sys.modules  # enabling it imported nothing
import jax, jax.numpy as jnp, jax.monitoring
events = []
jax.monitoring.register_event_listener(lambda e, **_: events.append(e))
jax.jit(lambda x: jnp.cos(x) @ x)(jnp.ones((3, 3))).block_until_ready()
print(jax.config.jax_enable_x64, events.count("/jax/compilation_cache/cache_hits"),
      events.count("/jax/compilation_cache/cache_misses"))
"""


def test_a_second_process_reuses_the_first_ones_compile(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO), compile_cache.ENV_DIR: str(tmp_path / "c")}
    env.pop(compile_cache.ENV_OFF, None)
    runs = [
        subprocess.run(
            [sys.executable, "-c", CHILD], env=env, capture_output=True, text=True, timeout=300
        )
        for _ in range(2)
    ]
    for run in runs:
        assert run.returncode == 0, run.stderr
    # a kernel of milliseconds: JAX's own threshold (1 s) would compile it again every run
    x64, hits, misses = runs[0].stdout.split()
    assert (x64, hits) == ("True", "0") and int(misses) >= 1, runs[0].stdout
    assert runs[1].stdout.split() == ["True", misses, "0"], runs[1].stdout
