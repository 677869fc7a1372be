"""JAX's persistent compilation cache: the fits, triangulation and bundle adjustment compile once
per machine, not once per run.

On by default, in a per-user folder (:func:`default_cache_dir`); ``JAXPOSE_CACHE_DIR`` moves it,
``JAXPOSE_NO_CACHE=1`` (the CLI's ``--no-cache``) turns it off. The command line turns it on
before any JAX work; from Python::

    from jaxpose import compile_cache

    compile_cache.enable()  # before the first fit; track_session and calibrate do it too

Process-wide state, set by the entry points, never by the objects that compile. Where JAX is
not imported yet only environment variables are set (JAX reads them when it is imported), so
enabling the cache costs nothing to commands that never compile.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path

__all__ = [
    "CONFIG_DEFAULT",
    "ENV_DIR",
    "ENV_OFF",
    "MIN_COMPILE_TIME_SECS",
    "compile_notice",
    "default_cache_dir",
    "disable",
    "enable",
    "is_disabled",
]

ENV_DIR = "JAXPOSE_CACHE_DIR"
"""Environment variable: the cache folder (instead of :func:`default_cache_dir`)."""

ENV_OFF = "JAXPOSE_NO_CACHE"
"""Environment variable: "1" turns the cache off (``jaxpose --no-cache`` sets it)."""

CONFIG_DEFAULT = "~/.cache/jaxpose/jax"
"""The configs' ``compilation_cache_dir`` default: it stands for the per-user folder (moved by
``JAXPOSE_CACHE_DIR``); any other value is used as given, "" is off."""

MIN_COMPILE_TIME_SECS = 0.0
"""Cache every compile: with JAX's default (1 s) most of our kernels, which compile in 0.05-0.9 s
each but are many, are compiled again on every run (measured: experiments/bench_startup.py)."""

_WARNED: set[tuple[str, ...]] = set()


def is_disabled() -> bool:
    """Whether the cache is turned off for this process (``--no-cache``, ``JAXPOSE_NO_CACHE``)."""
    return os.environ.get(ENV_OFF, "") not in ("", "0")


def default_cache_dir() -> Path:
    """The per-user cache folder: ``$JAXPOSE_CACHE_DIR``, else the platform's cache folder
    (``$XDG_CACHE_HOME/jaxpose/jax``, ``~/.cache/jaxpose/jax``; macOS ``~/Library/Caches``,
    Windows ``%LOCALAPPDATA%``)."""
    if os.environ.get(ENV_DIR):
        return Path(os.path.expanduser(os.environ[ENV_DIR]))
    if os.environ.get("XDG_CACHE_HOME"):
        return Path(os.environ["XDG_CACHE_HOME"]) / "jaxpose" / "jax"
    if sys.platform == "darwin":
        return Path.home() / "Library" / "Caches" / "jaxpose" / "jax"
    if sys.platform == "win32" and os.environ.get("LOCALAPPDATA"):
        return Path(os.environ["LOCALAPPDATA"]) / "jaxpose" / "jax"
    return Path.home() / ".cache" / "jaxpose" / "jax"


def _candidates(directory: str | os.PathLike) -> list[Path]:
    """The folders to try, in order: the one asked for, then the per-user ones."""
    asked = Path(os.path.expanduser(str(directory)))
    first = default_cache_dir() if str(directory) == CONFIG_DEFAULT else asked
    out: list[Path] = []
    for path in (first, default_cache_dir(), asked, _xdg_dir()):
        if path is not None and path not in out:
            out.append(path)
    return out


def _xdg_dir() -> Path | None:
    xdg = os.environ.get("XDG_CACHE_HOME")
    return Path(xdg) / "jaxpose" / "jax" if xdg else None


def _writable_folder(path: Path) -> bool:
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError:
        return False
    return True


def _set(name: str, value: str | float | bool) -> None:
    """A JAX setting: through jax.config where JAX is imported, else its environment variable."""
    if "jax" in sys.modules:
        sys.modules["jax"].config.update(name, value)
    else:
        os.environ[name.upper()] = str(value)


def enable(directory: str | os.PathLike | None = CONFIG_DEFAULT) -> Path | None:
    """Turn on JAX's persistent compilation cache.

    Args:
        directory: the folder (``~`` expanded); :data:`CONFIG_DEFAULT` (the default) is the
            per-user one (:func:`default_cache_dir`); "" or None is off.

    Where the folder cannot be written (an unwritable HOME on a cluster or in a container) the
    per-user one, then ``$XDG_CACHE_HOME/jaxpose/jax`` are tried; where none can be written the
    cache is off, with one warning naming the folders.

    Returns:
        The folder in use, or None (off).
    """
    if not directory or is_disabled():
        return None
    tried = _candidates(directory)
    for path in tried:
        if _writable_folder(path):
            _set("jax_compilation_cache_dir", str(path))
            _set("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_TIME_SECS)
            # -1: every entry, however small, on every filesystem (0 lets JAX raise it)
            _set("jax_persistent_cache_min_entry_size_bytes", -1)
            return path
    key = tuple(str(p) for p in tried)
    if key not in _WARNED:
        _WARNED.add(key)
        warnings.warn(
            f"JAX's compilation cache is off: cannot write {' or '.join(key)}; every run "
            f"compiles the fits afresh. Set {ENV_DIR} (or the config's compilation_cache_dir) "
            'to a writable folder, or compilation_cache_dir = "" to silence this.',
            stacklevel=2,
        )
    return None


def disable() -> None:
    """Turn the cache off for this process and the processes it starts (``--no-cache``)."""
    os.environ[ENV_OFF] = "1"
    _set("jax_enable_compilation_cache", False)


def _marker(folder: Path, command: str) -> Path:
    """The file that says `command` has compiled into `folder` with these versions."""
    from importlib.metadata import PackageNotFoundError, version

    def ver(name: str) -> str:
        try:
            return version(name)
        except PackageNotFoundError:
            return "none"

    from jaxpose import __version__

    return folder / f".jaxpose-{command}-{__version__}-jax{ver('jax')}-jaxlib{ver('jaxlib')}"


class _CompileClock:
    """Seconds JAX spent tracing, lowering and compiling, and its cache misses, since made."""

    _EVENTS = (
        "/jax/core/compile/jaxpr_trace_duration",
        "/jax/core/compile/jaxpr_to_mlir_module_duration",
        "/jax/core/compile/backend_compile_duration",
    )

    def __init__(self) -> None:
        import jax.monitoring

        self.seconds = 0.0
        self.misses = 0
        jax.monitoring.register_event_duration_secs_listener(self._duration)
        jax.monitoring.register_event_listener(self._event)

    def _duration(self, event: str, duration: float, **_: object) -> None:
        if event in self._EVENTS:
            self.seconds += duration

    def _event(self, event: str, **_: object) -> None:
        if event == "/jax/compilation_cache/cache_misses":
            self.misses += 1

    def close(self) -> None:
        import jax.monitoring

        jax.monitoring.unregister_event_duration_listener(self._duration)
        jax.monitoring.unregister_event_listener(self._event)


@contextlib.contextmanager
def compile_notice(command: str, folder: Path | None, say: Callable[[str], None]) -> Iterator[None]:
    """Around a command that compiles: on its first run with this cache ``folder`` and these
    versions of jaxpose, jax and jaxlib (no marker file for them in the folder), ``say`` that it
    compiles, and when it ends how long compiling took; then leave the marker.

    Nothing is said where the cache is off (``folder`` None: every run compiles) or where the
    folder holds the marker.
    """
    marker = None if folder is None or is_disabled() else _marker(Path(folder), command)
    if marker is None or marker.exists():
        yield
        return
    say(
        f"first `jaxpose {command}` with this JAX on this machine: compiling the fits once "
        f"(kept in {folder}; later runs reuse them) ..."
    )
    clock = _CompileClock()
    start = time.perf_counter()
    try:
        yield
    finally:
        clock.close()
    say(
        f"compiled in {clock.seconds:.1f} s of this run's {time.perf_counter() - start:.1f} s "
        f"({clock.misses} kernel(s) cached for the next runs)."
    )
    with contextlib.suppress(OSError):
        marker.touch()
