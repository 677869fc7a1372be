"""Similarity alignment of point sets and of camera rigs (numpy; used to compare with truth).

Two calibrations of one rig differ by a similarity (the world frame and, from a board of unknown
print scale, the unit); camera errors are only meaningful after removing it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jaxpose.geometry.camera import Camera


@dataclass(frozen=True)
class Similarity:
    """``x -> scale * R x + t``."""

    scale: float
    rotation: np.ndarray
    translation: np.ndarray

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Map points ``(..., 3)``."""
        return self.scale * np.asarray(points) @ self.rotation.T + self.translation


def umeyama(
    source: np.ndarray, target: np.ndarray, with_scale: bool = True, weights=None
) -> Similarity:
    """Least-squares similarity taking ``source`` onto ``target`` (Umeyama 1991).

    Args:
        source, target: ``(n, 3)`` corresponding points (rows with NaN are ignored).
        with_scale: estimate the scale (else it is 1: a rigid transform).
        weights: optional ``(n,)`` non-negative weights.

    Returns:
        The :class:`Similarity` minimising ``sum w |target - (s R source + t)|^2``.
    """
    src = np.asarray(source, dtype=float)
    dst = np.asarray(target, dtype=float)
    w = np.ones(len(src)) if weights is None else np.asarray(weights, dtype=float)
    ok = np.all(np.isfinite(src), 1) & np.all(np.isfinite(dst), 1) & (w > 0)
    src, dst, w = src[ok], dst[ok], w[ok]
    if len(src) < 3:
        raise ValueError("umeyama needs at least 3 finite point pairs")
    w = w / w.sum()
    mu_s, mu_d = w @ src, w @ dst
    xs, xd = src - mu_s, dst - mu_d
    cov = (xd * w[:, None]).T @ xs
    u, d, vt = np.linalg.svd(cov)
    sign = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[-1] = -1.0
    rot = u @ np.diag(sign) @ vt
    var_s = np.sum(w * np.sum(xs * xs, 1))
    scale = float(np.sum(d * sign) / var_s) if with_scale else 1.0
    t = mu_d - scale * rot @ mu_s
    return Similarity(scale, rot, t)


def _rotations(rig: Camera) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(np.array(rig.rvec, dtype=float)).as_matrix()


def rig_centres(rig: Camera) -> np.ndarray:
    """Camera centres ``-R^T t`` of a rig, ``(cams, 3)``."""
    rot = _rotations(rig)
    return -np.einsum("cji,cj->ci", rot, np.asarray(rig.tvec, dtype=float))


def centre_errors_from_camera(rig: Camera, reference_rig: Camera, camera: int) -> np.ndarray:
    """``(cams,)`` distances of ``rig``'s centres to ``reference_rig``'s, both taken in the
    frame of their camera ``camera`` (no scale, no fit): the errors a calibration whose world
    is that camera's frame makes relative to it (that camera's own is 0)."""

    def local(r: Camera) -> np.ndarray:
        return rig_centres(r) @ _rotations(r)[camera].T + np.asarray(r.tvec, float)[camera]

    return np.linalg.norm(local(rig) - local(reference_rig), axis=1)


@dataclass(frozen=True)
class RigAlignment:
    """Errors of a rig against a reference rig after a similarity alignment.

    Attributes:
        similarity: maps the rig's world frame into the reference's.
        centre_errors_mm: ``(cams,)`` distance of aligned camera centres to the reference's.
        rotation_errors_deg: ``(cams,)`` angle between aligned and reference orientations.
        focal_errors_pct: ``(cams, 2)`` ``100 (f - f_ref) / f_ref`` for fx, fy.
        principal_point_errors_px: ``(cams,)`` distance between principal points.
    """

    similarity: Similarity
    centre_errors_mm: np.ndarray
    rotation_errors_deg: np.ndarray
    focal_errors_pct: np.ndarray
    principal_point_errors_px: np.ndarray

    def summary(self) -> dict[str, float]:
        """Means and maxima (for reports)."""
        return {
            "scale": float(self.similarity.scale),
            "centre_mean_mm": float(np.mean(self.centre_errors_mm)),
            "centre_max_mm": float(np.max(self.centre_errors_mm)),
            "rotation_mean_deg": float(np.mean(self.rotation_errors_deg)),
            "rotation_max_deg": float(np.max(self.rotation_errors_deg)),
            "focal_mean_pct": float(np.mean(np.abs(self.focal_errors_pct))),
            "focal_max_pct": float(np.max(np.abs(self.focal_errors_pct))),
            "principal_point_mean_px": float(np.mean(self.principal_point_errors_px)),
            "principal_point_max_px": float(np.max(self.principal_point_errors_px)),
        }


def align_rig(
    rig: Camera, reference_rig: Camera, with_scale: bool = True, use_orientations: bool = True
) -> RigAlignment:
    """Align ``rig`` onto ``reference_rig`` (same camera order) and measure the differences.

    The similarity is fitted to the camera centres and, with ``use_orientations``, to points one
    rig-size along each camera's three axes (so that two cameras, whose centres alone leave a
    rotation about the baseline free, still align; orientations then weigh like positions).
    """
    if rig.n_cams != reference_rig.n_cams:
        raise ValueError(f"rigs have {rig.n_cams} and {reference_rig.n_cams} cameras")
    c_src, c_dst = rig_centres(rig), rig_centres(reference_rig)
    r_src, r_dst = _rotations(rig), _rotations(reference_rig)
    n = len(c_src)
    spread_src = np.sqrt(np.mean(np.sum((c_src - c_src.mean(0)) ** 2, 1)))
    spread_dst = np.sqrt(np.mean(np.sum((c_dst - c_dst.mean(0)) ** 2, 1)))
    if spread_src <= 0 or spread_dst <= 0:
        raise ValueError("camera centres coincide: nothing to align on")
    src, dst = [c_src], [c_dst]
    if use_orientations or n < 3:
        # camera axes in world: rows of R; the scale of the arms follows the rigs' spreads
        src.append((c_src[:, None, :] + spread_src * r_src).reshape(-1, 3))
        dst.append((c_dst[:, None, :] + spread_dst * r_dst).reshape(-1, 3))
    sim = umeyama(np.concatenate(src), np.concatenate(dst), with_scale=with_scale)
    centre_err = np.linalg.norm(sim.apply(c_src) - c_dst, axis=1)
    # aligned world→camera rotation: x_cam = R_src X_src, X_src = R_sim^T (X_dst - t) / s
    r_aligned = r_src @ sim.rotation.T
    rel = np.einsum("cij,ckj->cik", r_aligned, r_dst)
    # the angle from sine and cosine: arccos alone loses half the digits near 0 (1e-8 rad of
    # rounding reads as 1.7e-6 deg)
    cos = (np.trace(rel, axis1=1, axis2=2) - 1) / 2
    skew = np.stack(
        [rel[:, 2, 1] - rel[:, 1, 2], rel[:, 0, 2] - rel[:, 2, 0], rel[:, 1, 0] - rel[:, 0, 1]], -1
    )
    rot_err = np.degrees(np.arctan2(np.linalg.norm(skew, axis=1) / 2, cos))
    f_src, f_dst = np.asarray(rig.focal, float), np.asarray(reference_rig.focal, float)
    focal_err = 100.0 * (f_src - f_dst) / f_dst
    pp_err = np.linalg.norm(
        np.asarray(rig.center, float) - np.asarray(reference_rig.center, float), axis=1
    )
    return RigAlignment(sim, centre_err, rot_err, focal_err, pp_err)
