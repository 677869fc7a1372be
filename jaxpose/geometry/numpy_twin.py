"""The geometry core's formulas in NumPy/OpenCV, for small point sets that change size.

The front end triangulates a few dozen points per frame, their number different every frame,
and the annotation page a few at a time: a jitted JAX function would compile for every new
shape (``experiments/bench_triangulate.py`` measures both). These functions compute what
:mod:`jaxpose.geometry.camera` and :mod:`jaxpose.geometry.triangulate` define, with the same
iteration counts; ``tests/test_numpy_twin.py`` holds them to the core on noisy pixels. The
core itself never imports this module (nor OpenCV).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from jaxpose.geometry.camera import UNDISTORT_ITERATIONS, Camera
from jaxpose.geometry.triangulate import TRIANGULATE_ITERATIONS


def project_points(
    points: np.ndarray,
    rvec: np.ndarray,
    tvec: np.ndarray,
    K: np.ndarray,
    dist: np.ndarray,
    fisheye: bool = False,
) -> np.ndarray:
    """World points ``(n, 3)`` → distorted pixels ``(n, 2)``.

    ``cv2.projectPoints``, or ``cv2.fisheye.projectPoints`` for a fisheye lens (``dist`` then
    holds k1..k4 in its first four entries); ``K[0, 1]`` (skew) is honoured in both.
    """
    pts = np.ascontiguousarray(points, dtype=float).reshape(-1, 1, 3)
    if len(pts) == 0:
        return np.zeros((0, 2))
    K = np.asarray(K, float)
    rvec, tvec = np.asarray(rvec, float).reshape(3, 1), np.asarray(tvec, float).reshape(3, 1)
    dist = np.asarray(dist, float).ravel()
    if fisheye:
        out, _ = cv2.fisheye.projectPoints(pts, rvec, tvec, K, dist[:4], alpha=K[0, 1] / K[0, 0])
        return out.reshape(-1, 2)
    out, _ = cv2.projectPoints(pts, rvec, tvec, K, dist)
    out = out.reshape(-1, 2)
    if K[0, 1] != 0.0:
        # cv2.projectPoints ignores K's skew: add it back, skew * yd with yd = (v - cy) / fy
        out[:, 0] += K[0, 1] * (out[:, 1] - K[1, 2]) / K[1, 1]
    return out


def undistort_normalized(
    xd: np.ndarray, yd: np.ndarray, dist: np.ndarray, iterations: int = UNDISTORT_ITERATIONS
) -> tuple[np.ndarray, np.ndarray]:
    """Invert OpenCV's distortion on normalized coordinates (any shape), as the core does."""
    k1, k2, p1, p2, k3 = (float(v) for v in dist)
    x, y = np.array(xd, dtype=float), np.array(yd, dtype=float)
    for _ in range(iterations):
        r2 = x * x + y * y
        rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        drad = 2.0 * (k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2))
        ex = x * rad + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - xd
        ey = y * rad + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - yd
        a = rad + x * x * drad + 2.0 * p1 * y + 6.0 * p2 * x
        b = x * y * drad + 2.0 * p1 * x + 2.0 * p2 * y
        d = rad + y * y * drad + 6.0 * p1 * y + 2.0 * p2 * x
        det = a * d - b * b
        x, y = x - (d * ex - b * ey) / det, y - (a * ey - b * ex) / det
    return x, y


def undistort_fisheye_normalized(
    xd: np.ndarray, yd: np.ndarray, k: np.ndarray, iterations: int = UNDISTORT_ITERATIONS
) -> tuple[np.ndarray, np.ndarray]:
    """Invert ``cv2.fisheye``'s distortion (k1..k4) on normalized coordinates, as the core does."""
    k1, k2, k3, k4 = (float(v) for v in np.asarray(k, float).ravel()[:4])
    xd, yd = np.asarray(xd, dtype=float), np.asarray(yd, dtype=float)
    theta_d = np.sqrt(xd * xd + yd * yd)
    theta = theta_d.copy()
    for _ in range(iterations):
        t2 = theta * theta
        ratio = 1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))
        slope = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)))
        theta = theta - (theta * ratio - theta_d) / slope
    small = theta_d * theta_d < 1e-20  # the core's limit on the optical axis
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(small, 1.0, np.tan(theta) / np.where(small, 1.0, theta_d))
    return xd * scale, yd * scale


@dataclass(frozen=True)
class RigArrays:
    """Per-camera K (skew included), distortion, R, t, P = K [R | t] and lens as float64 arrays."""

    K: np.ndarray  # (cams, 3, 3)
    dist: np.ndarray  # (cams, 5)
    R: np.ndarray  # (cams, 3, 3)
    t: np.ndarray  # (cams, 3)
    P: np.ndarray  # (cams, 3, 4)
    sizes: tuple[tuple[int, int], ...]
    fisheye: np.ndarray | None = None  # (cams,) bool; None: all pinhole

    @property
    def n_cams(self) -> int:
        return len(self.K)

    @staticmethod
    def from_rig(rig: Camera) -> RigArrays:
        n = rig.n_cams
        focal = np.asarray(rig.focal, float).reshape(n, 2)
        center = np.asarray(rig.center, float).reshape(n, 2)
        K = np.zeros((n, 3, 3))
        K[:, 0, 0], K[:, 1, 1] = focal[:, 0], focal[:, 1]
        K[:, 0, 2], K[:, 1, 2] = center[:, 0], center[:, 1]
        K[:, 0, 1] = np.asarray(rig.skew, float).reshape(n)
        K[:, 2, 2] = 1.0
        rvec = np.asarray(rig.rvec, float).reshape(n, 3)
        R = np.stack([cv2.Rodrigues(r)[0] for r in rvec])
        t = np.asarray(rig.tvec, float).reshape(n, 3)
        P = K @ np.concatenate([R, t[:, :, None]], axis=2)
        sizes = tuple(rig.sizes) if rig.sizes else tuple((0, 0) for _ in range(n))
        dist = np.asarray(rig.dist, float).reshape(n, 5)
        fisheye = np.asarray(rig.fisheye, float).reshape(n) > 0.5
        return RigArrays(K, dist, R, t, P, sizes, fisheye)

    def is_fisheye(self, cam: int) -> bool:
        """Whether camera ``cam`` has a fisheye lens."""
        return self.fisheye is not None and bool(self.fisheye[cam])

    def project(self, cam: int, points: np.ndarray) -> np.ndarray:
        """World points (n, 3) → distorted pixels (n, 2) of camera ``cam``."""
        rvec = cv2.Rodrigues(self.R[cam])[0]
        return project_points(
            points, rvec, self.t[cam], self.K[cam], self.dist[cam], self.is_fisheye(cam)
        )

    def depth(self, cam: int, points: np.ndarray) -> np.ndarray:
        """Depth (mm) of world points along camera ``cam``'s optical axis."""
        pts = np.asarray(points, float).reshape(-1, 3)
        return pts @ self.R[cam][2] + self.t[cam][2]

    def undistort(self, cam: int, pixels: np.ndarray) -> np.ndarray:
        """Distorted pixels (n, 2) → undistorted pixels of the same K (the core's solve)."""
        px = np.asarray(pixels, float).reshape(-1, 2)
        k = self.K[cam]
        yd = (px[:, 1] - k[1, 2]) / k[1, 1]
        xd = (px[:, 0] - k[0, 2] - k[0, 1] * yd) / k[0, 0]
        solve = undistort_fisheye_normalized if self.is_fisheye(cam) else undistort_normalized
        x, y = solve(xd, yd, self.dist[cam])
        return np.stack([x * k[0, 0] + y * k[0, 1] + k[0, 2], y * k[1, 1] + k[1, 2]], axis=1)

    def triangulate(self, pixels: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
        """World points ``(n, 3)`` from distorted pixels ``(cams, n, 2)``, as the core's.

        NaN pixels (or weight 0) drop a view; NaN with fewer than two views.
        """
        pixels = np.asarray(pixels, float).reshape(self.n_cams, -1, 2)
        n = pixels.shape[1]
        seen = np.all(np.isfinite(pixels), axis=-1)
        und = np.full(pixels.shape, np.nan)
        for c in range(self.n_cams):
            if seen[c].any():
                und[c, seen[c]] = self.undistort(c, pixels[c, seen[c]])
        proj = np.broadcast_to(self.P, (n, self.n_cams, 3, 4))
        w = None if weights is None else np.asarray(weights, float).reshape(self.n_cams, n).T
        return triangulate_views(proj, np.transpose(und, (1, 0, 2)), w)

    def fundamental(self, a: int, b: int) -> np.ndarray:
        """F with ``x_b^T F x_a = 0`` for undistorted pixels of cameras a and b."""
        R = self.R[b] @ self.R[a].T
        t = self.t[b] - R @ self.t[a]
        tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
        F = np.linalg.inv(self.K[b]).T @ tx @ R @ np.linalg.inv(self.K[a])
        return F / np.linalg.norm(F)


def epipolar_distances(
    F: np.ndarray, xa: np.ndarray, xb: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Distances (ka, kb) of each xb to the epipolar line of each xa, and vice versa (px)."""
    ha = np.concatenate([xa, np.ones((len(xa), 1))], axis=1)
    hb = np.concatenate([xb, np.ones((len(xb), 1))], axis=1)
    lines_b = ha @ F.T  # lines in b of each xa
    lines_a = hb @ F  # lines in a of each xb
    num = ha @ F.T @ hb.T  # (ka, kb) = x_b^T F x_a
    d_in_b = np.abs(num) / np.linalg.norm(lines_b[:, :2], axis=1)[:, None]
    d_in_a = np.abs(num) / np.linalg.norm(lines_a[:, :2], axis=1)[None, :]
    return d_in_b, d_in_a


def _residuals(P, x, w, point):
    """Weighted pixel residuals ``(n, v, 2)``, the projections and depths (the core's)."""
    h = np.matmul(P[..., :3], point[:, None, :, None])[..., 0] + P[..., 3]
    z = h[..., 2]
    z = np.where(np.abs(z) > 1e-12, z, 1e-12)
    uv = h[..., :2] / z[..., None]
    return (x - uv) * w[..., None], uv, z


def _cost(P, x, w, point):
    r = _residuals(P, x, w, point)[0]
    return np.sum(r * r, axis=(1, 2))


def _step(P, x, w, point):
    """The core's Gauss–Newton step, batched: the cost at ``point`` (n,) and the step (n, 3)."""
    r, uv, z = _residuals(P, x, w, point)
    jac = (P[..., :2, :3] - uv[..., :, None] * P[..., 2:3, :3]) / z[..., None, None]
    jac = (jac * w[..., None, None]).reshape(len(point), -1, 3)
    jac_t = np.swapaxes(jac, 1, 2)
    r = r.reshape(len(point), -1, 1)
    return np.sum(r * r, axis=(1, 2)), _solve3(np.matmul(jac_t, jac), np.matmul(jac_t, r)[..., 0])


def _solve3(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Batched ``m⁻¹ v`` for symmetric 3x3 ``m``; NaN where singular (as the core's)."""
    try:
        return np.linalg.solve(m, v[..., None])[..., 0]  # one call: numpy's overhead is per call
    except np.linalg.LinAlgError:
        pass
    a, b, c = m[:, 0, 0], m[:, 0, 1], m[:, 0, 2]
    d, e, f = m[:, 1, 1], m[:, 1, 2], m[:, 2, 2]
    ca, cb, cc = d * f - e * e, c * e - b * f, b * e - c * d
    cd, ce, cf = a * f - c * c, b * c - a * e, a * d - b * b
    det = a * ca + b * cb + c * cc
    det = np.where(np.abs(det) > 1e-300, det, np.nan)
    x, y, zz = v[:, 0], v[:, 1], v[:, 2]
    adj_v = [ca * x + cb * y + cc * zz, cb * x + cd * y + ce * zz, cc * x + ce * y + cf * zz]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.stack(adj_v, axis=1) / det[:, None]


def triangulate_views(
    P: np.ndarray,
    points: np.ndarray,
    weights: np.ndarray | None = None,
    iterations: int = TRIANGULATE_ITERATIONS,
) -> np.ndarray:
    """A batch of points, each from its own set of views (the core's ``triangulate_point``).

    Args:
        P: (n, v, 3, 4) projection matrices of the views used for each point.
        points: (n, v, 2) undistorted pixels; rows with NaN are left out.
        weights: (n, v) each view's residual scale (default 1; 0 drops the view).
        iterations: Gauss–Newton steps from the linear start.

    Returns:
        (n, 3) world points minimizing the weighted squared reprojection error; NaN with fewer
        than two views.
    """
    P = np.asarray(P, float)
    x = np.asarray(points, float)
    w = np.ones(x.shape[:-1]) if weights is None else np.asarray(weights, float)
    ok = np.all(np.isfinite(x), axis=-1) & (w > 0)
    out = np.full((len(x), 3), np.nan)
    enough = ok.sum(axis=1) >= 2
    if not enough.any():
        return out
    P, x, w, ok = P[enough], x[enough], w[enough], ok[enough]
    x = np.where(ok[..., None], x, 0.0)
    w = np.where(ok, w, 0.0)
    rows = np.concatenate(
        [x[..., 0:1] * P[..., 2, :] - P[..., 0, :], x[..., 1:2] * P[..., 2, :] - P[..., 1, :]],
        axis=-2,
    )
    norm = np.linalg.norm(rows[..., :3], axis=-1, keepdims=True)
    rows = rows / np.where(norm > 0, norm, 1.0) * np.concatenate([w, w], axis=-1)[..., None]
    a, b = rows[..., :3], -rows[..., 3]
    a_t = np.swapaxes(a, 1, 2)
    start = _solve3(np.matmul(a_t, a), np.matmul(a_t, b[..., None])[..., 0])
    with np.errstate(invalid="ignore", over="ignore"):
        start_cost, delta = _step(P, x, w, start)
        point = start + delta
        for _ in range(iterations - 1):
            delta = _step(P, x, w, point)[1]
            point = point + delta
            # converged: the core's remaining steps move the point by < 1e-12 mm
            if not np.nanmax(np.abs(delta), initial=0.0) > 1e-10:
                break
        cost = _cost(P, x, w, point)
        keep = np.isfinite(cost) & (cost <= start_cost)
    out[enough] = np.where(keep[:, None], point, start)
    return out


__all__ = [
    "RigArrays",
    "epipolar_distances",
    "project_points",
    "triangulate_views",
    "undistort_fisheye_normalized",
    "undistort_normalized",
]


class RigGeometry:
    """Projection, triangulation and epipolar curves of a rig."""

    def __init__(self, rig):
        self.arrays = RigArrays.from_rig(rig)
        self.n_cams = self.arrays.n_cams
        self.centers = -np.einsum("cji,cj->ci", self.arrays.R, self.arrays.t)
        self.look_distance = np.linalg.norm(self.centers - self._look_point(), axis=1)

    def _look_point(self) -> np.ndarray:
        """The point closest to every optical axis: where the cameras look."""
        a, b = np.zeros((3, 3)), np.zeros(3)
        for c, axis in zip(self.centers, self.arrays.R[:, 2], strict=True):
            m = np.eye(3) - np.outer(axis, axis)
            a += m
            b += m @ c
        return np.linalg.lstsq(a, b, rcond=None)[0]

    def project(self, points: np.ndarray) -> np.ndarray:
        """Pixels ``(cams, n, 2)`` of world points ``(n, 3)``; NaN for unknown points."""
        points = np.asarray(points, float).reshape(-1, 3)
        finite = np.all(np.isfinite(points), axis=1)
        out = np.full((self.n_cams, len(points), 2), np.nan)
        if finite.any():
            for c in range(self.n_cams):
                out[c, finite] = self.arrays.project(c, points[finite])
        return out

    def triangulate(self, pixels: np.ndarray) -> np.ndarray:
        """World points ``(n, 3)`` from pixels ``(cams, n, 2)`` (NaN = unseen); NaN if < 2 views."""
        pixels = np.asarray(pixels, float)
        n = pixels.shape[1]
        seen = np.all(np.isfinite(pixels), axis=-1)
        und = np.full(pixels.shape, np.nan)
        for c in range(self.n_cams):
            if seen[c].any():
                und[c, seen[c]] = self.arrays.undistort(c, pixels[c, seen[c]])
        proj = np.broadcast_to(self.arrays.P, (n, self.n_cams, 3, 4))
        points = triangulate_views(proj, np.transpose(und, (1, 0, 2)))
        points[seen.sum(axis=0) < 2] = np.nan
        return points

    def epipolar_curves(self, cam: int, pixel: np.ndarray, samples: int = 64) -> list[np.ndarray]:
        """The image in every camera of the ray through ``pixel`` of camera ``cam``.

        Returns one polyline ``(k, 2)`` per camera (empty for ``cam`` itself and where the ray
        runs behind a camera); lens distortion bends them, hence polylines.
        """
        uv = self.arrays.undistort(cam, np.asarray(pixel, float)[None])[0]
        xy = np.linalg.solve(self.arrays.K[cam], np.array([uv[0], uv[1], 1.0]))
        direction = self.arrays.R[cam].T @ xy
        direction /= np.linalg.norm(direction)
        d = self.look_distance[cam]
        depths = np.linspace(0.4 * d, 1.6 * d, samples)
        points = self.centers[cam] + depths[:, None] * direction
        proj = self.project(points)
        out = []
        for b in range(self.n_cams):
            if b == cam:
                out.append(np.zeros((0, 2)))
                continue
            ok = (self.arrays.depth(b, points) > 0) & np.all(np.isfinite(proj[b]), axis=1)
            out.append(proj[b][ok])
        return out
