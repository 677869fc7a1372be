"""Drawn spider silhouettes with known tips, and boundary noise, for tests and benchmarks.

Independent of the synthetic generator: two body ellipses and eight tapered three-segment
legs drawn with OpenCV, so the skeleton code can be checked against exactly known tips.
"""

from __future__ import annotations

import cv2
import numpy as np

_SHIFT = 4
_SCALE = 1 << _SHIFT


def _fix(p) -> tuple[int, int]:
    return int(round(p[0] * _SCALE)), int(round(p[1] * _SCALE))


def draw_tapered(mask: np.ndarray, points: np.ndarray, widths: np.ndarray) -> None:
    """Draw a polyline whose width goes linearly from joint to joint (round joints)."""
    for k in range(len(points) - 1):
        a, b = points[k], points[k + 1]
        wa, wb = widths[k] / 2.0, widths[k + 1] / 2.0
        d = b - a
        n = np.array([-d[1], d[0]]) / max(np.hypot(*d), 1e-9)
        quad = np.array([a + n * wa, b + n * wb, b - n * wb, a - n * wa])
        cv2.fillConvexPoly(
            mask, np.array([_fix(q) for q in quad], np.int32), 255, cv2.LINE_8, _SHIFT
        )
        cv2.circle(mask, _fix(a), int(round(wa * _SCALE)), 255, -1, cv2.LINE_8, _SHIFT)
    cv2.circle(
        mask, _fix(points[-1]), int(round(widths[-1] / 2 * _SCALE)), 255, -1, cv2.LINE_8, _SHIFT
    )


def draw_spider(
    size: tuple[int, int] = (659, 494),
    center: tuple[float, float] | None = None,
    scale: float = 1.0,
    angle_deg: float = 0.0,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """A spider-like silhouette and its 8 leg tips.

    Returns:
        mask: uint8 (H, W), 255 on the animal.
        tips: (8, 2) px, the centre of each leg's last segment end (the tip joint).
    """
    rng = np.random.default_rng(seed)
    w, h = size
    c = np.array(center if center is not None else (w / 2, h / 2), float)
    mask = np.zeros((h, w), np.uint8)
    rot = np.deg2rad(angle_deg)
    axis = np.array([np.cos(rot), np.sin(rot)])
    side = np.array([-axis[1], axis[0]])
    pro = c + axis * 14 * scale
    abd = c - axis * 26 * scale
    for centre, (a, b) in ((pro, (26, 20)), (abd, (32, 24))):
        cv2.ellipse(
            mask,
            _fix(centre),
            (int(a * scale * _SCALE), int(b * scale * _SCALE)),
            angle_deg,
            0,
            360,
            255,
            -1,
            cv2.LINE_8,
            _SHIFT,
        )
    tips = []
    base_angles = [35, 75, 110, 150]
    for sgn in (1.0, -1.0):
        for ang in base_angles:
            a0 = np.deg2rad(ang + rng.uniform(-8, 8))
            direction = axis * np.cos(a0) + side * np.sin(a0) * sgn
            perp = np.array([-direction[1], direction[0]]) * sgn
            root = pro + direction * 16 * scale
            lengths = np.array([45, 50, 40]) * scale * rng.uniform(0.9, 1.1)
            bend = np.deg2rad(rng.uniform(15, 35))
            d1 = direction * np.cos(-bend * 0.3) + perp * np.sin(-bend * 0.3)
            knee = root + d1 * lengths[0]
            d2 = direction * np.cos(bend) + perp * np.sin(bend)
            ankle = knee + d2 * lengths[1]
            d3 = direction * np.cos(bend * 1.6) + perp * np.sin(bend * 1.6)
            tip = ankle + d3 * lengths[2]
            pts = np.array([root, knee, ankle, tip])
            widths = np.array([9.0, 7.5, 6.0, 4.0]) * max(scale, 0.6)
            draw_tapered(mask, pts, widths)
            tips.append(tip)
    return mask, np.array(tips)


def boundary_noise(mask: np.ndarray, amplitude_px: float = 1.0, seed: int = 0) -> np.ndarray:
    """Jitter the boundary by about ``amplitude_px`` (random dilate/erode of boundary pixels)."""
    rng = np.random.default_rng(seed)
    binary = (mask > 0).astype(np.uint8)
    k = max(int(round(amplitude_px)), 1)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1))
    grown = cv2.dilate(binary, kernel)
    shrunk = cv2.erode(binary, kernel)
    noise = rng.random(mask.shape)
    # smooth-ish random field so the boundary wobbles rather than speckles
    noise = cv2.GaussianBlur(noise.astype(np.float32), (0, 0), 1.0)
    noise = (noise - noise.mean()) / (noise.std() + 1e-9)
    out = np.where(noise > 0.5, grown, np.where(noise < -0.5, shrunk, binary))
    return (out * 255).astype(np.uint8)


def add_hairs(
    mask: np.ndarray, n: int = 300, length_px: tuple[float, float] = (3, 9), seed: int = 0
) -> np.ndarray:
    """Add ``n`` one-pixel hairs sticking out of the boundary along the local normal (±30°)."""
    rng = np.random.default_rng(seed)
    out = mask.copy()
    contours, _ = cv2.findContours(
        (mask > 0).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE
    )
    contours = [c for c in contours if len(c) >= 20]
    h, w = mask.shape
    for _ in range(n):
        c = contours[rng.integers(len(contours))].reshape(-1, 2).astype(float)
        i = rng.integers(len(c))
        t = c[(i + 3) % len(c)] - c[i - 3]
        normal = np.array([t[1], -t[0]]) / max(np.hypot(*t), 1e-9)
        probe = np.round(c[i] + 2 * normal).astype(int)
        inside = 0 <= probe[0] < w and 0 <= probe[1] < h and mask[probe[1], probe[0]] > 0
        if inside:
            normal = -normal
        ang = rng.uniform(-0.5, 0.5)
        d = np.array(
            [
                normal[0] * np.cos(ang) - normal[1] * np.sin(ang),
                normal[0] * np.sin(ang) + normal[1] * np.cos(ang),
            ]
        )
        q = c[i] + d * rng.uniform(*length_px)
        p0 = (int(c[i][0]), int(c[i][1]))
        cv2.line(out, p0, (int(round(q[0])), int(round(q[1]))), 255, 1, cv2.LINE_8)
    return out


__all__ = ["add_hairs", "boundary_noise", "draw_spider", "draw_tapered"]
