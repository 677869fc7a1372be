"""What each command prints when it is done: the session, the calibration, the run, the plots
(read from the files the command wrote, through the run record)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from jaxpose.console import console, escape, fmt, table


def session_summary(path: Path, title: str) -> None:
    from jaxpose.io.session import load_session

    session = load_session(path)
    rows = []
    for cam in session.cameras:
        source = session.video_source(cam)
        n = "-"
        if source is not None and source.is_dir():
            n = sum(1 for _ in source.iterdir())
        rows.append([cam, "" if source is None else source.relative_to(path).as_posix(), n])
    table(f"{title}: {path}", ["camera", "video", "frames"], rows)


def sources_line(session: Path) -> str:
    """What `track` will observe: the videos (image front end), the keypoints, or both."""
    from jaxpose.check import keypoint_files, observation_sources
    from jaxpose.io.session import load_session

    parsed = load_session(session)
    sources = observation_sources(parsed)
    parts = []
    if "videos" in sources:
        parts.append("videos (the image front end)")
    if "keypoints" in sources:
        cams = list(keypoint_files(parsed))
        parts.append(f"keypoints ({len(cams)} of {parsed.n_cams} cameras: {', '.join(cams)})")
    return " + ".join(parts) or "none"


def calibration_summary(session: Path, result: Any) -> None:
    from jaxpose.io.rigfile import read_rig

    path = session / "calibration.toml"
    if not path.is_file():
        return
    rig, metadata = read_rig(path)
    columns, per_camera = per_camera_metadata(metadata, rig.names)
    rows = [[cam] + [per_camera[c].get(cam) for c in columns] for cam in rig.names]
    table(f"calibration written: {path}", ["camera", *columns], rows)
    scalars = {
        k: v
        for k, v in metadata.items()
        if isinstance(v, (int, float)) and not isinstance(v, bool) or k == "reference_camera"
    }
    if scalars:
        console().print(", ".join(f"{k} = {fmt(v)}" for k, v in scalars.items()))
    worst = metadata.get("board_worst_instants")
    if worst:
        console().print(f"worst board instants: {escape('; '.join(worst))}")


def per_camera_metadata(metadata: dict, cameras: tuple[str, ...]):
    """Metadata entries that hold one value per camera (a table keyed by camera, or a list)."""
    columns: list[str] = []
    values: dict[str, dict[str, Any]] = {}
    for key, value in metadata.items():
        if isinstance(value, dict) and set(value) & set(cameras):
            flat = {c: v for c, v in value.items() if isinstance(v, (int, float, str))}
            if flat:
                columns.append(key)
                values[key] = flat
        elif (
            isinstance(value, list)
            and len(value) == len(cameras)
            and all(isinstance(v, (int, float)) for v in value)
        ):
            columns.append(key)
            values[key] = dict(zip(cameras, value, strict=True))
    for cam in cameras:
        per_cam = metadata.get(cam)
        if isinstance(per_cam, dict):
            for key, v in per_cam.items():
                if isinstance(v, (int, float, str)):
                    if key not in values:
                        columns.append(key)
                        values[key] = {}
                    values[key][cam] = v
    return columns, values


def track_summary(run_dir: Path) -> None:
    from jaxpose.record.report import read_report, report_path

    if not report_path(run_dir).is_file():
        console().print(f"run folder: {escape(str(run_dir))}")
        return
    report = read_report(run_dir).to_dict()
    ms = report.get("ms_per_frame") or {}
    convergence = report.get("convergence") or {}
    rows = [["frames", report.get("n_frames")], ["frames lost", report.get("frames_lost")]]
    for name, value in ms.items():
        rows.append([f"ms/frame ({name})", value])
    for name, c in convergence.items():
        if isinstance(c, dict) and c.get("total"):
            rows.append([f"solved legs ({name})", f"{c.get('solved')}/{c.get('total')}"])
            rows.append([f"mean solver steps ({name})", c.get("mean_steps")])
            rows.append([f"leg-frames at the step budget ({name})", c.get("at_step_budget")])
    if report.get("resumed"):
        rows.append(["resumed after chunks", report.get("chunks_finished_before_this_call")])
    rows.append(["flagged frames", len(report.get("flagged_frames") or [])])
    evidence = report.get("evidence") or {}
    if evidence.get("leg_frames"):
        rows.append(
            ["leg-frames from priors alone", f"{evidence['prior_only']}/{evidence['leg_frames']}"]
        )
    seq = report.get("sequence") or {}
    shares = [v["frames_share"] for v in (seq.get("per_leg") or {}).values() if "frames_share" in v]
    if shares:
        import numpy as np

        from jaxpose.track.sequence import span

        # how much of the anatomy the frames placed (the rest is the clicks')
        height = np.array([s["root_height"] for s in shares])
        across = np.array([sum(s["root_horizontal"]) / 2 for s in shares])
        rows.append(["roots' place from the frames, horizontal", span(across, ".0%")])
        rows.append(["roots' height from the frames", span(height, ".0%")])
    table(f"run written: {run_dir}", ["", "value"], rows)
    from jaxpose.track.node_support import unplaced_lines

    for line in unplaced_lines(report.get("nodes")):
        console().print(f"warning: {escape(line)}")
    if seq.get("note"):
        console().print(f"note (sequence): {escape(seq['note'])}")


def plot_summary(session: Path, run: str, paths: list[Path]) -> None:
    gait_file = session / "runs" / run / "plots" / "gait.json"
    if gait_file.is_file():
        gait = json.loads(gait_file.read_text())
        rows = [
            [
                leg,
                g.get("steps"),
                g.get("step_frequency_hz"),
                g.get("stride_length_mm"),
                g.get("duty_factor"),
            ]
            for leg, g in gait.get("legs", {}).items()
        ]
        table(f"gait of {run}", ["leg", "steps", "step freq (Hz)", "stride (mm)", "duty"], rows)
    folders = sorted({p.parent for p in paths})
    console().print(f"wrote {len(paths)} file(s) in " + ", ".join(escape(str(f)) for f in folders))
