"""Which node-frames of a skeleton run get a 3D point, and why the others do not.

A node-frame is *measured* where two or more cameras detected the node. It is *supported*
where it is measured, or a member of a rigid group of which three or more members are
measured (the group's shape places it), or seen by one camera with an edge neighbour measured
(its ray and the edge's length place it). A run of unsupported frames no longer than
``max_gap`` next to a supported frame is bridged by the fit's step prior. Everything else is
NaN, each node's count and reason stated. Pure NumPy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jaxpose.skeleton import Skeleton

MAX_GAP = 10
"""Frames in a row a node may go unsupported and still be placed by the step prior."""


@dataclass(frozen=True)
class NodeSupport:
    """Per node-frame ``(frames, N)``: ``placed`` (has a 3D point), ``measured`` (two or more
    views); ``unplaced``: one entry per node with NaN frames: node, frames, why."""

    placed: np.ndarray
    measured: np.ndarray
    unplaced: tuple[dict, ...]

    def summary(self) -> dict:
        """report.json's ``nodes`` entry."""
        total = int(self.placed.size)
        return {
            "node_frames": total,
            "measured": int(self.measured.sum()),
            "placed_from_neighbours_or_time": int((self.placed & ~self.measured).sum()),
            "not_placed": int((~self.placed).sum()),
            "unplaced": list(self.unplaced),
        }


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[start, end)`` of each run of True."""
    edges = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))


def node_support(views: np.ndarray, skeleton: Skeleton, max_gap: int = MAX_GAP) -> NodeSupport:
    """Decide each node-frame from ``views`` ``(frames, N)``, the number of cameras that
    detected each node in each frame."""
    views = np.asarray(views)
    measured = views >= 2
    supported = measured.copy()
    idx = {n: i for i, n in enumerate(skeleton.nodes)}
    for members in skeleton.rigid.values():
        cols = [idx[n] for n in members]
        if len(cols) >= 3:
            enough = measured[:, cols].sum(axis=1) >= 3
            supported[:, cols] |= enough[:, None]
    for a, b in skeleton.edges:
        i, j = idx[a], idx[b]
        supported[:, i] |= (views[:, i] >= 1) & measured[:, j]
        supported[:, j] |= (views[:, j] >= 1) & measured[:, i]
    placed = supported.copy()
    n_frames = len(views)
    for n in range(views.shape[1]):
        if not supported[:, n].any():
            continue
        for a, b in _runs(~supported[:, n]):
            if b - a <= max_gap and (a > 0 or b < n_frames):
                placed[a:b, n] = True
    unplaced = []
    for n, name in enumerate(skeleton.nodes):
        missing = int((~placed[:, n]).sum())
        if not missing:
            continue
        if not supported[:, n].any():
            why = "never seen by two cameras (nor placed by its rigid group or an edge)"
        else:
            why = (
                f"seen by fewer than two cameras for more than {max_gap} frames in a row "
                "(too long a gap for the step prior to bridge)"
            )
        unplaced.append({"node": name, "frames": missing, "why": why})
    return NodeSupport(placed, measured, tuple(unplaced))


def unplaced_lines(nodes: dict | None) -> list[str]:
    """One sentence per node of report.json's ``nodes`` entry that has NaN frames."""
    if not nodes:
        return []
    return [
        f"node {u['node']!r}: no 3D point in {u['frames']} frame(s), {u['why']}."
        for u in nodes.get("unplaced", [])
    ]
