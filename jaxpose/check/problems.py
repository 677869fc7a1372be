"""What `jaxpose check` finds: a :class:`Problem` per finding, the :class:`Report` the checks
add to, and the verdicts (:func:`errors`, :func:`blocking`) commands follow."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from jaxpose.errors import JaxposeError

Severity = Literal["error", "defect", "warning", "advice"]


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a session folder.

    Attributes:
        file: the file or folder concerned.
        key: the key, camera, leg or joint concerned (or None).
        message: what is wrong and what is expected.
        fix: what to do about it (or None).
        severity: "error": the session cannot be used as it is; "defect": some frames are
            damaged (tracking runs, degraded, on the views that have them); "warning": a step
            still to do (no calibration.toml or init.toml yet); "advice": usable, but
            better input would give better results (it never stops a command).
        area: what it concerns: "session", "videos", "board", "rig", "init", "truth" or
            "keypoints" (commands heed only the areas they read).
    """

    file: Path
    key: str | None
    message: str
    fix: str | None = None
    severity: Severity = "error"
    area: str = "session"

    def __str__(self) -> str:
        where = f"{self.file}" + (f" [{self.key}]" if self.key else "")
        text = f"{where}: {self.message}"
        if self.fix:
            text += f" {self.fix}"
        prefix = {
            "error": "",
            "defect": "damaged frames: ",
            "warning": "warning: ",
            "advice": "advice: ",
        }[self.severity]
        return prefix + " ".join(text.split())

    @classmethod
    def from_error(cls, error: JaxposeError, file: Path, area: str = "session") -> Problem:
        path = error.file or file
        fix = error.fix or (
            f"Correct {'[' + error.key + ']' if error.key else 'it'} in {path.name} and run "
            "`jaxpose check` again."
        )
        return cls(path, error.key, error.problem, fix, "error", area)


@dataclass
class Report:
    """What the checks found, plus facts later checks compare against."""

    problems: list[Problem] = field(default_factory=list)
    # camera -> (width, height) seen in its video frames / board images
    video_sizes: dict[str, tuple[int, int]] = field(default_factory=dict)
    board_sizes: dict[str, tuple[int, int]] = field(default_factory=dict)
    frame_counts: dict[str, int] = field(default_factory=dict)
    rig: Any = None  # calibration.toml's rig where it is usable with the session as it is
    clicks: Any = None  # init.toml's clicks, where readable
    keypoints: Any = None  # the keypoint files as `track` reads them, where readable
    area: str = "session"

    def add(
        self,
        file: Path,
        key: str | None,
        message: str,
        fix: str | None = None,
        severity: Severity = "error",
    ) -> None:
        self.problems.append(Problem(Path(file), key, message, fix, severity, self.area))

    def guard(self, file: Path, fn: Callable[[], object]) -> object | None:
        """Run ``fn``; a JaxposeError becomes a problem (and None is returned)."""
        try:
            return fn()
        except JaxposeError as e:
            self.problems.append(Problem.from_error(e, file, self.area))
            return None


def errors(problems: list[Problem]) -> list[Problem]:
    """The problems that make ``jaxpose check`` fail: errors and damaged frames."""
    return [p for p in problems if p.severity in ("error", "defect")]


def blocking(problems: list[Problem], areas: tuple[str, ...] | None = None) -> list[Problem]:
    """The errors in ``areas`` (a command's inputs; None: all) that it cannot run with.

    The one verdict: ``jaxpose check`` fails on exactly these (all areas), ``track`` and the
    other commands on those of their areas; damaged frames ("defect") stop neither, the views
    that have them are left out of those frames.
    """
    return [p for p in problems if p.severity == "error" and (areas is None or p.area in areas)]


def few(items: list, n: int = 5) -> str:
    items = list(items)
    text = ", ".join(str(i) for i in items[:n])
    return text + (f" (+{len(items) - n} more)" if len(items) > n else "")
