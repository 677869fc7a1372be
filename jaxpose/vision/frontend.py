"""The image front end: from the synchronized images of one frame to its observations.

Per view (in a thread pool; OpenCV and the numba loop release the GIL): silhouette, DCE-pruned
skeleton and its endpoints, and the three full-frame maps the fit reads (exact L2 distance to
the skeleton and to the silhouette, nearest skeleton pixel). Across views: the 3D leg tips
(matched to the previous frame's) and the roots carried by the reference marks.

``FrontEnd`` keeps the state between frames (previous tips, marks, 2D roots): call
``process`` on consecutive frames, starting at the init frame.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import cv2
import numpy as np

from jaxpose.errors import JaxposeError
from jaxpose.geometry.camera import Camera
from jaxpose.io.init_file import InitClicks
from jaxpose.io.session import Session
from jaxpose.vision.cameras import RigArrays, triangulate_views
from jaxpose.vision.config import FrontendConfig, SilhouetteConfig, silhouette_config
from jaxpose.vision.roots import MarkTracker, carry_points
from jaxpose.vision.silhouette import median_background, silhouette_and_outline
from jaxpose.vision.skeleton import dce_skeleton
from jaxpose.vision.tips import TipTracker, tip_candidates, up_axis


@dataclass
class FrameObservations:
    """What the image side knows about one frame (see docs/ARCHITECTURE.md, "Contracts").

    Attributes:
        frame: the frame index.
        skeleton_dt: float32 (cams, H, W) px to the nearest pruned-skeleton pixel (0 where the
            view is not ok).
        silhouette_dt: float32 (cams, H, W) px to the silhouette, 0 inside it.
        skeleton_nearest: int16 (cams, H, W, 2) (x, y) of that nearest skeleton pixel (-1 where
            the view is not ok); None unless ``[frontend] nearest_map`` is on.
        view_ok: bool (cams,) False = view unusable this frame.
        tips: (legs, 3) mm, matched tips (predicted where not found).
        tip_found: bool (legs,).
        tip_reacquired: bool (legs,), tips found again after ``reacquire_frames`` or more
            frames unseen: the fit restarts those legs from the rest pose (their last pose
            may be far off).
        roots: (legs, 3) mm.
        reference: (n_ref, 3) mm, the reference marks.
        flags: what degraded the frame, one line each.
        endpoints_2d: per view a (k, 2) array of pruned skeleton endpoints (px).
        silhouettes: uint8 (cams, H, W), 255 on the animal.
        roots_2d: (root cams, legs, 2) px, the carried 2D roots.
        timings_ms: stage → milliseconds (wall) for this frame.
    """

    frame: int
    skeleton_dt: np.ndarray
    silhouette_dt: np.ndarray
    skeleton_nearest: np.ndarray | None
    view_ok: np.ndarray
    tips: np.ndarray
    tip_found: np.ndarray
    roots: np.ndarray
    reference: np.ndarray
    flags: list[str]
    endpoints_2d: list[np.ndarray]
    silhouettes: np.ndarray | None = None
    roots_2d: np.ndarray | None = None
    timings_ms: dict[str, float] = field(default_factory=dict)
    tip_reacquired: np.ndarray | None = None


@dataclass
class ViewResult:
    """The per-view part of a frame."""

    ok: bool
    reason: str | None
    mask: np.ndarray | None = None
    skeleton: np.ndarray | None = None
    endpoints: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    timings_ms: dict[str, float] = field(default_factory=dict)


def distance_maps(
    skeleton: np.ndarray, mask: np.ndarray, nearest: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Exact L2 distance to the skeleton and to the silhouette, and the nearest skeleton pixel.

    The distances are OpenCV's exact transform (``DIST_MASK_PRECISE``). The nearest pixel comes
    from ``distanceTransformWithLabels`` (OpenCV has no exact labelled variant; its 5x5 mask
    picks a pixel at most a fraction of a pixel farther than the nearest one); None when
    ``nearest`` is False.
    """
    src = np.bitwise_xor(skeleton.view(np.uint8), 1)
    skel_dt = cv2.distanceTransform(src, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    outside = cv2.compare(mask, 0, cv2.CMP_EQ)
    sil_dt = cv2.distanceTransform(outside, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    if not nearest:
        return skel_dt, sil_dt, None
    _, labels = cv2.distanceTransformWithLabels(src, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
    ys, xs = np.nonzero(skeleton)
    lut = np.full((int(labels.max()) + 1, 2), -1, np.int16)
    lut[labels[ys, xs]] = np.stack([xs, ys], axis=1)
    return skel_dt, sil_dt, np.take(lut, labels, axis=0)


def level_rotation(a: np.ndarray, b: np.ndarray, up: np.ndarray) -> np.ndarray:
    """The rotation that turns direction ``a`` into ``b`` and keeps ``up`` as upright as it can.

    Two marks fix the body's heading and pitch but not its roll about the line through them;
    an animal walking on a floor stays level, so the roll is taken as the one that keeps the
    body's up axis closest to where it was. (The smallest rotation from ``a`` to ``b`` would
    roll the body instead once it has turned far: at a half turn its axis is undefined.)
    """

    def frame(axis, hint):
        x = axis / np.linalg.norm(axis)
        z = hint - (hint @ x) * x
        if np.linalg.norm(z) < 1e-9:  # up along the axis: any normal will do
            z = np.cross(x, [1.0, 0.0, 0.0])
            if np.linalg.norm(z) < 1e-6:
                z = np.cross(x, [0.0, 1.0, 0.0])
        z = z / np.linalg.norm(z)
        return np.stack([x, np.cross(z, x), z], axis=1)

    up = np.asarray(up, float)
    return frame(np.asarray(b, float), up) @ frame(np.asarray(a, float), up).T


def _pad(image: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    h, w = image.shape[:2]
    if (h, w) == shape:
        return image
    out = np.zeros(shape + image.shape[2:], image.dtype)
    out[:h, :w] = image
    return out


class FrontEnd:
    """Frames → :class:`FrameObservations`, keeping tips, marks and 2D roots between frames.

    The state is internal: call :meth:`process` on consecutive frames, the first call on the
    init frame (``init_clicks.frame``), whose images give the mark templates. The first tips
    and roots are the triangulated clicks (all views); tips are then matched frame to frame,
    roots carried by the marks (``FrontendConfig.root_model``).

    Args:
        session: the session (cameras, root cameras, ``[silhouette]`` table).
        rig: the cameras (session order).
        config: the ``[frontend]`` settings (defaults if None).
        init_clicks: the init.toml clicks: the first tips, roots and marks.
        silhouette_settings: overrides the session's ``[silhouette]`` table.
        backgrounds: per camera background images (``background`` method).
    """

    def __init__(
        self,
        session: Session,
        rig: Camera,
        config: FrontendConfig | None = None,
        init_clicks: InitClicks | None = None,
        silhouette_settings: SilhouetteConfig | None = None,
        backgrounds: list[np.ndarray] | None = None,
    ):
        self.session = session
        self.config = config or FrontendConfig()
        self.sil_config = silhouette_settings or silhouette_config(
            session.silhouette, session.toml_path
        )
        if rig.n_cams != session.n_cams:
            raise JaxposeError(
                f"the rig has {rig.n_cams} cameras, the session {session.n_cams}.",
                file=session.calibration_toml,
                fix="Use the calibration of this session.",
            )
        self.rig = RigArrays.from_rig(rig)
        sizes = [s for s in self.rig.sizes if s[0] > 0]
        self.shape = (max(s[1] for s in sizes), max(s[0] for s in sizes)) if sizes else None
        self.backgrounds = backgrounds
        self.root_cams = [session.camera_index(c) for c in session.recording.root_cameras]
        self.pool = ThreadPoolExecutor(self.config.workers) if self.config.workers > 1 else None
        self.init_clicks = init_clicks
        self._frames_done = 0
        if init_clicks is not None:
            self._init_from_clicks(init_clicks)

    # ------------------------------------------------------------------ initial state
    def _triangulate_all(self, points_2d: np.ndarray) -> np.ndarray:
        """(cams, n, 2) distorted px, NaN = unseen → (n, 3) mm."""
        n_cams, n = points_2d.shape[:2]
        und = np.full(points_2d.shape, np.nan)
        for c in range(n_cams):
            seen = np.all(np.isfinite(points_2d[c]), axis=1)
            if seen.any():
                und[c, seen] = self.rig.undistort(c, points_2d[c, seen])
        P = np.broadcast_to(self.rig.P, (n, n_cams, 3, 4))
        pts = triangulate_views(P, np.transpose(und, (1, 0, 2)))
        few = np.isfinite(und[..., 0]).sum(axis=0) < 2
        pts[few] = np.nan
        return pts

    def _init_from_clicks(self, clicks: InitClicks) -> None:
        n_cams, n_legs, n_joints, _ = clicks.joints_2d.shape
        joints = self._triangulate_all(clicks.joints_2d.reshape(n_cams, -1, 2))
        self.init_joints = joints.reshape(n_legs, n_joints, 3)
        self.init_reference = self._triangulate_all(clicks.reference_2d)
        reach = np.linalg.norm(np.diff(self.init_joints, axis=1), axis=-1).sum(axis=1)
        self.tracker = TipTracker(
            self.init_joints[:, -1],
            self.config.max_motion_mm,
            self.config.lost_frames,
            roots=self.init_joints[:, 0],
            reach=reach,
            reacquire_deg=self.config.reacquire_deg,
        )
        self.roots = self.init_joints[:, 0].copy()
        self.reference = self.init_reference.copy()
        # roots in the root cameras: the projection of the triangulated clicks (all views
        # vote, so the two root views agree with each other and with the rig)
        self.roots_2d = np.stack([self.rig.project(c, self.roots) for c in self.root_cams])
        self.roots_2d_init = self.roots_2d.copy()
        self.roots_init = self.roots.copy()
        self.body_up = up_axis(self.init_joints[:, 0], self.init_joints[:, -1])
        marks = []
        for c in self.root_cams:
            m = clicks.reference_2d[c].copy()
            missing = ~np.all(np.isfinite(m), axis=1)
            if missing.any():
                m[missing] = self.rig.project(c, self.init_reference)[missing]
            marks.append(m)
        self.marks_init = marks
        self.mark_trackers: list[MarkTracker | None] = [None] * len(self.root_cams)

    def fit_backgrounds(self, reader, samples: int | None = None) -> None:
        """Median background of each camera over frames sampled evenly from ``reader``."""
        n = samples or self.sil_config.background_frames
        idx = np.unique(np.linspace(0, len(reader) - 1, n).round().astype(int))
        frames = [reader[int(i)] for i in idx]
        self.backgrounds = []
        for c in range(self.session.n_cams):
            imgs = [f[c] for f in frames if f[c] is not None]
            self.backgrounds.append(median_background(imgs) if imgs else None)

    # ------------------------------------------------------------------ per view
    def _view(self, c: int, image: np.ndarray | None) -> ViewResult:
        cam = self.session.cameras[c]
        if image is None:
            return ViewResult(False, f"{cam}: no image")
        t0 = time.perf_counter()
        if image.size == 0 or float(image.max()) < 10.0:
            return ViewResult(False, f"{cam}: black image")
        bg = self.backgrounds[c] if self.backgrounds is not None else None
        if self.sil_config.method == "background" and bg is None:
            return ViewResult(False, f"{cam}: no background model")
        mask, outline = silhouette_and_outline(image, self.sil_config, bg)
        t1 = time.perf_counter()
        area = np.count_nonzero(mask)
        if area == 0:
            return ViewResult(False, f"{cam}: no animal found", mask)
        if area > 0.5 * mask.size:
            return ViewResult(False, f"{cam}: silhouette covers {area / mask.size:.0%}", mask)
        cfg = self.config
        result = dce_skeleton(
            mask,
            cfg.dce_vertices,
            cfg.dce_max_relevance,
            retract=cfg.retract_tips,
            max_hole_area=self.sil_config.max_hole_px,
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
        inner = (
            (ends[:, 0] >= 2) & (ends[:, 0] <= W - 3) & (ends[:, 1] >= 2) & (ends[:, 1] <= H - 3)
        )
        touches = mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any()
        if touches or not inner.all():
            reason = f"{cam}: animal touches the image border"
        timings = {"silhouette": (t1 - t0) * 1e3, "skeleton": (t2 - t1) * 1e3}
        return ViewResult(True, reason, mask, skel, ends[inner], timings)

    def _view_maps(self, c: int, image: np.ndarray | None):
        t0 = time.perf_counter()
        view = self._view(c, image)
        t1 = time.perf_counter()
        shape = self.shape or (image.shape[:2] if image is not None else (1, 1))
        with_nearest = self.config.nearest_map
        if view.ok:
            skel_dt, sil_dt, nearest = distance_maps(view.skeleton, view.mask, with_nearest)
            near = None if nearest is None else _pad(nearest, shape)
            maps = (_pad(skel_dt, shape), _pad(sil_dt, shape), near)
            mask = _pad(view.mask, shape)
        else:
            maps = (
                np.zeros(shape, np.float32),
                np.zeros(shape, np.float32),
                np.full(shape + (2,), -1, np.int16) if with_nearest else None,
            )
            mask = np.zeros(shape, np.uint8) if view.mask is None else _pad(view.mask, shape)
        view.timings_ms["distance_maps"] = (time.perf_counter() - t1) * 1e3
        view.timings_ms["view_total"] = (time.perf_counter() - t0) * 1e3
        return view, maps, mask

    # ------------------------------------------------------------------ per frame
    def _update_roots(self, images, view_ok, flags) -> np.ndarray:
        """Track the marks, carry the 2D roots, triangulate; returns (root cams,) ok flags."""
        n_root = len(self.root_cams)
        carried = np.zeros(n_root, bool)
        for k, c in enumerate(self.root_cams):
            cam = self.session.cameras[c]
            if images[c] is None or not view_ok[c]:
                flags.append(f"{cam}: reference marks not tracked (view unusable)")
                continue
            tracker = self.mark_trackers[k]
            if tracker is None and self._frames_done > 0:
                # the templates come from the init frame; a view unusable then stays out
                flags.append(f"{cam}: reference marks not tracked (view unusable at the start)")
                continue
            if tracker is None:
                self.mark_trackers[k] = MarkTracker(
                    images[c],
                    self.marks_init[k],
                    self.config.template_px,
                    self.config.search_px,
                    self.config.min_correlation,
                    self.config.refresh_correlation,
                    self.config.refresh_shift_px,
                    self.config.refresh_blend,
                    self.config.refine_marks_px,
                )
                # the first frame's marks, as refined
                self.marks_init[k] = self.mark_trackers[k].marks.copy()
                carried[k] = True
                continue
            new, found = tracker.track(images[c])
            if found[:2].all():
                # from the first frame's marks straight to this frame's: the 2-point
                # similarities compose exactly, so no error accumulates frame to frame
                if self.config.root_model == "similarity":
                    self.roots_2d[k] = carry_points(self.marks_init[k], new, self.roots_2d_init[k])
                carried[k] = True
            else:
                low = tracker.correlation.min()
                flags.append(f"{cam}: reference mark lost (correlation {low:.2f})")
        return carried

    def _triangulate_roots(self, carried: np.ndarray, flags: list[str]) -> None:
        if carried.sum() < 2:
            flags.append("roots kept from the previous frame (fewer than two root views)")
            return
        n_cams = self.session.n_cams
        marks = np.full((n_cams, len(self.reference), 2), np.nan)
        first = np.full_like(marks, np.nan)
        for k, c in enumerate(self.root_cams):
            if carried[k]:
                marks[c] = self.mark_trackers[k].marks
                first[c] = self.marks_init[k]
        self.reference = self._triangulate_all(marks)
        if self.config.root_model == "similarity":
            pts = np.full((n_cams, len(self.roots), 2), np.nan)
            for k, c in enumerate(self.root_cams):
                if carried[k]:
                    pts[c] = self.roots_2d[k]
            self.roots = self._triangulate_all(pts)
            return
        # rigid: the marks' 3D motion since the first frame (the level rotation turning
        # the mark axis, the first mark's translation) moves the first frame's roots
        a0, b0 = self._triangulate_all(first)[:2]
        a1, b1 = self.reference[:2]
        rot = level_rotation(b0 - a0, b1 - a1, self.body_up)
        self.roots = (self.roots_init - a0) @ rot.T + a1
        for k, c in enumerate(self.root_cams):
            self.roots_2d[k] = self.rig.project(c, self.roots)

    def process(self, frame_index: int, images: list[np.ndarray | None]) -> FrameObservations:
        """Observations of one frame (call on consecutive frames from the init frame on)."""
        if self.init_clicks is None:
            raise JaxposeError(
                "the front end needs the init clicks (init.toml) to start.",
                file=self.session.init_toml,
                fix="Run `jaxpose annotate` on the session.",
            )
        n_cams = self.session.n_cams
        if len(images) != n_cams:
            raise JaxposeError(f"got {len(images)} images for {n_cams} cameras.", key="images")
        t0 = time.perf_counter()
        if self.pool is not None:
            results = list(self.pool.map(self._view_maps, range(n_cams), images))
        else:
            results = [self._view_maps(c, im) for c, im in enumerate(images)]
        t1 = time.perf_counter()
        flags = [v.reason for v, _, _ in results if v.reason]
        view_ok = np.array([v.ok for v, _, _ in results])
        endpoints = [v.endpoints for v, _, _ in results]
        cfg = self.config
        cands = tip_candidates(
            self.rig,
            endpoints,
            view_ok,
            cfg.epipolar_px,
            cfg.support_px,
            cfg.min_views,
            cfg.cluster_mm,
        )
        t_cands = time.perf_counter()
        carried = self._update_roots(images, view_ok, flags)
        self._triangulate_roots(carried, flags)
        self._frames_done += 1
        t2 = time.perf_counter()
        # the roots first: a tip not seen rides with the body they carry
        missed_before = self.tracker.missed.copy()
        tips, found, _ = self.tracker.update(cands.points, self.roots)
        reacquired = found & (missed_before >= self.config.reacquire_frames)
        for li in np.flatnonzero(reacquired):
            flags.append(
                f"{self.session.animal.legs[li]}: tip found again after {missed_before[li]} frames"
            )
        for li in np.flatnonzero(~found):
            flags.append(f"{self.session.animal.legs[li]}: tip not found, predicted")
        t3 = time.perf_counter()
        timings = {
            "views": (t1 - t0) * 1e3,
            "roots": (t2 - t_cands) * 1e3,
            "tips": (t_cands - t1 + t3 - t2) * 1e3,
        }
        for stage in ("silhouette", "skeleton", "distance_maps"):
            timings[stage + "_sum"] = sum(v.timings_ms.get(stage, 0.0) for v, _, _ in results)
        return FrameObservations(
            frame=frame_index,
            skeleton_dt=np.stack([m[0] for _, m, _ in results]),
            silhouette_dt=np.stack([m[1] for _, m, _ in results]),
            skeleton_nearest=(
                np.stack([m[2] for _, m, _ in results]) if self.config.nearest_map else None
            ),
            view_ok=view_ok,
            tips=tips,
            tip_found=found,
            tip_reacquired=reacquired,
            roots=self.roots.copy(),
            reference=self.reference.copy(),
            flags=flags,
            endpoints_2d=endpoints,
            silhouettes=np.stack([s for _, _, s in results]),
            roots_2d=self.roots_2d.copy(),
            timings_ms=timings,
        )

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown()


__all__ = ["FrameObservations", "FrontEnd", "distance_maps"]
