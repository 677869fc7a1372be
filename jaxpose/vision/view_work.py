"""A frame's per-view work, one view at a time (any thread, any worker): the silhouette, the
DCE-pruned skeleton and its endpoints from the image alone; the distance maps the fit reads."""

from __future__ import annotations

import time

import numpy as np

from jaxpose.vision.config import FrontendConfig, SilhouetteConfig
from jaxpose.vision.distance_maps import distance_maps
from jaxpose.vision.observations import FrameViews, ViewResult
from jaxpose.vision.silhouette import silhouette_and_outline
from jaxpose.vision.skeleton import dce_skeleton


def pad(image: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    h, w = image.shape[:2]
    if (h, w) == shape:
        return image
    out = np.zeros(shape + image.shape[2:], image.dtype)
    out[:h, :w] = image
    return out


def observe_view(
    cam: str,
    image: np.ndarray | None,
    config: FrontendConfig,
    sil_config: SilhouetteConfig,
    background: np.ndarray | None,
) -> ViewResult:
    """One view's image-only work: silhouette, DCE-pruned skeleton, its endpoints off the image
    border (or why the view is unusable)."""
    if image is None:
        return ViewResult(False, f"{cam}: no image")
    t0 = time.perf_counter()
    if image.size == 0 or float(image.max()) < 10.0:
        return ViewResult(False, f"{cam}: black image")
    bg = background
    if sil_config.method == "background" and bg is None:
        return ViewResult(False, f"{cam}: no background model")
    mask, outline = silhouette_and_outline(image, sil_config, bg)
    t1 = time.perf_counter()
    area = np.count_nonzero(mask)
    if area == 0:
        return ViewResult(False, f"{cam}: no animal found", mask)
    if area > 0.5 * mask.size:
        return ViewResult(False, f"{cam}: silhouette covers {area / mask.size:.0%}", mask)
    cfg = config
    result = dce_skeleton(
        mask,
        cfg.dce_vertices,
        cfg.dce_max_relevance,
        retract=cfg.retract_tips,
        max_hole_area=sil_config.max_hole_px,
        vertex_open_px=cfg.vertex_open_px,
        outline=outline,
    )
    t2 = time.perf_counter()
    if result is None or not result.skeleton.any():
        return ViewResult(False, f"{cam}: no skeleton", mask)
    skel = np.zeros(mask.shape, bool)
    x0, y0 = result.offset
    h, w = result.skeleton.shape
    skel[y0 : y0 + h, x0 : x0 + w] = result.skeleton
    ends = result.endpoints
    reason = None
    H, W = mask.shape
    # a branch cut by the image edge ends there: that end is not a tip
    inner = (ends[:, 0] >= 2) & (ends[:, 0] <= W - 3) & (ends[:, 1] >= 2) & (ends[:, 1] <= H - 3)
    touches = mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any()
    if touches or not inner.all():
        reason = f"{cam}: animal touches the image border"
    timings = {"silhouette": (t1 - t0) * 1e3, "skeleton": (t2 - t1) * 1e3}
    return ViewResult(True, reason, mask, skel, ends[inner], timings)


def view_bitmaps(
    cam: str,
    image: np.ndarray | None,
    shape: tuple[int, int] | None,
    config: FrontendConfig,
    sil_config: SilhouetteConfig,
    background: np.ndarray | None,
):
    """A view's result and its silhouette and skeleton padded to the frame's ``shape``."""
    t0 = time.perf_counter()
    view = observe_view(cam, image, config, sil_config, background)
    shape = shape or (image.shape[:2] if image is not None else (1, 1))
    mask = np.zeros(shape, np.uint8) if view.mask is None else pad(view.mask, shape)
    skel = pad(view.skeleton, shape) if view.ok else np.zeros(shape, bool)
    view.timings_ms["view_total"] = (time.perf_counter() - t0) * 1e3
    return view, mask, skel


def view_maps(views: FrameViews, skeletons, silhouettes, c: int, with_nearest: bool):
    """One view's distance maps (padded to the frame's shape), and the milliseconds they took."""
    t0 = time.perf_counter()
    shape = views.shape
    if views.view_ok[c]:
        h, w = (int(v) for v in views.view_shapes[c])
        skeleton = np.ascontiguousarray(skeletons[c, :h, :w])
        mask = np.ascontiguousarray(silhouettes[c, :h, :w])
        skel_dt, sil_dt, nearest = distance_maps(skeleton, mask, with_nearest)
        near = None if nearest is None else pad(nearest, shape)
        maps = (pad(skel_dt, shape), pad(sil_dt, shape), near)
    else:
        maps = (
            np.zeros(shape, np.float32),
            np.zeros(shape, np.float32),
            np.full(shape + (2,), -1, np.int16) if with_nearest else None,
        )
    return maps, (time.perf_counter() - t0) * 1e3
