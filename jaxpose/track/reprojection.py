"""Reprojection residuals of a fitted pose against a frame's skeletons (px, per camera)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxpose.geometry.camera import Camera, project_rig

# module-level: every run of the same rig shape reuses one compiled projection
_project_rig = jax.jit(project_rig)


def bilinear(image: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Sample ``image`` (H, W) at pixel positions ``xy`` (n, 2); NaN outside the image."""
    h, w = image.shape
    x, y = xy[:, 0], xy[:, 1]
    inside = np.isfinite(x) & np.isfinite(y) & (x >= 0) & (y >= 0) & (x <= w - 1) & (y <= h - 1)
    xs, ys = np.where(inside, x, 0.0), np.where(inside, y, 0.0)
    x0 = np.minimum(np.floor(xs).astype(int), w - 2)
    y0 = np.minimum(np.floor(ys).astype(int), h - 2)
    fx, fy = xs - x0, ys - y0
    v = (
        image[y0, x0] * (1 - fx) * (1 - fy)
        + image[y0, x0 + 1] * fx * (1 - fy)
        + image[y0 + 1, x0] * (1 - fx) * fy
        + image[y0 + 1, x0 + 1] * fx * fy
    )
    return np.where(inside, v, np.nan)


class SkeletonReprojection:
    """Distance (px) from each projected joint to the nearest skeleton pixel, per view.

    This is the image-side residual every method can be judged by without ground truth: a
    pose on the animal projects onto its skeleton in every usable view.
    """

    def __init__(self, rig: Camera, n_legs: int, n_joints: int):
        self._rig = rig
        self.n_cams = rig.n_cams
        self.shape = (n_legs * n_joints, 3)
        self.legs_joints = (n_legs, n_joints)

    def residuals(self, joints: np.ndarray, obs) -> tuple[np.ndarray, np.ndarray]:
        """Per camera: sum of squared distances and the number of joints measured."""
        pts = np.asarray(joints, float).reshape(self.shape)
        finite = np.all(np.isfinite(pts), axis=-1)
        xy = np.asarray(_project_rig(self._rig, jnp.asarray(np.where(finite[:, None], pts, 0.0))))
        sq = np.zeros(self.n_cams)
        cnt = np.zeros(self.n_cams, dtype=np.int64)
        view_ok = np.asarray(getattr(obs, "view_ok", np.ones(self.n_cams, bool)), bool)
        dt = obs.skeleton_dt
        for c in range(self.n_cams):
            if not view_ok[c]:
                continue
            d = bilinear(np.asarray(dt[c], float), np.where(finite[:, None], xy[c], np.nan))
            ok = np.isfinite(d)
            sq[c] = float(np.sum(d[ok] ** 2))
            cnt[c] = int(ok.sum())
        return sq, cnt

    def support_views(self, joints: np.ndarray, obs, within_px: float) -> np.ndarray:
        """``(legs, J)`` the usable views whose skeleton lies within ``within_px`` of each
        projected joint (the evidence the images give of a pose)."""
        pts = np.asarray(joints, float).reshape(self.shape)
        finite = np.all(np.isfinite(pts), axis=-1)
        xy = np.asarray(_project_rig(self._rig, jnp.asarray(np.where(finite[:, None], pts, 0.0))))
        near = np.zeros(self.shape[0], dtype=np.int64)
        view_ok = np.asarray(getattr(obs, "view_ok", np.ones(self.n_cams, bool)), bool)
        for c in range(self.n_cams):
            if view_ok[c]:
                dt = np.asarray(obs.skeleton_dt[c], float)
                d = bilinear(dt, np.where(finite[:, None], xy[c], np.nan))
                near += np.nan_to_num(d, nan=np.inf) <= within_px
        return near.reshape(self.legs_joints)
