"""The annotation page's geometry, in numpy and OpenCV: instant answers, nothing to compile.

OpenCV's pinhole + (k1, k2, p1, p2, k3) model is the one of :mod:`jaxpose.geometry`; the page
only needs it on a few dozen points at a time, where a jitted JAX function would spend longer
compiling than computing. The tests check these answers against the JAX core.
"""

from __future__ import annotations

import cv2
import numpy as np

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)


class RigGeometry:
    """Projection, undistortion, triangulation and epipolar curves of a rig."""

    def __init__(self, rig):
        self.n_cams = rig.n_cams
        self.rvec = np.asarray(rig.rvec, float)
        self.tvec = np.asarray(rig.tvec, float)
        self.dist = np.asarray(rig.dist, float)
        focal, center = np.asarray(rig.focal, float), np.asarray(rig.center, float)
        self.k = np.zeros((self.n_cams, 3, 3))
        self.k[:, 0, 0], self.k[:, 1, 1] = focal[:, 0], focal[:, 1]
        self.k[:, 0, 2], self.k[:, 1, 2] = center[:, 0], center[:, 1]
        self.k[:, 2, 2] = 1.0
        self.rot = np.stack([cv2.Rodrigues(r)[0] for r in self.rvec])
        self.centers = -np.einsum("cji,cj->ci", self.rot, self.tvec)
        self.look_distance = np.linalg.norm(self.centers - self._look_point(), axis=1)

    def _look_point(self) -> np.ndarray:
        """The point closest to every optical axis: where the cameras look."""
        a, b = np.zeros((3, 3)), np.zeros(3)
        for c, axis in zip(self.centers, self.rot[:, 2], strict=True):
            m = np.eye(3) - np.outer(axis, axis)
            a += m
            b += m @ c
        return np.linalg.lstsq(a, b, rcond=None)[0]

    def depth(self, cam: int, points: np.ndarray) -> np.ndarray:
        return points @ self.rot[cam, 2] + self.tvec[cam, 2]

    def project(self, points: np.ndarray) -> np.ndarray:
        """Pixels ``(cams, n, 2)`` of world points ``(n, 3)``; NaN for unknown points."""
        points = np.asarray(points, float).reshape(-1, 3)
        finite = np.all(np.isfinite(points), axis=1)
        out = np.full((self.n_cams, len(points), 2), np.nan)
        if not finite.any():
            return out
        for c in range(self.n_cams):
            px, _ = cv2.projectPoints(
                points[finite], self.rvec[c], self.tvec[c], self.k[c], self.dist[c]
            )
            out[c, finite] = px.reshape(-1, 2)
        return out

    def undistort(self, cam: int, pixels: np.ndarray) -> np.ndarray:
        """Normalized undistorted coordinates ``(n, 2)`` of pixels ``(n, 2)`` of one camera."""
        pixels = np.asarray(pixels, float).reshape(-1, 1, 2)
        # iterate to convergence: the default 5 fixed iterations leave errors at the corners
        xy = cv2.undistortPoints(
            pixels, self.k[cam], self.dist[cam], None, None, None, _UNDISTORT_CRITERIA
        )
        return xy.reshape(-1, 2)

    def triangulate(self, pixels: np.ndarray) -> np.ndarray:
        """World points ``(n, 3)`` from pixels ``(cams, n, 2)`` (NaN = unseen); NaN if < 2 views.

        Linear triangulation on undistorted normalized coordinates (rows of
        ``cv2.triangulatePoints``, one pair per seen view).
        """
        n = pixels.shape[1]
        seen = np.all(np.isfinite(pixels), axis=-1)
        rows = np.zeros((n, 2 * self.n_cams, 4))
        for c in range(self.n_cams):
            if not seen[c].any():
                continue
            xy = np.zeros((n, 2))
            xy[seen[c]] = self.undistort(c, pixels[c, seen[c]])
            p = np.concatenate([self.rot[c], self.tvec[c][:, None]], axis=1)
            w = seen[c][:, None].astype(float)
            rows[:, 2 * c] = w * (xy[:, 0:1] * p[2] - p[0])
            rows[:, 2 * c + 1] = w * (xy[:, 1:2] * p[2] - p[1])
        _, _, vt = np.linalg.svd(rows)
        h = vt[:, -1]
        with np.errstate(invalid="ignore", divide="ignore"):
            points = h[:, :3] / h[:, 3:4]
        points[seen.sum(axis=0) < 2] = np.nan
        return points

    def epipolar_curves(self, cam: int, pixel: np.ndarray, samples: int = 64) -> list[np.ndarray]:
        """The image in every camera of the ray through ``pixel`` of camera ``cam``.

        Returns one polyline ``(k, 2)`` per camera (empty for ``cam`` itself and where the ray
        runs behind a camera); lens distortion bends them, hence polylines.
        """
        xy = self.undistort(cam, np.asarray(pixel, float)[None])[0]
        direction = self.rot[cam].T @ np.array([xy[0], xy[1], 1.0])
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
            ok = (self.depth(b, points) > 0) & np.all(np.isfinite(proj[b]), axis=1)
            out.append(proj[b][ok])
        return out
