"""Discrete curve evolution (Latecki & Lakämper) of a closed contour.

Repeatedly removes the vertex of least relevance ``K = β l1 l2 / (l1 + l2)`` (β the turning
angle, l1 and l2 the adjacent edge lengths over the original perimeter) until ``n_vertices``
remain or the least relevance exceeds ``max_relevance``. Only the two neighbours of a removed
vertex change relevance. A vertex is *blocked* while another vertex lies strictly inside the
triangle (prev, v, next): removing it would make the polygon cross itself and cut off real tips.

The loop is compiled with numba when it is available (a few ms for a 2000-point contour);
without numba the same code runs as plain Python (slow but equal).
"""

from __future__ import annotations

import math

import numpy as np

try:  # numba comes with skan; the loop is plain Python without it
    from numba import njit
except ImportError:  # pragma: no cover

    def njit(*args, **kwargs):
        if args and callable(args[0]):
            return args[0]
        return lambda f: f


@njit(cache=True, nogil=True)
def _relevance(px, py, pv, pn, i, perimeter):
    a, c = pv[i], pn[i]
    ax, ay = px[i] - px[a], py[i] - py[a]
    bx, by = px[c] - px[i], py[c] - py[i]
    l1 = math.sqrt(ax * ax + ay * ay)
    l2 = math.sqrt(bx * bx + by * by)
    if l1 == 0.0 or l2 == 0.0:
        return 0.0
    cross = ax * by - ay * bx
    dot = ax * bx + ay * by
    beta = abs(math.atan2(cross, dot))
    l1 /= perimeter
    l2 /= perimeter
    return beta * l1 * l2 / (l1 + l2)


@njit(cache=True, nogil=True)
def _blocked(px, py, pv, pn, alive, i, bx0, by0, grid, cell, gw, gh):
    a, c = pv[i], pn[i]
    x0, y0, x1, y1, x2, y2 = px[a], py[a], px[i], py[i], px[c], py[c]
    area = (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0)
    if abs(area) < 1e-9:
        return False
    s = 1.0 if area > 0 else -1.0
    lo_x, hi_x = min(x0, x1, x2), max(x0, x1, x2)
    lo_y, hi_y = min(y0, y1, y2), max(y0, y1, y2)
    gx0 = max(int((lo_x - bx0) / cell), 0)
    gx1 = min(int((hi_x - bx0) / cell), gw - 1)
    gy0 = max(int((lo_y - by0) / cell), 0)
    gy1 = min(int((hi_y - by0) / cell), gh - 1)
    base = gw * gh
    for gy in range(gy0, gy1 + 1):
        for gx in range(gx0, gx1 + 1):
            j = grid[gy * gw + gx]
            while j >= 0:
                if alive[j] and j != a and j != i and j != c:
                    qx, qy = px[j], py[j]
                    if lo_x <= qx <= hi_x and lo_y <= qy <= hi_y:
                        d0 = s * ((x1 - x0) * (qy - y0) - (y1 - y0) * (qx - x0))
                        d1 = s * ((x2 - x1) * (qy - y1) - (y2 - y1) * (qx - x1))
                        d2 = s * ((x0 - x2) * (qy - y2) - (y0 - y2) * (qx - x2))
                        if d0 > 1e-9 and d1 > 1e-9 and d2 > 1e-9:
                            return True
                j = grid[base + j]
    return False


@njit(cache=True, nogil=True)
def _evolve(px, py, n_keep, max_relevance, perimeter):
    n = px.shape[0]
    pv = np.empty(n, np.int64)
    pn = np.empty(n, np.int64)
    for i in range(n):
        pv[i] = (i - 1) % n
        pn[i] = (i + 1) % n
    if perimeter == 0.0:
        perimeter = 1.0
    alive = np.ones(n, np.bool_)
    # bucket grid: grid[cell] = first point of a cell, grid[gw * gh + j] = next point after j
    bx0, by0 = px.min(), py.min()
    cell = 8.0
    gw = int((px.max() - bx0) / cell) + 1
    gh = int((py.max() - by0) / cell) + 1
    grid = np.full(gw * gh + n, -1, np.int64)
    for j in range(n):
        g = int((py[j] - by0) / cell) * gw + int((px[j] - bx0) / cell)
        grid[gw * gh + j] = grid[g]
        grid[g] = j
    rel = np.empty(n, np.float64)
    for i in range(n):
        rel[i] = _relevance(px, py, pv, pn, i, perimeter)
    blocked_stamp = np.full(n, -1, np.int64)
    count = n
    step = 0
    while count > n_keep and count > 3:
        best = -1
        best_rel = np.inf
        # least relevance among the vertices not known to be blocked at this step
        while True:
            best = -1
            best_rel = np.inf
            for i in range(n):
                if alive[i] and blocked_stamp[i] != step and rel[i] < best_rel:
                    best_rel = rel[i]
                    best = i
            if best < 0:
                break
            if _blocked(px, py, pv, pn, alive, best, bx0, by0, grid, cell, gw, gh):
                blocked_stamp[best] = step
                continue
            break
        if best < 0 or best_rel > max_relevance:
            break
        a, c = pv[best], pn[best]
        pn[a] = c
        pv[c] = a
        alive[best] = False
        count -= 1
        rel[a] = _relevance(px, py, pv, pn, a, perimeter)
        rel[c] = _relevance(px, py, pv, pn, c, perimeter)
        step += 1
    return alive, rel


def evolve_contour(
    contour: np.ndarray, n_vertices: int = 16, max_relevance: float = np.inf
) -> np.ndarray:
    """Indices (ascending) of the contour points that survive DCE.

    Args:
        contour: ``(n, 2)`` ordered closed contour (x, y), e.g. from ``cv2.findContours``
            with ``CHAIN_APPROX_NONE``.
        n_vertices: stop when this many vertices remain.
        max_relevance: or stop when the least relevance exceeds this.
    """
    pts = np.asarray(contour, dtype=np.float64).reshape(-1, 2)
    if len(pts) <= max(n_vertices, 3):
        return np.arange(len(pts))
    edge_in = pts - np.roll(pts, 1, axis=0)
    edge_out = np.roll(pts, -1, axis=0) - pts
    perimeter = float(np.sum(np.hypot(edge_out[:, 0], edge_out[:, 1])))
    # the points inside straight runs have relevance 0 and stay 0 while others go, so the
    # evolution removes them first, all of them (they are never blocked): skip that phase
    # (half of a pixel contour; the loop is quadratic in the points)
    straight = (edge_in[:, 0] * edge_out[:, 1] == edge_in[:, 1] * edge_out[:, 0]) & (
        np.sum(edge_in * edge_out, axis=1) > 0
    )
    index = np.flatnonzero(~straight)
    if len(index) <= max(n_vertices, 3) or max_relevance < 0:
        index = np.arange(len(pts))
    alive, _ = _evolve(
        np.ascontiguousarray(pts[index, 0]),
        np.ascontiguousarray(pts[index, 1]),
        int(n_vertices),
        float(max_relevance),
        perimeter,
    )
    return index[alive]


def convex_vertices(polygon: np.ndarray) -> np.ndarray:
    """Boolean mask of the convex vertices of a closed polygon ``(k, 2)``.

    Convex = the turn at the vertex has the sign of the polygon's orientation (its signed
    area); a majority vote over turns ties on real shapes, the area never does.
    """
    p = np.asarray(polygon, dtype=np.float64)
    prev = np.roll(p, 1, axis=0)
    nxt = np.roll(p, -1, axis=0)
    a = p - prev
    b = nxt - p
    turn = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    area = 0.5 * np.sum(p[:, 0] * nxt[:, 1] - nxt[:, 0] * p[:, 1])
    return np.sign(turn) == np.sign(area)


__all__ = ["convex_vertices", "evolve_contour"]
