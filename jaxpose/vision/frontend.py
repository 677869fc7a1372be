"""The image front end: from the synchronized images of one frame to its observations.

Per view (in a thread pool; OpenCV and the numba loop release the GIL): silhouette, DCE-pruned
skeleton and its endpoints, and the three full-frame maps the fit reads (exact L2 distance to
the skeleton and to the silhouette, nearest skeleton pixel). Across views: the 3D leg tips
(matched to the previous frame's) and the roots carried by the reference marks.

``FrontEnd`` keeps the state between frames (previous tips, marks, 2D roots): call
``process`` on consecutive frames, starting at the init frame. That state is also a value,
:class:`FrontEndState` (``FrontEnd.state()``, ``FrontEnd.from_state(...)``; flat numpy arrays
through ``to_arrays`` / ``from_arrays``), so a run can stop after any frame and go on later or
elsewhere from exactly where it was, without replaying the frames before.

A frame's work splits in two. :meth:`FrontEnd.observe_views` (silhouettes, skeletons, endpoints,
tip candidates: most of the time) depends on the images alone, so any worker may compute it for
any frame, given the same settings, rig and background models; it gives a :class:`FrameViews`
(plain arrays, ~0.5 MB a frame: pickled or saved as they are). :meth:`FrontEnd.associate` (the
distance maps from the views' bits, the marks, the roots, the tips matched to the previous
frame's) is the sequential rest and carries the state. ``process(t, images)`` is
``associate(t, images, observe_views(t, images))``.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, fields
from functools import partial

import cv2
import numpy as np

from jaxpose.errors import JaxposeError
from jaxpose.geometry.camera import Camera
from jaxpose.geometry.numpy_twin import RigArrays, triangulate_views
from jaxpose.io.init_file import InitClicks
from jaxpose.io.session import Session
from jaxpose.vision.config import FrontendConfig, SilhouetteConfig, silhouette_config
from jaxpose.vision.roots import MarkTracker, MarkTrackerState, carry_points
from jaxpose.vision.silhouette import median_background, silhouette_and_outline
from jaxpose.vision.skeleton import dce_skeleton
from jaxpose.vision.tips import (
    TipCandidates,
    TipTracker,
    TipTrackerState,
    tip_candidates,
    up_axis,
)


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


@dataclass(frozen=True, eq=False)
class FrameViews:
    """What the images of one frame give on their own: per view the silhouette, the pruned
    skeleton and its endpoints, across views the 3D tip candidates
    (:meth:`FrontEnd.observe_views`).

    Nothing in it depends on an earlier frame, so it may be computed on any worker;
    :meth:`FrontEnd.associate` turns it into the frame's :class:`FrameObservations`. The
    silhouettes and skeletons travel as bits (~0.5 MB a frame of six 659x494 views) and the
    distance maps are computed again from them in :meth:`FrontEnd.associate`: the maps
    themselves (float32, ~16 MB a frame) cost more to pickle across processes than to compute.

    Attributes:
        frame: the frame index.
        view_ok: bool (cams,) False = view unusable this frame.
        reasons: per view what degraded it (None = nothing); the frame's first flags.
        endpoints: per view a (k, 2) float array of pruned skeleton endpoints (px) off the
            image border (empty where the view is not ok).
        view_shapes: int (cams, 2) (h, w) of each view's silhouette before padding ((0, 0)
            where there is none).
        silhouette_bits: uint8 (cams, H, ceil(W / 8)), :func:`numpy.packbits` along x of the
            padded silhouettes (:meth:`silhouettes`).
        skeleton_bits: the same of the pruned skeletons (none where the view is not ok).
        width: W, the padded width.
        candidates: the 3D tip candidates of the endpoints.
        view_timings_ms: per view stage → ms (``silhouette`` and ``skeleton`` where the view
            is ok, ``view_total``).
        timings_ms: ``views`` (all views, wall) and ``candidates`` (ms).
    """

    frame: int
    view_ok: np.ndarray
    reasons: tuple[str | None, ...]
    endpoints: tuple[np.ndarray, ...]
    view_shapes: np.ndarray
    silhouette_bits: np.ndarray
    skeleton_bits: np.ndarray
    width: int
    candidates: TipCandidates
    view_timings_ms: tuple[dict[str, float], ...]
    timings_ms: dict[str, float]

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W), the padded shape of every view's maps."""
        return int(self.silhouette_bits.shape[1]), self.width

    def silhouettes(self) -> np.ndarray:
        """uint8 (cams, H, W), 255 on the animal."""
        bits = np.unpackbits(self.silhouette_bits, axis=-1, count=self.width)
        return bits * np.uint8(255)

    def skeletons(self) -> np.ndarray:
        """bool (cams, H, W), the pruned skeletons."""
        return np.unpackbits(self.skeleton_bits, axis=-1, count=self.width).view(bool)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Flat ``name -> array`` (for ``np.savez``, no pickles); :meth:`from_arrays` reads it
        back exactly. The endpoints are concatenated (``endpoint_counts`` splits them), a
        reason of None is ``""``, a stage a view did not reach is NaN."""
        out = {
            "frame": np.array(self.frame, np.int64),
            "view_ok": np.asarray(self.view_ok, bool),
            "reasons": np.array([r or "" for r in self.reasons], str),
            "endpoint_counts": np.array([len(e) for e in self.endpoints], np.int64),
            "endpoints": np.concatenate(
                [np.asarray(e, float).reshape(-1, 2) for e in self.endpoints]
            ),
            "view_shapes": np.asarray(self.view_shapes, np.int64),
            "silhouette_bits": self.silhouette_bits,
            "skeleton_bits": self.skeleton_bits,
            "width": np.array(self.width, np.int64),
        }
        for f in fields(TipCandidates):
            out[f"candidates.{f.name}"] = np.asarray(getattr(self.candidates, f.name))
        stages = dict.fromkeys(k for t in self.view_timings_ms for k in t)
        for stage in stages:
            out[f"view_timings_ms.{stage}"] = np.array(
                [t.get(stage, np.nan) for t in self.view_timings_ms], float
            )
        for key, value in self.timings_ms.items():
            out[f"timings_ms.{key}"] = np.array(value, float)
        return out

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> FrameViews:
        """The views written by :meth:`to_arrays` (a dict or an opened .npz).

        Raises:
            KeyError: an array is missing (the views were cut or are of another version).
        """
        counts = np.asarray(arrays["endpoint_counts"], np.int64)
        ends = np.asarray(arrays["endpoints"], float).reshape(-1, 2)
        view_timings: list[dict[str, float]] = [{} for _ in counts]
        timings: dict[str, float] = {}
        for key in arrays:
            if key.startswith("view_timings_ms."):
                stage = key[len("view_timings_ms.") :]
                for c, v in enumerate(np.asarray(arrays[key], float)):
                    if not np.isnan(v):
                        view_timings[c][stage] = float(v)
            elif key.startswith("timings_ms."):
                timings[key[len("timings_ms.") :]] = float(arrays[key])
        return cls(
            frame=int(arrays["frame"]),
            view_ok=np.asarray(arrays["view_ok"], bool),
            reasons=tuple(str(r) or None for r in np.asarray(arrays["reasons"]).tolist()),
            endpoints=tuple(np.array(e) for e in np.split(ends, np.cumsum(counts)[:-1])),
            view_shapes=np.asarray(arrays["view_shapes"], np.int64),
            silhouette_bits=np.asarray(arrays["silhouette_bits"], np.uint8),
            skeleton_bits=np.asarray(arrays["skeleton_bits"], np.uint8),
            width=int(arrays["width"]),
            candidates=TipCandidates(
                **{
                    f.name: np.asarray(arrays[f"candidates.{f.name}"])
                    for f in fields(TipCandidates)
                }
            ),
            view_timings_ms=tuple(view_timings),
            timings_ms=timings,
        )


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


@dataclass(frozen=True)
class FrontEndState:
    """Everything a :class:`FrontEnd` carries from one frame to the next.

    The rest (the rig, the settings, the first frame's triangulated clicks) is given to the
    constructor again; a front end made with the same arguments and this state continues
    exactly as the one it was taken from.

    Attributes:
        last_frame: the frame processed last (-1: none yet).
        frames_done: frames processed so far.
        roots: (legs, 3) mm; reference: (n_ref, 3) mm; roots_2d: (root cams, legs, 2) px.
        marks_init: (root cams, n_ref, 2) px, the first frame's marks (as refined).
        tips: the tip tracker's state.
        marks: per root camera the mark tracker's state (None: not started, its view was
            unusable on the first frame).
        backgrounds: per camera the background model (``background`` method), or None.
    """

    last_frame: int
    frames_done: int
    roots: np.ndarray
    reference: np.ndarray
    roots_2d: np.ndarray
    marks_init: np.ndarray
    tips: TipTrackerState
    marks: tuple[MarkTrackerState | None, ...]
    backgrounds: tuple[np.ndarray | None, ...] | None = None

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Flat ``name -> array`` (for ``np.savez``); :meth:`from_arrays` reads it back."""
        out = {
            "last_frame": np.array(self.last_frame, np.int64),
            "frames_done": np.array(self.frames_done, np.int64),
            "roots": np.asarray(self.roots, float),
            "reference": np.asarray(self.reference, float),
            "roots_2d": np.asarray(self.roots_2d, float),
            "marks_init": np.asarray(self.marks_init, float),
            "marks_started": np.array([m is not None for m in self.marks], bool),
        }
        for f in fields(TipTrackerState):
            out[f"tips.{f.name}"] = np.asarray(getattr(self.tips, f.name))
        for k, m in enumerate(self.marks):
            for f in fields(MarkTrackerState) if m is not None else ():
                out[f"marks.{k}.{f.name}"] = np.asarray(getattr(m, f.name))
        if self.backgrounds is not None:
            given = [b is not None for b in self.backgrounds]
            out["backgrounds_given"] = np.array(given, bool)
            for c, b in enumerate(self.backgrounds):
                if b is not None:
                    out[f"backgrounds.{c}"] = np.asarray(b)
        return out

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> FrontEndState:
        """The state written by :meth:`to_arrays`.

        Raises:
            KeyError: an array is missing (the state was cut or is of another version).
        """
        tips = {f.name: np.asarray(arrays[f"tips.{f.name}"]) for f in fields(TipTrackerState)}
        tips["body_scale"] = float(tips["body_scale"])
        marks = tuple(
            MarkTrackerState(
                **{
                    f.name: np.asarray(arrays[f"marks.{k}.{f.name}"])
                    for f in fields(MarkTrackerState)
                }
            )
            if started
            else None
            for k, started in enumerate(np.asarray(arrays["marks_started"], bool))
        )
        backgrounds = None
        if "backgrounds_given" in arrays:
            backgrounds = tuple(
                np.asarray(arrays[f"backgrounds.{c}"]) if given else None
                for c, given in enumerate(np.asarray(arrays["backgrounds_given"], bool))
            )
        return cls(
            last_frame=int(arrays["last_frame"]),
            frames_done=int(arrays["frames_done"]),
            roots=np.asarray(arrays["roots"], float),
            reference=np.asarray(arrays["reference"], float),
            roots_2d=np.asarray(arrays["roots_2d"], float),
            marks_init=np.asarray(arrays["marks_init"], float),
            tips=TipTrackerState(**tips),
            marks=marks,
            backgrounds=backgrounds,
        )


def _pad(image: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    h, w = image.shape[:2]
    if (h, w) == shape:
        return image
    out = np.zeros(shape + image.shape[2:], image.dtype)
    out[:h, :w] = image
    return out


class FrontEnd:
    """Frames → :class:`FrameObservations`, keeping tips, marks and 2D roots between frames.

    Call :meth:`process` on consecutive frames, the first call on the init frame
    (``init_clicks.frame``), whose images give the mark templates; :meth:`state` and
    :meth:`from_state` take the state between frames out and put it back. The first tips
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
        self._last_frame = -1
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

    def _mark_settings(self) -> dict:
        cfg = self.config
        return {
            "template_px": cfg.template_px,
            "search_px": cfg.search_px,
            "min_correlation": cfg.min_correlation,
            "refresh_correlation": cfg.refresh_correlation,
            "refresh_shift_px": cfg.refresh_shift_px,
            "refresh_blend": cfg.refresh_blend,
            "refine_px": cfg.refine_marks_px,
        }

    # ------------------------------------------------------------------ state
    def state(self) -> FrontEndState:
        """The state after the last :meth:`process` call (copies; the front end goes on)."""
        self._need_clicks()
        return FrontEndState(
            last_frame=self._last_frame,
            frames_done=self._frames_done,
            roots=self.roots.copy(),
            reference=self.reference.copy(),
            roots_2d=self.roots_2d.copy(),
            marks_init=np.stack(self.marks_init).astype(float),
            tips=self.tracker.state(),
            marks=tuple(None if t is None else t.state() for t in self.mark_trackers),
            backgrounds=None
            if self.backgrounds is None
            else tuple(None if b is None else np.asarray(b).copy() for b in self.backgrounds),
        )

    def load_state(self, state: FrontEndState) -> None:
        """Continue from ``state``, taken from a front end made with the same arguments."""
        self._need_clicks()
        n_root = len(self.root_cams)
        shapes = {
            "roots": (np.shape(state.roots), self.roots.shape),
            "reference": (np.shape(state.reference), self.reference.shape),
            "roots_2d": (np.shape(state.roots_2d), self.roots_2d.shape),
            "marks": ((len(state.marks),), (n_root,)),
        }
        for key, (got, want) in shapes.items():
            if tuple(got) != tuple(want):
                raise JaxposeError(
                    f"the saved front-end state has {key} of shape {tuple(got)}, this session "
                    f"needs {tuple(want)}: it was saved for another session or animal.",
                    key=key,
                    fix="Start the run afresh (--force).",
                )
        self._last_frame = int(state.last_frame)
        self._frames_done = int(state.frames_done)
        self.roots = np.array(state.roots, float)
        self.reference = np.array(state.reference, float)
        self.roots_2d = np.array(state.roots_2d, float)
        self.marks_init = [np.array(m, float) for m in state.marks_init]
        self.tracker.load_state(state.tips)
        self.mark_trackers = [
            None if m is None else MarkTracker.from_state(m, **self._mark_settings())
            for m in state.marks
        ]
        if state.backgrounds is not None:
            self.backgrounds = [None if b is None else np.asarray(b) for b in state.backgrounds]

    @classmethod
    def from_state(
        cls,
        state: FrontEndState,
        session: Session,
        rig: Camera,
        config: FrontendConfig | None = None,
        init_clicks: InitClicks | None = None,
        silhouette_settings: SilhouetteConfig | None = None,
    ) -> FrontEnd:
        """A front end that goes on from ``state`` (its next frame: ``state.last_frame + 1``);
        the other arguments as for the constructor (the backgrounds come with the state)."""
        frontend = cls(session, rig, config, init_clicks, silhouette_settings)
        frontend.load_state(state)
        return frontend

    def _need_clicks(self) -> None:
        if self.init_clicks is None:
            raise JaxposeError(
                "the front end needs the init clicks (init.toml) to start.",
                file=self.session.init_toml,
                fix="Run `jaxpose annotate` on the session.",
            )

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

    def _view_bitmaps(self, c: int, image: np.ndarray | None):
        """A view's result and its silhouette and skeleton padded to the frame's shape."""
        t0 = time.perf_counter()
        view = self._view(c, image)
        shape = self.shape or (image.shape[:2] if image is not None else (1, 1))
        mask = np.zeros(shape, np.uint8) if view.mask is None else _pad(view.mask, shape)
        skel = _pad(view.skeleton, shape) if view.ok else np.zeros(shape, bool)
        view.timings_ms["view_total"] = (time.perf_counter() - t0) * 1e3
        return view, mask, skel

    def _view_maps(self, views: FrameViews, skeletons, silhouettes, c: int):
        """One view's distance maps (padded), and the milliseconds they took."""
        t0 = time.perf_counter()
        shape = views.shape
        with_nearest = self.config.nearest_map
        if views.view_ok[c]:
            h, w = (int(v) for v in views.view_shapes[c])
            skeleton = np.ascontiguousarray(skeletons[c, :h, :w])
            mask = np.ascontiguousarray(silhouettes[c, :h, :w])
            skel_dt, sil_dt, nearest = distance_maps(skeleton, mask, with_nearest)
            near = None if nearest is None else _pad(nearest, shape)
            maps = (_pad(skel_dt, shape), _pad(sil_dt, shape), near)
        else:
            maps = (
                np.zeros(shape, np.float32),
                np.zeros(shape, np.float32),
                np.full(shape + (2,), -1, np.int16) if with_nearest else None,
            )
        return maps, (time.perf_counter() - t0) * 1e3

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
                    images[c], self.marks_init[k], **self._mark_settings()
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

    def _check_images(self, images) -> None:
        n_cams = self.session.n_cams
        if len(images) != n_cams:
            raise JaxposeError(f"got {len(images)} images for {n_cams} cameras.", key="images")

    def observe_views(self, frame_index: int, images: list[np.ndarray | None]) -> FrameViews:
        """Each view's silhouette, pruned skeleton and endpoints, and the frame's tip candidates.

        Reads no state carried between frames and changes none (only the settings, the rig
        and the background models): any frame, in any order, on any worker.

        Args:
            frame_index: the frame's index (kept with the views).
            images: one image per camera (session order), None where a view has none.

        Returns:
            The frame's :class:`FrameViews`, for :meth:`associate`.
        """
        self._check_images(images)
        t0 = time.perf_counter()
        if self.pool is not None:
            results = list(self.pool.map(self._view_bitmaps, range(len(images)), images))
        else:
            results = [self._view_bitmaps(c, im) for c, im in enumerate(images)]
        t1 = time.perf_counter()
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
        t2 = time.perf_counter()
        masks = np.stack([m for _, m, _ in results])
        return FrameViews(
            frame=int(frame_index),
            view_ok=view_ok,
            reasons=tuple(v.reason for v, _, _ in results),
            endpoints=tuple(endpoints),
            view_shapes=np.array(
                [(0, 0) if v.mask is None else v.mask.shape for v, _, _ in results], np.int64
            ),
            silhouette_bits=np.packbits(masks != 0, axis=-1),
            skeleton_bits=np.packbits(np.stack([k for _, _, k in results]), axis=-1),
            width=int(masks.shape[-1]),
            candidates=cands,
            view_timings_ms=tuple(dict(v.timings_ms) for v, _, _ in results),
            timings_ms={"views": (t1 - t0) * 1e3, "candidates": (t2 - t1) * 1e3},
        )

    def associate(
        self, frame_index: int, images: list[np.ndarray | None], views: FrameViews
    ) -> FrameObservations:
        """The sequential part of a frame: marks, roots, and tips matched to the last frame's.

        Call on consecutive frames from the init frame on, as :meth:`process`.

        Args:
            frame_index: the frame's index.
            images: one entry per camera (session order); only the root cameras' images are
                read (the marks), the others may be None.
            views: :meth:`observe_views` of this frame, by this front end or one made with the
                same session, rig, settings and background models.

        Returns:
            The frame's observations; the distance maps are computed here, from the views'
            skeletons and silhouettes (``[frontend] workers`` threads).
        """
        self._need_clicks()
        self._check_images(images)
        n_cams = self.session.n_cams
        if views.frame != frame_index or len(views.view_ok) != n_cams:
            raise JaxposeError(
                f"the views given for frame {frame_index} are of frame {views.frame} "
                f"({len(views.view_ok)} cameras, the session has {n_cams}).",
                key="views",
                fix="Associate each frame's own views, in frame order.",
            )
        t0 = time.perf_counter()
        skeletons, silhouettes = views.skeletons(), views.silhouettes()
        one_view = partial(self._view_maps, views, skeletons, silhouettes)
        if self.pool is not None:
            maps = list(self.pool.map(one_view, range(n_cams)))
        else:
            maps = [one_view(c) for c in range(n_cams)]
        t_maps = time.perf_counter()
        flags = [r for r in views.reasons if r]
        view_ok = views.view_ok
        carried = self._update_roots(images, view_ok, flags)
        self._triangulate_roots(carried, flags)
        self._frames_done += 1
        self._last_frame = int(frame_index)
        t1 = time.perf_counter()
        # the roots first: a tip not seen rides with the body they carry
        missed_before = self.tracker.missed.copy()
        tips, found, _ = self.tracker.update(views.candidates.points, self.roots)
        reacquired = found & (missed_before >= self.config.reacquire_frames)
        for li in np.flatnonzero(reacquired):
            flags.append(
                f"{self.session.animal.legs[li]}: tip found again after {missed_before[li]} frames"
            )
        for li in np.flatnonzero(~found):
            flags.append(f"{self.session.animal.legs[li]}: tip not found, predicted")
        t2 = time.perf_counter()
        timings = {
            "views": views.timings_ms["views"] + (t_maps - t0) * 1e3,
            "roots": (t1 - t_maps) * 1e3,
            "tips": views.timings_ms["candidates"] + (t2 - t1) * 1e3,
        }
        for stage in ("silhouette", "skeleton"):
            timings[stage + "_sum"] = sum(t.get(stage, 0.0) for t in views.view_timings_ms)
        timings["distance_maps_sum"] = sum(ms for _, ms in maps)
        return FrameObservations(
            frame=frame_index,
            skeleton_dt=np.stack([m[0] for m, _ in maps]),
            silhouette_dt=np.stack([m[1] for m, _ in maps]),
            skeleton_nearest=(
                np.stack([m[2] for m, _ in maps]) if self.config.nearest_map else None
            ),
            view_ok=view_ok,
            tips=tips,
            tip_found=found,
            tip_reacquired=reacquired,
            roots=self.roots.copy(),
            reference=self.reference.copy(),
            flags=flags,
            endpoints_2d=list(views.endpoints),
            silhouettes=silhouettes,
            roots_2d=self.roots_2d.copy(),
            timings_ms=timings,
        )

    def process(self, frame_index: int, images: list[np.ndarray | None]) -> FrameObservations:
        """Observations of one frame (call on consecutive frames from the init frame on):
        :meth:`associate` of :meth:`observe_views`."""
        self._need_clicks()
        return self.associate(frame_index, images, self.observe_views(frame_index, images))

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown()


__all__ = ["FrameObservations", "FrameViews", "FrontEnd", "FrontEndState", "distance_maps"]
