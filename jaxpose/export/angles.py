"""Joint angles as CSV for R and spreadsheets: one row per frame and leg, degrees.

Columns ``frame, time_s, leg`` then one per middle joint, named by the two segments it joins
(``coxa_femur_deg``, ``femur_tibia_deg``, ``tibia_metatarsus_deg`` for 5-joint legs): the
interior angle, 180 = straight. ``NA`` where a joint is unknown (R's and pandas' missing value).

A skeleton run's CSV has one row per frame: ``frame, time_s``, then one column per angle at
each node with two or more edges, between each pair of them, named by its two neighbours
around it (``neck-elbow_L-paw_L_deg``: the angle at ``elbow_L``).
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from jaxpose.export.common import ExportData
from jaxpose.report.gait import angle_names, joint_angles
from jaxpose.skeleton.angles import angle_name, angle_triples, node_angles


def columns(n_joints: int) -> list[str]:
    """The CSV's header for legs of ``n_joints`` joints."""
    return ["frame", "time_s", "leg"] + [
        f"{a}_{b}_deg" for a, b in (name.split("-") for name in angle_names(n_joints))
    ]


def write(data: ExportData, path: str | Path) -> Path:
    """Write the joint angles of ``data`` as CSV at ``path`` (as given: ``export_run`` moves
    it into place)."""
    if data.skeleton is not None:
        return _write_nodes(data, Path(path))
    angles = joint_angles(data.joints)  # (frames, legs, J-2)
    buffer = io.StringIO()
    out = csv.writer(buffer, lineterminator="\n")
    out.writerow(columns(data.n_joints))
    for t in range(len(angles)):
        for i, leg in enumerate(data.legs):
            values = ["NA" if not np.isfinite(a) else repr(float(a)) for a in angles[t, i]]
            out.writerow([t, repr(t / data.fps), leg, *values])
    path = Path(path)
    path.write_text(buffer.getvalue(), encoding="utf-8")
    return path


def node_columns(data: ExportData) -> list[str]:
    """A skeleton run's header: frame, time_s, then ``<a>-<node>-<b>_deg`` per angle."""
    return ["frame", "time_s"] + [f"{angle_name(t)}_deg" for t in angle_triples(data.skeleton)]


def _write_nodes(data: ExportData, path: Path) -> Path:
    angles = node_angles(data.flat(), data.skeleton)  # (frames, angles)
    buffer = io.StringIO()
    out = csv.writer(buffer, lineterminator="\n")
    out.writerow(node_columns(data))
    for t, row in enumerate(angles):
        values = ["NA" if not np.isfinite(a) else repr(float(a)) for a in row]
        out.writerow([t, repr(t / data.fps), *values])
    path.write_text(buffer.getvalue(), encoding="utf-8")
    return path
