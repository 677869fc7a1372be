"""Atomic writes: write a temporary file beside the target, then rename it into place.

A run that is killed mid-write leaves either the old file or the new one, never half of one;
:func:`atomic_paths` writes several files together (all of them, or none).
"""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np


@contextlib.contextmanager
def atomic_path(path: str | Path, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path in the target's folder; rename it onto ``path`` on success."""
    path = Path(path)
    with atomic_paths([path], [suffix]) as (tmp,):
        yield tmp


@contextlib.contextmanager
def atomic_paths(
    paths: Sequence[str | Path], suffixes: Sequence[str | None] | None = None
) -> Iterator[list[Path]]:
    """Yield one temporary path per target, each in its target's folder; on success move them
    all into place, else none.

    Several files are not one rename: each earlier file is first kept under a hard link
    (a copy where the filesystem has none), every temporary is renamed onto its target, and a
    failed rename puts every earlier file back. A failure while the caller writes leaves the
    targets as they were and no temporary behind. An ``OSError`` that names no file, or a
    temporary, is raised again naming the target the user asked for.

    Args:
        paths: the files to write.
        suffixes: each temporary's suffix (default: the target's suffix + ``.tmp``); a
            writer that adds its own extension needs the bare one.
    """
    targets = [Path(p) for p in paths]
    if len(set(targets)) != len(targets):
        raise ValueError(f"a target is named twice: {[str(p) for p in targets]}")
    suffixes = list(suffixes) if suffixes is not None else [None] * len(targets)
    tmps: list[Path] = []
    try:
        for path, suffix in zip(targets, suffixes, strict=True):
            tmps.append(_temporary(path, suffix))
        with _naming_targets(tmps, targets):
            yield list(tmps)
        mode = 0o666 & ~_umask()  # mkstemp makes files 0600; give what open() would
        together = len(targets) > 1
        for tmp in tmps:
            if tmp.exists():
                os.chmod(tmp, mode)
                if together:  # on the disk before any of them replaces an earlier file
                    _fsync(tmp)
        with _naming_targets(tmps, targets):
            _replace_all(tmps, targets)
        if together:
            for folder in {p.parent for p in targets}:
                _fsync(folder)
    finally:
        for tmp in tmps:
            if tmp.exists():
                tmp.unlink()


def replace_folder(src: str | Path, dst: str | Path) -> list[Path]:
    """Replace folder ``dst`` with the complete folder ``src`` (same file system); the old one
    is removed only once the new one is in place. Returns ``dst``'s entries."""
    src, dst = Path(src), Path(dst)
    old = None
    if dst.exists():
        old = dst.with_name(f".{dst.name}.old")
        if old.exists():
            shutil.rmtree(old)
        os.replace(dst, old)
    os.replace(src, dst)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    return sorted(dst.iterdir())


def _temporary(path: Path, suffix: str | None) -> Path:
    """A new empty file beside ``path`` (an OSError names ``path``, not the temporary)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        fd, tmp = tempfile.mkstemp(
            prefix=f".{path.name}.",
            suffix=suffix if suffix is not None else path.suffix + ".tmp",
            dir=path.parent,
        )
    except OSError as e:  # name the file the user asked for, not our temporary one
        raise type(e)(e.errno, e.strerror, str(path)) from e
    os.close(fd)
    return Path(tmp)


def _replace_all(tmps: list[Path], targets: list[Path]) -> None:
    """Rename each temporary onto its target; on a failure, restore every earlier target."""
    if len(targets) == 1:
        os.replace(tmps[0], targets[0])  # one rename is atomic by itself
        return
    kept: list[tuple[Path, Path]] = []  # (target, its earlier file under a temporary name)
    moved: list[Path] = []
    try:
        for target in targets:
            if target.is_file():
                backup = _temporary(target, ".old")
                backup.unlink()
                try:
                    os.link(target, backup)
                except OSError:  # no hard links here (FAT, some network filesystems)
                    shutil.copy2(target, backup)
                kept.append((target, backup))
        for tmp, target in zip(tmps, targets, strict=True):
            os.replace(tmp, target)
            moved.append(target)
    except BaseException:
        earlier = {target for target, _ in kept}
        for target in moved:
            if target not in earlier:
                target.unlink(missing_ok=True)
        for target, backup in kept:
            os.replace(backup, target)
        raise
    finally:
        for _, backup in kept:
            backup.unlink(missing_ok=True)


@contextlib.contextmanager
def _naming_targets(tmps: list[Path], targets: list[Path]) -> Iterator[None]:
    """An OSError naming a temporary (or no file, with one target) again naming its target."""
    try:
        yield
    except OSError as e:
        by_tmp = {str(t): str(p) for t, p in zip(tmps, targets, strict=False)}
        if e.errno is None:
            raise
        if e.filename is None and len(targets) == 1:
            name = str(targets[0])
        elif e.filename is not None and str(e.filename) in by_tmp:
            name = by_tmp[str(e.filename)]
        else:
            raise
        try:
            renamed = type(e)(e.errno, e.strerror, name)
        except TypeError:  # a subclass with other arguments (BlockingIOError): as it was
            raise e from None
        raise renamed from e


def _fsync(path: Path) -> None:
    """Flush a file's (or a folder's entries') data to the disk, where the OS allows it."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # a folder that cannot be fsync'd (some filesystems): the rename still holds
    finally:
        os.close(fd)


def _umask() -> int:
    """The process's umask (reading it means setting it: set it straight back)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write bytes atomically (fsync'd before the rename)."""
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    return path


def write_text(path: str | Path, text: str) -> Path:
    """Write UTF-8 text atomically."""
    return write_bytes(path, text.encode("utf-8"))


def save_npz(path: str | Path, **arrays: np.ndarray) -> Path:
    """``np.savez_compressed`` atomically."""
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    return write_bytes(path, buffer.getvalue())


def write_image(path: str | Path, image: np.ndarray) -> Path:
    """Write an image with OpenCV atomically (format from the suffix)."""
    import cv2

    path = Path(path)
    ok, encoded = cv2.imencode(path.suffix, image)
    if not ok:
        raise OSError(f"could not encode image for {path}")
    return write_bytes(path, encoded.tobytes())
