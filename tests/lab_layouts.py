"""Small lab layouts for the importer tests (no tests here): a 3-camera rig looking at a
4-node animal, its projections written as SLEAP .slp or DeepLabCut .h5 files."""

from __future__ import annotations

import functools

import cv2
import numpy as np

NODES = ("nose", "neck", "hip", "tail")
EDGES = (("nose", "neck"), ("neck", "hip"), ("hip", "tail"))
SIZE = (160, 120)
FRAMES = 6


@functools.lru_cache(maxsize=4)
def toy_rig(names=("back", "mid", "side")):
    """Cameras 400 mm from the origin, 35 degrees apart, looking at it (pinhole, no skew)."""
    from jaxpose.geometry.camera import make_camera
    from jaxpose.synth.rig import look_at

    rvecs, tvecs = [], []
    for k in range(len(names)):
        a = np.radians(-35.0 + 35.0 * k)
        centre = 400.0 * np.array([np.sin(a), -np.cos(a), 0.5])
        rot = look_at(centre, np.zeros(3), np.array([0.0, 0.0, -1.0]))
        rvecs.append(cv2.Rodrigues(rot)[0].ravel())
        tvecs.append(-rot @ centre)
    n, (w, h) = len(names), SIZE
    return make_camera(
        np.array(rvecs), np.array(tvecs), np.full((n, 2), 300.0), np.tile([w / 2, h / 2], (n, 1)),
        names=tuple(names), sizes=(SIZE,) * n,
    )  # fmt: skip


def toy_points(rig, seed=0):
    """``(frames, cams, nodes, 2)`` px: an animal of 4 nodes in a line, moving a little."""
    from jaxpose.geometry.numpy_twin import project_points

    rng = np.random.default_rng(seed)
    base = np.array([[-30.0, 0, 0], [-10, 0, 0], [10, 0, 0], [30, 0, 0]])
    xyz = base[None] + rng.normal(0, 2.0, (FRAMES, 1, 3))
    out = np.empty((FRAMES, rig.n_cams, len(NODES), 2))
    for c in range(rig.n_cams):
        cam = rig[c]
        K = np.array(
            [[cam.focal[0], 0, cam.center[0]], [0, cam.focal[1], cam.center[1]], [0, 0, 1]]
        )
        uv = project_points(
            xyz.reshape(-1, 3), np.asarray(cam.rvec), np.asarray(cam.tvec), K, np.asarray(cam.dist)
        )
        out[:, c] = uv.reshape(FRAMES, len(NODES), 2)
    return out


def write_slp(path, points, nodes=NODES, edges=EDGES):
    """One camera's ``(frames, nodes, 2)`` as a SLEAP .slp (predicted instances, score 0.9)."""
    import sleap_io as sio

    sk = sio.Skeleton(list(nodes), edges=[list(e) for e in edges])
    video = sio.Video(filename=f"{path.stem}.mp4", open_backend=False)
    frames = [
        sio.LabeledFrame(
            video,
            t,
            [sio.PredictedInstance.from_numpy(p, sk, point_scores=np.full(len(p), 0.9), score=1.0)],
        )
        for t, p in enumerate(points)
    ]
    sio.save_slp(sio.Labels(frames, videos=[video], skeletons=[sk]), str(path))
    return path


def write_dlc_h5(path, points, parts=NODES):
    """One camera's ``(frames, parts, 2)`` as DeepLabCut's .h5 (likelihood 0.95)."""
    import pandas as pd

    cols = pd.MultiIndex.from_tuples(
        [("DLC_resnet50", p, c) for p in parts for c in ("x", "y", "likelihood")],
        names=["scorer", "bodyparts", "coords"],
    )
    values = np.concatenate([points, np.full(points.shape[:-1] + (1,), 0.95)], -1)
    df = pd.DataFrame(values.reshape(len(points), -1), columns=cols)
    df.to_hdf(path, key="df_with_missing", format="table", mode="w")
    return path


def write_png(path, size=SIZE):
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.full((size[1], size[0]), 128, np.uint8))
    return path


def write_video(path, frames=3, size=SIZE):
    """A tiny real video (mp4v), whatever the suffix (.MOV, .avi, .mp4)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, size)
    for k in range(frames):
        out.write(np.full((size[1], size[0], 3), 40 * k, np.uint8))
    out.release()
    return path
