"""Shared fixtures: float64 everywhere, one synthetic session built once per test run."""

from __future__ import annotations

import os
from collections.abc import Callable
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


def built_once(tmp_path_factory, name: str, build: Callable[[Path], Path]) -> Path:
    """``build(folder)``'s result, built by the first of the run's xdist workers to ask and
    reused by the others (a lock and a marker file in the run's shared temporary folder).

    Read-only for the tests: a test that writes copies it first.
    """
    import tempfile

    from filelock import FileLock

    if os.environ.get("PYTEST_XDIST_WORKER") is None:  # one process: nothing to share
        return build(tmp_path_factory.mktemp(name))
    root = tmp_path_factory.getbasetemp().parent / f"shared-{name}"
    done = root.with_name(root.name + ".done")
    with FileLock(str(root) + ".lock"):
        if not done.is_file():  # a fresh folder: a worker's failed build leaves its own
            root.mkdir(exist_ok=True)
            done.write_text(str(build(Path(tempfile.mkdtemp(dir=root)))))
    return Path(done.read_text())


@pytest.fixture(scope="session")
def synth_session(tmp_path_factory) -> Path:
    """A small synthetic session (12 frames, seed 0), written once and shared read-only.

    Its annotator is configs/floor_clicks.toml's (the roots clicked in the floor views only):
    the tests of `jaxpose check`'s advice on narrowly clicked joints need one.
    """
    from jaxpose.synth.writer import write_synthetic_session

    floor_clicks = {"noise": {"hidden_click_px": 0.0}}

    def build(folder: Path) -> Path:
        return write_synthetic_session(
            folder / "session", frames=12, seed=0, overrides=floor_clicks
        )

    return built_once(tmp_path_factory, "synth", build)


os.environ.setdefault("JAXPOSE_TEST", "1")
# JAX's compilation cache of the tests goes beside pytest's own, never into the user's; one
# folder per xdist worker (JAX writes a cache entry without a lock: a worker reading another's
# entry mid-write would recompile with a warning, which tests that forbid warnings would fail)
_WORKER = os.environ.get("PYTEST_XDIST_WORKER", "main")
os.environ["JAXPOSE_CACHE_DIR"] = str(REPO / ".pytest_cache" / f"jax-{_WORKER}")


def pytest_collection_modifyitems(session, config, items) -> None:
    """The files with the most ``slow`` tests first, each file's tests in their order: xdist
    hands out whole files in this order, so the long ones start early instead of ending the run.
    """
    from collections import Counter

    slow = Counter(item.location[0] for item in items if item.get_closest_marker("slow"))
    order = {path: i for i, path in enumerate(dict.fromkeys(item.location[0] for item in items))}
    items.sort(key=lambda item: (-slow[item.location[0]], order[item.location[0]]))
