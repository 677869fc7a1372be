"""SLEAP analysis ``.h5`` files written from label arrays (the layout ``sleap-convert --format
analysis`` writes and :mod:`jaxpose.io.keypoints` reads): NaN where a point is not labelled,
one row per frame, the skeleton's nodes and edges carried in the file."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxpose.io.atomic import atomic_path


def write_analysis_h5(
    path: Path,
    points_2d: np.ndarray,
    nodes: tuple[str, ...],
    edges: tuple[tuple[str, str], ...],
    scores: np.ndarray | None = None,
) -> Path:
    """One camera's ``(frames, nodes, 2)`` px as a one-track analysis file.

    ``scores`` ``(frames, nodes)``: default 1 where a point is labelled, 0 where it is NaN.
    """
    import h5py

    points_2d = np.asarray(points_2d, float)
    seen = np.all(np.isfinite(points_2d), axis=-1)
    if scores is None:
        scores = seen.astype(float)
    index = {n: i for i, n in enumerate(nodes)}
    edge_inds = np.array([[index[a], index[b]] for a, b in edges], dtype=np.int64).reshape(-1, 2)
    with atomic_path(path, suffix=".h5.tmp") as tmp:
        with h5py.File(tmp, "w") as f:
            f["tracks"] = np.transpose(points_2d, (2, 1, 0))[None]  # tracks, 2, nodes, frames
            f["point_scores"] = np.asarray(scores, float).T[None]  # tracks, nodes, frames
            f["instance_scores"] = np.where(seen.any(-1), 1.0, np.nan)[None]
            f["tracking_scores"] = np.zeros((1, len(points_2d)))
            f["track_occupancy"] = seen.any(-1).astype(np.uint8)[:, None]  # frames, tracks
            f["node_names"] = [n.encode() for n in nodes]
            f["edge_names"] = [(a.encode(), b.encode()) for a, b in edges]
            f["edge_inds"] = edge_inds
            f["track_names"] = [b"track_0"]
    return path
