"""Synthetic board-corner observations of a synthetic rig (for solver tests and benchmarks).

No images: corners are projected through known cameras and disturbed by Gaussian noise, so a
bundle adjustment can be checked against the exact truth. (Rendered sessions with images come
from :mod:`jaxpose.synth`.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from jaxpose.geometry.camera import Camera, make_camera
from jaxpose.geometry.numpy_twin import RigArrays
from jaxpose.io.session import chessboard_points


@dataclass(frozen=True)
class SyntheticBoards:
    """Truth and observations of a synthetic calibration.

    Attributes:
        rig: the true cameras.
        board_points: ``(n_corners, 3)`` board-frame corners (mm).
        board_poses: ``(instants, 6)`` true board→world ``(rvec, tvec)``.
        corners: ``(cams, instants, n_corners, 2)`` noisy pixels, NaN where unseen.
    """

    rig: Camera
    board_points: np.ndarray
    board_poses: np.ndarray
    corners: np.ndarray


def look_at(center: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> tuple[np.ndarray, ...]:
    """World→camera ``(rvec, tvec)`` of a camera at ``center`` looking at ``target``."""
    z = target - center
    z = z / np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, (0.0, 1.0, 0.0))
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    rot = np.stack([x, y, z])
    return Rotation.from_matrix(rot).as_rotvec(), -rot @ center


def ring_rig(
    n_cams: int = 6,
    radius: float = 450.0,
    height: float = 250.0,
    size: tuple[int, int] = (659, 494),
    focal: float = 800.0,
    seed: int = 0,
) -> Camera:
    """Cameras on a ring around the origin, looking at it, with varied intrinsics."""
    rng = np.random.default_rng(seed)
    rvecs, tvecs, focals, centers, dists = [], [], [], [], []
    for i in range(n_cams):
        a = 2 * np.pi * i / n_cams
        h = height if i % 2 == 0 else -0.6 * height
        c = np.array([radius * np.cos(a), radius * np.sin(a), h])
        rv, tv = look_at(c, np.zeros(3))
        rvecs.append(rv)
        tvecs.append(tv)
        f = focal * rng.uniform(0.95, 1.05)
        focals.append([f, f * rng.uniform(0.995, 1.005)])
        centers.append([size[0] / 2 + rng.uniform(-8, 8), size[1] / 2 + rng.uniform(-8, 8)])
        dists.append(
            [
                rng.uniform(-0.25, -0.1),
                rng.uniform(0.0, 0.1),
                1e-3 * rng.normal(),
                1e-3 * rng.normal(),
                0.0,
            ]
        )
    names = tuple(f"cam{i}" for i in range(n_cams))
    return make_camera(rvecs, tvecs, focals, centers, dists, names=names, sizes=(size,) * n_cams)


def _project_np(cam: Camera, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    rot = Rotation.from_rotvec(np.array(cam.rvec)).as_matrix()
    p = points @ rot.T + np.asarray(cam.tvec)
    z = p[:, 2]
    if float(cam.fisheye) > 0.5 or float(cam.skew) != 0.0:
        arrays = RigArrays.from_rig(cam)
        return arrays.project(0, points), z
    xy = p[:, :2] / z[:, None]
    k1, k2, p1, p2, k3 = np.asarray(cam.dist)
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    rad = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    px = np.stack([xd, yd], 1) * np.asarray(cam.focal) + np.asarray(cam.center)
    return px, z


def synthetic_boards(
    rig: Camera,
    n_boards: int = 40,
    inner_corners: tuple[int, int] = (9, 6),
    square_mm: float = 25.0,
    noise_px: float = 0.3,
    spread_mm: float = 80.0,
    max_tilt_deg: float = 40.0,
    seed: int = 0,
    all_visible: bool = False,
) -> SyntheticBoards:
    """Random board poses near the origin, seen by the cameras that face them.

    A view counts when every corner lies inside the image (with a 5 px margin), in front of the
    camera, and the board faces the camera (angle < 75°) — unless ``all_visible``, which keeps
    every view in front of the camera (a dense benchmark problem).
    """
    rng = np.random.default_rng(seed)
    obj = chessboard_points(inner_corners, square_mm)
    centre = obj.mean(0)
    n_cams = rig.n_cams
    poses = np.zeros((n_boards, 6))
    corners = np.full((n_cams, n_boards, len(obj), 2), np.nan)
    cam_centres = []
    for c in range(n_cams):
        cam = rig[c]
        rot = Rotation.from_rotvec(np.array(cam.rvec)).as_matrix()
        cam_centres.append(-rot.T @ np.asarray(cam.tvec))
    for b in range(n_boards):
        # face a random camera (or the ring's axis), tilted by up to max_tilt_deg
        c_face = cam_centres[rng.integers(n_cams)]
        pos = rng.uniform(-spread_mm, spread_mm, 3) * np.array([1, 1, 0.5])
        normal_to = c_face - pos
        z = -normal_to / np.linalg.norm(normal_to)  # board z points away from the camera
        tilt = Rotation.from_rotvec(
            np.deg2rad(max_tilt_deg) * rng.uniform(-1, 1, 3) * np.array([1, 1, 0.0])
        )
        x = np.cross((0.0, 0.0, 1.0), z)
        x = x / np.linalg.norm(x)
        y = np.cross(z, x)
        base = np.stack([x, y, z], 1)
        spin = Rotation.from_rotvec([0, 0, rng.uniform(-np.pi, np.pi)]).as_matrix()
        r_board = tilt.as_matrix() @ base @ spin
        t_board = pos - r_board @ centre
        poses[b] = np.concatenate([Rotation.from_matrix(r_board).as_rotvec(), t_board])
        world = obj @ r_board.T + t_board
        normal = r_board[:, 2]
        for c in range(n_cams):
            cam = rig[c]
            px, z_cam = _project_np(cam, world)
            w, h = rig.sizes[c]
            to_cam = cam_centres[c] - world.mean(0)
            facing = abs(normal @ to_cam) / np.linalg.norm(to_cam) > np.cos(np.deg2rad(75))
            inside = np.all(
                (px[:, 0] > 5) & (px[:, 0] < w - 6) & (px[:, 1] > 5) & (px[:, 1] < h - 6)
            )
            if np.all(z_cam > 0) and (all_visible or (inside and facing)):
                corners[c, b] = px + rng.normal(0, noise_px, px.shape)
    return SyntheticBoards(rig, obj, poses, corners)
