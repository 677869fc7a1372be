"""Per-camera intrinsics with ``cv2.calibrateCamera`` (full K, the configured distortion terms),
or ``cv2.fisheye.calibrate`` for a fisheye lens."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jaxpose.calib import fisheye_cv
from jaxpose.calib.config import DISTORTION_TERMS, CalibrationConfig
from jaxpose.calib.fisheye_cv import calibrate_fisheye


@dataclass(frozen=True)
class Intrinsics:
    """One camera's intrinsics and the board poses they imply.

    Attributes:
        matrix: ``(3, 3)`` K.
        dist: ``(5,)`` k1 k2 p1 p2 k3.
        rms: calibrateCamera's RMS (px) over the views it used.
        views: instant indices of every view with enough corners.
        rvecs, tvecs: ``(len(views), 3)`` board→camera poses of those views.
        view_errors: ``(len(views),)`` RMS per view (px) under the final K and distortion.
        used: ``(len(views),)`` the view took part in the final calibrateCamera.
        fisheye: the lens is ``cv2.fisheye``'s (``dist`` is then ``(k1, k2, k3, k4, 0)``).
    """

    matrix: np.ndarray
    dist: np.ndarray
    rms: float
    views: np.ndarray
    rvecs: np.ndarray
    tvecs: np.ndarray
    view_errors: np.ndarray
    used: np.ndarray
    fisheye: bool = False


def calibration_flags(config: CalibrationConfig) -> int:
    """calibrateCamera flags fixing the distortion terms the config leaves out."""
    import cv2

    flags = 0
    fixed = {"k1": cv2.CALIB_FIX_K1, "k2": cv2.CALIB_FIX_K2, "k3": cv2.CALIB_FIX_K3}
    for term, flag in fixed.items():
        if term not in config.distortion:
            flags |= flag
    if "p1" not in config.distortion:
        flags |= cv2.CALIB_ZERO_TANGENT_DIST
    if config.fix_principal_point:
        flags |= cv2.CALIB_FIX_PRINCIPAL_POINT
    return flags


def free_distortion_mask(config: CalibrationConfig) -> np.ndarray:
    """``(5,)`` 1 where a distortion term is free (a fisheye lens: its four terms)."""
    if config.fisheye:
        return np.array([1.0, 1.0, 1.0, 1.0, 0.0])
    return np.array([t in config.distortion for t in DISTORTION_TERMS], dtype=float)


# calibrateCamera's default stops at a relative step of DBL_EPSILON, i.e. after all 30 of its
# iterations; at 1e-10 the lens cross-validation's held-out RMS agree with it to 1e-7 px (the
# same models chosen on a 6-camera synthetic rig) and the calibrated rig to 1e-15 px RMS, in
# about half the time. (Starting each fold from the all-view fit was slower: most of a call is
# its per-view initialisation, which a warm start does not skip.)
CRITERIA = (3, 30, 1e-10)  # cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS


def _calibrate(obj, img, size, flags, fisheye: bool = False, fix_principal_point: bool = False):
    import cv2

    if fisheye:
        rms, k, d, rv, tv = calibrate_fisheye(obj, img, size, fix_principal_point)
        views = zip(obj, img, rv, tv, strict=True)
        per_view = np.array([fisheye_cv.view_rms(o, i, r, t, k, d, True) for o, i, r, t in views])
        return rms, k, d, rv, tv, per_view

    rms, k, d, rv, tv, _, _, per_view = cv2.calibrateCameraExtended(
        obj,
        img,
        (int(size[0]), int(size[1])),
        np.eye(3),
        np.zeros(5),
        flags=flags,
        criteria=CRITERIA,
    )
    return rms, k, np.asarray(d, float).ravel()[:5], rv, tv, np.asarray(per_view).ravel()


def calibrate_intrinsics(
    corners: np.ndarray,
    board_points: np.ndarray,
    image_size: tuple[int, int],
    config: CalibrationConfig | None = None,
) -> Intrinsics:
    """Calibrate one camera from its views.

    Args:
        corners: ``(instants, n_corners, 2)`` px, NaN where not detected.
        board_points: ``(n_corners, 3)`` mm.
        image_size: ``(width, height)``.
        config: free distortion terms, principal point, view rejection factor.

    Views whose RMS exceeds ``reject_view_factor`` times the median (and
    ``reject_view_min_px``) are dropped and the calibration repeated once (they are usually
    mis-detected corners).
    """
    config = config or CalibrationConfig()
    views = usable_views(corners, config.min_corners)
    obj, img = view_points(corners, board_points, views)
    flags = calibration_flags(config)
    lens = (config.fisheye, config.fix_principal_point)
    rms, k, d, rv, tv, per_view = _calibrate(obj, img, image_size, flags, *lens)
    used = np.ones(len(views), bool)
    if config.reject_view_factor > 0 and len(views) > 6:
        keep = per_view <= max(
            config.reject_view_factor * np.median(per_view), config.reject_view_min_px
        )
        if not np.all(keep) and keep.sum() >= 4:
            used = keep
            sub = np.nonzero(keep)[0]
            rms, k, d, rv_k, tv_k, _ = _calibrate(
                [obj[i] for i in sub], [img[i] for i in sub], image_size, flags, *lens
            )
    # every view's pose and error under the final intrinsics (dropped views stay candidates
    # for the bundle adjustment, which judges them again)
    rvecs, tvecs, errors = view_poses(obj, img, k, d, config.fisheye)
    return Intrinsics(
        np.asarray(k, float), d, float(rms), views, rvecs, tvecs, errors, used, config.fisheye
    )


def usable_views(corners: np.ndarray, min_corners: int) -> np.ndarray:
    """Instants of ``corners`` ``(instants, n, 2)`` with at least ``max(min_corners, 6)``
    detected corners."""
    ok = np.all(np.isfinite(corners), axis=-1)
    return np.nonzero(ok.sum(1) >= max(min_corners, 6))[0]


def view_points(corners: np.ndarray, board_points: np.ndarray, views) -> tuple[list, list]:
    """OpenCV's object and image points (float32) of each view's detected corners."""
    ok = np.all(np.isfinite(corners), axis=-1)
    obj = [board_points[ok[v]].astype(np.float32) for v in views]
    img = [corners[v][ok[v]].astype(np.float32).reshape(-1, 1, 2) for v in views]
    return obj, img


def view_poses(obj: list, img: list, k: np.ndarray, d: np.ndarray, fisheye: bool = False):
    """Each view's board pose (``solvePnP``; a fisheye lens: ``cv2.fisheye.solvePnP``) and RMS
    error (px) under intrinsics ``k, d``: ``rvecs, tvecs (views, 3), errors (views,)``."""
    rvecs = np.zeros((len(obj), 3))
    tvecs = np.zeros((len(obj), 3))
    errors = np.zeros(len(obj))
    for i in range(len(obj)):
        rvecs[i], tvecs[i] = fisheye_cv.view_pose(obj[i], img[i], k, d, fisheye)
        errors[i] = fisheye_cv.view_rms(obj[i], img[i], rvecs[i], tvecs[i], k, d, fisheye)
    return rvecs, tvecs, errors


def with_views(
    intr: Intrinsics, corners: np.ndarray, board_points: np.ndarray, instants: np.ndarray
) -> Intrinsics:
    """The same intrinsics with more views (``instants`` of ``corners`` ``(instants, n, 2)``):
    each new view's board pose by ``solvePnP`` and its error under them, not used in the
    calibration itself (the bundle adjustment refines the lens on every view)."""
    obj, img = view_points(corners, board_points, instants)
    rvecs, tvecs, errors = view_poses(obj, img, intr.matrix, intr.dist, intr.fisheye)
    order = np.argsort(np.r_[intr.views, instants], kind="stable")
    return Intrinsics(
        intr.matrix,
        intr.dist,
        intr.rms,
        np.r_[intr.views, instants][order],
        np.concatenate([intr.rvecs, rvecs])[order],
        np.concatenate([intr.tvecs, tvecs])[order],
        np.r_[intr.view_errors, errors][order],
        np.r_[intr.used, np.zeros(len(instants), bool)][order],
        intr.fisheye,
    )
