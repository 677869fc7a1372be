"""A finished run's chunks joined into poses.npz arrays and the run's report."""

from __future__ import annotations

from typing import Any

import numpy as np

from jaxpose.record import evidence as ev
from jaxpose.record.chunks import FINAL, MAIN, SKELETON, Chunk
from jaxpose.record.poses import Names, Poses
from jaxpose.record.report import RunReport


def assemble(
    chunks: list[Chunk], n_total: int, names: Names, methods: list[str], variants: list[str]
) -> Poses:
    """The poses over the whole recording (the run's answer: the main fit's, or the sequence
    pass's where it ran). Frames outside the tracked range stay NaN with status -1 (not
    tracked)."""
    poses = Poses.empty(n_total, names, [*methods, *variants])
    for chunk in chunks:
        frames = chunk.frames
        poses.joints[frames] = chunk.final_joints
        cov = chunk.final_cov
        if cov is not None:  # chunks written before covariances were kept have none
            poses.cov[frames] = cov
        every = chunk.all_methods()
        for m in [*methods, *variants]:
            poses.methods[m][frames] = every[m]
        solve = chunk.all_fits()[chunk.answer_fit]
        poses.status[frames] = solve.status
        poses.steps[frames] = solve.steps
        poses.cost[frames] = solve.cost
        # the data held the same leg-frames whichever fit ran on it (a sequence pass too)
        poses.evidence[frames] = ev.NOT_ASSESSED if chunk.evidence is None else chunk.evidence
    return poses


def _joined(chunks: list[Chunk], part) -> np.ndarray:
    """``part(chunk)`` of every chunk, joined along the frames."""
    return np.concatenate([part(c) for c in chunks])


def _status_name(code: int) -> str:
    try:
        from jaxpose.fit.solve import STATUS_NAMES
    except ImportError:  # pragma: no cover
        return str(code)
    if code == -1:
        return "not_tracked"
    return STATUS_NAMES[code] if 0 <= code < len(STATUS_NAMES) else str(code)


def _max_steps_code() -> int:
    try:
        from jaxpose.fit.solve import MAX_STEPS
    except ImportError:  # pragma: no cover
        return -2
    return int(MAX_STEPS)


def _timing(seconds: np.ndarray) -> dict[str, float]:
    ms = 1000.0 * np.asarray(seconds, float)
    if ms.size == 0:
        return {}
    steady = ms[1:] if ms.size > 1 else ms
    return {
        "first_ms": float(ms[0]),
        "median_ms": float(np.median(steady)),
        "mean_ms": float(np.mean(steady)),
        "p90_ms": float(np.percentile(steady, 90)),
    }


def calibration_rms(metadata: dict[str, Any], cameras: tuple[str, ...]) -> dict[str, float]:
    """Per-camera reprojection RMS recorded in calibration.toml's metadata, when present."""
    for key in ("rms_per_camera_px", "camera_rms_px", "reprojection_rms_px", "rms_px"):
        value = metadata.get(key)
        if isinstance(value, dict):
            return {c: float(value[c]) for c in cameras if c in value}
        if isinstance(value, list) and len(value) == len(cameras):
            return {c: float(v) for c, v in zip(cameras, value, strict=True)}
    out = {}
    for c in cameras:
        table = metadata.get(c)
        if isinstance(table, dict):
            for key in ("rms_px", "reprojection_rms_px", "rms"):
                if isinstance(table.get(key), (int, float)):
                    out[c] = float(table[key])
    return out


def run_report(chunks: list[Chunk], poses: Poses, session, cfg, rig_meta, info) -> RunReport:
    """report.json of a run: timings, reprojection RMS, convergence, flagged frames."""
    cams = session.cameras
    frames = _joined(chunks, lambda c: c.frames)
    fit_tags = list(chunks[0].all_fits())
    solves = {
        tag: {
            k: _joined(chunks, lambda c, t=tag, k=k: getattr(c.all_fits()[t], k))
            for k in ("status", "steps")
        }
        for tag in fit_tags
    }
    times = {k: _joined(chunks, lambda c, k=k: c.timings_s()[k]) for k in chunks[0].timings_s()}
    timings = {k: float(v.sum()) for k, v in times.items()}
    timings["setup"] = info["setup"]
    per_frame = {k: _timing(v) for k, v in times.items()}
    # ms per frame after compile (median over frames): the front end, then each method's fit;
    # with [track] time_methods the fit stopped after each earlier method is timed too
    ms_per_frame: dict[str, float] = {
        "frontend": per_frame["frontend"].get("median_ms", float("nan")),
        "prepare": per_frame["prepare"].get("median_ms", float("nan")),
    }
    for tag in fit_tags:
        total = per_frame[f"fit_{tag}"].get("median_ms", float("nan"))
        if tag != "main":
            ms_per_frame[tag] = total
            continue
        methods = cfg.fit.per_frame_methods
        ms_per_frame[methods[-1]] = total
        for m in methods[:-1]:
            key = f"fit_main_{m}_only"
            if key in times:
                ms_per_frame[m] = per_frame[key].get("median_ms", float("nan"))
        last_before = f"fit_main_{methods[-2]}_only" if len(methods) > 1 else ""
        if last_before in times:
            ms_per_frame[f"{methods[-1]}_refinement"] = float(
                1000 * np.median((times["fit_main"] - times[last_before])[1:])
            )

    rms: dict[str, dict[str, float]] = {}
    cal = calibration_rms(rig_meta, cams)
    if cal:
        rms["calibration"] = cal
    scored = chunks[0].all_residuals()
    for name, first in scored.items():
        # the distance to the skeletons (image runs), or to the 2D detections used
        sq = _joined(chunks, lambda c, n=name: c.all_residuals()[n].sq).sum(0)
        cnt = _joined(chunks, lambda c, n=name: c.all_residuals()[n].count).sum(0)
        rms[f"{first.source}_{name}"] = {
            c: float(np.sqrt(sq[i] / cnt[i])) if cnt[i] else float("nan")
            for i, c in enumerate(cams)
        }

    convergence = {}
    for tag in fit_tags:
        st, sp = solves[tag]["status"], solves[tag]["steps"]
        codes, counts = np.unique(st, return_counts=True)
        convergence[tag] = {
            "solved": int(np.sum(st == 0)),
            "at_step_budget": int(np.sum(st == _max_steps_code())),
            "total": int(st.size),
            "mean_steps": float(np.mean(sp)) if sp.size else 0.0,
            "max_steps": int(np.max(sp)) if sp.size else 0,
            "by_status": {_status_name(int(c)): int(n) for c, n in zip(codes, counts, strict=True)},
        }

    flagged: dict[int, list[str]] = {}
    for chunk in chunks:
        for t, fl in chunk.flags.items():
            flagged.setdefault(int(t), []).extend(fl)
    # a fixed-budget solve that used its budget is not a failure; anything else is
    main = solves[MAIN]["status"]
    failed = (main != 0) & (main != _max_steps_code())
    for i in np.flatnonzero(np.any(failed, axis=1)):
        legs = [poses.names.legs[li] for li in np.flatnonzero(failed[i])]
        codes = sorted({_status_name(int(c)) for c in main[i][failed[i]]})
        flagged.setdefault(int(frames[i]), []).append(
            f"fit failed for legs {','.join(legs)} ({', '.join(codes)})"
        )
    if FINAL in scored and scored[FINAL].source == SKELETON:
        sq = _joined(chunks, lambda c: c.all_residuals()[FINAL].sq).sum(1)
        cnt = _joined(chunks, lambda c: c.all_residuals()[FINAL].count).sum(1)
        frame_rms = np.sqrt(sq / np.maximum(cnt, 1))
        # hidden leg points keep every frame's RMS above zero: flag the outliers of this run
        limit = max(cfg.track.flag_rms_px, 2.0 * float(np.median(frame_rms)))
        for t, r in zip(frames, frame_rms, strict=True):
            if r > limit:
                flagged.setdefault(int(t), []).append(f"skeleton RMS {r:.2f} px")
    lost = ~np.all(np.isfinite(poses.joints[frames]), axis=(1, 2, 3))
    for t in frames[lost]:
        flagged.setdefault(int(t), []).append("joints not estimated")
    evidence = poses.evidence[frames]
    for t, flag in ev.frame_flags(evidence, frames, session.animal.legs).items():
        flagged.setdefault(t, []).append(flag)
    timings["total_tracking"] = float(
        sum(v for k, v in timings.items() if k != "setup" and not k.endswith("_only"))
    )
    return RunReport(
        session=session.root.name,
        frames=[int(frames.min()), int(frames.max()) + 1],
        n_frames=int(frames.size),
        frames_lost=int(lost.sum()),
        resumed=bool(info["resumed"]),
        chunks_finished_before_this_call=int(info["chunks_before"]),
        timings_s=timings,
        per_frame=per_frame,
        ms_per_frame=ms_per_frame,
        reprojection_rms_px=rms,
        convergence=convergence,
        flagged_frames=[{"frame": t, "flags": fl} for t, fl in sorted(flagged.items())],
        evidence=ev.evidence_report(evidence, frames, session.animal.legs),
    )


def degradation(report: RunReport, poses: Poses) -> list[str]:
    """Why a finished run cannot be trusted, one cause a line (empty: it did its job).

    A run is degraded when more than half of its leg-frames have no pose, a failed solve or no
    evidence (the priors alone placed them: :mod:`jaxpose.record.evidence`), or when every
    frame is flagged. The causes are the leading flags (as report.json counts
    them, numbers and leg names folded) and the solver's failure statuses.
    """
    import re
    from collections import Counter

    frames = np.arange(*report.frames)
    joints = poses.joints[frames]
    status = poses.status[frames]
    lost = ~np.all(np.isfinite(joints), axis=(-1, -2))
    failed = lost | ((status != 0) & (status != _max_steps_code()))
    evidence = poses.evidence
    prior = np.zeros_like(failed) if evidence is None else ev.prior_only(evidence[frames])
    failed = failed | prior
    n_flagged = len(report.flagged_frames)
    bad_legs = failed.mean() > 0.5 if failed.size else True
    every_frame = n_flagged >= report.n_frames > 0
    if not (bad_legs or every_frame):
        return []
    causes = [
        f"{int(failed.sum())} of {failed.size} leg-frames have no pose, a failed solve or no "
        f"evidence ({int(prior.sum())} placed by the priors alone: no observation held them); "
        f"{n_flagged} of {report.n_frames} frames are flagged."
    ]
    counter: Counter[str] = Counter()
    for item in report.flagged_frames:
        for flag in set(item["flags"]):
            counter[re.sub(r"\d+(\.\d+)?", "#", re.sub(r"\b[LR]\d\b", "<leg>", flag))] += 1
    for flag, count in counter.most_common(3):
        causes.append(f"{count} frames: {flag}")
    solver_failed = (status != 0) & (status != _max_steps_code())
    codes, counts = np.unique(status[solver_failed & ~lost], return_counts=True)
    for code, count in sorted(zip(codes, counts, strict=True), key=lambda x: -x[1])[:2]:
        causes.append(f"{count} leg-frames: solver {_status_name(int(code))}")
    return causes
