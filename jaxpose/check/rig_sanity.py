"""The calibration sanity check at the edges: the session's detections gathered for
:mod:`jaxpose.calib.sanity`, and the verdict that stops `track` before anything is fitted.

``jaxpose check`` adds the findings as problems of calibration.toml (area "rig"); `track`
raises the errors as one :class:`~jaxpose.errors.JaxposeError` naming each broken camera.
"""

from __future__ import annotations

import numpy as np

from jaxpose.calib.sanity import RigFinding, reprojection_findings, rig_findings
from jaxpose.errors import JaxposeError


def detection_pixels(keypoints=None, clicks=None) -> np.ndarray | None:
    """The session's 2D observations as ``(cams, n, 2)`` px, NaN where unseen.

    Args:
        keypoints: a :class:`~jaxpose.io.keypoints.Keypoints` (its points are NaN below the
            likelihood threshold already), or None.
        clicks: init.toml's :class:`~jaxpose.io.init_file.InitClicks`, or None.

    Returns:
        The points of both, or None when there are none.
    """
    parts = []
    if keypoints is not None:
        n_cams = keypoints.points.shape[1]
        for arr in (keypoints.points, keypoints.body_points):
            if arr is not None and arr.size:
                parts.append(np.moveaxis(arr, 1, 0).reshape(n_cams, -1, 2))
    if clicks is not None and getattr(clicks, "joints_2d", None) is not None:
        joints = np.asarray(clicks.joints_2d, float)
        n_cams = joints.shape[0]
        parts.append(joints.reshape(n_cams, -1, 2))
        parts.append(np.asarray(clicks.reference_2d, float).reshape(n_cams, -1, 2))
    parts = [p for p in parts if p.shape[1]]
    if not parts:
        return None
    return np.concatenate(parts, axis=1)


def detection_findings(rig, keypoints=None, clicks=None) -> list[RigFinding]:
    """Cameras whose detections lie far from where the other cameras place the points."""
    pixels = detection_pixels(keypoints, clicks)
    if pixels is None or pixels.shape[0] != rig.n_cams:
        return []
    return reprojection_findings(rig, pixels)[0]


def init_clicks(session):
    """init.toml's clicks (None: no init.toml, or one the model's reading will refuse)."""
    from jaxpose.io.init_file import read_init

    if not session.init_toml.is_file():
        return None
    try:
        return read_init(session.init_toml, session)
    except JaxposeError:
        return None


def refuse_broken_rig(session, rig, keypoints=None) -> None:
    """Raise when a camera of ``rig`` (the session's calibration.toml) is broken.

    The geometric checks first (size, focal length, principal point, lens, cameras at one
    pose); where those pass, the reprojection per camera of the detections (``keypoints``
    and init.toml's clicks).

    Raises:
        JaxposeError: naming each broken camera and what is wrong with it.
    """
    errors = [f for f in rig_findings(rig) if f.severity == "error"]
    if not errors:
        found = detection_findings(rig, keypoints, init_clicks(session))
        errors = [f for f in found if f.severity == "error"]
    if not errors:
        return
    cameras = ", ".join(dict.fromkeys(f.camera for f in errors))
    listing = " ".join(f"[{f.camera}] {f.message}" for f in errors)
    raise JaxposeError(
        f"the calibration is broken for camera(s) {cameras}; nothing was fitted. {listing}",
        file=session.calibration_toml,
        key=errors[0].camera,
        fix=errors[0].fix + " `jaxpose check` lists every problem.",
    )


__all__ = ["detection_findings", "detection_pixels", "init_clicks", "refuse_broken_rig"]
