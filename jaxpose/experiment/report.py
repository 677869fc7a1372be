"""The experiment report: report.md tables from an evaluated run's report.json."""

from __future__ import annotations

from typing import Any


def _f(v: Any, digits: int = 3) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return lines


def _anatomy_lines(seq: dict) -> list[str]:
    """The sequence solve's anatomy per leg: what moved, how well it is known before (the
    clicks) and after, and the frames' share of that knowledge."""
    per = seq.get("per_leg") or {}
    if not per or not all("frames_share" in v for v in per.values()):
        return []
    lines = ["", "## Anatomy from the sequence (per leg)", ""]
    lines += [
        f"{len(seq['frames'])} frames, {seq['steps']} steps ({seq['status']}). Root sd along "
        "the body's two horizontal axes and its up axis, mm; the frames' share of what is "
        "known (1 − variance after / variance from the clicks; below 0: less certain than "
        "clicked, through the link lengths held at the clicks' values).",
        "",
    ]
    rows = []
    for leg, v in per.items():
        before, after, share = v["root_sd_clicks_body_mm"], v["root_sd_body_mm"], v["frames_share"]
        rows.append(
            [
                leg,
                _f(v["root_offset_norm_mm"]),
                " / ".join(_f(x, 2) for x in before),
                " / ".join(_f(x, 2) for x in after),
                " / ".join(f"{x:.0%}" for x in share["root_horizontal"]),
                f"{share['root_height']:.0%}",
                _f(v["length_change_mm"][0]),
                f"{share['lengths'][0]:.0%}",
            ]
        )
    lines += _table(
        [
            "leg",
            "root moved",
            "root sd, clicks",
            "root sd, after",
            "share, horizontal",
            "share, height",
            "coxa change",
            "share, coxa",
        ],
        rows,
    )
    if seq.get("note"):
        lines += ["", f"Note: {seq['note']}"]
    return lines


def truth_free_lines(truth_free: dict | None) -> list[str]:
    """The truth-free evaluation's sections (:mod:`jaxpose.experiment.truth_free_report`)."""
    from jaxpose.experiment.truth_free_report import markdown_lines

    return markdown_lines(truth_free)


def markdown_report(report: dict, title: str) -> str:
    """Markdown of a run's report: methods against truth, per leg, per joint, reprojection."""
    lines = [f"# {title}", ""]
    exp = report.get("experiment", {})
    if exp:
        lines += [
            f"Session `{exp.get('session_name', '')}`, {report.get('n_frames', '?')} frames "
            f"tracked, calibration: {exp.get('calibration_source', '?')}.",
            "",
        ]
    ev = report.get("evaluation")
    ms = report.get("ms_per_frame") or {}
    if ev and ev.get("methods"):
        methods = ev["methods"]
        lines += ["## Joint error against truth (mm)", ""]
        rows = []
        for m, e in methods.items():
            rows.append(
                [
                    m,
                    _f(e["mean"]),
                    _f(e["median"]),
                    _f(e["p95"]),
                    _f(e["max"]),
                    str(e["frames_lost"]),
                    _f(ms.get(m), 2),
                ]
            )
        lines += _table(["method", "mean", "median", "p95", "max", "frames lost", "ms/frame"], rows)
        legs = list(next(iter(methods.values()))["per_leg"]) if methods else []
        lines += ["", "## Mean joint error per leg (mm)", ""]
        lines += _table(
            ["method", *legs],
            [[m, *(_f(e["per_leg"][g]["mean"]) for g in legs)] for m, e in methods.items()],
        )
        joints = list(next(iter(methods.values()))["per_joint"]) if methods else []
        lines += ["", "## Joint error per joint, root→tip (mean / p95, mm)", ""]
        rows = [(m, e["per_joint"]) for m, e in methods.items()]
        clicks = ev.get("clicks")
        if clicks:
            # what the clicks allow: every frame's roots inherit this unless re-estimated
            rows.append((f"clicks (frame {clicks['frame']}, triangulated)", clicks["per_joint"]))
        lines += _table(
            ["method", *(f"joint {j}" for j in joints)],
            [[m, *(f"{_f(pj[j]['mean'])} / {_f(pj[j]['p95'])}" for j in joints)] for m, pj in rows],
        )
        cover = ev.get("coverage")
        if cover:
            lines += ["", f"## Coverage of the {cover['level']:.0%} ellipsoids (last method)", ""]
            per = cover["per_joint"]
            lines += _table(
                ["all", *(f"joint {j}" for j in per), "median Mahalanobis²"],
                [
                    [
                        _f(cover["all"]),
                        *(_f(v) for v in per.values()),
                        _f(cover["median_mahalanobis2"], 2),
                    ]
                ],
            )
        al = ev.get("alignment") or {}
        if al:
            cams = list(al["center_error_mm"])
            lines += ["", "## Calibration against truth (after similarity alignment)", ""]
            lines += [f"Scale {al['scale']:.6f}.", ""]
            lines += _table(
                ["", *cams],
                [
                    ["centre error (mm)", *(_f(al["center_error_mm"][c]) for c in cams)],
                    ["rotation error (deg)", *(_f(al["rotation_error_deg"][c], 4) for c in cams)],
                ],
            )
    lines += truth_free_lines((ev or {}).get("truth_free"))
    lines += _anatomy_lines(report.get("sequence") or {})
    rms = report.get("reprojection_rms_px") or {}
    if rms:
        lines += ["", "## Reprojection RMS per camera (px)", ""]
        cams = sorted({c for v in rms.values() for c in v})
        lines += _table(["", *cams], [[k, *(_f(v.get(c)) for c in cams)] for k, v in rms.items()])
    conv = report.get("convergence") or {}
    if conv:
        lines += ["", "## Convergence", ""]
        lines += _table(
            ["fit", "legs solved", "legs total", "mean steps", "max steps"],
            [
                [k, str(v["solved"]), str(v["total"]), _f(v["mean_steps"], 1), str(v["max_steps"])]
                for k, v in conv.items()
            ],
        )
    timings = report.get("timings_s") or {}
    if timings:
        lines += ["", "## Timings (s)", ""]
        lines += _table(list(timings), [[_f(v, 2) for v in timings.values()]])
    flagged = report.get("flagged_frames") or []
    lines += ["", f"Frames flagged: {len(flagged)}."]
    return "\n".join(lines) + "\n"
