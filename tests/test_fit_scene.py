"""A synthetic scene for the fitting tests (no tests here): true rig, walk, rendered DTs.

The skeleton distance transform is rendered the way a front end would see it: the projected
legs (densely sampled 3D links, so lens distortion bends them) drawn as one-pixel lines with
OpenCV, at 3x resolution for sub-pixel accuracy, then distance-transformed.
"""

from __future__ import annotations

import functools

import cv2
import jax.numpy as jnp
import numpy as np

from jaxpose.fit.data import make_frame_data
from jaxpose.fit.model import model_from_joints
from jaxpose.geometry import project_rig

LEGS = ("L1", "L2", "L3", "L4", "R1", "R2", "R3", "R4")
SUPER = 3  # odd: the centre pixel of each 3x3 block is the small pixel's centre


@functools.lru_cache(maxsize=1)
def world(n_frames: int = 6):
    from jaxpose.synth.animal import simulate_walk
    from jaxpose.synth.config import load_config
    from jaxpose.synth.rig import make_rig

    cfg = load_config()
    return make_rig(cfg, 0), simulate_walk(n_frames, 0, cfg)


def render(rig, joints: np.ndarray, leg_radius_px: float = 3.0):
    """Skeleton and silhouette distance transforms ``(cams, H, W)`` float32 of a pose."""
    t = np.linspace(0.0, 1.0, 24)
    a, b = joints[:, :-1], joints[:, 1:]
    dense = a[:, :, None] + t[None, None, :, None] * (b - a)[:, :, None]  # legs, links, 24, 3
    dense = dense.reshape(joints.shape[0], -1, 3)
    uv = np.asarray(project_rig(rig, jnp.asarray(dense)))  # cams, legs, n, 2
    w, h = rig.sizes[0]
    skel, sil = [], []
    for c in range(uv.shape[0]):
        line = np.full((h * SUPER, w * SUPER), 255, np.uint8)
        body = np.full((h * SUPER, w * SUPER), 255, np.uint8)
        for leg in uv[c]:
            pts = np.round(((leg + 0.5) * SUPER - 0.5) * 16).astype(np.int32)
            cv2.polylines(line, [pts], False, 0, 1, cv2.LINE_8, 4)
            cv2.polylines(body, [pts], False, 0, int(2 * leg_radius_px * SUPER), cv2.LINE_8, 4)
        centre = (SUPER - 1) // 2
        d = cv2.distanceTransform(line, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        skel.append(d[centre::SUPER, centre::SUPER] / SUPER)
        d = cv2.distanceTransform(body, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        sil.append(d[centre::SUPER, centre::SUPER] / SUPER)
    return np.stack(skel).astype(np.float32), np.stack(sil).astype(np.float32)


@functools.lru_cache(maxsize=2)
def frame(index: int = 3):
    """(rig, truth joints, previous joints, FrameData with truth tips and roots)."""
    rig, motion = world()
    truth, prev = motion.joints[index], motion.joints[index - 1]
    skel, sil = render(rig, truth)
    data = make_frame_data(
        prev, skeleton_dt=skel, silhouette_dt=sil, tips=truth[:, -1], roots=truth[:, 0]
    )
    return rig, truth, prev, data


def rest_model():
    """The animal measured on the walk's first frame."""
    return model_from_joints(world()[1].joints[0], LEGS)


def start_from(prev, index: int = 3, **extra):
    """Frame ``index``'s FrameData (its rendered maps, true tips and roots) started from
    ``prev``; ``extra``: more make_frame_data fields (keypoints)."""
    _, truth, _, data = frame(index)
    return make_frame_data(
        prev,
        skeleton_dt=data.skeleton_dt,
        silhouette_dt=data.silhouette_dt,
        tips=truth[:, -1],
        roots=truth[:, 0],
        **extra,
    )
