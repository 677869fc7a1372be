"""Joint angles of any skeleton: at each node with two or more edges, the angle between each
pair of its edges, named by the node and its two neighbours. Pure NumPy."""

from __future__ import annotations

import numpy as np

from jaxpose.skeleton.graph import Skeleton


def angle_triples(skeleton: Skeleton) -> tuple[tuple[str, str, str], ...]:
    """``(a, node, b)`` for each node with two or more edges and each pair ``a, b`` of its
    neighbours (in node order): the angle at ``node`` between its edges to ``a`` and ``b``."""
    order = {n: i for i, n in enumerate(skeleton.nodes)}
    neighbours: dict[str, list[str]] = {n: [] for n in skeleton.nodes}
    for a, b in skeleton.edges:
        neighbours[a].append(b)
        neighbours[b].append(a)
    out = []
    for node in skeleton.nodes:
        nb = sorted(neighbours[node], key=order.__getitem__)
        out += [(a, node, b) for i, a in enumerate(nb) for b in nb[i + 1 :]]
    return tuple(out)


def angle_name(triple: tuple[str, str, str]) -> str:
    """``"Hip-Knee-Ankle"``: the angle at the middle node."""
    return "-".join(triple)


def node_angles(
    points: np.ndarray, skeleton: Skeleton, triples: tuple[tuple[str, str, str], ...] | None = None
) -> np.ndarray:
    """Interior angles (deg) ``(frames, len(triples))`` of points ``(frames, N, 3)`` in the
    skeleton's node order; 180 = straight, NaN where a node of the triple is unknown."""
    triples = angle_triples(skeleton) if triples is None else triples
    if not triples:
        return np.zeros((len(points), 0))
    idx = {n: i for i, n in enumerate(skeleton.nodes)}
    a, m, b = (np.array([idx[t[k]] for t in triples]) for k in range(3))
    u = points[:, a] - points[:, m]
    v = points[:, b] - points[:, m]
    nu, nv = np.linalg.norm(u, axis=-1), np.linalg.norm(v, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.sum(u * v, axis=-1) / (nu * nv)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
