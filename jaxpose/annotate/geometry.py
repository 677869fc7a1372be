"""The annotation page's geometry, in numpy and OpenCV: instant answers, nothing to compile.

It builds on the front end's numpy view of a rig (:class:`jaxpose.vision.cameras.RigArrays`,
the formulas of :mod:`jaxpose.geometry`): the page needs them on a few dozen points at a time,
where a jitted JAX function would spend longer compiling than computing. The tests check these
answers against the JAX core.
"""

from __future__ import annotations

import numpy as np

from jaxpose.vision.cameras import RigArrays, triangulate_views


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
