"""Skeletons pruned by discrete curve evolution (Bai, Latecki & Liu 2007), and their graphs.

The pruned skeleton is *grown*, not trimmed: a pixel of the silhouette is skeleton where its
nearest boundary point and a 4-neighbour's nearest boundary point lie on different contour arcs,
the arcs being the pieces of the contour between consecutive convex DCE vertices. A branch can
therefore only end at a convex DCE vertex, and boundary noise inside one arc (a wobble, a hair)
never sprouts a branch. The band of such pixels is thinned to one pixel with ``skeletonize``.

Graph work (endpoints, junctions, branch paths) goes through skan.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage
from skimage.morphology import skeletonize

from jaxpose.vision.dce import convex_vertices, evolve_contour


@dataclass(frozen=True)
class SkeletonResult:
    """A skeleton on a crop of the image.

    Attributes:
        skeleton: bool (h, w) one-pixel skeleton on the crop.
        offset: (x0, y0) of the crop in the image.
        endpoints: (k, 2) float (x, y) image px of the branch ends (after tip retraction).
        junctions: (m, 2) float (x, y) image px of pixels of degree >= 3.
        dce_vertices: list of (v, 2) image px DCE polygons (one per outer contour).
        convex: list of (v,) bool, convex vertices of each polygon.
    """

    skeleton: np.ndarray
    offset: tuple[int, int]
    endpoints: np.ndarray
    junctions: np.ndarray
    dce_vertices: list
    convex: list


def crop_box(mask: np.ndarray, margin: int = 4) -> tuple[int, int, int, int] | None:
    """(x0, y0, x1, y1) bounding box of the nonzero pixels plus ``margin``; None if empty."""
    pts = cv2.findNonZero((mask > 0).astype(np.uint8))
    if pts is None:
        return None
    x, y, w, h = cv2.boundingRect(pts)
    H, W = mask.shape[:2]
    return max(x - margin, 0), max(y - margin, 0), min(x + w + margin, W), min(y + h + margin, H)


def fill_small_holes(mask: np.ndarray, max_area: float) -> np.ndarray:
    """Fill the holes of a binary uint8 mask smaller than ``max_area`` px (in place, returned)."""
    contours, hierarchy = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    if hierarchy is None:
        return mask
    small = [
        c
        for c, h in zip(contours, hierarchy[0], strict=True)
        if h[3] >= 0 and cv2.contourArea(c) < max_area
    ]
    if small:
        cv2.drawContours(mask, small, -1, 1, -1)
    return mask


def _dce_polygons(mask: np.ndarray, n_vertices: int, max_relevance: float, min_contour: int):
    """DCE polygons (vertex indices, points, convex flags) of the outer contours of a mask."""
    contours, hierarchy = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    out = []
    for ci, contour in enumerate(contours):
        pts = contour.reshape(-1, 2)
        if hierarchy[0, ci, 3] >= 0 or len(pts) < min_contour:
            continue
        keep = evolve_contour(pts, n_vertices, max_relevance)
        out.append((keep, pts[keep], convex_vertices(pts[keep])))
    return contours, hierarchy, out


def arc_labels(
    mask: np.ndarray,
    n_vertices: int,
    max_relevance: float = np.inf,
    min_contour: int = 8,
    vertex_mask: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, list, list]:
    """Label every boundary pixel of ``mask`` by its contour arc between convex DCE vertices.

    Args:
        mask: uint8 0/1 silhouette (crop).
        n_vertices, max_relevance: DCE stopping rules.
        min_contour: shorter contours are one arc.
        vertex_mask: find the DCE vertices on this (e.g. an opened copy without hairs) and cut
            the arcs of ``mask``'s contour at the contour points nearest to them.

    Returns:
        boundary: (n, 2) int (x, y) boundary pixels (outer contours and holes).
        labels: (n,) int arc label of each (holes get a label of their own).
        polygons, convex: the DCE polygons of the outer contours and their convex flags.
    """
    contours, hierarchy, dce = _dce_polygons(mask, n_vertices, max_relevance, min_contour)
    if not contours:
        return np.zeros((0, 2), int), np.zeros(0, int), [], []
    outer = [
        ci for ci, c in enumerate(contours) if hierarchy[0, ci, 3] < 0 and len(c) >= min_contour
    ]
    if vertex_mask is None:
        cuts_of = {ci: keep[cv] for ci, (keep, _, cv) in zip(outer, dce, strict=True)}
        polygons = [p for _, p, _ in dce]
        convex = [cv for _, _, cv in dce]
    else:
        _, _, vdce = _dce_polygons(vertex_mask, n_vertices, max_relevance, min_contour)
        polygons = [p for _, p, _ in vdce]
        convex = [cv for _, _, cv in vdce]
        cuts_of = {ci: [] for ci in outer}
        if outer and vdce:
            pts = np.concatenate([contours[ci].reshape(-1, 2) for ci in outer])
            owner = np.concatenate([np.full(len(contours[ci]), ci) for ci in outer])
            start = {ci: 0 for ci in outer}
            acc = 0
            for ci in outer:
                start[ci] = acc
                acc += len(contours[ci])
            corners = np.concatenate([p[cv] for _, p, cv in vdce]).reshape(-1, 2)
            for q in corners:
                j = int(np.argmin(np.sum((pts - q) ** 2, axis=1)))
                cuts_of[owner[j]].append(j - start[owner[j]])
        cuts_of = {ci: np.unique(np.asarray(v, int)) for ci, v in cuts_of.items()}
    boundary, labels = [], []
    next_label = 1
    for ci, contour in enumerate(contours):
        pts = contour.reshape(-1, 2)
        cuts = cuts_of.get(ci)
        if cuts is None or len(cuts) < 2:
            arc = np.zeros(len(pts), int)
        else:
            # arc k runs from convex vertex k to convex vertex k+1 (the last wraps around)
            arc = np.searchsorted(cuts, np.arange(len(pts)), side="right") % len(cuts)
        boundary.append(pts)
        labels.append(arc + next_label)
        next_label += int(arc.max()) + 1
    return np.concatenate(boundary), np.concatenate(labels), polygons, convex


def grow_skeleton(mask: np.ndarray, boundary: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """The one-pixel skeleton of pixels whose nearest boundary arcs differ from a neighbour's."""
    inside = mask > 0
    if len(boundary) == 0:
        return np.zeros_like(inside)
    arc_image = np.zeros(mask.shape, np.int64)
    arc_image[boundary[:, 1], boundary[:, 0]] = labels
    src = np.ones(mask.shape, np.uint8)
    src[boundary[:, 1], boundary[:, 0]] = 0
    idx = ndimage.distance_transform_edt(src, return_distances=False, return_indices=True)
    nearest_arc = arc_image[idx[0], idx[1]]
    band = np.zeros_like(inside)
    right = (nearest_arc[:, :-1] != nearest_arc[:, 1:]) & inside[:, :-1] & inside[:, 1:]
    down = (nearest_arc[:-1, :] != nearest_arc[1:, :]) & inside[:-1, :] & inside[1:, :]
    band[:, :-1] |= right
    band[:, 1:] |= right
    band[:-1, :] |= down
    band[1:, :] |= down
    return skeletonize(band)


def raw_skeleton(mask: np.ndarray) -> np.ndarray:
    """Plain ``skeletonize`` of the silhouette (the unpruned baseline)."""
    return skeletonize(mask > 0)


def skeleton_graph_points(skeleton: np.ndarray) -> tuple[np.ndarray, np.ndarray, list]:
    """Endpoints, junction pixels and branch paths of a skeleton, through skan.

    Returns:
        endpoints: (k, 2) int (x, y) pixels of degree 1.
        junctions: (m, 2) int (x, y) pixels of degree >= 3.
        paths: list of (p, 2) int (x, y) branch paths that start or end at an endpoint,
            oriented from the endpoint inward.
    """
    from skan import Skeleton

    if skeleton.sum() < 2:
        ys, xs = np.nonzero(skeleton)
        return np.stack([xs, ys], 1), np.zeros((0, 2), int), []
    skel = Skeleton(skeleton.astype(bool))
    coords = skel.coordinates.astype(int)  # (n, 2) row, col
    degrees = skel.degrees
    ends = np.flatnonzero(degrees == 1)
    junc = np.flatnonzero(degrees >= 3)
    end_set = set(ends.tolist())
    paths = []
    for i in range(skel.n_paths):
        path = skel.path(i)
        if path[0] in end_set:
            paths.append(coords[path][:, ::-1])
        elif path[-1] in end_set:
            paths.append(coords[path[::-1]][:, ::-1])
    return coords[ends][:, ::-1], coords[junc][:, ::-1], paths


def skel_degree(skeleton: np.ndarray, p: np.ndarray) -> int:
    """Number of 8-neighbours of skeleton pixel ``p`` (x, y)."""
    x, y = int(p[0]), int(p[1])
    h, w = skeleton.shape
    win = skeleton[max(y - 1, 0) : min(y + 2, h), max(x - 1, 0) : min(x + 2, w)]
    return int(win.sum()) - int(skeleton[y, x])


def retract_tip(path: np.ndarray, dist: np.ndarray, max_px: float = 8.0) -> int:
    """How many pixels to drop from a branch's end so it stops at the centre of a round cap.

    The grown skeleton reaches the contour at the convex DCE vertex, a cap radius beyond the
    tip joint. Inside a round cap the distance to the boundary grows as fast as the arc
    length from the end; along the shaft it stays flat; so ``dist - s / 2`` peaks at the cap's
    centre (a pointed end, where it never grows faster than ``s / 2``, keeps its end).
    Only the first ``max_px`` of the branch are searched.
    """
    if len(path) < 2:
        return 0
    steps = np.hypot(*np.diff(path, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(steps)])
    n = max(int(np.searchsorted(s, max_px, side="right")), 1)
    # leave at least two pixels of the branch, so an endpoint stays an endpoint
    n = min(n, len(path) - 2) if len(path) > 2 else 1
    d = dist[path[:n, 1], path[:n, 0]]
    return int(np.argmax(d - 0.5 * s[:n]))


def _refine_end(
    path: np.ndarray,
    crop: np.ndarray,
    dist: np.ndarray,
    back_px: int = 6,
    max_back_px: float = 2.0,
) -> np.ndarray:
    """Sub-pixel tip: the end moved along its branch to one cap radius inside the outline.

    ``path`` runs from the (retracted) end into the branch. Along the branch's direction the
    outline lies ``b`` px ahead of the end; a round cap of radius ``r`` (the distance to the
    outline at the end) is centred ``b - r`` ahead. Measured on the synthetic session: the
    error along the leg drops from a median of -0.35 px (pixel steps, ±2 px) to -0.16 px.
    """
    end = path[0].astype(float)
    if len(path) < 3:
        return end
    u = end - path[min(back_px, len(path) - 1)]
    norm = np.hypot(*u)
    if norm < 1e-9:
        return end
    u /= norm
    h, w = crop.shape
    steps = np.arange(0.0, 12.0, 0.25)
    pts = end + steps[:, None] * u
    xi = np.clip(np.round(pts[:, 0]).astype(int), 0, w - 1)
    yi = np.clip(np.round(pts[:, 1]).astype(int), 0, h - 1)
    out = np.nonzero(crop[yi, xi] == 0)[0]
    if len(out) == 0:
        return end
    b = steps[out[0]] - 0.5
    r = float(dist[int(end[1]), int(end[0])]) - 0.5
    # ahead it never passes the outline; back, a blunt end (the abdomen's) moves at most
    # ``max_back_px`` (a refinement, not a relocation)
    return end + u * max(b - r, -max_back_px)


def _inside_distance(crop: np.ndarray) -> np.ndarray:
    """Exact distance to the outline inside a 0/1 crop (the crop's border counts as outside)."""
    return cv2.distanceTransform(np.pad(crop, 1), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]


def dce_skeleton(
    mask: np.ndarray,
    n_vertices: int = 16,
    max_relevance: float = np.inf,
    margin: int = 4,
    retract: bool = True,
    max_hole_area: float = 60.0,
    vertex_open_px: int = 0,
    min_branch_ratio: float = 1.0,
    outline: np.ndarray | None = None,
) -> SkeletonResult | None:
    """DCE-pruned skeleton of a silhouette, computed on its bounding-box crop.

    Args:
        mask: uint8/bool (H, W) silhouette.
        n_vertices: DCE stops at this many vertices (the key setting).
        max_relevance: or when the least relevance exceeds this.
        margin: crop margin in px.
        retract: move each endpoint back to the centre of a round tip cap (sub-pixel).
        max_hole_area: holes smaller than this (px) are filled first.
        vertex_open_px: find the DCE vertices on the mask opened by a disc of this radius
            (hairs cannot then hold a vertex), cut the arcs of the unopened contour there.
        min_branch_ratio: end branches shorter than ``2 + ratio * radius`` at their junction
            (thinning stubs) are removed; 0 keeps them.
        outline: the key's own edge around ``mask`` (``silhouette.key_outline``), against
            which the ends are placed to sub-pixel precision; None = ``mask``.

    Returns:
        The skeleton, or None when the mask is empty.
    """
    box = crop_box(mask, margin)
    if box is None:
        return None
    x0, y0, x1, y1 = box
    crop = np.ascontiguousarray((mask[y0:y1, x0:x1] > 0).astype(np.uint8))
    # hairs that touch enclose tiny holes; each hole would grow a loop of skeleton
    fill_small_holes(crop, max_hole_area)
    vertex_mask = None
    if vertex_open_px > 0:
        vertex_mask = cv2.morphologyEx(
            crop,
            cv2.MORPH_OPEN,
            cv2.getStructuringElement(
                cv2.MORPH_ELLIPSE, (2 * vertex_open_px + 1, 2 * vertex_open_px + 1)
            ),
        )
    boundary, labels, polygons, convex = arc_labels(
        crop, n_vertices, max_relevance, vertex_mask=vertex_mask
    )
    skel = grow_skeleton(crop, boundary, labels)
    ends, junctions, paths = skeleton_graph_points(skel)
    dist = _inside_distance(crop)
    if min_branch_ratio > 0 and len(paths):
        # thinning leaves stubs at junctions, shorter than the silhouette is thick there;
        # every real tip ends a branch as long as a leg segment
        stubs = [
            q
            for q in paths
            if skel_degree(skel, q[-1]) >= 3
            and len(q) - 1 < 2.0 + min_branch_ratio * dist[q[-1][1], q[-1][0]]
        ]
        if stubs:
            for q in stubs:
                skel[q[:-1, 1], q[:-1, 0]] = False
            # the other branches keep their paths; the stubs' ends go, and a junction left
            # with one branch is an end now (at the centre of its tip: no retraction)
            gone = {tuple(q[0]) for q in stubs}
            kept = [tuple(e) for e in ends if tuple(e) not in gone]
            for q in stubs:
                j = tuple(int(v) for v in q[-1])
                if skel[j[1], j[0]] and skel_degree(skel, q[-1]) == 1 and j not in kept:
                    kept.append(j)
            ends = np.array(kept, int).reshape(-1, 2)
            paths = [q for q in paths if tuple(q[0]) not in gone]
    if retract and len(paths):
        edge, edge_dist = crop, dist
        if outline is not None:
            edge = np.ascontiguousarray((outline[y0:y1, x0:x1] > 0).astype(np.uint8))
            edge_dist = _inside_distance(edge)
        new_ends = []
        for path in paths:
            k = retract_tip(path, dist)
            if k > 0:
                skel[path[:k, 1], path[:k, 0]] = False
            # sub-pixel: the end moved along its branch to a cap radius inside the outline
            new_ends.append(_refine_end(path[k:], edge, edge_dist))
        covered = {tuple(p[0]) for p in paths}
        rest = [np.asarray(e, float) for e in ends if tuple(e) not in covered]
        ends = np.array(new_ends + rest, float).reshape(-1, 2)
    off = np.array([x0, y0])
    return SkeletonResult(
        skeleton=skel,
        offset=(x0, y0),
        endpoints=(ends + off).astype(float),
        junctions=(junctions + off).astype(float),
        dce_vertices=[p + off for p in polygons],
        convex=convex,
    )


__all__ = [
    "SkeletonResult",
    "arc_labels",
    "crop_box",
    "dce_skeleton",
    "fill_small_holes",
    "grow_skeleton",
    "raw_skeleton",
    "retract_tip",
    "skeleton_graph_points",
]
