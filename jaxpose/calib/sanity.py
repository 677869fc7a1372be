"""Is a rig physically plausible? Checks of a calibration before anything is fitted with it.

A calibration.toml from another tool, edited by hand or copied between sessions can be wrong in
ways that parse: a lens whose distortion polynomial folds back inside the image, a focal length
of 1 px, a principal point off the image, two cameras at one pose. Each check here names the
camera and what is implausible; :func:`reprojection_findings` measures, where detections exist,
how far each camera's pixels lie from where the other cameras place the points. NumPy only (no
JAX compile): ``jaxpose check`` runs these on every call.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Literal

import numpy as np

from jaxpose.geometry.camera import Camera
from jaxpose.geometry.numpy_twin import (
    RigArrays,
    triangulate_views,
    undistort_normalized,
)

Severity = Literal["error", "advice"]

# Focal length bounds, as multiples of the image diagonal. f = diag / 10 is a diagonal field of
# view of 2 atan(5) = 157 deg, past the widest lens the pinhole + polynomial model describes
# (fisheye-ish lenses of 120-150 deg have f = 0.13-0.29 diag); f = 50 diag is 1.1 deg, a
# telephoto beyond the 600 mm lens on a full-frame sensor (f = 14 diag) or a 100 mm lens on a
# 1/3" machine-vision sensor (17 diag). A value outside is a unit or transcription mistake.
FOCAL_MIN_DIAG = 0.1
FOCAL_MAX_DIAG = 50.0
# fx / fy: square pixels give 1; anamorphic lenses and 2x1 binning stay within 2
ASPECT_MAX = 3.0
# a lens that cannot be inverted over more than this share of its image is an error even where
# the inscribed rectangle is clear (a fold in the corners alone is an advice: OpenCV's own
# stereo sample calibration, k3 fixed at 0, folds in its corners over 1-9% of the image)
LENS_ERROR_SHARE = 0.2
# a distorted pixel that does not come back within this after undistort + distort
ROUND_TRIP_PX = 0.5
# two cameras at one pose: centres closer than this share of the rig's size, and optical frames
# closer than this angle (a copied table; no real rig mounts two cameras so)
SAME_CENTRE_FRACTION = 0.01
SAME_ROTATION_DEG = 1.0
# a camera's median reprojection error (each point triangulated from other cameras) "far above
# the others'": above this multiple of the others' median and above this share of its diagonal
REPROJECTION_RATIO = 4.0
REPROJECTION_FLOOR_DIAG = 0.03
# detections used at most (frames evenly spread), and the fewest points for a verdict
MAX_POINTS = 1000
MIN_POINTS = 5


@dataclass(frozen=True)
class RigFinding:
    """One implausible thing about a rig.

    Attributes:
        camera: the camera named (two cameras: ``"a+b"``).
        kind: ``"size"``, ``"focal"``, ``"center"``, ``"lens"``, ``"same_pose"`` or
            ``"reprojection"``.
        message: what is wrong, with the numbers.
        fix: what to do.
        severity: ``"error"`` (results made with this camera are wrong) or ``"advice"``.
    """

    camera: str
    kind: str
    message: str
    fix: str
    severity: Severity = "error"


_RECALIBRATE = "Re-run `jaxpose calibrate`, or correct the camera's table in calibration.toml."


def _names(rig: Camera) -> tuple[str, ...]:
    return tuple(rig.names) if rig.names else tuple(f"cam_{i}" for i in range(rig.n_cams))


def rig_findings(rig: Camera) -> list[RigFinding]:
    """The geometric checks (no detections needed): sizes, focal lengths and centres, lenses,
    cameras at one pose."""
    arrays = RigArrays.from_rig(rig)
    names = _names(rig)
    found: list[RigFinding] = []
    for c, name in enumerate(names):
        own = intrinsics_findings(name, arrays.K[c], arrays.sizes[c])
        found += own
        if own:  # a lens is judged over its image: needs a sane size, focal and centre
            continue
        if arrays.fisheye is not None and bool(arrays.fisheye[c]):
            found += fisheye_lens_findings(name, arrays.K[c], arrays.dist[c], arrays.sizes[c])
        else:
            found += lens_findings(name, arrays.K[c], arrays.dist[c], arrays.sizes[c])
    return found + same_pose_findings(names, arrays.R, arrays.t)


def intrinsics_findings(name: str, K: np.ndarray, size: tuple[int, int]) -> list[RigFinding]:
    """Image size positive, focal lengths plausible for it, principal point inside it."""
    w, h = (int(v) for v in size)
    if w < 1 or h < 1:
        return [
            RigFinding(
                name,
                "size",
                f"size = [{w}, {h}]: the image size must be the camera's width and height in "
                "px (the focal length and the detections are judged against it).",
                "Set size to the images' [width, height] (the calibration's resolution).",
            )
        ]
    diag = float(np.hypot(w, h))
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    found = []
    wrong = [(axis, f) for axis, f in (("fx", fx), ("fy", fy)) if not _plausible(f, diag)]
    if wrong:
        said = ", ".join(
            f"{axis} = {f:.6g} px ({f / diag:.3g}x the diagonal, a "
            f"{np.degrees(2 * np.arctan(diag / (2 * f))):.3g} deg field of view)"
            for axis, f in wrong
        )
        found.append(
            RigFinding(
                name,
                "focal",
                f"implausible focal length for its {w}x{h} image: {said}; the lenses the "
                f"model describes lie between {FOCAL_MIN_DIAG:g}x (fisheye-ish) and "
                f"{FOCAL_MAX_DIAG:g}x (long telephoto) the diagonal.",
                "The matrix is [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] in px of this image "
                "size (not mm, not another resolution). " + _RECALIBRATE,
            )
        )
    if not found and not 1 / ASPECT_MAX <= fx / fy <= ASPECT_MAX:
        found.append(
            RigFinding(
                name,
                "focal",
                f"fx / fy = {fx / fy:.3g} (fx {fx:.6g}, fy {fy:.6g} px): pixels are square or "
                f"nearly (at most {ASPECT_MAX:g}x apart).",
                _RECALIBRATE,
            )
        )
    if not (0 <= cx <= w and 0 <= cy <= h):
        found.append(
            RigFinding(
                name,
                "center",
                f"the principal point ({cx:.6g}, {cy:.6g}) px lies outside the {w}x{h} image.",
                "cx, cy are the matrix's [0][2] and [1][2] in px of this image size. "
                + _RECALIBRATE,
            )
        )
    return found


def _plausible(f: float, diag: float) -> bool:
    return bool(FOCAL_MIN_DIAG * diag <= f <= FOCAL_MAX_DIAG * diag)


def _distort(x: np.ndarray, y: np.ndarray, dist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    k1, k2, p1, p2, k3 = (float(v) for v in dist)
    r2 = x * x + y * y
    rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    return (
        x * rad + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
        y * rad + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
    )


def radial_reach(dist: np.ndarray, needed: float) -> tuple[float, float]:
    """How far out the radial map ``r -> r (1 + k1 r^2 + k2 r^4 + k3 r^6)`` stays increasing.

    Args:
        dist: (k1, k2, p1, p2, k3).
        needed: the distorted radius (normalized) the image's farthest corner lies at.

    Returns:
        ``(reach, r_fold)``: the largest distorted radius the map reaches while it increases
        (``inf`` where that passes ``needed``), and the undistorted radius where it first
        stops increasing (``inf`` where it never does).
    """
    k1, k2, _, _, k3 = (float(v) for v in dist)
    # the slope 1 + 3 k1 s + 5 k2 s^2 + 7 k3 s^3 (s = r^2) first vanishes at its least
    # positive root; with none the map increases without bound
    roots = np.roots(np.trim_zeros([7.0 * k3, 5.0 * k2, 3.0 * k1, 1.0], "f"))
    real = roots[(np.abs(roots.imag) < 1e-12 * np.maximum(1.0, np.abs(roots))) & (roots.real > 0)]
    if real.size == 0:
        return float("inf"), float("inf")
    r_fold = float(np.sqrt(real.real.min()))
    s = r_fold * r_fold
    reach = r_fold * (1.0 + s * (k1 + s * (k2 + s * k3)))
    return (float("inf") if reach >= needed else float(reach)), r_fold


def lens_findings(
    name: str, K: np.ndarray, dist: np.ndarray, size: tuple[int, int], grid: int = 41
) -> list[RigFinding]:
    """Is the distortion invertible over the image? Each pixel of a grid over it is undistorted
    (the core's iteration) and distorted back, and the radial map must increase out to the
    corners; a fold inside the image's inscribed rectangle is an error, one in its corners only
    an advice (those corners' pixels cannot be undistorted)."""
    w, h = (int(v) for v in size)
    f = np.array([K[0, 0], K[1, 1]])
    c = K[:2, 2]
    corners = (np.array([[0, 0], [w, 0], [0, h], [w, h]], float) - c) / f
    needed = float(np.linalg.norm(corners, axis=1).max())
    inner = float(min(c[0] / f[0], (w - c[0]) / f[0], c[1] / f[1], (h - c[1]) / f[1]))
    reach, r_fold = radial_reach(dist, needed)
    u, v = np.meshgrid(np.linspace(0, w, grid), np.linspace(0, h, grid))
    xd, yd = (u.ravel() - c[0]) / f[0], (v.ravel() - c[1]) / f[1]
    with np.errstate(all="ignore"):
        x, y = undistort_normalized(xd, yd, dist)
        bx, by = _distort(x, y, dist)
        miss = np.hypot((bx - xd) * f[0], (by - yd) * f[1])
    wrong = ~np.isfinite(miss) | (miss > ROUND_TRIP_PX) | (np.hypot(x, y) > r_fold)
    bad = min(reach, float(np.hypot(xd, yd)[wrong].min()) if wrong.any() else float("inf"))
    if bad >= needed:
        return []
    scale = float(f.mean())
    k1, k2, p1, p2, k3 = (float(v) for v in dist)
    terms = f"k1 {k1:.4g}, k2 {k2:.4g}, p1 {p1:.3g}, p2 {p2:.3g}, k3 {k3:.4g}"
    where = (
        f"its radial distortion ({terms}) folds back: past {bad * scale:.0f} px from the "
        "principal point no undistorted point maps there"
        if reach <= bad
        else f"its distortion ({terms}) cannot be inverted past {bad * scale:.0f} px from the "
        f"principal point (undistorting and distorting back misses by over {ROUND_TRIP_PX} px)"
    )
    share = float(np.mean(wrong))
    if bad < inner or share > LENS_ERROR_SHARE:
        return [
            RigFinding(
                name,
                "lens",
                f"{where}; the image's nearest edge is {inner * scale:.0f} px away, its "
                f"farthest corner {needed * scale:.0f} px: {share:.0%} of its pixels cannot be "
                "undistorted.",
                "Re-calibrate with the board seen out to the image's edges, or fix the "
                "distortions (k1 k2 p1 p2 k3) in calibration.toml.",
            )
        ]
    return [
        RigFinding(
            name,
            "lens",
            f"{where}, in the image's corners (the farthest is {needed * scale:.0f} px away): "
            f"{share:.0%} of its pixels cannot be undistorted, and detections there are "
            "misplaced.",
            "Re-calibrate with the board seen in the image's corners too.",
            "advice",
        )
    ]


def fisheye_lens_findings(
    name: str, K: np.ndarray, dist: np.ndarray, size: tuple[int, int], samples: int = 4000
) -> list[RigFinding]:
    """A fisheye lens (``cv2.fisheye``: ``theta_d = theta (1 + k1 theta^2 + ... + k4 theta^8)``)
    is invertible while ``theta_d`` increases with the ray's angle ``theta``; it must do so out
    to the image's farthest corner, or to 90 deg where the lens's field ends first (a circular
    fisheye's black corners are no fault). A fold inside the image's inscribed rectangle is an
    error, one in its corners only an advice."""
    w, h = (int(v) for v in size)
    f = float(np.mean([K[0, 0], K[1, 1]]))
    c = K[:2, 2]
    corners = np.array([[0, 0], [w, 0], [0, h], [w, h]], float) - c
    needed = float(np.linalg.norm(corners, axis=1).max()) / f
    inner = float(min(c[0], w - c[0], c[1], h - c[1])) / f
    k1, k2, k3, k4 = (float(v) for v in dist[:4])
    theta = np.linspace(0.0, np.pi / 2, samples)
    t2 = theta * theta
    theta_d = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
    slope = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
    folds = np.flatnonzero(slope <= 0)
    if not folds.size:
        return []
    reach = float(theta_d[: folds[0]].max()) if folds[0] else 0.0
    if reach >= needed:
        return []
    u, v = np.meshgrid(np.linspace(0, w, 41), np.linspace(0, h, 41))
    share = float(np.mean(np.hypot(u - c[0], v - c[1]) / f > reach))
    terms = f"k1 {k1:.4g}, k2 {k2:.4g}, k3 {k3:.4g}, k4 {k4:.4g}"
    where = (
        f"its fisheye distortion ({terms}) folds back at {np.degrees(theta[folds[0]]):.0f} deg "
        f"from the axis: past {reach * f:.0f} px from the principal point no ray maps there"
    )
    if reach < inner or share > LENS_ERROR_SHARE:
        return [
            RigFinding(
                name,
                "lens",
                f"{where}; the image's nearest edge is {inner * f:.0f} px away: {share:.0%} of "
                "its pixels cannot be undistorted.",
                "Re-calibrate with the board seen out to the image's edges, or fix the "
                "distortions (k1 k2 k3 k4) in calibration.toml.",
            )
        ]
    return [
        RigFinding(
            name,
            "lens",
            f"{where}, in the image's corners: {share:.0%} of its pixels cannot be undistorted.",
            "Re-calibrate with the board seen in the image's corners too.",
            "advice",
        )
    ]


def _angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    cos = (np.trace(Ra @ Rb.T) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def same_pose_findings(names, R: np.ndarray, t: np.ndarray) -> list[RigFinding]:
    """Two cameras at one pose (centre and orientation): one table copied onto another."""
    centres = -np.einsum("cji,cj->ci", R, t)
    pairs = list(itertools.combinations(range(len(names)), 2))
    spans = [np.linalg.norm(centres[a] - centres[b]) for a, b in pairs]
    # the rig's size; with two cameras, their distance to the world origin (the board's or
    # the arena's) sets the scale
    scale = max(max(spans, default=0.0), float(np.median(np.linalg.norm(t, axis=1))))
    found = []
    for (a, b), span in zip(pairs, spans, strict=True):
        angle = _angle_deg(R[a], R[b])
        if span <= SAME_CENTRE_FRACTION * scale and angle <= SAME_ROTATION_DEG:
            found.append(
                RigFinding(
                    f"{names[a]}+{names[b]}",
                    "same_pose",
                    f"cameras {names[a]} and {names[b]} are at the same pose (centres "
                    f"{span:.3g} apart in a rig {scale:.3g} across, orientations "
                    f"{angle:.2g} deg apart): one camera's table was copied onto the other's.",
                    f"Re-run `jaxpose calibrate`, or restore the rotation and translation of "
                    f"{names[a]} or {names[b]} in calibration.toml.",
                )
            )
    return found


@dataclass(frozen=True)
class Reprojection:
    """Each camera's median reprojection error (px) of the detections.

    Attributes:
        all_views: the points triangulated from every camera that saw them (NaN: too few).
        others: each point triangulated from pairs of the other cameras (the median over
            pairs), so that a bad camera does not spoil the rest (NaN: too few).
        counts: how many points each camera's ``others`` figure rests on.
    """

    all_views: np.ndarray
    others: np.ndarray
    counts: np.ndarray


def _errors(arrays: RigArrays, c: int, world: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """Pixel distance of camera ``c``'s detections to the projections (inf behind it)."""
    out = np.full(len(world), np.nan)
    ok = np.all(np.isfinite(world), axis=1)
    if not ok.any():
        return out
    proj = arrays.project(c, world[ok])
    err = np.linalg.norm(proj - pixels[ok], axis=1)
    out[ok] = np.where(arrays.depth(c, world[ok]) > 0, err, np.inf)
    return out


def _triangulate(arrays: RigArrays, views: list[int], und: np.ndarray) -> np.ndarray:
    P = np.broadcast_to(arrays.P[views], (und.shape[1], len(views), 3, 4))
    # one Gauss-Newton step from the linear start: px-level accuracy is all a verdict needs
    return triangulate_views(P, np.transpose(und[views], (1, 0, 2)), iterations=1)


def reprojection(rig: Camera, pixels: np.ndarray) -> Reprojection:
    """Per camera, how far its detections lie from where the other cameras put the points.

    Args:
        rig: the cameras.
        pixels: ``(cams, n, 2)`` distorted px of n points, NaN where a camera did not see one.
    """
    arrays = RigArrays.from_rig(rig)
    pixels = np.asarray(pixels, float)
    n_cams, n = arrays.n_cams, pixels.shape[1]
    seen = np.all(np.isfinite(pixels), axis=-1)
    und = np.full(pixels.shape, np.nan)
    for c in range(n_cams):
        if seen[c].any():
            und[c, seen[c]] = arrays.undistort(c, pixels[c, seen[c]])
    all_views, others = np.full(n_cams, np.nan), np.full(n_cams, np.nan)
    counts = np.zeros(n_cams, int)
    # errors[c] collects, per pair of other cameras, camera c's error on the pair's points
    errors: list[list[np.ndarray]] = [[] for _ in range(n_cams)]
    with np.errstate(all="ignore"):
        everywhere = _triangulate(arrays, list(range(n_cams)), und)
        for a, b in itertools.combinations(range(n_cams), 2):
            use = seen[a] & seen[b]
            if use.sum() < MIN_POINTS:
                continue
            world = np.full((n, 3), np.nan)
            world[use] = _triangulate(arrays, [a, b], und[:, use])
            in_front = (arrays.depth(a, world) > 0) & (arrays.depth(b, world) > 0)
            world[~in_front] = np.nan
            for c in range(n_cams):
                if c not in (a, b) and (seen[c] & use).sum() >= MIN_POINTS:
                    errors[c].append(_errors(arrays, c, world, pixels[c]))
        for c in range(n_cams):
            err = _errors(arrays, c, everywhere, pixels[c])
            if np.sum(~np.isnan(err)) >= MIN_POINTS:
                all_views[c] = float(np.median(err[~np.isnan(err)]))
            if not errors[c]:
                continue
            stack = np.stack(errors[c])
            valid = ~np.isnan(stack)
            point_ok = valid.any(axis=0)
            if point_ok.sum() < MIN_POINTS:
                continue
            # the median over the pairs: a pair that holds a bad camera is outvoted
            ranked = np.sort(np.where(valid, stack, np.inf)[:, point_ok], axis=0)
            k = valid[:, point_ok].sum(axis=0)
            per_point = ranked[(k - 1) // 2, np.arange(point_ok.sum())]
            others[c] = float(np.median(per_point))
            counts[c] = int(point_ok.sum())
    return Reprojection(all_views, others, counts)


def reprojection_findings(rig: Camera, pixels: np.ndarray) -> tuple[list[RigFinding], Reprojection]:
    """Name the cameras whose detections lie far from where the other cameras put the points.

    A camera is named when its median error (points triangulated from pairs of the others) is
    above :data:`REPROJECTION_RATIO` times the median of the other cameras' and above
    :data:`REPROJECTION_FLOOR_DIAG` of its diagonal; with two cameras (nothing to compare),
    when both are above that floor.
    """
    names = _names(rig)
    pixels = _spread_subset(np.asarray(pixels, float))
    result = reprojection(rig, pixels)
    sizes = RigArrays.from_rig(rig).sizes
    floors = np.array([REPROJECTION_FLOOR_DIAG * np.hypot(*s) for s in sizes])
    table = ", ".join(
        f"{n} {e:.3g}" for n, e in zip(names, result.all_views, strict=True) if np.isfinite(e)
    )
    found = []
    scores = result.others
    for c, name in enumerate(names):
        rest = np.delete(scores, c)
        rest = rest[np.isfinite(rest)]
        if not np.isfinite(scores[c]) or rest.size == 0:
            continue
        typical = float(np.median(rest))
        if scores[c] > floors[c] and scores[c] > REPROJECTION_RATIO * typical:
            found.append(
                RigFinding(
                    name,
                    "reprojection",
                    f"camera {name}'s detections lie {scores[c]:.3g} px (median, "
                    f"{result.counts[c]} points) from where the other cameras place them, the "
                    f"other cameras' {typical:.3g} px: its calibration (pose, focal length or "
                    f"lens) does not fit the others'. Reprojection error of the points "
                    f"triangulated from all cameras, median px: {table}.",
                    f"Re-run `jaxpose calibrate`, or correct camera {name}'s table in "
                    f"calibration.toml (is it another camera's, or another session's?); if "
                    f"the calibration is right, check {name}'s detections.",
                )
            )
    if len(names) == 2:
        e = result.all_views
        if np.all(np.isfinite(e)) and np.all(e > floors):
            found.append(
                RigFinding(
                    f"{names[0]}+{names[1]}",
                    "reprojection",
                    f"the two cameras disagree: the points triangulated from both reproject "
                    f"{e[0]:.3g} px ({names[0]}) and {e[1]:.3g} px ({names[1]}) (median) from "
                    "the detections; one camera's calibration is wrong.",
                    "Re-run `jaxpose calibrate`, or correct calibration.toml.",
                )
            )
    return found, result


def _spread_subset(pixels: np.ndarray) -> np.ndarray:
    """At most :data:`MAX_POINTS` of the points seen by two cameras or more, evenly spread
    (the points come frame by frame: the subset spans the recording)."""
    useful = np.flatnonzero(np.all(np.isfinite(pixels), axis=-1).sum(axis=0) >= 2)
    if useful.size > MAX_POINTS:
        useful = useful[np.linspace(0, useful.size - 1, MAX_POINTS).round().astype(int)]
    return pixels[:, useful]


__all__ = [
    "Reprojection",
    "RigFinding",
    "intrinsics_findings",
    "lens_findings",
    "radial_reach",
    "reprojection",
    "reprojection_findings",
    "rig_findings",
    "same_pose_findings",
]
