"""The truth-free evaluation shown: the console tables and report.md's sections."""

from __future__ import annotations

from typing import Any


def _f(v: Any, digits: int = 3) -> str:
    return "-" if v is None or v != v else f"{v:.{digits}f}"


def _edge_rows(edges: dict[str, dict[str, Any]]) -> list[list[str]]:
    return [
        [
            name,
            _f(e.get("median_mm")),
            _f(e.get("std_mm")),
            _f(e.get("p5_p95_mm")),
            _f(e.get("std_rel"), 4),
            _f(e.get("p5_p95_rel"), 4),
            str(e.get("n_frames", 0)),
        ]
        for name, e in edges.items()
    ]


EDGE_COLUMNS = ["edge", "median mm", "std mm", "p5-p95 mm", "std/median", "p5-p95/median", "frames"]


def tables(truth_free: dict[str, Any]) -> list[tuple[str, list[str], list[list[str]]]]:
    """The evaluation's tables: ``(title, columns, rows)`` each."""
    out = []
    entry = truth_free.get("leave_one_out")
    beside = truth_free.get("beside_truth") or {}
    if entry:
        thr = entry.get("confidence_threshold")
        title = (
            "reprojection error (px) of each camera's detections (confidence >= "
            f"{_f(thr, 2)}) against the points fitted without it"
        )
        cols = ["camera", "median", "mean", "p95", "n", "in-sample median"]
        if beside:
            cols.append("truth mm (fit without it)")
        rows = []
        for cam, e in entry["per_camera"].items():
            row = [cam, _f(e["median"]), _f(e["mean"]), _f(e["p95"]), str(e["n"])]
            row.append(_f(e["in_sample_median"]))
            if beside:
                row.append(_f(beside["per_camera"][cam]["loo_truth_mm_mean"]))
            rows.append(row)
        o, s = entry["overall"], entry["in_sample"]
        row = ["all", _f(o["median"]), _f(o["mean"]), _f(o["p95"]), str(o["n"]), _f(s["median"])]
        if beside:
            row.append(_f(beside.get("truth_mm_mean")))
        rows.append(row)
        out.append((title, cols, rows))
        cols = ["node", "median", "mean", "p95", "in-sample median"]
        if beside:
            cols += ["truth mm (run)", "truth mm (left out)"]
        rows = []
        for node, e in entry["per_node"].items():
            row = [node, _f(e["median"]), _f(e["mean"]), _f(e["p95"]), _f(e["in_sample_median"])]
            if beside:
                b = beside["per_node"][node]
                row += [_f(b["truth_mm_mean"]), _f(b["loo_truth_mm_mean"])]
            rows.append(row)
        out.append(("leave-one-out reprojection error per node (px, over the cameras)", cols, rows))
    elif truth_free.get("camera_residuals_px"):
        res = truth_free["camera_residuals_px"]
        cams = sorted({c for v in res.values() for c in v})
        rows = [[k, *(_f(v.get(c)) for c in cams)] for k, v in res.items()]
        out.append(("the run's reprojection RMS per camera (px)", ["", *cams], rows))
    edges = truth_free.get("edges") or {}
    if edges:
        title = f"edge length over frames (from {truth_free.get('edges_from', 'the run')})"
        out.append((title, EDGE_COLUMNS, _edge_rows(edges)))
    return out


def notes(truth_free: dict[str, Any]) -> list[str]:
    """The sentences that go with the tables."""
    lines = []
    if truth_free.get("leave_one_out_note"):
        lines.append(f"Leave one camera out: {truth_free['leave_one_out_note']}")
    entry = truth_free.get("leave_one_out")
    if entry:
        secs = entry.get("seconds") or {}
        lines.append(
            f"Refit without each camera: {entry.get('fit')}; {sum(secs.values()):.1f} s for "
            f"{len(secs)} cameras, {entry.get('compiles_after_first')} compilations after the "
            "first fit."
        )
        for cam, why in (entry.get("failed") or {}).items():
            lines.append(f"Camera {cam} could not be left out (its figures are empty): {why}")
    beside = truth_free.get("beside_truth")
    if beside:
        lines.append(
            "How the truth-free figure tracks the true error: Spearman "
            f"{_f(beside.get('spearman_nodes'), 2)} (Pearson {_f(beside.get('pearson_nodes'), 2)})"
            " across nodes (left-out px vs the run's truth mm), Spearman "
            f"{_f(beside.get('spearman_cameras'), 2)} across cameras (left-out px vs the truth "
            "mm of the fit without that camera)."
        )
    return lines


def markdown_lines(truth_free: dict[str, Any] | None) -> list[str]:
    """report.md's truth-free sections (none without an evaluation)."""
    if not truth_free:
        return []
    lines = ["", "## Truth-free evaluation", ""]
    for note in notes(truth_free):
        lines += [note, ""]
    for title, cols, rows in tables(truth_free):
        lines += [f"### {title[0].upper()}{title[1:]}", ""]
        lines.append("| " + " | ".join(cols) + " |")
        lines.append("|" + "---|" * len(cols))
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        lines.append("")
    return lines


def print_truth_free(truth_free: dict[str, Any], title: str) -> None:
    """The truth-free evaluation on the console (rich tables)."""
    from rich.console import Console
    from rich.table import Table

    console = Console(highlight=False, soft_wrap=True)
    console.print(f"[bold]{title}[/bold]")
    for name, cols, rows in tables(truth_free):
        table = Table(title=name)
        for i, col in enumerate(cols):
            table.add_column(col, justify="left" if i == 0 else "right")
        for row in rows:
            table.add_row(*row)
        console.print(table)
    for note in notes(truth_free):
        console.print(note, markup=False)
