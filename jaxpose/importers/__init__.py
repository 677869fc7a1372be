"""Lab layouts as jaxpose sessions: ``jaxpose import KIND SRC DEST``.

One module per kind (``dannce``, ``deepfly3d``, ``sleap_anipose``, ``anipose``); each reads
SRC (never modifies it) and writes a new session folder DEST that every later command reads
(``check``, ``calibrate``, ``track``, ``evaluate``). Shared: the destination folder
(:mod:`~jaxpose.importers.destination`) and the boards as anipose states them
(:mod:`~jaxpose.importers.boards`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from jaxpose.errors import JaxposeError

KINDS = ("dannce", "deepfly3d", "sleap-anipose", "anipose")
_OPTIONS = {
    "dannce": {"size", "skeleton_file", "noise_seed", "fps"},
    "deepfly3d": {"size", "fps"},
    "sleap-anipose": {"fps", "videos"},
    "anipose": {"fps", "videos", "trial"},
}
_FLAGS = {
    "size": "--size",
    "skeleton_file": "--skeleton",
    "noise_seed": "--noise-seed",
    "fps": "--fps",
    "videos": "--videos",
    "trial": "--trial",
}


def import_session(kind: str, src: str | Path, dest: str | Path, *, force: bool = False,
                   **options: Any) -> list[str]:  # fmt: skip
    """Import SRC (a lab's layout of kind ``kind``) as the new session DEST; returns notes.

    Options that do not apply to ``kind`` are refused (named), unset ones (None) ignored.
    """
    if kind not in KINDS:
        raise JaxposeError(
            f"unknown import kind {kind!r}.", key="KIND", fix=f"Use one of: {', '.join(KINDS)}."
        )
    given = {k: v for k, v in options.items() if v is not None and v is not False}
    wrong = sorted(set(given) - _OPTIONS[kind])
    if wrong:
        raise JaxposeError(
            f"{', '.join(_FLAGS.get(k, k) for k in wrong)} does not apply to `import {kind}`.",
            key=_FLAGS.get(wrong[0], wrong[0]),
            fix=f"Options of `import {kind}`: "
            f"{', '.join(sorted(_FLAGS[k] for k in _OPTIONS[kind]))}.",
        )
    src, dest = Path(src), Path(dest)
    if not src.exists():
        raise JaxposeError("the source is not found.", file=src, fix="Check the path.")
    if kind == "dannce":
        from jaxpose.importers.dannce import import_dannce

        return import_dannce(src, dest, force=force, **given)
    if kind == "deepfly3d":
        from jaxpose.importers.deepfly3d import import_deepfly3d

        return import_deepfly3d(src, dest, force=force, **given)
    if kind == "sleap-anipose":
        from jaxpose.importers.sleap_anipose import import_sleap_anipose

        return import_sleap_anipose(src, dest, force=force, **given)
    from jaxpose.importers.anipose import import_anipose

    return import_anipose(src, dest, force=force, **given)


def print_import_summary(kind: str, dest: Path, notes: list[str]) -> None:
    """The console's account of an import: where the session is, what was decided, next."""
    from rich.console import Console

    console = Console()
    console.print(f"[green]imported[/] {kind} -> {dest}")
    for note in notes:
        console.print(f"  - {note}")
    console.print(f"next: jaxpose check {dest}")


__all__ = ["KINDS", "import_session", "print_import_summary"]
