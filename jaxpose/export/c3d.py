"""C3D through ezc3d: one marker per joint (``L1_0`` ..), then per body point, mm, at the
capture rate.

C3D stores coordinates as 32-bit floats (to ~2e-5 mm at 300 mm from the origin). A joint not
estimated in a frame is written as C3D marks a missing marker: residual -1 (its coordinates
0); ezc3d reads it back as NaN. Where the run kept each joint's covariance, a known marker's
residual is the joint's RMS standard deviation ``sqrt(trace(C) / 3)`` in mm, to within 1/255 of
the largest (a C3D residual is one byte times ``POINT:SCALE``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxpose.export.common import ExportData
from jaxpose.io.atomic import atomic_path


def write(data: ExportData, path: str | Path) -> Path:
    """Write ``data`` as a C3D file at ``path``."""
    import ezc3d

    path = Path(path)
    flat = data.flat()  # (frames, markers, 3)
    known = np.all(np.isfinite(flat), axis=-1)
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [data.fps]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = data.keypoints
    c3d["parameters"]["POINT"]["DESCRIPTIONS"]["value"] = [
        f"jaxpose {data.method}, body point {kp}"
        if kp in data.body_names
        else f"jaxpose {data.method}, leg {kp.rsplit('_', 1)[0]} joint {kp.rsplit('_', 1)[1]}"
        for kp in data.keypoints
    ]
    points = np.ones((4, flat.shape[1], flat.shape[0]))
    points[:3] = np.where(known[..., None], flat, 0.0).transpose(2, 1, 0)
    c3d["data"]["points"] = points
    # residual: -1 = missing (the C3D convention); else the joint's RMS standard deviation
    # (mm, from the run's covariance; 0 where the run has none)
    std = data.rms_std()
    quality = np.zeros(known.shape) if std is None else np.where(np.isfinite(std), std, 0.0)
    residuals = np.where(known, quality, -1.0).T[None]
    if quality[known].max(initial=0.0) > 0:
        # a float C3D keeps a residual as one byte times |POINT:SCALE| (the coordinates are
        # floats, only the scale's sign marks them so): 255 steps up to the largest
        step = float(quality[known].max()) / 255.0
        c3d["parameters"]["POINT"]["SCALE"]["value"] = [-step]
    c3d["data"]["meta_points"] = {
        "residuals": residuals,
        "camera_masks": np.zeros((7,) + residuals.shape[1:], bool),
    }
    c3d.add_parameter("POINT", "UNITS", ["mm"])
    # ezc3d adds ".c3d" to a name without it: the temporary keeps the suffix
    with atomic_path(path, suffix=".c3d") as tmp:
        c3d.write(str(tmp))
    return path
