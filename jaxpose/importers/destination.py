"""The new session folder an importer writes: refused where it holds files (unless forced),
built beside it and moved into place in one rename, so a failed import leaves nothing half.

The source is only read: files are copied, never moved or linked.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import tomli_w

from jaxpose.errors import JaxposeError
from jaxpose.io.atomic import atomic_path, write_text

RECORD = "import.toml"
"""What an import wrote down about its source (kind, source folder, notes), in DEST."""


def check_destination(dest: Path, src: Path, force: bool) -> None:
    """``dest`` must be new or empty (or ``force``), and neither inside nor around ``src``."""
    dest, src = dest.resolve(), src.resolve()
    if dest == src or src in dest.parents or dest in src.parents:
        raise JaxposeError(
            "the new session folder cannot be the source folder, inside it or around it "
            "(the source is never modified).",
            file=dest,
            fix="Give DEST outside the source, e.g. a sibling folder.",
        )
    if dest.exists() and not dest.is_dir():
        raise JaxposeError("exists and is not a folder.", file=dest, fix="Choose another DEST.")
    if dest.is_dir() and any(dest.iterdir()) and not force:
        raise JaxposeError(
            "the destination folder exists and is not empty.",
            file=dest,
            fix="Choose a new folder, or pass --force to replace it (its files are deleted).",
        )


@contextlib.contextmanager
def new_session_folder(dest: Path, src: Path, force: bool) -> Iterator[Path]:
    """Yield a scratch folder beside ``dest``; on success it becomes ``dest`` (a folder that
    ``force`` replaces is deleted only then), on failure it is removed."""
    check_destination(dest, src, force)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.import-", dir=dest.parent))
    try:
        yield tmp
        old = None
        if dest.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{dest.name}.old-", dir=dest.parent))
            os.replace(dest, old / dest.name)
        os.replace(tmp, dest)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def copy_file(source: Path, target: Path) -> Path:
    """Copy ``source`` to ``target`` through an atomic write (the source is only read)."""
    try:
        with atomic_path(target) as tmp:
            shutil.copyfile(source, tmp)
    except OSError as err:
        raise JaxposeError(f"cannot copy this file ({err.strerror}).", file=source) from err
    return target


def write_toml(path: Path, data: dict[str, Any]) -> Path:
    return write_text(path, tomli_w.dumps(data))


def write_record(folder: Path, kind: str, src: Path, notes: list[str], **extra: Any) -> None:
    """``import.toml``: where the session came from, and what the import decided."""
    write_toml(
        folder / RECORD,
        {"import": {"kind": kind, "source": str(src.resolve()), **extra, "notes": notes}},
    )
