"""C3D through ezc3d: one marker per joint (``L1_0`` ..), then per body point, mm, at the
capture rate.

C3D stores coordinates as 32-bit floats (to ~2e-5 mm at 300 mm from the origin). A joint not
estimated in a frame is written as C3D marks a missing marker: residual -1 (its coordinates
0); ezc3d reads it back as NaN. Where the run kept each joint's covariance, a known marker's
residual is the joint's RMS standard deviation ``sqrt(trace(C) / 3)`` in mm, to within 1/255 of
the largest (a C3D residual is one byte times ``POINT:SCALE``). ezc3d reports success for a file
a full disk cut short: its size is checked against its header.
"""

from __future__ import annotations

import errno
from pathlib import Path

import numpy as np

from jaxpose.export.common import ExportData


def write(data: ExportData, path: str | Path) -> Path:
    """Write ``data`` as a C3D file at ``path`` (as given: ``export_run`` moves it into place;
    ezc3d adds ".c3d" to a name without it)."""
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
        else f"jaxpose {data.method}, node {kp}"
        if data.skeleton is not None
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
    c3d.write(str(path))
    _check_complete(path, n_frames=flat.shape[0], n_markers=flat.shape[1])
    return path


def _check_complete(path: Path, n_frames: int, n_markers: int) -> None:
    """ezc3d reports success for a file a full disk cut short: check the file against its
    header. The header's ``DATA_START`` block is set last (a cut file keeps the placeholder,
    not past the parameters' first block); the data that follow it are 4 float32 per marker
    and frame (no analog channels), padded to whole 512-byte blocks."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        header = f.read(18)
    complete = len(header) == 18 and header[1] == 0x50
    if complete:
        parameter_start = header[0]
        data_start = int.from_bytes(header[16:18], "little")
        data_blocks = -(-n_frames * n_markers * 16 // 512)
        expected = (data_start - 1 + data_blocks) * 512
        complete = data_start > parameter_start >= 1 and size >= expected
    if not complete:
        raise OSError(
            errno.ENOSPC,
            f"the C3D writer stopped short after {size} bytes: the disk is likely full",
            str(path),
        )
