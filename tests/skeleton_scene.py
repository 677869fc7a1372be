"""A small skeleton session for tests (no tests here): 3 cameras, a 10-node tree whose neck is
shared by the head, both forelimbs and the spine, written as SLEAP ``.slp`` files (sleap-io)
with a calibration.toml and no ``[keypoints]``/``[animal]`` table.
"""

from __future__ import annotations

import functools
from pathlib import Path

import cv2
import numpy as np
import tomli_w

NODES = (
    "snout", "ear", "head", "neck", "elbow_L", "paw_L", "elbow_R", "paw_R", "spine", "tail",
)  # fmt: skip
EDGES = (
    ("snout", "head"), ("ear", "head"), ("snout", "ear"), ("head", "neck"),
    ("neck", "elbow_L"), ("elbow_L", "paw_L"), ("neck", "elbow_R"), ("elbow_R", "paw_R"),
    ("neck", "spine"), ("spine", "tail"),
)  # fmt: skip
REST = np.array(
    [
        [18.0, 0.0, 4.0],  # snout
        [10.0, 4.0, 7.0],  # ear
        [11.0, 0.0, 5.0],  # head
        [5.0, 0.0, 3.0],  # neck
        [4.0, 5.0, -3.0],  # elbow_L
        [6.0, 6.0, -8.0],  # paw_L
        [4.0, -5.0, -3.0],  # elbow_R
        [6.0, -6.0, -8.0],  # paw_R
        [-6.0, 0.0, 2.0],  # spine
        [-16.0, 0.0, 0.0],  # tail
    ]
)
SIZE = (640, 480)
CAMERAS = ("cam0", "cam1", "cam2")
TABLE = {
    "rigid": {"head": ["snout", "ear", "head"]},
    "limbs": {"fore_L": ["neck", "elbow_L", "paw_L"], "fore_R": ["neck", "elbow_R", "paw_R"]},
}


@functools.lru_cache(maxsize=1)
def rig():
    """Three cameras 250 mm from the origin, 120 degrees apart, looking down at it."""
    from jaxpose.geometry.camera import make_camera
    from jaxpose.synth.rig import look_at

    rvecs, tvecs = [], []
    for azimuth in (0.0, 120.0, 240.0):
        a = np.radians(azimuth)
        centre = 250.0 * np.array([np.cos(a), np.sin(a), 0.7])
        rot = look_at(centre, np.zeros(3), np.array([0.0, 0.0, 1.0]))
        rvecs.append(cv2.Rodrigues(rot)[0].ravel())
        tvecs.append(-rot @ centre)
    w, h = SIZE
    return make_camera(
        np.array(rvecs),
        np.array(tvecs),
        np.full((3, 2), 800.0),
        np.tile([w / 2, h / 2], (3, 1)),
        np.zeros((3, 5)),
        names=CAMERAS,
        sizes=(SIZE,) * 3,
    )


@functools.lru_cache(maxsize=4)
def walk(n_frames: int) -> np.ndarray:
    """``(frames, N, 3)`` mm: the body turns and drifts; the paws swing (edge lengths kept)."""
    out = []
    for t in range(n_frames):
        yaw = 0.25 * np.sin(0.2 * t)
        c, s = np.cos(yaw), np.sin(yaw)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        pts = REST.copy()
        for elbow, paw, phase in ((4, 5, 0.0), (6, 7, np.pi)):
            link = REST[paw] - REST[elbow]
            a = 0.4 * np.sin(0.5 * t + phase)
            ca, sa = np.cos(a), np.sin(a)
            swing = np.array([[ca, 0.0, sa], [0.0, 1.0, 0.0], [-sa, 0.0, ca]])
            pts[paw] = REST[elbow] + swing @ link
        out.append(pts @ rot.T + np.array([0.8 * t, 0.3 * t, 0.0]))
    return np.stack(out)


def project(points: np.ndarray) -> np.ndarray:
    """``(frames, cams, N, 2)`` px of ``(frames, N, 3)``."""
    import jax

    from jaxpose.geometry.camera import project_rig

    return np.asarray(jax.vmap(lambda x: project_rig(rig(), x))(points))


def _write_slp(path: Path, uv: np.ndarray) -> None:
    import sleap_io as sio

    sk = sio.Skeleton(list(NODES), edges=[list(e) for e in EDGES])
    video = sio.Video(filename=f"{path.stem}.mp4", open_backend=False)
    frames = [
        sio.LabeledFrame(video, t, [sio.Instance.from_numpy(uv[t], sk)]) for t in range(len(uv))
    ]
    sio.save_slp(sio.Labels(frames, videos=[video], skeletons=[sk]), str(path))


def write_session(
    root: Path,
    n_frames: int = 24,
    *,
    noise_px: float = 0.3,
    blind=(),
    blind_frames: slice = slice(None),
    seed: int = 0,
) -> Path:
    """A skeleton session of ``.slp`` files: ``blind`` = ``{node: cameras that miss it}`` in
    the frames ``blind_frames``."""
    from jaxpose.io.rigfile import write_rig

    rng = np.random.default_rng(seed)
    uv = project(walk(n_frames)) + rng.normal(0.0, noise_px, (n_frames, 3, len(NODES), 2))
    for node, cams in dict(blind).items():
        for cam in cams:
            uv[blind_frames, CAMERAS.index(cam), NODES.index(node)] = np.nan
    (root / "keypoints").mkdir(parents=True, exist_ok=True)
    data = {"recording": {"cameras": list(CAMERAS), "fps": 30.0}, "skeleton": TABLE}
    (root / "session.toml").write_text(tomli_w.dumps(data))
    write_rig(root / "calibration.toml", rig())
    for c, cam in enumerate(CAMERAS):
        _write_slp(root / "keypoints" / f"{cam}.slp", uv[:, c])
    return root
