"""Rendering the chessboard through a true, distorted camera.

Per pixel, the camera's undistorted ray meets the board plane; the board coordinates there
give the pattern, box-filtered over the pixel's footprint in closed form (the integral of
the checker pattern over the footprint), so edges are anti-aliased without supersampling.
With ``board.both_sides`` the pattern is seen from either side (a glass board); otherwise the
back is a plain grey card.
"""

from __future__ import annotations

import numpy as np

from jaxpose.synth.boards import board_outline_local
from jaxpose.synth.config import SynthConfig
from jaxpose.synth.rays import CameraNp

WHITE, BLACK, BACK = 225.0, 28.0, 150.0


def _odd_integral(x: np.ndarray) -> np.ndarray:
    """Integral from 0 of the indicator of odd squares (1 on [1, 2) mod 2), x in squares."""
    half = np.floor(x * np.float32(0.5))
    return half + np.maximum(x - np.float32(2.0) * half - np.float32(1.0), np.float32(0.0))


def _box_means(x: np.ndarray, w: np.ndarray, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
    """Box-filter means over ``[x - w/2, x + w/2]`` of the region ``[lo, hi]`` and of the odd
    squares inside it (all in square units)."""
    a = np.clip(x - np.float32(0.5) * w, lo, hi)
    b = np.clip(x + np.float32(0.5) * w, lo, hi)
    return (b - a) / w, (_odd_integral(b) - _odd_integral(a)) / w


def _box_filtered_step(x: np.ndarray, lo: float, hi: float, w: np.ndarray) -> np.ndarray:
    half = np.float32(0.5)
    return np.clip((x - np.float32(lo)) / w + half, 0, 1) * np.clip(
        (np.float32(hi) - x) / w + half, 0, 1
    )


def render_board(
    cam: CameraNp,
    rays: np.ndarray,
    rot: np.ndarray,
    trans: np.ndarray,
    cfg: SynthConfig,
    backdrop: np.ndarray,
) -> tuple[np.ndarray, tuple[int, int, int, int]]:
    """The board over ``backdrop`` ``(H, W, 3)`` float32 (no noise yet), and the region
    ``(x0, y0, x1, y1)`` it covers (empty when the board is out of view)."""
    u0, u1, v0, v1 = board_outline_local(cfg)
    outline = np.array([[u0, v0, 0], [u1, v0, 0], [u1, v1, 0], [u0, v1, 0]], dtype=float)
    # the outline's edges, densely, so the bounding box holds the distorted (curved) edges
    s = np.linspace(0, 1, 16)[:, None]
    edges = np.concatenate(
        [a + s * (b - a) for a, b in zip(outline, np.roll(outline, -1, 0), strict=True)]
    )
    world = edges @ rot.T + trans
    img = backdrop.copy()
    w, h = cam.size
    if np.any(cam.depth(world) <= 1.0):
        x0, y0, x1, y1 = 0, 0, w, h
    else:
        p = cam.project(world)
        x0, y0 = np.maximum(np.floor(p.min(axis=0)).astype(int) - 2, 0)
        x1, y1 = np.minimum(np.ceil(p.max(axis=0)).astype(int) + 3, [w, h])
    if x1 <= x0 or y1 <= y0:
        return img, (0, 0, 0, 0)
    # float32 is ample here: 1e-5 mm on the board is 1e-4 px
    rd = np.asarray(rays[y0:y1, x0:x1])
    normal = rot[:, 2].astype(np.float32)
    ro = cam.position
    denom = rd @ normal
    denom = np.where(np.abs(denom) < 1e-9, np.float32(1e-9), denom)
    t = np.float32((trans - ro) @ normal) / denom
    # board coordinates of the hit: (ro - trans + t rd) projected on the board axes
    axes = rot[:, :2].astype(np.float32)
    uv = np.float32((ro - trans) @ rot[:, :2]) + t[..., None] * (rd @ axes)
    u, v = uv[..., 0], uv[..., 1]
    sq = cfg.board.square_mm
    # footprint of a pixel in board units, from neighbour differences (as shaders' fwidth)
    du = np.abs(np.gradient(u, axis=1)) + np.abs(np.gradient(u, axis=0)) + np.float32(1e-4)
    dv = np.abs(np.gradient(v, axis=1)) + np.abs(np.gradient(v, axis=0)) + np.float32(1e-4)
    inv = np.float32(1.0 / sq)
    nx, ny = cfg.board.inner_corners
    # exact box filter of the squares (separable in u, v): dark where the parities of the
    # square indices agree, so the corner squares are dark as on OpenCV's pattern
    a0, a1 = _box_means(u * inv, du * inv, -1.0, float(nx))
    b0, b1 = _box_means(v * inv, dv * inv, -1.0, float(ny))
    dark = a0 * b0 - a1 * b0 - a0 * b1 + np.float32(2.0) * a1 * b1
    tone = np.float32(WHITE) + dark * np.float32(BLACK - WHITE)
    cover = _box_filtered_step(u, u0, u1, du) * _box_filtered_step(v, v0, v1, dv)
    cover = np.where(t > 0, cover, 0.0)
    front = denom < 0
    if not cfg.board.both_sides:
        tone = np.where(front, tone, np.float32(BACK))
    # a little shading across the board: lit from above, and a paper tint
    light = np.float32(0.92 + 0.08 * abs(float(normal[2])))
    tint = np.array([0.97, 1.0, 1.0], dtype=np.float32)
    board = (tone * light)[..., None] * tint
    sub = img[y0:y1, x0:x1]
    c3 = cover[..., None]
    img[y0:y1, x0:x1] = sub + c3 * (board - sub)
    return img, (int(x0), int(y0), int(x1), int(y1))
