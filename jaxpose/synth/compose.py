"""From a rendered layer to a camera image: blue backdrop, outline noise, blur, sensor noise."""

from __future__ import annotations

import cv2
import numpy as np

from jaxpose.synth.config import SynthConfig


def background(size: tuple[int, int], cfg: SynthConfig, seed: int) -> np.ndarray:
    """A chroma-key blue backdrop ``(H, W, 3)`` float32 with a gradient and vignetting."""
    w, h = size
    r = cfg.render
    rng = np.random.default_rng([seed, 303])
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    xn, yn = (x - w / 2) / (w / 2), (y - h / 2) / (h / 2)
    angle = rng.uniform(0, 2 * np.pi)
    grad = 1.0 + r.background_gradient * (np.cos(angle) * xn + np.sin(angle) * yn)
    vig = 1.0 - r.vignetting * 0.5 * (xn**2 + yn**2) ** 1.2
    blotch = cv2.GaussianBlur(rng.normal(0, 1, (h, w)).astype(np.float32), (0, 0), 40.0)
    blotch = 1.0 + 0.03 * blotch / max(float(blotch.std()), 1e-6)
    gain = (grad * vig * blotch)[..., None]
    return np.asarray(r.background_bgr, dtype=np.float32)[None, None] * gain


def jitter_outline(
    color: np.ndarray,
    alpha: np.ndarray,
    amount_px: float,
    rng: np.random.Generator,
    scale_px: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Warp the animal layer by a random displacement field of rms ``amount_px``.

    Only the outline moves; the texture inside the animal stays where it was. The field is
    white noise blurred by ``scale_px`` (its correlation length): at 1 px
    neighbouring pixels move nearly independently, which tears structures a few px wide
    (thin leg tips) as well as roughening the outline; larger scales wobble it smoothly.
    """
    h, w = alpha.shape
    field = rng.normal(0.0, 1.0, (2, h, w)).astype(np.float32)
    field = np.stack([cv2.GaussianBlur(f, (0, 0), scale_px) for f in field])
    field *= amount_px / max(float(field.std()), 1e-6)
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    mx, my = x + field[0], y + field[1]
    warped = cv2.remap(color, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    new_alpha = cv2.remap(alpha, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    # only the outline moves: inside the animal the texture (and the reference marks) stays
    # put; the pixels at the rim take the warped colour (all premultiplied by alpha)
    straight = np.where(
        (alpha > 0.99)[..., None],
        color / np.maximum(alpha, 1e-6)[..., None],
        warped / np.maximum(new_alpha, 1e-6)[..., None],
    )
    return (straight * new_alpha[..., None]).astype(color.dtype), new_alpha


def add_hairs(
    color: np.ndarray,
    alpha: np.ndarray,
    count: int,
    length_px: tuple[float, float],
    hair_bgr: tuple[float, float, float],
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """Draw ``count`` thin 1-px spurs sticking out of the outline, along its outward normal."""
    mask = (alpha > 0.5).astype(np.uint8)
    if count <= 0 or not mask.any():
        return color, alpha
    edge = mask - cv2.erode(mask, np.ones((3, 3), np.uint8))
    ys, xs = np.nonzero(edge)
    smooth = cv2.GaussianBlur(alpha, (0, 0), 2.0)
    gy, gx = np.gradient(smooth)
    pick = rng.integers(0, len(xs), count)
    color, alpha = color.copy(), alpha.copy()
    for k in pick:
        x, y = int(xs[k]), int(ys[k])
        n = -np.array([gx[y, x], gy[y, x]])
        if np.linalg.norm(n) < 1e-6:
            continue
        n = n / np.linalg.norm(n)
        bend = rng.uniform(-0.5, 0.5)
        d = np.array([n[0] - bend * n[1], n[1] + bend * n[0]])
        d /= np.linalg.norm(d)
        length = rng.uniform(*length_px)
        end = (int(round(x + d[0] * length)), int(round(y + d[1] * length)))
        cv2.line(color, (x, y), end, tuple(float(v) for v in hair_bgr), 1, cv2.LINE_8)
        cv2.line(alpha, (x, y), end, 1.0, 1, cv2.LINE_8)
    return color, alpha


class NoiseBank:
    """Sensor noise for many images at the cost of a few: random crops of a larger field.

    Neighbouring images share shifted noise; each pixel's noise is still Gaussian and white.
    """

    def __init__(self, size: tuple[int, int], sigma: float, seed: int):
        w, h = size
        rng = np.random.default_rng([seed, 606])
        self.field = sigma * rng.standard_normal((2 * h, 2 * w * 3), dtype=np.float32)
        self.h, self.w = h, w

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        y = int(rng.integers(0, self.h))
        x = int(rng.integers(0, self.w)) * 3
        return self.field[y : y + self.h, x : x + 3 * self.w].reshape(self.h, self.w, 3)


def finish(
    backdrop: np.ndarray,
    color: np.ndarray | None,
    alpha: np.ndarray | None,
    cfg: SynthConfig,
    rng: np.random.Generator,
    region: tuple[int, int, int, int] | None = None,
    noise: NoiseBank | None = None,
) -> np.ndarray:
    """Composite the premultiplied layer over the backdrop, blur, add noise, quantize.

    ``color``/``alpha`` None: the backdrop is the whole picture. ``region`` (x0, y0, x1, y1):
    the only part that differs from the (smooth) backdrop; compositing and blur stay inside
    it (the blur of the smooth backdrop is the backdrop).
    """
    h, w = backdrop.shape[:2]
    x0, y0, x1, y1 = (0, 0, w, h) if region is None else region
    pad = int(np.ceil(3 * cfg.render.blur_px)) + 1
    x0, y0 = max(x0 - pad, 0), max(y0 - pad, 0)
    x1, y1 = min(x1 + pad, w), min(y1 + pad, h)
    img = backdrop.copy()
    if x1 > x0 and y1 > y0:
        sub = backdrop[y0:y1, x0:x1]
        if alpha is not None:
            a = alpha[y0:y1, x0:x1, None]
            sub = color[y0:y1, x0:x1] + sub * (1.0 - a)
        if cfg.render.blur_px > 0:
            sub = cv2.GaussianBlur(sub, (0, 0), cfg.render.blur_px)
        img[y0:y1, x0:x1] = sub
    if cfg.noise.sensor_sigma > 0:
        if noise is None:
            noise = NoiseBank((w, h), cfg.noise.sensor_sigma, int(rng.integers(0, 2**31)))
        img = cv2.add(img, noise.sample(rng))
    return cv2.convertScaleAbs(img)
