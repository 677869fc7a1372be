"""A small scene for unit tests (no tests here): 2 cameras, 2 planar chains of 5 joints.

Cheap to build and to compile against (small images, few residuals); the rendered 6-camera
spider of ``test_fit_scene`` stays for the end-to-end fits. The distance maps are rendered as
``test_fit_scene.render`` renders the spider's.
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

LEGS = ("L", "R")
SIZE = (96, 72)  # width, height (px)


@functools.lru_cache(maxsize=1)
def toy_rig():
    """Two cameras 60 mm from the origin, 40 degrees apart, looking down at it (mild lens
    distortion, so the projection is not a pinhole's)."""
    from jaxpose.geometry.camera import make_camera
    from jaxpose.synth.rig import look_at

    rvecs, tvecs = [], []
    for azimuth in (-20.0, 20.0):
        a = np.radians(azimuth)
        centre = 60.0 * np.array([np.sin(a), -np.cos(a), 0.6])
        rot = look_at(centre, np.zeros(3), np.array([0.0, 0.0, -1.0]))
        rvecs.append(cv2.Rodrigues(rot)[0].ravel())
        tvecs.append(-rot @ centre)
    w, h = SIZE
    return make_camera(
        np.array(rvecs),
        np.array(tvecs),
        np.full((2, 2), 500.0),
        np.tile([w / 2 - 0.3, h / 2 + 0.2], (2, 1)),
        np.tile([-0.05, 0.01, 0.0, 0.0, 0.0], (2, 1)),
        names=("cam0", "cam1"),
        sizes=(SIZE, SIZE),
    )


def _chain(root: np.ndarray, heading: float) -> np.ndarray:
    """One leg in the vertical plane of ``heading``: up-out coxa, then bending down to the
    floor (planar, so the plane term is 0 at the truth)."""
    out = np.array([np.cos(heading), np.sin(heading), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    steps = [(0.8, 0.5), (1.5, 0.7), (1.3, -0.6), (1.0, -1.2)]  # (along, up) per link, mm
    joints = [root]
    for along, rise in steps:
        joints.append(joints[-1] + along * out + rise * up)
    return np.stack(joints)


@functools.lru_cache(maxsize=4)
def toy_walk(n_frames: int = 6) -> np.ndarray:
    """``(frames, legs, 5, 3)`` mm: each chain swings about the vertical through its root
    (rigid: link lengths, planarity and the coxa's elevation kept) while the body drifts."""
    frames = []
    for t in range(n_frames):
        drift = np.array([0.15 * t, 0.05 * t, 0.0])
        legs = []
        for side, base in ((-1, np.pi), (1, 0.0)):
            root = np.array([0.6 * side, 0.0, 0.0]) + drift
            legs.append(_chain(root, base + side * 0.12 * np.sin(0.7 * t)))
        frames.append(np.stack(legs))
    return np.stack(frames)


def toy_model():
    """The animal measured on the walk's first frame."""
    from jaxpose.fit.model import model_from_joints

    return model_from_joints(toy_walk()[0], LEGS)


def toy_keypoints(joints: np.ndarray, noise_px: float = 0.0, seed: int = 0) -> np.ndarray:
    """``(frames, cams, legs, J, 2)`` projections of ``joints`` ``(frames, legs, J, 3)``, with
    Gaussian pixel noise."""
    import jax.numpy as jnp

    from jaxpose.geometry import project_rig

    uv = np.asarray(project_rig(toy_rig(), jnp.asarray(joints)))  # cams, frames, ...
    uv = np.moveaxis(uv, 0, 1)
    return uv + np.random.default_rng(seed).normal(0.0, noise_px, uv.shape)


@functools.lru_cache(maxsize=2)
def toy_frame(index: int = 3):
    """(rig, truth joints, previous joints, FrameData with rendered distance maps, truth tips
    and roots), as ``test_fit_scene.frame`` gives the spider's."""
    from test_fit_scene import render

    from jaxpose.fit.data import make_frame_data

    rig, walk = toy_rig(), toy_walk()
    truth, prev = walk[index], walk[index - 1]
    skel, sil = render(rig, truth, leg_radius_px=2.0)
    data = make_frame_data(
        prev, skeleton_dt=skel, silhouette_dt=sil, tips=truth[:, -1], roots=truth[:, 0]
    )
    return rig, truth, prev, data


def toy_start_from(prev, index: int = 3, **extra):
    """Frame ``index``'s FrameData (its rendered maps, true tips and roots) started from
    ``prev``; ``extra``: more make_frame_data fields (keypoints)."""
    from jaxpose.fit.data import make_frame_data

    _, truth, _, data = toy_frame(index)
    return make_frame_data(
        prev,
        skeleton_dt=data.skeleton_dt,
        silhouette_dt=data.silhouette_dt,
        tips=truth[:, -1],
        roots=truth[:, 0],
        **extra,
    )
