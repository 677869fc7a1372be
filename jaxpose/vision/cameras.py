"""NumPy views of a rig for the per-frame front end (no JAX compile per point count).

The geometry core (``jaxpose.geometry``) is the reference; these are the same formulas in
NumPy/OpenCV for the small, variable-size point sets of one frame (tests compare the two).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from jaxpose.geometry.camera import Camera


@dataclass(frozen=True)
class RigArrays:
    """Per-camera K, distortion, R, t and P = K [R | t] as float64 arrays."""

    K: np.ndarray  # (cams, 3, 3)
    dist: np.ndarray  # (cams, 5)
    R: np.ndarray  # (cams, 3, 3)
    t: np.ndarray  # (cams, 3)
    P: np.ndarray  # (cams, 3, 4)
    sizes: tuple[tuple[int, int], ...]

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
        K[:, 2, 2] = 1.0
        rvec = np.asarray(rig.rvec, float).reshape(n, 3)
        R = np.stack([cv2.Rodrigues(r)[0] for r in rvec])
        t = np.asarray(rig.tvec, float).reshape(n, 3)
        P = K @ np.concatenate([R, t[:, :, None]], axis=2)
        sizes = tuple(rig.sizes) if rig.sizes else tuple((0, 0) for _ in range(n))
        return RigArrays(K, np.asarray(rig.dist, float).reshape(n, 5), R, t, P, sizes)

    def project(self, cam: int, points: np.ndarray) -> np.ndarray:
        """World points (n, 3) → distorted pixels (n, 2) of camera ``cam``."""
        pts = np.asarray(points, float).reshape(-1, 3)
        if len(pts) == 0:
            return np.zeros((0, 2))
        rvec = cv2.Rodrigues(self.R[cam])[0]
        out, _ = cv2.projectPoints(pts, rvec, self.t[cam], self.K[cam], self.dist[cam])
        return out.reshape(-1, 2)

    def depth(self, cam: int, points: np.ndarray) -> np.ndarray:
        """Depth (mm) of world points along camera ``cam``'s optical axis."""
        pts = np.asarray(points, float).reshape(-1, 3)
        return pts @ self.R[cam][2] + self.t[cam][2]

    def undistort(self, cam: int, pixels: np.ndarray, iterations: int = 12) -> np.ndarray:
        """Distorted pixels (n, 2) → undistorted pixels of the same K.

        Gauss–Newton on the distortion model from the distorted point (as the geometry core
        does); exact to ~1e-10 px within the image.
        """
        px = np.asarray(pixels, float).reshape(-1, 2)
        if len(px) == 0:
            return np.zeros((0, 2))
        K = self.K[cam]
        k1, k2, p1, p2, k3 = self.dist[cam]
        f = np.array([K[0, 0], K[1, 1]])
        c = np.array([K[0, 2], K[1, 2]])
        target = (px - c) / f
        xy = target.copy()
        for _ in range(iterations):
            x, y = xy[:, 0], xy[:, 1]
            r2 = x * x + y * y
            rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            drad = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
            xd = x * rad + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
            yd = y * rad + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
            a = rad + 2.0 * x * x * drad + 2.0 * p1 * y + 6.0 * p2 * x
            b = 2.0 * x * y * drad + 2.0 * p1 * x + 2.0 * p2 * y
            d = rad + 2.0 * y * y * drad + 6.0 * p1 * y + 2.0 * p2 * x
            rx, ry = xd - target[:, 0], yd - target[:, 1]
            det = a * d - b * b
            xy = xy - np.stack([(d * rx - b * ry) / det, (a * ry - b * rx) / det], axis=1)
        return xy * f + c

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


def triangulate_views(P: np.ndarray, points: np.ndarray) -> np.ndarray:
    """DLT of a batch of points, each from its own set of views (``cv2.triangulatePoints`` rows).

    Args:
        P: (n, v, 3, 4) projection matrices of the views used for each point.
        points: (n, v, 2) undistorted pixels; rows with NaN are left out.

    Returns:
        (n, 3) world points.
    """
    P = np.asarray(P, float)
    x = np.asarray(points, float)
    ok = np.all(np.isfinite(x), axis=-1)
    x = np.where(ok[..., None], x, 0.0)
    w = ok.astype(float)[..., None]
    rows_x = (x[..., 0:1] * P[..., 2, :] - P[..., 0, :]) * w
    rows_y = (x[..., 1:2] * P[..., 2, :] - P[..., 1, :]) * w
    A = np.concatenate([rows_x, rows_y], axis=-2)
    # equalize the views: scale each row by the norm of its direction part only. The full
    # row norm includes K t, which depends on where the world origin is: with the origin at
    # one camera (a calibrated rig) that camera's rows would dominate and the point would be
    # pulled onto its ray.
    A = A / (np.linalg.norm(A[..., :3], axis=-1, keepdims=True) + 1e-300)
    _, _, vt = np.linalg.svd(A)
    h = vt[..., -1, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        return h[..., :3] / h[..., 3:4]


__all__ = ["RigArrays", "epipolar_distances", "triangulate_views"]
