"""Run the default experiment and the loss-term ablations, then draw the comparison figures.

    python experiments/compare_methods.py out/figures
    python experiments/compare_methods.py out/figures --no-run    # only redraw from reports
    python experiments/compare_methods.py out/figures --configs configs/default.toml \
        configs/variants.toml    # the ablations as variants: one front-end pass for all

Writes into the given folder: ``errors_by_method.png`` (mean / median / p95 per method),
``errors_by_leg.png``, ``errors_by_joint.png`` and ``comparison.md`` (the table behind them).
The methods are the default run's fabrik, paper and joint, then the joint fit of each
ablation (``no_<term>``) and each variant of the runs.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def default_configs() -> list[Path]:
    return [
        REPO / "configs" / "default.toml",
        *sorted((REPO / "configs" / "ablations").glob("*.toml")),
    ]


def report_of(config: Path, run: bool) -> dict:
    from jaxpose.experiment.config import load_experiment
    from jaxpose.experiment.run import run_experiment

    if run:
        out = run_experiment(config)
    else:
        cfg = load_experiment(config)
        out = cfg.experiment.output or cfg.experiment.session / "runs" / cfg.experiment.run
    return json.loads((Path(out) / "report.json").read_text())


def collect(reports: dict[str, dict]) -> dict[str, dict]:
    """Method label → its error summary (and ms/frame), across the experiments.

    The first experiment gives every method under its own name; the others only what they
    change: their joint fit (labelled by the experiment) and their variants (by variant name).
    """
    rows: dict[str, dict] = {}
    for i, (name, rep) in enumerate(reports.items()):
        ev = rep.get("evaluation", {}).get("methods", {})
        ms = rep.get("ms_per_frame", {})
        for method, e in ev.items():
            if i == 0:
                label = method
            elif method in ("fabrik", "paper"):
                continue  # the same front end and FABRIK as the first experiment
            elif method == "joint":
                label = name
            else:
                label = method if method not in rows else f"{name}:{method}"
            rows[label] = {**e, "ms_per_frame": ms.get(method)}
    return rows


def _save(fig, path: Path) -> Path:
    """PNG written atomically (rendered to memory, then renamed into place)."""
    import io

    from jaxpose.io.atomic import write_bytes

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    return write_bytes(path, buf.getvalue())


def plot_methods(rows: dict[str, dict], folder: Path) -> Path:
    labels = list(rows)
    x = np.arange(len(labels))
    fig, ax = plt.subplots(figsize=(max(6, 0.9 * len(labels)), 4))
    for i, (stat, color) in enumerate((("mean", "C0"), ("median", "C1"), ("p95", "C3"))):
        vals = [rows[m][stat] if rows[m][stat] is not None else np.nan for m in labels]
        ax.bar(x + (i - 1) * 0.27, vals, 0.27, label=stat, color=color)
    ax.set_xticks(x, labels, rotation=30, ha="right")
    ax.set_ylabel("joint error (mm)")
    ax.set_title("Joint error against truth, per method")
    ax.legend()
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    path = folder / "errors_by_method.png"
    return _save(fig, path)


def plot_groups(rows: dict[str, dict], key: str, folder: Path, xlabel: str) -> Path:
    labels = list(rows)
    groups = list(next(iter(rows.values()))[key])
    x = np.arange(len(groups))
    width = 0.8 / max(len(labels), 1)
    fig, ax = plt.subplots(figsize=(max(6, 0.8 * len(groups) + 2), 4))
    for i, m in enumerate(labels):
        vals = [
            rows[m][key][g]["mean"] if rows[m][key][g]["mean"] is not None else np.nan
            for g in groups
        ]
        ax.bar(x - 0.4 + (i + 0.5) * width, vals, width, label=m)
    ax.set_xticks(x, groups if key == "per_leg" else [f"joint {g}" for g in groups])
    ax.set_xlabel(xlabel)
    ax.set_ylabel("mean joint error (mm)")
    ax.set_title(f"Mean joint error {'per leg' if key == 'per_leg' else 'per joint (root → tip)'}")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    path = folder / f"errors_by_{'leg' if key == 'per_leg' else 'joint'}.png"
    return _save(fig, path)


def table(rows: dict[str, dict]) -> str:
    def f(v, d=3):
        return "-" if v is None else f"{v:.{d}f}"

    lines = [
        "| method | mean (mm) | median (mm) | p95 (mm) | max (mm) | frames lost | ms/frame |",
        "|---|---|---|---|---|---|---|",
    ]
    for m, e in rows.items():
        lines.append(
            f"| {m} | {f(e['mean'])} | {f(e['median'])} | {f(e['p95'])} | "
            f"{f(e['max'])} | {e['frames_lost']} | {f(e['ms_per_frame'], 2)} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folder", type=Path, help="where the figures go")
    parser.add_argument(
        "--configs",
        type=Path,
        nargs="*",
        default=None,
        help="experiment configs (default: configs/default.toml + ablations)",
    )
    parser.add_argument("--no-run", action="store_true", help="read existing reports only")
    args = parser.parse_args(argv)
    configs = args.configs or default_configs()
    reports = {}
    for c in configs:
        name = c.stem
        print(f"== {c}", flush=True)
        reports[name] = report_of(c, run=not args.no_run)
    rows = collect(reports)
    if not rows:
        print("no evaluated methods in the reports", file=sys.stderr)
        return 1
    args.folder.mkdir(parents=True, exist_ok=True)
    from jaxpose.io.atomic import write_text

    paths = [
        plot_methods(rows, args.folder),
        plot_groups(rows, "per_leg", args.folder, "leg"),
        plot_groups(rows, "per_joint", args.folder, "joint"),
    ]
    md = table(rows)
    write_text(args.folder / "comparison.md", "# Methods against truth\n\n" + md)
    print(md)
    for p in paths:
        print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
