"""A run's report: the one writer and the one reader of ``runs/RUN/report.json``.

The tracking writes its entries (:class:`RunReport`'s fields down to ``body_points``); later
stages add theirs (``evaluation`` by ``jaxpose evaluate``, ``experiment`` by ``jaxpose run``)
by :func:`dataclasses.replace` and :func:`write_report`. Entries this jaxpose does not know (a
newer one's) are kept, after the known ones, so a report reads and writes back the same.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from jaxpose.io.atomic import write_text

REPORT_FILE = "report.json"


def json_ready(value: Any) -> Any:
    """Plain JSON values (NaN/inf as null, numpy as Python)."""
    if isinstance(value, dict):
        return {str(k): json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_ready(value.tolist())
    if isinstance(value, np.generic):
        return json_ready(value.item())
    if isinstance(value, float) and not np.isfinite(value):
        return None
    if isinstance(value, Path):
        return str(value)
    return value


@dataclass(frozen=True)
class RunReport:
    """report.json's entries, in the file's order (None: not written by this run).

    Attributes:
        session: the session folder's name.
        frames: ``[first, end)`` of the tracked frames.
        n_frames, frames_lost: frames tracked, and those without every joint estimated.
        resumed, chunks_finished_before_this_call: whether this call resumed a run, after how
            many finished chunks.
        timings_s: seconds per step of the run (sums over frames), ``setup``, ``write``...
        per_frame: step -> first/median/mean/p90 ms per frame.
        ms_per_frame: the front end's and each method's median ms per frame after compile.
        reprojection_rms_px: ``calibration``, ``skeleton_<pose>`` or ``keypoints_<pose>`` ->
            camera -> px.
        convergence: fit -> solved, at the step budget, total, steps, by status.
        flagged_frames: ``{"frame", "flags"}`` per flagged frame.
        evidence: what held the leg-frames: the rule, how many the observations held and how
            many the priors alone placed, per leg and reason, and those spans
            (:func:`jaxpose.record.evidence.evidence_report`).
        sequence: the sequence method's anatomy (where it ran).
        degraded: why the run cannot be trusted (empty: it did its job).
        body_points: each body point's rest place, frames posed, reprojection error.
        nodes: a skeleton run's node-frames measured, placed and not, and each node without a
            3D point in some frames: its frame count and why.
        evaluation: the errors against the truth, and the truth-free figures under
            ``truth_free`` (each camera left out of the fit, the edges' length spreads)
            (``jaxpose evaluate``).
        experiment: the experiment that made the run (``jaxpose run``).
        other: entries this jaxpose does not know, kept as they are.
    """

    session: str | None = None
    frames: list[int] | None = None
    n_frames: int | None = None
    frames_lost: int | None = None
    resumed: bool | None = None
    chunks_finished_before_this_call: int | None = None
    timings_s: dict[str, float] | None = None
    per_frame: dict[str, dict[str, float]] | None = None
    ms_per_frame: dict[str, float] | None = None
    reprojection_rms_px: dict[str, dict[str, float]] | None = None
    convergence: dict[str, dict[str, Any]] | None = None
    flagged_frames: list[dict[str, Any]] | None = None
    evidence: dict[str, Any] | None = None
    sequence: dict[str, Any] | None = None
    degraded: list[str] | None = None
    body_points: dict[str, dict[str, Any]] | None = None
    nodes: dict[str, Any] | None = None
    evaluation: dict[str, Any] | None = None
    experiment: dict[str, Any] | None = None
    other: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """The entries as report.json holds them (the unset ones left out)."""
        out = {
            f.name: getattr(self, f.name)
            for f in fields(self)
            if f.name != "other" and getattr(self, f.name) is not None
        }
        return {**out, **self.other}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RunReport:
        known = {f.name for f in fields(cls)} - {"other"}
        return cls(
            **{k: v for k, v in data.items() if k in known},
            other={k: v for k, v in data.items() if k not in known},
        )

    def to_json(self) -> str:
        return json.dumps(json_ready(self.to_dict()), indent=1)

    @classmethod
    def from_json(cls, text: str) -> RunReport:
        return cls.from_dict(json.loads(text))

    def replace(self, **entries: Any) -> RunReport:
        return dataclasses.replace(self, **entries)


def report_path(run_dir: Path) -> Path:
    return Path(run_dir) / REPORT_FILE


def write_report(run_dir: Path, report: RunReport) -> Path:
    """report.json, atomically (NaN as null)."""
    return write_text(report_path(run_dir), report.to_json())


def read_report(run_dir: Path) -> RunReport:
    """A run's report.json (an empty report where there is none)."""
    path = report_path(run_dir)
    return RunReport.from_json(path.read_text()) if path.is_file() else RunReport()
