"""Per-pixel viewing rays of a distorted camera (numpy/OpenCV; computed once per camera).

The projection and the undistortion are the geometry's NumPy twin
(:mod:`jaxpose.geometry.numpy_twin`): the renderer's workers run no JAX.

Rendering through the true, distorted camera means casting, for every (sub)pixel, the ray
that the lens maps onto it: undistort the pixel grid once, then intersect those rays with
the scene. Sub-pixel centres of an ``ss``-times supersampled grid sit at
``(i + 0.5) / ss - 0.5`` in image pixels.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np
from scipy.interpolate import RectBivariateSpline

from jaxpose.geometry.numpy_twin import (
    project_points,
    undistort_fisheye_normalized,
    undistort_normalized,
)


@dataclass(frozen=True)
class CameraNp:
    """One camera as plain numpy arrays (renderer processes never touch JAX)."""

    rvec: np.ndarray
    tvec: np.ndarray
    focal: np.ndarray
    center: np.ndarray
    dist: np.ndarray
    size: tuple[int, int]
    skew: float = 0.0
    fisheye: bool = False

    @cached_property
    def rotation(self) -> np.ndarray:
        return cv2.Rodrigues(np.asarray(self.rvec, dtype=float))[0]

    @cached_property
    def position(self) -> np.ndarray:
        return -self.rotation.T @ self.tvec

    @cached_property
    def matrix(self) -> np.ndarray:
        fx, fy = self.focal
        cx, cy = self.center
        return np.array([[fx, self.skew, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    def project(self, points: np.ndarray) -> np.ndarray:
        """World points ``(n, 3)`` → distorted pixels ``(n, 2)`` (OpenCV, either lens)."""
        return project_points(points, self.rvec, self.tvec, self.matrix, self.dist, self.fisheye)

    def depth(self, points: np.ndarray) -> np.ndarray:
        return points @ self.rotation[2] + self.tvec[2]

    def normalized(self, pixels: np.ndarray) -> np.ndarray:
        """Distorted pixels ``(n, 2)`` → undistorted normalized coordinates ``(n, 2)``."""
        px = np.asarray(pixels, dtype=float).reshape(-1, 2)
        if not self.fisheye and self.skew == 0.0:
            # OpenCV's solve, as the pinhole rigs' board plans were drawn with
            return cv2.undistortPoints(px[:, None], self.matrix, self.dist).reshape(-1, 2)
        yd = (px[:, 1] - self.center[1]) / self.focal[1]
        xd = (px[:, 0] - self.center[0] - self.skew * yd) / self.focal[0]
        solve = undistort_fisheye_normalized if self.fisheye else undistort_normalized
        return np.stack(solve(xd, yd, self.dist), axis=1)


def cameras_from_arrays(arrays: dict[str, np.ndarray], sizes) -> list[CameraNp]:
    """Split rig arrays (leading camera axis) into numpy cameras."""
    return [
        CameraNp(
            np.asarray(arrays["rvec"][i], dtype=float),
            np.asarray(arrays["tvec"][i], dtype=float),
            np.asarray(arrays["focal"][i], dtype=float),
            np.asarray(arrays["center"][i], dtype=float),
            np.asarray(arrays["dist"][i], dtype=float),
            tuple(int(v) for v in sizes[i]),
            float(arrays["skew"][i]) if "skew" in arrays else 0.0,
            bool(arrays["fisheye"][i] > 0.5) if "fisheye" in arrays else False,
        )
        for i in range(len(sizes))
    ]


def pixel_rays(cam: CameraNp, ss: int) -> np.ndarray:
    """Unit world directions ``(H*ss, W*ss, 3)`` float32 of every sub-pixel centre."""
    w, h = cam.size
    xs = (np.arange(w * ss) + 0.5) / ss - 0.5
    ys = (np.arange(h * ss) + 0.5) / ss - 0.5
    # the undistortion map is smooth: solve it exactly on a coarse grid, spline it in between
    # (error ~1e-6 px against a per-pixel solve, far below the float32 storage)
    step = 6
    cx = np.append(xs[::step], xs[-1]) if (len(xs) - 1) % step else xs[::step]
    cy = np.append(ys[::step], ys[-1]) if (len(ys) - 1) % step else ys[::step]
    gx, gy = np.meshgrid(cx - cam.center[0], (cy - cam.center[1]) / cam.focal[1])
    gx = (gx - cam.skew * gy) / cam.focal[0]
    solve = undistort_fisheye_normalized if cam.fisheye else undistort_normalized
    ux, uy = solve(gx, gy, cam.dist)
    x = RectBivariateSpline(cy, cx, ux, kx=3, ky=3)(ys, xs).astype(np.float32)
    y = RectBivariateSpline(cy, cx, uy, kx=3, ky=3)(ys, xs).astype(np.float32)
    inv = 1.0 / np.sqrt(x * x + y * y + np.float32(1.0))
    rot = cam.rotation.astype(np.float32)
    out = np.empty((h * ss, w * ss, 3), np.float32)
    for k in range(3):
        # world direction = R^T (x, y, 1): rows of R weighted by the camera coordinates
        out[..., k] = (x * rot[0, k] + y * rot[1, k] + rot[2, k]) * inv
    return out


class RayCache:
    """Lazily computed ray maps per (camera index, supersampling)."""

    def __init__(self, cameras: list[CameraNp]):
        self.cameras = cameras
        self._maps: dict[tuple[int, int], np.ndarray] = {}

    def get(self, cam_index: int, ss: int) -> np.ndarray:
        key = (cam_index, ss)
        if key not in self._maps:
            self._maps[key] = pixel_rays(self.cameras[cam_index], ss)
        return self._maps[key]
