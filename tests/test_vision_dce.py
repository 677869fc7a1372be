"""DCE, the grown (Bai) skeleton and the distance maps, on drawn silhouettes with known tips."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy import ndimage
from scipy.spatial import cKDTree

from jaxpose.synth.drawn_spider import add_hairs, boundary_noise, draw_spider, draw_tapered
from jaxpose.vision import dce
from jaxpose.vision.frontend import distance_maps
from jaxpose.vision.skeleton import (
    dce_skeleton,
    raw_skeleton,
    retract_tip,
    skeleton_graph_points,
)

SEEDS = range(4)


def _star(n=5, r_out=80.0, r_in=35.0, c=(120.0, 110.0)):
    ang = np.arange(2 * n) * np.pi / n - np.pi / 2
    r = np.where(np.arange(2 * n) % 2 == 0, r_out, r_in)
    corners = np.stack([c[0] + r * np.cos(ang), c[1] + r * np.sin(ang)], 1)
    mask = np.zeros((230, 240), np.uint8)
    cv2.fillPoly(mask, [np.round(corners).astype(np.int32)], 255)
    return mask, corners


def _contour(mask):
    cs, _ = cv2.findContours((mask > 0).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    return max(cs, key=len).reshape(-1, 2)


def test_dce_keeps_star_corners_and_their_convexity():
    mask, corners = _star()
    contour = _contour(mask)
    keep = dce.evolve_contour(contour, n_vertices=10)
    poly = contour[keep]
    assert len(poly) == 10
    d, j = cKDTree(poly).query(corners)
    assert d.max() < 2.5
    convex = dce.convex_vertices(poly)[j]
    # outer corners (even) convex, inner (odd) concave, whatever the contour's orientation
    np.testing.assert_array_equal(convex, np.arange(10) % 2 == 0)
    np.testing.assert_array_equal(dce.convex_vertices(poly[::-1])[::-1], dce.convex_vertices(poly))


def test_compiled_loop_equals_plain_python():
    mask, _ = draw_spider((260, 220), scale=0.5, seed=3)
    contour = _contour(boundary_noise(mask, 1.0, seed=1)).astype(float)
    fn = dce._evolve
    if not hasattr(fn, "py_func"):
        pytest.skip("numba not installed: the loop is plain Python already")
    x, y = np.ascontiguousarray(contour[:, 0]), np.ascontiguousarray(contour[:, 1])
    args = (x, y, 16, np.inf, float(np.sum(np.hypot(*(np.roll(contour, -1, 0) - contour).T))))
    a, _ = fn(*args)
    b, _ = fn.py_func(*args)
    np.testing.assert_array_equal(a, b)


def _full_evolution(contour, n_vertices, max_relevance=np.inf):
    """The evolution over every contour point, straight runs included."""
    c = contour.astype(float)
    perimeter = float(np.sum(np.hypot(*(np.roll(c, -1, 0) - c).T)))
    alive, _ = dce._evolve(
        np.ascontiguousarray(c[:, 0]),
        np.ascontiguousarray(c[:, 1]),
        n_vertices,
        max_relevance,
        perimeter,
    )
    return np.flatnonzero(alive)


@pytest.mark.parametrize("seed", SEEDS)
def test_skipping_the_straight_runs_keeps_the_same_vertices(seed):
    mask, _ = draw_spider(seed=seed, angle_deg=25 * seed, scale=0.8)
    shapes = [mask, boundary_noise(mask, 1.0, seed), add_hairs(mask, 300, seed=seed), _star()[0]]
    rect = np.zeros((60, 80), np.uint8)
    rect[10:50, 10:70] = 255  # four corners: fewer than the vertices asked for
    for shape in [*shapes, rect]:
        contour = _contour(shape)
        for n, rel in ((16, np.inf), (32, np.inf), (8, 0.002)):
            np.testing.assert_array_equal(
                dce.evolve_contour(contour, n, rel), _full_evolution(contour, n, rel)
            )


def _segments_cross(p, q, r, s):
    def orient(a, b, c):
        return np.sign((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))

    return orient(p, q, r) * orient(p, q, s) < 0 and orient(r, s, p) * orient(r, s, q) < 0


@pytest.mark.parametrize("seed", SEEDS)
def test_dce_polygon_does_not_cross_itself(seed):
    mask, _ = draw_spider(seed=seed, angle_deg=25 * seed, scale=0.8)
    noisy = add_hairs(boundary_noise(mask, 1.0, seed), 300, seed=seed)
    contour = _contour(noisy)
    poly = contour[dce.evolve_contour(contour, 16)]
    k = len(poly)
    for i in range(k):
        for j in range(i + 2, k):
            if i == 0 and j == k - 1:
                continue
            assert not _segments_cross(poly[i], poly[(i + 1) % k], poly[j], poly[(j + 1) % k])


def _score(ends, tips, radius=3.0):
    if len(ends) == 0:
        return 0, 0
    found = int((cKDTree(ends).query(tips)[0] <= radius).sum())
    spurious = int((cKDTree(tips).query(ends)[0] > radius).sum())
    return found, spurious


def _spiders():
    for seed in SEEDS:
        yield draw_spider(seed=seed, angle_deg=30 * seed, scale=0.8 + 0.05 * seed)


def test_pruned_skeleton_finds_the_tips_of_clean_silhouettes():
    found = spurious = raw_spurious = total = 0
    for mask, tips in _spiders():
        res = dce_skeleton(mask, 16, vertex_open_px=1)
        f, s = _score(res.endpoints, tips)
        raw_ends, _, _ = skeleton_graph_points(raw_skeleton(mask))
        raw_spurious += _score(raw_ends, tips)[1]
        found, spurious, total = found + f, spurious + s, total + len(tips)
    n = len(SEEDS)
    print(f"\nclean: tips {found}/{total}, spurious/view DCE {spurious / n:.2f}", end=" ")
    print(f"raw {raw_spurious / n:.2f}")
    assert found >= 0.95 * total
    assert spurious / n <= 1.0


@pytest.mark.parametrize("kind", ["boundary", "hairs"])
def test_pruning_survives_boundary_noise_where_raw_skeletons_do_not(kind):
    found = spurious = raw_found = raw_spurious = total = 0
    for seed, (mask, tips) in zip(SEEDS, _spiders(), strict=True):
        noisy = (
            boundary_noise(mask, 1.0, seed)
            if kind == "boundary"
            else add_hairs(mask, 300, seed=seed)
        )
        res = dce_skeleton(noisy, 16, vertex_open_px=1)
        f, s = _score(res.endpoints, tips)
        rf, rs = _score(skeleton_graph_points(raw_skeleton(noisy))[0], tips)
        found, spurious, raw_found, raw_spurious = (
            found + f,
            spurious + s,
            raw_found + rf,
            raw_spurious + rs,
        )
        total += len(tips)
    n = len(SEEDS)
    print(
        f"\n{kind}: DCE tips {found}/{total} spurious/view {spurious / n:.2f}; "
        f"raw tips {raw_found}/{total} spurious/view {raw_spurious / n:.2f}"
    )
    assert found >= 0.9 * total
    assert spurious / n <= 2.0
    # the raw skeleton drowns the tips in spurs (or loses them)
    assert raw_spurious / n >= 10 * max(spurious / n, 1.0) or raw_found < 0.9 * total


@pytest.mark.parametrize("end_width", [4.0, 6.0, 10.0, 14.0])
def test_leg_end_lies_at_the_centre_of_its_round_cap(end_width):
    mask = np.zeros((120, 200), np.uint8)
    pts = np.array([[20.0, 60.0], [100.0, 50.0], [170.3, 70.6]])
    draw_tapered(mask, pts, np.array([16.0, 14.0, end_width]))
    res = dce_skeleton(mask, 8)
    assert np.linalg.norm(res.endpoints - pts[-1], axis=1).min() <= 2.0


def test_retract_tip_finds_where_the_radius_stops_growing():
    # a straight branch from the contour into a round cap of radius 5 on a shaft of radius 5
    path = np.stack([np.arange(30, 10, -1), np.full(20, 7)], axis=1)
    dist = np.zeros((15, 40))
    s = 30 - np.arange(40)
    dist[7] = np.clip(s + 0.5, 0, 5.5)
    assert retract_tip(path, dist) == 5
    # a pointed end (radius grows slowly) keeps its end
    dist[7] = np.clip(0.3 * s + 0.5, 0, 5.0)
    assert retract_tip(path, dist) == 0


def test_distance_maps_equal_the_exact_euclidean_transform():
    mask, _ = draw_spider(seed=1, scale=0.8)
    res = dce_skeleton(mask, 16)
    skel = np.zeros(mask.shape, bool)
    x0, y0 = res.offset
    h, w = res.skeleton.shape
    skel[y0 : y0 + h, x0 : x0 + w] = res.skeleton
    skel_dt, sil_dt, nearest = distance_maps(skel, mask)
    exact, idx = ndimage.distance_transform_edt(~skel, return_indices=True)
    np.testing.assert_allclose(skel_dt, exact, atol=1e-3)
    np.testing.assert_allclose(sil_dt, ndimage.distance_transform_edt(mask == 0), atol=1e-3)
    assert skel_dt.dtype == np.float32 and nearest.dtype == np.int16
    # every nearest pixel is a skeleton pixel, at most a fraction of a pixel farther than the
    # exact nearest one
    assert skel[nearest[..., 1], nearest[..., 0]].all()
    yy, xx = np.mgrid[0 : mask.shape[0], 0 : mask.shape[1]]
    d_label = np.hypot(nearest[..., 0] - xx, nearest[..., 1] - yy)
    near = exact < 30
    excess = (d_label - exact)[near]
    p99 = np.quantile(excess, 0.99)
    print(f"\nnearest-pixel excess within 30 px: max {excess.max():.3f} px, p99 {p99:.3f}")
    assert excess.max() < 1.0
