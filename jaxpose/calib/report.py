"""The calibration report: errors per camera and per view, the board as referee (mm), and the
rig drawn in 3D (``calibration_report.png``); the same figures in ``calibration_report.json``."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from jaxpose.geometry.align import rig_centres
from jaxpose.io.atomic import atomic_path, write_text


def _axes_world(rig) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(np.array(rig.rvec, dtype=float)).as_matrix()


def _json_safe(value):
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return _json_safe(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Path):
        return str(value)
    return value


def report_dict(result) -> dict:
    """What ``calibration_report.json`` holds: the [metadata] of calibration.toml, each
    rejected view, and the board score of every instant."""
    out = dict(result.metadata)
    out["rejected"] = [
        {"camera": r.camera, "instant": r.instant, "source": r.source, "reason": r.reason}
        | ({"rms_px": r.rms_px} if math.isfinite(r.rms_px) else {})
        for r in result.rejected
    ]
    score = result.board_score
    if score is not None:
        out["board_per_instant"] = [
            {"instant": s.instant, "rms_mm": s.rms_mm, "max_mm": s.max_mm, "cameras": s.cameras}
            for s in score.per_instant
        ]
    return _json_safe(out)


def write_report_json(path: str | Path, result) -> Path:
    """Write ``calibration_report.json`` atomically (NaN as null)."""
    return write_text(path, json.dumps(report_dict(result), indent=1) + "\n")


def report_figure(result):
    """The report's matplotlib figure (see :func:`draw_report`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    names = list(result.rig.names)
    fig = plt.figure(figsize=(18, 5))
    grid = fig.add_gridspec(1, 4, width_ratios=(1, 1, 1, 1.25), wspace=0.3)
    ax1 = fig.add_subplot(grid[0])
    rms = [result.camera_rms_px[n] for n in names]
    views = [result.views_per_camera[n] for n in names]
    bars = ax1.bar(names, rms, color="tab:blue")
    for b, v in zip(bars, views, strict=False):
        ax1.annotate(
            f"{v} views",
            (b.get_x() + b.get_width() / 2, b.get_height()),
            ha="center",
            va="bottom",
            fontsize=8,
        )
    ax1.set_ylabel("RMS corner error (px)")
    ax1.set_title(f"per camera (all: {result.rms_px:.3f} px)")

    ax2 = fig.add_subplot(grid[1])
    rejected = {(r.camera, r.instant) for r in result.rejected}
    det = result.detections
    for c, name in enumerate(names):
        vals = result.view_rms_px[c]
        idx = np.nonzero(np.isfinite(vals))[0]
        bad = np.array([(name, det.instants[i]) in rejected for i in idx]) if det else None
        jitter = c + np.linspace(-0.25, 0.25, max(len(idx), 1))[: len(idx)]
        if bad is not None and bad.any():
            ax2.scatter(jitter[bad], vals[idx][bad], s=10, color="tab:red", marker="x")
        good = ~bad if bad is not None else np.ones(len(idx), bool)
        ax2.scatter(jitter[good], vals[idx][good], s=6, color="tab:blue")
    ax2.set_xticks(range(len(names)), names)
    ax2.set_yscale("log")
    ax2.set_ylabel("RMS per view (px)")
    ax2.set_title(f"per view ({len(result.rejected)} rejected, red)")

    ax4 = fig.add_subplot(grid[2])
    score = getattr(result, "board_score", None)
    if score is not None and score.instants:
        per = sorted(score.per_instant, key=lambda s: s.instant)
        ax4.bar(range(len(per)), [s.rms_mm for s in per], color="tab:green", width=0.8)
        worst = {s.instant for s in score.per_instant[:3]}
        for i, s in enumerate(per):
            if s.instant in worst:
                ax4.annotate(
                    s.instant, (i, s.rms_mm), ha="center", va="bottom", fontsize=7, rotation=90
                )
        ax4.axhline(score.median_mm, color="k", lw=0.8, ls="--")
        ax4.set_xlabel("board instant")
        ax4.xaxis.set_major_locator(MaxNLocator(6, integer=True))
        ax4.set_title(
            f"board as referee: {score.rms_mm:.3f} mm RMS, {score.median_mm:.3f} median\n"
            f"adjacent corners {score.square_bias_mm:+.3f} ± {score.square_error_mm:.3f} mm "
            "off the square",
            fontsize=10,
        )
    else:
        ax4.set_title("board as referee: no instant seen by two cameras", fontsize=10)
    ax4.set_ylabel("board fitted to the triangulated corners, RMS (mm)")

    ax3 = fig.add_subplot(grid[3], projection="3d")
    centres = rig_centres(result.rig)
    rots = _axes_world(result.rig)
    span = max(np.ptp(centres, axis=0).max(), 1.0)
    precision = getattr(result, "precision", None)
    for c, name in enumerate(names):
        z = rots[c][2]
        ax3.quiver(*centres[c], *(0.15 * span * z), color="tab:orange")
        sd = float(precision.centre_sd_mm[c]) if precision is not None else 0.0
        # each camera's centre standard error (the reference camera's is 0 by definition)
        ax3.text(*centres[c], f"{name} ±{sd:.3g} mm" if sd > 0 else name, fontsize=8)
    ax3.scatter(*centres.T, color="tab:orange", s=20)
    poses = result.board_poses
    ok = np.all(np.isfinite(poses), axis=1)
    if ok.any():
        centre = result.board_points.mean(0)
        from scipy.spatial.transform import Rotation

        pts = Rotation.from_rotvec(poses[ok, :3]).apply(centre) + poses[ok, 3:]
        ax3.scatter(*pts.T, color="tab:green", s=4)
    # few, small ticks: the default's crowd overlaps on a panel this size
    for axis in (ax3.xaxis, ax3.yaxis, ax3.zaxis):
        axis.set_major_locator(MaxNLocator(4))
    ax3.tick_params(labelsize=7, pad=1)
    ax3.set_xlabel("x (mm)", labelpad=2)
    ax3.set_ylabel("y (mm)", labelpad=2)
    ax3.set_zlabel("z (mm)", labelpad=2)
    # shrink the box so that the z label stays inside the panel
    ax3.set_box_aspect(None, zoom=0.8)
    ax3.set_title(
        f"rig and {int(ok.sum())} boards (world = {names[0]} frame)"
        if result.metadata.get("reference_camera") is None
        else f"rig, {int(ok.sum())} boards; world = {result.metadata['reference_camera']}",
        fontsize=10,
    )
    fig.subplots_adjust(left=0.04, right=0.99, bottom=0.12, top=0.86)
    return fig


def draw_report(path: str | Path, result) -> Path:
    """Draw ``calibration_report.png``: RMS per camera and per view, the board score per
    instant, the rig and boards in 3D.

    Args:
        path: the PNG to write (atomically).
        result: a :class:`jaxpose.calib.pipeline.CalibrationResult`.
    """
    import matplotlib.pyplot as plt

    fig = report_figure(result)
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)
    return path
