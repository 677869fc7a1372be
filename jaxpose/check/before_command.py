"""Before a command writes anything: the session checked for what the command reads, every
problem listed at once, the command refused on an error (nothing written)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from jaxpose.check.keypoints import observation_sources
from jaxpose.check.problems import blocking
from jaxpose.check.session import check_session
from jaxpose.console import console, escape
from jaxpose.errors import JaxposeError

# the areas of `jaxpose check` whose errors stop `track`
TRACK_AREAS = ("session", "videos", "rig", "init", "keypoints")


def refuse_unusable(session: Path, *, areas: tuple[str, ...], need: tuple[str, ...]) -> None:
    """Check the session first, so that every problem is listed at once and nothing is written.

    Errors in ``areas`` stop the command, as do warnings about the files in ``need`` (not made
    yet); damaged frames are listed and the command goes on (those views are left out).
    """
    problems = check_session(session)
    bad = blocking(problems, areas) + [
        dataclasses.replace(p, severity="error")
        for p in problems
        if p.severity == "warning" and p.file.name in need
    ]
    err = console(stderr=True)
    damaged = [p for p in problems if p.severity == "defect" and p.area in areas]
    for p in damaged:
        err.print(f"[yellow]{escape(str(p))}[/]")
    if bad:
        for p in bad:
            err.print(f"[red]{escape(str(p))}[/]")
        raise JaxposeError(
            f"{len(bad)} problem(s) listed above; nothing was written.",
            file=session,
            fix="Fix them (`jaxpose check` lists them again) and rerun.",
        )
    advice = [p for p in problems if p.severity == "advice" and p.area in areas]
    if advice:
        err.print(
            f"[yellow]{len(advice)} advice note(s) on the input ({advice[0].message.split(':')[0]}"
            f"{', ...' if len(advice) > 1 else ''}): `jaxpose check` lists them.[/]"
        )
    warned = [p for p in problems if p.severity == "warning" and p.file.name not in need]
    if warned:
        err.print(
            f"[yellow]{len(warned)} warning(s) from check (run `jaxpose check "
            f"{escape(str(session))}` to list them).[/]"
        )
    if damaged:
        err.print(
            f"[yellow]{len(damaged)} damaged-frame problem(s): tracking goes on without "
            "those views in those frames (they are flagged in the report).[/]"
        )


def track_needs(session: Path) -> tuple[str, ...]:
    """The files whose absence stops `track`: a keypoints session without videos needs
    neither videos nor init.toml (the animal is measured on the detections)."""
    from jaxpose.io.session import load_session

    try:
        sources = observation_sources(load_session(session))
    except JaxposeError:
        sources = []  # session.toml's own error is listed by the check
    if sources == ["keypoints"]:
        return ("calibration.toml",)
    # the image front end starts from the clicked reference marks
    return ("videos", "init.toml", "calibration.toml")
