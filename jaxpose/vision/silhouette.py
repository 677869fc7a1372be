"""Silhouettes: the animal cut out of one image (chroma key, threshold or background model).

After the key, a Gaussian-weighted majority vote heals one-pixel tears and removes speckle
and one-pixel hairs (an optional opening after it takes wider hairs), a closing fills cracks,
small holes are filled, and only the animal's component(s) are kept: the largest, plus any
other at least ``keep_fraction`` of its area (a leg cut off by the image edge or an occlusion),
plus the small pieces within ``attach_px`` of those, bridged to them (a thin leg tip that the
key or the opening broke off).

The vote also shaves a pixel off the narrowest leg tips; :func:`key_outline` gives the key's
own edge around the cleaned silhouette, against which the tip ends are placed.
"""

from __future__ import annotations

from collections.abc import Iterable

import cv2
import numpy as np

from jaxpose.errors import JaxposeError
from jaxpose.vision.config import SilhouetteConfig


def _disc(radius: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def _gray(image: np.ndarray) -> np.ndarray:
    if image.ndim == 2:
        return image
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)


def chroma_key(image: np.ndarray, ratio: float, margin: float) -> np.ndarray:
    """uint8 mask (1 = animal) of a BGR image on a blue background.

    Background = blue's share of the brightness above ``ratio`` and blue above green and red
    by ``margin``: the share does not change under vignetting or a brightness change.
    """
    if image.ndim != 3 or image.shape[2] < 3:
        raise JaxposeError(
            "the chroma key needs colour (BGR) images.",
            key="silhouette.method",
            fix='Use method = "threshold" or "background" for grey images.',
        )
    b, g, r = cv2.split(np.ascontiguousarray(image[..., :3]))
    # B / (B + G + R + 1) > ratio  <=>  (1 - ratio) B - ratio (G + R) > ratio
    weights = np.array([[1.0 - ratio, -ratio, -ratio]], np.float32)
    share = cv2.transform(image[..., :3].astype(np.float32), weights)
    blue_over = cv2.subtract(b, cv2.max(g, r))
    background = (share.reshape(b.shape) > ratio) & (blue_over > margin)
    return (~background).astype(np.uint8)


def threshold_key(image: np.ndarray, threshold: float, dark_animal: bool) -> np.ndarray:
    """uint8 mask (1 = animal) by a plain grey-level threshold."""
    gray = _gray(image)
    mode = cv2.THRESH_BINARY_INV if dark_animal else cv2.THRESH_BINARY
    _, mask = cv2.threshold(gray, threshold, 1, mode)
    return mask.astype(np.uint8)


def median_background(images: Iterable[np.ndarray]) -> np.ndarray:
    """Per-pixel median of sampled frames (the animal moves, the box does not)."""
    stack = np.stack([np.asarray(im) for im in images])
    if len(stack) == 0:
        raise JaxposeError("no frames to build the background model from.", key="silhouette")
    return np.median(stack, axis=0).astype(np.uint8)


def background_key(image: np.ndarray, background: np.ndarray, diff: float) -> np.ndarray:
    """uint8 mask (1 = animal) where the image differs from the background model."""
    d = cv2.absdiff(image, background)
    if d.ndim == 3:
        d = d.max(axis=2)
    return (d > diff).astype(np.uint8)


def _attach_fragments(
    m: np.ndarray, labels: np.ndarray, stats: np.ndarray, keep: np.ndarray, reach: int
) -> np.ndarray:
    """Keep the small pieces within ``reach`` px of the kept mask, each bridged back to it.

    A thin leg tip that the key or the opening broke off is such a piece: dropped, the leg
    loses its tip; kept alone, its skeleton ends twice. Pieces near an attached piece are
    taken in the next pass (a tip broken twice). Works on each piece's own box.
    """
    disc = _disc(reach)
    h, w = m.shape
    pending = [k for k in range(1, len(keep)) if not keep[k]]
    for _ in range(3):
        attached = []
        for k in pending:
            x, y, bw, bh = stats[k, :4]
            x0, y0 = max(x - reach - 1, 0), max(y - reach - 1, 0)
            x1, y1 = min(x + bw + reach + 1, w), min(y + bh + reach + 1, h)
            piece = labels[y0:y1, x0:x1] == k
            near = cv2.dilate(piece.astype(np.uint8), disc) & m[y0:y1, x0:x1]
            body = np.argwhere(near > 0)
            if len(body) == 0:
                continue
            cells = np.argwhere(piece)
            d = np.linalg.norm(cells[:, None, :] - body[None, :, :], axis=-1)
            i, j = np.unravel_index(np.argmin(d), d.shape)
            p, q = cells[i] + (y0, x0), body[j] + (y0, x0)
            m[y0:y1, x0:x1][piece] = 1
            cv2.line(m, (int(p[1]), int(p[0])), (int(q[1]), int(q[0])), 1, 2)
            attached.append(k)
        if not attached:
            break
        pending = [k for k in pending if k not in attached]
    return m


def clean_mask(mask: np.ndarray, config: SilhouetteConfig) -> np.ndarray:
    """Majority vote, opening, closing, small-hole filling, the animal's components (0/255)."""
    m = (mask > 0).astype(np.uint8)
    if config.smooth_px > 0:
        # in 8 bits: the weighted share of animal pixels above one half (0.26 ms a view)
        m = (cv2.GaussianBlur(m * 255, (0, 0), config.smooth_px) > 127).astype(np.uint8)
    if config.open_px > 0:
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _disc(config.open_px))
    if config.close_px > 0:
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, _disc(config.close_px))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    if n <= 1:
        return np.zeros_like(m)
    areas = stats[1:, cv2.CC_STAT_AREA]
    largest = int(areas.max())
    if largest < config.min_area_px:
        return np.zeros_like(m)
    keep = np.zeros(n, bool)
    keep[1:] = (areas >= config.keep_fraction * largest) & (areas >= 10)
    if not keep[1:].all():  # (a lookup over the whole image: 0.3 ms; usually nothing to drop)
        m = np.take(keep.astype(np.uint8), labels)
    if config.attach_px > 0:
        m = _attach_fragments(m, labels, stats, keep, config.attach_px)
    contours, hierarchy = cv2.findContours(m, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    if hierarchy is not None:
        small = [
            c
            for c, h in zip(contours, hierarchy[0], strict=True)
            if h[3] >= 0 and cv2.contourArea(c) < config.max_hole_px
        ]
        if small:
            cv2.drawContours(m, small, -1, 1, -1)
    return m * 255


def key_outline(key: np.ndarray, cleaned: np.ndarray) -> np.ndarray:
    """The cleaned silhouette plus the key's pixels touching it (uint8 0/255).

    What the cleanup shaved off the key's edge (a pixel at the narrowest tips) comes back;
    what it removed farther out (speckle, hairs, other pieces) does not.
    """
    m = (cleaned > 0).astype(np.uint8)
    rim = (key > 0).astype(np.uint8) & cv2.dilate(m, _disc(1))
    return (m | rim) * 255


def _key(image: np.ndarray, config: SilhouetteConfig, background: np.ndarray | None) -> np.ndarray:
    """The raw key of the session's method (uint8, 1 = animal), before any cleanup."""
    if config.method == "chroma":
        return chroma_key(image, config.chroma_ratio, config.chroma_margin)
    if config.method == "threshold":
        return threshold_key(image, config.threshold, config.dark_animal)
    if background is None:
        raise JaxposeError(
            "the background method needs a background model of the camera.",
            key="silhouette.method",
            fix="Build one with median_background() over sampled frames.",
        )
    return background_key(image, background, config.background_diff)


def silhouette(
    image: np.ndarray, config: SilhouetteConfig, background: np.ndarray | None = None
) -> np.ndarray:
    """The animal's silhouette in one image: uint8 (H, W), 255 on the animal.

    Args:
        image: BGR (or grey for ``threshold``/``background``) image.
        config: the session's silhouette settings.
        background: the camera's background model (``background`` method only).
    """
    return clean_mask(_key(image, config, background), config)


def silhouette_and_outline(
    image: np.ndarray, config: SilhouetteConfig, background: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`silhouette` and the :func:`key_outline` around it (both uint8 0/255)."""
    raw = _key(image, config, background)
    mask = clean_mask(raw, config)
    return mask, key_outline(raw, mask)


__all__ = [
    "background_key",
    "chroma_key",
    "clean_mask",
    "key_outline",
    "median_background",
    "silhouette",
    "silhouette_and_outline",
    "threshold_key",
]
