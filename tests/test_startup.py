"""Start-up: `jaxpose --help` imports no JAX, `jaxpose check` no solver, and importing jaxpose
still turns on JAX's 64-bit mode."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

HEAVY = ("jax", "jaxlib", "equinox", "optimistix", "lineax")

RUN_CLI = """
import sys
from jaxpose.cli import app
try:
    app(sys.argv[1:])
except SystemExit as e:
    code = e.code
print("\\nloaded:", " ".join(m for m in {heavy!r} if m in sys.modules), "exit:", code)
"""


def _cli(*args: str) -> tuple[list[str], str]:
    """Run the CLI in a fresh process: (the heavy packages it imported, its output)."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    done = subprocess.run(
        [sys.executable, "-c", RUN_CLI.format(heavy=HEAVY), *args],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    last = done.stdout.strip().splitlines()[-1]
    loaded, code = last.removeprefix("loaded:").split("exit:")
    assert code.strip() in ("0", "None"), done.stdout + done.stderr
    return loaded.split(), done.stdout


def test_help_imports_no_jax():
    loaded, out = _cli("--help")
    assert "track" in out and "--no-cache" in out
    assert loaded == [], f"`jaxpose --help` imported {loaded}"


def test_check_imports_no_solver(tmp_path):
    from jaxpose.synth.writer import write_synthetic_session

    session = write_synthetic_session(
        tmp_path / "s",
        frames=2,
        seed=0,
        overrides={"output": {"videos": False, "boards": False, "init": False, "keypoints": True}},
    )
    loaded, out = _cli("check", str(session))
    assert "OK" in out
    assert not {"optimistix", "lineax"} & set(loaded), f"`jaxpose check` imported {loaded}"


def test_importing_jaxpose_before_jax_still_means_float64():
    code = (
        "import sys, jaxpose; assert 'jax' not in sys.modules; "
        "import jax.numpy as jnp; print(jnp.ones(1).dtype, jnp.arange(2).dtype)"
    )
    env = {**os.environ, "PYTHONPATH": str(REPO), "JAX_ENABLE_X64": "0"}
    done = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["float64", "int64"]
