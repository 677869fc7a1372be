"""The run folder of a tracking run: a manifest, finished chunks, resume.

``runs/NAME/chunks/manifest.json`` records what the run was made from (the resolved config and
a hash of the input files); ``chunks/chunk_NNNNNN.npz`` holds the frames of one finished chunk
(:mod:`jaxpose.record.chunks` writes and reads them).
Every file is written atomically, so a run killed at any instant leaves only whole chunks; a
re-run with the same manifest resumes after the last contiguous finished chunk. A re-run whose
config or inputs differ is refused (naming what changed) unless ``force`` starts it afresh.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from jaxpose.errors import JaxposeError
from jaxpose.io.atomic import write_text
from jaxpose.record.chunks import chunk_files
from jaxpose.record.poses import BODY_CSV, POSES_CSV, POSES_FILE
from jaxpose.record.report import REPORT_FILE

MANIFEST_VERSION = 1
# Files of a run that a fresh (--force) start removes; nothing else in the folder is touched.
RUN_OUTPUTS = (
    POSES_FILE,
    POSES_CSV,
    BODY_CSV,
    "config.toml",
    REPORT_FILE,
    "report.md",
)
# what is made from a run's poses (jaxpose plot, jaxpose export): gone with them on a fresh start
RUN_FOLDERS = ("plots", "overlays", "export")


def file_digest(path: Path) -> str | None:
    """SHA-256 of a file (None when it does not exist)."""
    if not path.is_file():
        return None
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _flatten(data: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(data, dict):
        out: dict[str, Any] = {}
        for k, v in data.items():
            out.update(_flatten(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: data}


def manifest_differences(old: dict, new: dict, defaults: dict | None = None) -> list[str]:
    """Dotted keys whose values differ between two manifests.

    ``defaults``: the manifest of the default settings; a key the old manifest lacks (a
    setting added to jaxpose since that run was made) whose new value is its default is no
    difference: the old run computed what the default computes.
    """
    a, b = _flatten(old), _flatten(new)
    d = _flatten(defaults or {})
    missing = "<missing>"

    def differs(k: str) -> bool:
        if k not in a and k in b and k in d and d[k] == b[k]:
            return False
        return a.get(k, missing) != b.get(k, missing)

    return sorted(k for k in set(a) | set(b) if differs(k))


def _clean_temporaries(folder: Path) -> None:
    # a kill between mkstemp and rename leaves '.NAME.XXXX.tmp' files of our own atomic writes
    if folder.is_dir():
        for p in folder.glob(".*.tmp"):
            p.unlink(missing_ok=True)


def prepare_run(
    run_dir: Path,
    manifest: dict,
    force: bool = False,
    defaults: dict | None = None,
    restart: bool = False,
) -> bool:
    """Open (or create) a run folder for ``manifest``.

    ``force``: a folder made with another manifest is started afresh instead of refused.
    ``restart``: the folder is started afresh whatever it holds (``--force`` on the command
    line: the user asks for the run to be computed again). A task that may be restarted after
    a crash (a batch's, on Dask) passes ``force`` alone, so that its restart resumes.

    ``defaults``: the manifest of the default settings (see :func:`manifest_differences`): a
    run made before a setting existed resumes when that setting is at its default.

    Returns:
        True if an earlier run with the same manifest is resumed, False for a fresh start.

    Raises:
        JaxposeError: the folder holds a run made from another config or other inputs and
            ``force`` is False.
    """
    chunks = run_dir / "chunks"
    manifest_file = chunks / "manifest.json"
    manifest = json.loads(json.dumps(manifest))  # normalize tuples, paths were stringified
    defaults = None if defaults is None else json.loads(json.dumps(defaults))
    for folder in [run_dir, chunks, *(chunks.iterdir() if chunks.is_dir() else ())]:
        _clean_temporaries(folder)
    resumed = False
    if manifest_file.is_file() and not restart:
        try:
            old = json.loads(manifest_file.read_text())
        except (OSError, json.JSONDecodeError):
            old = None
        if old is not None and not manifest_differences(old, manifest, defaults):
            resumed = True
            if old != manifest:  # settings added since, at their defaults: recorded now
                write_text(manifest_file, json.dumps(manifest, indent=1, sort_keys=True))
        elif not force:
            diff = manifest_differences(old or {}, manifest, defaults)
            shown = ", ".join(diff[:8]) + (" ..." if len(diff) > 8 else "")
            raise JaxposeError(
                f"this run folder was made with a different config or inputs (changed: {shown}); "
                "resuming it would mix two runs.",
                file=run_dir,
                fix=(
                    "Pass --force to start this run afresh (or set [experiment] force = true), "
                    "or choose another run name (--run, or [experiment] run)."
                ),
            )
    if not resumed:
        # the tracking's chunks and every later stage's files (chunks/STAGE/*.npz)
        for p in [*chunk_files(run_dir), *chunks.glob("*/*.npz")] if chunks.is_dir() else []:
            p.unlink(missing_ok=True)
        for name in RUN_OUTPUTS:
            (run_dir / name).unlink(missing_ok=True)
        for name in RUN_FOLDERS:
            shutil.rmtree(run_dir / name, ignore_errors=True)
        write_text(manifest_file, json.dumps(manifest, indent=1, sort_keys=True))
    return resumed


@contextlib.contextmanager
def run_lock(run_dir: Path) -> Iterator[None]:
    """Hold the run folder's lock (``runs/NAME/.lock``) while a run writes it.

    A second run of the same name, ``--force`` or not, is refused while the first holds it
    (the lock is the operating system's: it goes with the process, however that ends). A run
    folder this call created and nothing else wrote is removed again.

    Raises:
        JaxposeError: another process holds the lock, or the folder cannot be written.
    """
    from filelock import FileLock, Timeout

    run_dir = Path(run_dir)
    created = [p for p in (run_dir.parent, run_dir) if not p.exists()]
    lock_file = run_dir / ".lock"
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        lock = FileLock(lock_file)
        lock.acquire(timeout=0)
    except Timeout:
        raise JaxposeError(
            "another `jaxpose track` is writing this run folder now (it holds runs/NAME/.lock); "
            "a second run of the same name would overwrite its results.",
            file=run_dir,
            fix="Wait until it has finished, or give this run another name (--run).",
        ) from None
    except OSError as e:
        raise JaxposeError(
            f"the run folder cannot be written ({e.strerror or e}).",
            file=e.filename or run_dir,
            fix="Make the session folder writable for you, or copy the session to a folder "
            "you can write and track it there.",
        ) from None
    try:
        yield
    finally:
        lock.release()
        if created and [p.name for p in run_dir.iterdir()] == [lock_file.name]:
            lock_file.unlink(missing_ok=True)
            for folder in reversed(created):
                with contextlib.suppress(OSError):
                    folder.rmdir()
