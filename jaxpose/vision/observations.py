"""What the front end hands on: a frame's observations (:class:`FrameObservations`, the fit's
input) and the views' image-only part (:class:`FrameViews`: any worker computes it for any
frame; plain arrays, pickled or saved as they are)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields

import numpy as np

from jaxpose.vision.tips import TipCandidates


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
