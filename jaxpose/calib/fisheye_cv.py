"""OpenCV's fisheye lens (``cv2.fisheye``) for the calibration's starting values.

``cv2.fisheye`` wants float64 points shaped ``(N, 1, 3)`` and ``(N, 1, 2)`` and four
distortion terms ``(k1, k2, k3, k4)``; the rest of jaxpose keeps five (``(k1, k2, k3, k4, 0)``,
see :class:`jaxpose.geometry.Camera`). These wrappers convert both ways, so the intrinsics, the
lens cross-validation and the pipeline call one function per job with a ``fisheye`` flag.
"""

from __future__ import annotations

import numpy as np

# cv2.fisheye.calibrate's default stops at 100 iterations or a step of DBL_EPSILON
FISHEYE_CRITERIA = (3, 100, 1e-10)  # cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS


def _obj(obj) -> np.ndarray:
    return np.asarray(obj, np.float64).reshape(-1, 1, 3)


def _img(img) -> np.ndarray:
    return np.asarray(img, np.float64).reshape(-1, 1, 2)


def four_terms(dist) -> np.ndarray:
    """``(4, 1)`` float64 fisheye terms from jaxpose's five."""
    return np.asarray(dist, np.float64).ravel()[:4].reshape(4, 1).copy()


def five_terms(d) -> np.ndarray:
    """jaxpose's ``(5,)`` fisheye distortion ``(k1, k2, k3, k4, 0)`` from OpenCV's four."""
    return np.r_[np.asarray(d, float).ravel()[:4], 0.0]


def fisheye_flags(fix_principal_point: bool, guess: bool = False) -> int:
    """``cv2.fisheye.calibrate`` flags: extrinsics recomputed each step, no skew, and the
    principal point held at the starting matrix's (the image centre) when asked."""
    import cv2

    flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
    if fix_principal_point:
        flags |= cv2.fisheye.CALIB_FIX_PRINCIPAL_POINT
    if guess or fix_principal_point:
        flags |= cv2.fisheye.CALIB_USE_INTRINSIC_GUESS
    return flags


def centred_matrix(size: tuple[int, int], focal: float | None = None) -> np.ndarray:
    """A starting K: principal point at the image centre, focal ``width / pi`` by default
    (``cv2.fisheye.calibrate``'s own start: 180 degrees across the image's width)."""
    w, h = int(size[0]), int(size[1])
    f = w / np.pi if focal is None else float(focal)
    return np.array([[f, 0.0, (w - 1) / 2], [0.0, f, (h - 1) / 2], [0.0, 0.0, 1.0]])


def calibrate_fisheye(obj: list, img: list, size: tuple[int, int], fix_principal_point: bool):
    """``cv2.fisheye.calibrate`` on views: ``rms, K (3, 3), dist (5,), rvecs, tvecs``."""
    import cv2

    k0 = centred_matrix(size)
    rms, k, d, rv, tv = cv2.fisheye.calibrate(
        [_obj(o) for o in obj],
        [_img(i) for i in img],
        (int(size[0]), int(size[1])),
        k0,
        np.zeros((4, 1)),
        flags=fisheye_flags(fix_principal_point),
        criteria=FISHEYE_CRITERIA,
    )
    return float(rms), np.asarray(k, float), five_terms(d), rv, tv


def project(obj, rvec, tvec, k, dist, fisheye: bool) -> np.ndarray:
    """``(N, 2)`` pixels of board points ``obj`` under a pose and a lens (either model)."""
    import cv2

    r = np.asarray(rvec, np.float64).reshape(3, 1)
    t = np.asarray(tvec, np.float64).reshape(3, 1)
    if fisheye:
        proj, _ = cv2.fisheye.projectPoints(_obj(obj), r, t, k, four_terms(dist))
    else:
        proj, _ = cv2.projectPoints(np.asarray(obj, np.float64), r, t, k, np.asarray(dist))
    return proj.reshape(-1, 2)


def view_rms(obj, img, rvec, tvec, k, dist, fisheye: bool) -> float:
    """RMS corner error (px) of one view under a pose and a lens."""
    proj = project(obj, rvec, tvec, k, dist, fisheye)
    return float(np.sqrt(np.mean(np.sum((proj - np.reshape(img, (-1, 2))) ** 2, axis=-1))))


def _refine_fisheye_pose(obj, img, k, dist, r, t, iterations: int = 8):
    """Gauss-Newton on the pixel error of a fisheye view's pose (``cv2.fisheye.solvePnP``
    fits undistorted coordinates; this makes the pose the pixels' least squares, as
    ``solvePnPRefineLM`` does for a pinhole lens)."""
    import cv2

    obj3, target = _obj(obj), np.asarray(img, np.float64).reshape(-1)
    d4 = four_terms(dist)
    x = np.r_[np.ravel(r), np.ravel(t)].astype(float)
    cost = np.inf
    for _ in range(iterations):
        proj, jac = cv2.fisheye.projectPoints(obj3, x[:3].reshape(3, 1), x[3:].reshape(3, 1), k, d4)
        res = proj.reshape(-1) - target
        new_cost = float(res @ res)
        if new_cost > cost * (1 - 1e-12):
            break
        cost = new_cost
        # the jacobian's columns: f (2), c (2), k (4), rvec (3), tvec (3), alpha (1)
        j = jac[:, 8:14]
        step, *_ = np.linalg.lstsq(j, -res, rcond=None)
        x = x + step
    return x[:3], x[3:]


def view_pose(obj, img, k, dist, fisheye: bool) -> tuple[np.ndarray, np.ndarray]:
    """One view's board→camera pose ``(rvec (3,), tvec (3,))`` under a lens."""
    import cv2

    if fisheye:
        _, r, t = cv2.fisheye.solvePnP(_obj(obj), _img(img), k, four_terms(dist))
        return _refine_fisheye_pose(obj, img, k, dist, r, t)
    _, r, t = cv2.solvePnP(
        np.asarray(obj, np.float32), np.asarray(img, np.float32).reshape(-1, 1, 2), k, dist
    )
    return r.ravel(), t.ravel()


def undistort(pixels, k, dist, fisheye: bool) -> np.ndarray:
    """``(N, 2)`` normalized (undistorted) coordinates of pixels under a lens."""
    import cv2

    px = np.asarray(pixels, np.float64).reshape(-1, 1, 2)
    if fisheye:
        return cv2.fisheye.undistortPoints(px, k, four_terms(dist)).reshape(-1, 2)
    return cv2.undistortPoints(px, k, np.asarray(dist, np.float64)).reshape(-1, 2)
