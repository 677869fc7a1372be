"""The calibration report: errors per camera and per view, and the rig drawn in 3D (PNG)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxpose.geometry.align import rig_centres
from jaxpose.io.atomic import atomic_path


def _axes_world(rig) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(np.array(rig.rvec, dtype=float)).as_matrix()


def draw_report(path: str | Path, result) -> Path:
    """Draw ``calibration_report.png``: RMS per camera, RMS per view, the rig and boards in 3D.

    Args:
        path: the PNG to write (atomically).
        result: a :class:`jaxpose.calib.pipeline.CalibrationResult`.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(result.rig.names)
    fig = plt.figure(figsize=(14, 5))
    ax1 = fig.add_subplot(1, 3, 1)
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

    ax2 = fig.add_subplot(1, 3, 2)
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

    ax3 = fig.add_subplot(1, 3, 3, projection="3d")
    centres = rig_centres(result.rig)
    rots = _axes_world(result.rig)
    span = max(np.ptp(centres, axis=0).max(), 1.0)
    for c, name in enumerate(names):
        z = rots[c][2]
        ax3.quiver(*centres[c], *(0.15 * span * z), color="tab:orange")
        ax3.text(*centres[c], name, fontsize=8)
    ax3.scatter(*centres.T, color="tab:orange", s=20)
    poses = result.board_poses
    ok = np.all(np.isfinite(poses), axis=1)
    if ok.any():
        centre = result.board_points.mean(0)
        from scipy.spatial.transform import Rotation

        pts = Rotation.from_rotvec(poses[ok, :3]).apply(centre) + poses[ok, 3:]
        ax3.scatter(*pts.T, color="tab:green", s=4)
    ax3.set_xlabel("x (mm)")
    ax3.set_ylabel("y (mm)")
    ax3.set_zlabel("z (mm)")
    ax3.set_title(
        f"rig and {int(ok.sum())} boards (world = {names[0]} frame)"
        if result.metadata.get("reference_camera") is None
        else f"rig, {int(ok.sum())} boards; world = {result.metadata['reference_camera']}"
    )
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)
    return path
