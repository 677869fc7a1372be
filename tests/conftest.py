"""Shared fixtures: float64 everywhere, one synthetic session built once per test run."""

from __future__ import annotations

import os
from pathlib import Path

import jax
import pytest

jax.config.update("jax_enable_x64", True)

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real data sets shipped beside the repository."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"shared data not found at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture(scope="session")
def synth_session(tmp_path_factory) -> Path:
    """A small synthetic session (12 frames, seed 0), written once and shared read-only.

    Its annotator is configs/floor_clicks.toml's (the roots clicked in the floor views only):
    the tests of `jaxpose check`'s advice on narrowly clicked joints need one.
    """
    from jaxpose.synth.writer import write_synthetic_session

    out = tmp_path_factory.mktemp("synth") / "session"
    floor_clicks = {"noise": {"hidden_click_px": 0.0}}
    return write_synthetic_session(out, frames=12, seed=0, overrides=floor_clicks)


os.environ.setdefault("JAXPOSE_TEST", "1")
# JAX's compilation cache of the tests goes beside pytest's own, never into the user's
os.environ["JAXPOSE_CACHE_DIR"] = str(REPO / ".pytest_cache" / "jax")
