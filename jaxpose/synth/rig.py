"""The true camera rig of a synthetic session: two floor cameras and lateral cameras.

World frame: the floor is z = 0, z points up, the animal walks near the origin. Floor cameras
sit below the (transparent) floor looking up; lateral cameras stand around the box looking
down at the animal. Every camera gets its own focal length, principal point and distortion
(a pinhole lens, or OpenCV's fisheye one: ``[rig] lens``).
"""

from __future__ import annotations

import numpy as np

from jaxpose.geometry.camera import Camera, make_camera
from jaxpose.synth.config import SynthConfig, camera_names


def look_at(center: np.ndarray, target: np.ndarray, down_hint: np.ndarray) -> np.ndarray:
    """World→camera rotation of a camera at ``center`` looking at ``target``.

    The image y axis (down) is the component of ``down_hint`` across the optical axis.
    """
    z = target - center
    z = z / np.linalg.norm(z)
    y = down_hint - (down_hint @ z) * z
    y = y / np.linalg.norm(y)
    x = np.cross(y, z)
    return np.stack([x, y, z])


def _small_rotation(rng: np.random.Generator, max_deg: float) -> np.ndarray:
    import cv2

    rvec = rng.uniform(-1.0, 1.0, 3) * np.radians(max_deg) / np.sqrt(3.0)
    return cv2.Rodrigues(rvec)[0]


def make_rig(cfg: SynthConfig, seed: int) -> Camera:
    """The true rig (cameras ``cam0..``, floor cameras first) for a seed."""
    import cv2

    rc = cfg.rig
    rng = np.random.default_rng([seed, 101])
    target = np.asarray(rc.target_mm, dtype=float)
    width, height = rc.image_size
    centers, rotations = [], []
    for i in range(rc.floor_cameras):
        angle = np.radians(200.0 + 360.0 * i / max(rc.floor_cameras, 1))
        c = target + np.array(
            [rc.floor_offset_mm * np.cos(angle), rc.floor_offset_mm * np.sin(angle), 0.0]
        )
        c[2] = target[2] - rc.floor_distance_mm
        centers.append(c)
        rotations.append(look_at(c, target, np.array([0.0, -1.0, 0.0])))
    for i in range(rc.lateral_cameras):
        a = np.radians(rc.lateral_azimuth_deg[i])
        e = np.radians(rc.lateral_elevation_deg)
        d = rc.lateral_distance_mm
        c = target + d * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
        centers.append(c)
        rotations.append(look_at(c, target, np.array([0.0, 0.0, -1.0])))
    rvecs, tvecs, focals, pps, dists = [], [], [], [], []
    for c, r in zip(centers, rotations, strict=True):
        r = _small_rotation(rng, rc.pose_jitter_deg) @ r
        rvecs.append(cv2.Rodrigues(r)[0].ravel())
        tvecs.append(-r @ c)
        fx = rng.uniform(*rc.focal_px)
        focals.append([fx, fx * (1.0 + rng.uniform(-rc.aspect_jitter, rc.aspect_jitter))])
        off = rng.uniform(-1.0, 1.0, 2) * rc.center_offset_px
        # keep the offset "several px": at least half the allowed value on each axis
        off = np.sign(off) * np.maximum(np.abs(off), 0.5 * rc.center_offset_px)
        pps.append([(width - 1) / 2.0 + off[0], (height - 1) / 2.0 + off[1]])
        p = rng.uniform(-rc.tangential, rc.tangential, 2)
        # k3 drawn only where asked: the default rigs keep their random stream
        k3 = rng.uniform(*rc.k3) if rc.k3 != (0.0, 0.0) else 0.0
        dists.append([rng.uniform(*rc.k1), rng.uniform(*rc.k2), p[0], p[1], k3])
    fisheye = rc.lens == "fisheye"
    if fisheye:
        # drawn after the pinhole terms: the pinhole rigs keep their random stream
        dists = [[rng.uniform(lo, hi) for lo, hi in rc.fisheye_k] + [0.0] for _ in dists]
    names = camera_names(cfg)
    return make_camera(
        np.array(rvecs),
        np.array(tvecs),
        np.array(focals),
        np.array(pps),
        np.array(dists),
        names=names,
        sizes=tuple((width, height) for _ in names),
        fisheye=fisheye,
    )


def rig_arrays(rig: Camera) -> dict[str, np.ndarray]:
    """The rig as plain numpy arrays (for renderer processes that never touch JAX)."""
    keys = ("rvec", "tvec", "focal", "center", "dist", "skew", "fisheye")
    return {k: np.asarray(getattr(rig, k)) for k in keys}


def scale_rig(rig: Camera, scale: float) -> Camera:
    """The rig shrunk about the world origin: camera centres times ``scale``, intrinsics kept.

    With ``x_cam = R X + t``, points ``scale * X`` seen from centres ``scale * C`` give
    ``scale * x_cam``: every projection is unchanged, so one set of images serves every scale.
    """
    import equinox as eqx

    return eqx.tree_at(lambda c: c.tvec, rig, rig.tvec * scale)
