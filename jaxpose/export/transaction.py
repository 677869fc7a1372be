"""One export as one transaction: every requested format, or none of them.

Each format is written to a temporary in the destination folder (the same filesystem, so a
full disk shows while writing, not while moving); only when all are written are they moved
into place together (:func:`jaxpose.io.atomic.atomic_paths`). A failure at any step leaves
the earlier files of that folder as they were and no temporary behind. A full disk, an
unwritable folder or ``--out`` naming a file is a :class:`~jaxpose.errors.JaxposeError`
naming the file. An export over an earlier one replaces its files (the tools that read them
look for the fixed names) and says which (:class:`ExportResult`).
"""

from __future__ import annotations

import errno
import importlib
import shutil
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from jaxpose.errors import JaxposeError
from jaxpose.export.common import FORMATS, ExportData, load_export_data, parse_formats
from jaxpose.io.atomic import atomic_paths

_FULL = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)


@dataclass(frozen=True)
class ExportResult:
    """What one export did.

    Attributes:
        written: the files written, in the order of the formats asked for.
        replaced: those of them that replaced a file of an earlier export.
        left: files of an earlier export in the same folder this one did not rewrite
            (another format; they may hold another run's or method's poses).
    """

    written: list[Path]
    replaced: list[Path]
    left: list[Path]


def export_run(
    session_dir: str | Path,
    run_name: str,
    formats: Iterable[str],
    *,
    out_dir: str | Path | None = None,
    method: str = "joints",
) -> list[Path]:
    """Write a run's poses in each format into ``out_dir`` (default ``runs/RUN/export/``),
    all together or none.

    Returns:
        The files written, in the order of ``formats``.
    """
    return export_files(session_dir, run_name, formats, out_dir=out_dir, method=method).written


def export_files(
    session_dir: str | Path,
    run_name: str,
    formats: Iterable[str],
    *,
    out_dir: str | Path | None = None,
    method: str = "joints",
) -> ExportResult:
    """:func:`export_run`, also saying which earlier files it replaced or left."""
    names = parse_formats(formats)
    for name in names:
        _require(name)
    data = load_export_data(session_dir, run_name, method)
    out = Path(out_dir) if out_dir is not None else data.source.parent / "export"
    targets = [out / FORMATS[name][1] for name in names]
    made = _check_destination(out, targets)
    try:
        _check_space(out, data, names)
        replaced = [t for t in targets if t.is_file()]
        others = (out / FORMATS[n][1] for n in FORMATS if n not in names)
        left = [p for p in others if p.is_file()]
        _write_all(data, names, targets, out)
    except BaseException:
        for folder in made:  # the folders this export made, deepest first, if still empty
            try:
                folder.rmdir()
            except OSError:
                break
        raise
    return ExportResult(written=targets, replaced=replaced, left=left)


def _write_all(data: ExportData, names: list[str], targets: list[Path], out: Path) -> None:
    """Each format to its temporary, then all moved into place (an OSError names the file)."""
    try:
        with atomic_paths(targets, [t.suffix for t in targets]) as tmps:
            for name, tmp, target in zip(names, tmps, targets, strict=True):
                write = importlib.import_module(FORMATS[name][0]).write
                try:
                    write(data, tmp)
                except OSError as e:
                    raise _write_error(e, target, name, out) from e
    except OSError as e:  # a temporary not made, or not moved into place
        target = Path(e.filename) if e.filename else out
        raise _write_error(e, target, None, out) from e


def _check_destination(out: Path, targets: list[Path]) -> list[Path]:
    """``--out`` must be a folder (or not yet exist below one); no target may be a folder.

    Returns:
        The folders it made for the export, deepest first.
    """
    made = []
    for folder in (out, *out.parents):
        if not (folder.exists() or folder.is_symlink()):
            made.append(folder)
        else:
            if not folder.is_dir():
                what = "is" if folder == out else f"lies in {folder}, which is"
                raise JaxposeError(
                    f"the export folder {what} a file, not a folder.",
                    file=out,
                    key="--out",
                    fix="Give --out a folder (it is made if missing), not a file's name.",
                )
            break
    for target in targets:
        if target.exists() and not target.is_file():
            raise JaxposeError(
                "is in the way of the export: it exists and is not a file.",
                file=target,
                key="--out",
                fix="Move it away, or export with --out to another folder.",
            )
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise _write_error(e, out, None, out) from e
    return made


def _check_space(out: Path, data: ExportData, names: list[str]) -> None:
    """Refuse before writing when the folder's disk cannot hold even the raw arrays (HDF5
    writers are said to crash, not raise, on a full disk)."""
    try:
        free = shutil.disk_usage(out).free
    except OSError:
        return  # no figure to go by: the writes still fail cleanly
    need = sum(needed_bytes(data, name) for name in names)
    if free < need:
        raise JaxposeError(
            f"has {free / 1e6:.1f} MB free, and this export needs at least {need / 1e6:.1f} MB "
            f"({', '.join(names)}); nothing was written.",
            file=out,
            key="--out",
            fix="Free space on that disk, or export with --out to a folder on another disk.",
        )


def needed_bytes(data: ExportData, name: str) -> int:
    """A lower bound on one format's file size: its raw arrays, no headers or layout."""
    frames, keypoints = data.flat().shape[:2]
    values = frames * keypoints
    has_cov = data.cov is not None
    if name == "nwb":  # float64 series, the covariance as (frames, keypoints, 3, 3)
        return values * 8 * (3 + (9 if has_cov else 0))
    if name == "netcdf":  # position, confidence, position_std
        return values * 8 * (3 + 1 + (3 if has_cov else 0))
    if name == "c3d":  # four float32 per marker and frame, then the residuals
        return values * 4 * 4
    if name == "angles":  # a few characters per angle
        return frames * len(data.legs) * max(data.n_joints - 2, 1) * 4
    raise ValueError(f"unknown export format {name!r}")


def _write_error(e: OSError, target: Path, name: str | None, out: Path) -> JaxposeError:
    """An OSError while exporting as the user's error, naming the file."""
    reason = e.strerror or " ".join(str(e).split()) or type(e).__name__
    what = f"the {name} export" if name else "the export"
    kept = f"Nothing of this export was written; the files already in {out} are unchanged."
    if e.errno in _FULL or "no space left" in str(e).lower():
        return JaxposeError(
            f"the disk is full: {what} cannot be written ({reason}). {kept}",
            file=target,
            key="--out",
            fix="Free space on that disk, or export with --out to a folder on another disk.",
        )
    return JaxposeError(
        f"{what} cannot be written ({reason}). {kept}",
        file=target,
        key="--out",
        fix="Make the folder writable, or export with --out to a folder you can write.",
    )


def _require(name: str) -> None:
    for package in FORMATS[name][2]:
        try:
            importlib.import_module(package)
        except ImportError as e:
            raise JaxposeError(
                f"the {name} export needs the Python package '{package}', not installed.",
                key="--to",
                fix="Install the export extra: pip install 'jaxpose[export]'.",
            ) from e
