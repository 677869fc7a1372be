"""Poses of the calibration board: where it is held at each calibration instant.

Each instant shows the board to a chosen group of cameras (the two floor cameras, two
neighbouring lateral cameras, a floor and a lateral camera, ...; the groups cycle so every
camera gets many views), tilted by up to ``max_tilt_deg`` about a random axis, rotated in its
plane at random and placed on the ray of a random pixel of the first camera of the group (so
boards land in all regions of every image) within the working volume. A pose is kept only if
at least two cameras see every corner at a workable angle and the board stays above the floor.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from jaxpose.synth.config import SynthConfig
from jaxpose.synth.rays import CameraNp


@dataclass(frozen=True)
class BoardPoses:
    """Board poses (board→world: ``X = R p + t``, board points ``p = (u, v, 0)`` mm).

    Attributes:
        rotation: ``(instants, 3, 3)``.
        translation: ``(instants, 3)``.
        corners_world: ``(instants, n_corners, 3)``, row-major (``v`` slowest) in board order.
    """

    rotation: np.ndarray
    translation: np.ndarray
    corners_world: np.ndarray


def board_corners_local(cfg: SynthConfig) -> np.ndarray:
    """Inner corners ``(n, 3)`` on the board: ``(i * s, j * s, 0)``, i fastest."""
    nx, ny = cfg.board.inner_corners
    s = cfg.board.square_mm
    j, i = np.mgrid[0:ny, 0:nx]
    return np.stack([i.ravel() * s, j.ravel() * s, np.zeros(nx * ny)], axis=1).astype(float)


def board_outline_local(cfg: SynthConfig) -> tuple[float, float, float, float]:
    """Board extent ``(u0, u1, v0, v1)`` mm including the white margin."""
    nx, ny = cfg.board.inner_corners
    s = cfg.board.square_mm
    m = (1.0 + cfg.board.margin_squares) * s
    return -m, nx * s - s + m, -m, ny * s - s + m


def _cross(a: np.ndarray, b) -> np.ndarray:
    # np.cross costs ~20 us of argument handling per call; this loop makes many thousand
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def _view_groups(n_floor: int, n_cams: int) -> list[tuple[int, ...]]:
    """Camera groups the board is shown to, in turn. The floor cameras see most boards anyway
    (from below, through the floor), so the lateral cameras get the most turns."""
    floor = list(range(n_floor))
    lateral = list(range(n_floor, n_cams))
    groups: list[tuple[int, ...]] = []
    if len(floor) >= 2:
        groups.append(tuple(floor))
    for k in range(len(lateral)):
        groups += [(lateral[k],), (lateral[k],)]
        if len(lateral) > 1:
            groups.append((lateral[k], lateral[(k + 1) % len(lateral)]))
    for i, lat in enumerate(lateral):
        if floor:
            groups.append((floor[i % len(floor)], lat))
    if not lateral:
        groups += [(c,) for c in floor]
    return groups


def corner_views(
    cams: list[CameraNp],
    rot: np.ndarray,
    trans: np.ndarray,
    corners_local: np.ndarray,
    margin_px: float = 4.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per camera: projected corners ``(cams, n, 2)``, in-view flags ``(cams, n)``, and the
    cosine between the board normal and the direction to the camera (sign = side seen)."""
    pts = corners_local @ rot.T + trans
    normal = rot[:, 2]
    out_px, out_in, out_cos = [], [], []
    for cam in cams:
        p = cam.project(pts)
        w, h = cam.size
        ok = (p[:, 0] >= margin_px) & (p[:, 0] <= w - 1 - margin_px)
        ok &= (p[:, 1] >= margin_px) & (p[:, 1] <= h - 1 - margin_px)
        ok &= cam.depth(pts) > 1.0
        to_cam = cam.position - pts.mean(axis=0)
        out_px.append(p)
        out_in.append(ok)
        out_cos.append(float(normal @ to_cam / np.linalg.norm(to_cam)))
    return np.array(out_px), np.array(out_in), np.array(out_cos)


def _board_center(cam: CameraNp, target: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A board centre on the ray of a random pixel of ``cam`` (inner 60% of the image), at
    about the distance of the target: boards land in every region of that camera's image."""
    w, h = cam.size
    px = np.array([[[rng.uniform(0.2, 0.8) * w, rng.uniform(0.2, 0.8) * h]]])
    xy = cam.normalized(px).reshape(2)
    d = cam.rotation.T @ np.array([xy[0], xy[1], 1.0])
    d /= np.linalg.norm(d)
    dist = np.linalg.norm(target - cam.position) * rng.uniform(0.8, 1.05)
    return cam.position + dist * d


def plan_board_poses(cfg: SynthConfig, cams: list[CameraNp], seed: int) -> BoardPoses:
    """``board.instants`` board poses, each fully seen by at least two cameras."""
    b = cfg.board
    rng = np.random.default_rng([seed, 404])
    local = board_corners_local(cfg)
    u0, u1, v0, v1 = board_outline_local(cfg)
    outline = np.array([[u0, v0, 0], [u1, v0, 0], [u1, v1, 0], [u0, v1, 0]], dtype=float)
    center_local = local.mean(axis=0)
    groups = _view_groups(cfg.rig.floor_cameras, len(cams))
    target = np.asarray(cfg.rig.target_mm, dtype=float)
    min_cos = np.cos(np.radians(72.0))
    rots, trans = [], []
    k = 0
    while len(rots) < b.instants:
        group = groups[k % len(groups)]
        k += 1
        for _attempt in range(200):
            c = _board_center(cams[group[0]], target, rng)
            if np.any(np.abs(c[:2]) > b.region_mm[:2]) or not 10.0 <= c[2] <= 10.0 + b.region_mm[2]:
                continue
            to = [cams[i].position - c for i in group]
            n = np.sum([v / np.linalg.norm(v) for v in to], axis=0)
            n /= np.linalg.norm(n)
            axis = _cross(n, rng.normal(size=3))
            axis /= np.linalg.norm(axis)
            tilt = rng.uniform(0, np.radians(b.max_tilt_deg))
            n = cv2.Rodrigues(axis * tilt)[0] @ n
            e1 = _cross(n, [0.0, 0.0, 1.0]) if abs(n[2]) < 0.95 else _cross(n, [1.0, 0, 0])
            e1 /= np.linalg.norm(e1)
            e2 = _cross(n, e1)
            spin = rng.uniform(-np.pi, np.pi)
            ex = np.cos(spin) * e1 + np.sin(spin) * e2
            ey = _cross(n, ex)
            rot = np.stack([ex, ey, n], axis=1)
            t = c - rot @ center_local
            if np.min((outline @ rot.T + t)[:, 2]) < 1.0:
                continue
            # the group's cameras first (cheap rejection), then all
            _, inside, cosines = corner_views([cams[i] for i in group], rot, t, local)
            facing = np.abs(cosines) if b.both_sides else cosines
            if not np.all(inside.all(axis=1) & (facing > min_cos)):
                continue
            _, inside, cosines = corner_views(cams, rot, t, local)
            facing = np.abs(cosines) if b.both_sides else cosines
            good = inside.all(axis=1) & (facing > min_cos)
            if good.sum() >= 2:
                rots.append(rot)
                trans.append(t)
                break
    rot = np.array(rots)
    tr = np.array(trans)
    return BoardPoses(rot, tr, np.einsum("kij,nj->kni", rot, local) + tr[:, None])
