"""Gait analysis from tracked leg tips (pure numpy): ground plane, contacts, steps, strides.

A tip is in stance when it is near the ground and nearly still: height above the ground plane
below a threshold and speed below another. The ground plane is fitted to the tips themselves
(lowest tips, several passes), so the analysis works in any world frame, calibrated or true.
Every default is free of the scene's scale: thresholds follow the data, and their floors are
fractions of the animal's own leg length (a spider's and a fly's walk give the same contacts).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GroundPlane:
    """The plane ``normal · x = offset`` (unit normal pointing from the ground to the body)."""

    normal: np.ndarray
    offset: float

    def height(self, points: np.ndarray) -> np.ndarray:
        """Signed distance of points (..., 3) above the plane (NaN stays NaN)."""
        return points @ self.normal - self.offset


@dataclass(frozen=True)
class GaitThresholds:
    """Contact thresholds; None = chosen from the data (see :func:`detect_contacts`)."""

    height_mm: float | None = None
    speed_mm_s: float | None = None
    min_frames: int = 3
    smooth_frames: int = 5


def fit_ground_plane(
    tips: np.ndarray, body: np.ndarray | None = None, passes: int = 4, low_fraction: float = 0.4
) -> GroundPlane:
    """Fit the ground to tip positions.

    Args:
        tips: ``(frames, legs, 3)`` tip positions (NaN allowed).
        body: points known to be above the ground (e.g. the leg roots) to orient the normal.
        passes: refits on the lowest tips.
        low_fraction: share of the lowest tips used in each refit (the stance tips).
    """
    points = tips.reshape(-1, 3)
    points = points[np.all(np.isfinite(points), axis=1)]
    if len(points) < 3:
        raise ValueError("need at least three finite tip positions to fit a ground plane")
    normal, offset = _plane(points)
    normal, offset = _orient(normal, offset, points, body)
    for _ in range(passes):
        h = points @ normal - offset
        low = points[h <= np.quantile(h, low_fraction)]
        if len(low) < 3:
            break
        new_normal, new_offset = _plane(low)
        if new_normal @ normal < 0:
            new_normal, new_offset = -new_normal, -new_offset
        normal, offset = new_normal, new_offset
    # the stance tips lie on the ground: put the plane through the lowest of them
    h = points @ normal - offset
    offset += float(np.quantile(h, 0.05))
    return GroundPlane(normal, float(offset))


def _plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    center = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - center, full_matrices=False)
    normal = vt[-1] / np.linalg.norm(vt[-1])
    return normal, float(normal @ center)


def _orient(normal, offset, points, body):
    if body is not None:
        b = body.reshape(-1, 3)
        b = b[np.all(np.isfinite(b), axis=1)]
        if len(b):
            side = np.median(b @ normal - offset)
            return (normal, offset) if side >= 0 else (-normal, -offset)
    # without the body: swing tips lift off, so heights are skewed upwards from the ground
    h = points @ normal - offset
    skew = np.mean(h) - np.median(h)
    return (normal, offset) if skew >= 0 else (-normal, -offset)


def tip_speed(tips: np.ndarray, fps: float, smooth_frames: int = 5) -> np.ndarray:
    """Speed (mm/s) of each tip ``(frames, legs, 3) -> (frames, legs)``, moving-average smoothed."""
    pos = _smooth(tips, smooth_frames)
    velocity = np.gradient(pos, axis=0) * fps if len(pos) > 1 else np.zeros_like(pos)
    return np.linalg.norm(velocity, axis=-1)


def _smooth(x: np.ndarray, width: int) -> np.ndarray:
    """Centered moving average along axis 0, NaN-aware, window shrinking at the ends."""
    if width <= 1 or len(x) < 2:
        return x.copy()
    half = width // 2
    finite = np.isfinite(x)
    values = np.where(finite, x, 0.0)
    csum = np.concatenate([np.zeros((1,) + x.shape[1:]), np.cumsum(values, axis=0)])
    ccount = np.concatenate([np.zeros((1,) + x.shape[1:]), np.cumsum(finite, axis=0)])
    idx = np.arange(len(x))
    lo, hi = np.clip(idx - half, 0, len(x)), np.clip(idx + half + 1, 0, len(x))
    total = csum[hi] - csum[lo]
    count = ccount[hi] - ccount[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        out = total / count
    return np.where(finite, out, np.nan)


# Floors of the data-adaptive contact thresholds, in the animal's own leg lengths (``L``: a
# leg's root-to-tip length), so that they mean the same for a spider at ~3 px/mm and a fly at
# 60+ px/mm: a rig frames its animal at a similar size in pixels, so tracking noise is about
# the same share of a leg at any scale. They decide only a leg that does not step (its lift
# and speed are noise, which the adaptive thresholds alone would cut into steps): 0.01 L is
# 0.5 mm on a 50 mm spider leg, above a still tip's smoothed noise and a tenth of a step's lift
# (~0.1 L); 0.1 L/s is 5 mm/s there, under a tenth of a swinging tip's speed (1-3 L/s on the
# synthetic walk). On a 50 mm leg they are the former fixed floors of 0.5 mm and 5 mm/s.
HEIGHT_FLOOR_LEGS = 0.01
SPEED_FLOOR_LEGS_S = 0.1


def leg_lengths(joints: np.ndarray) -> np.ndarray:
    """Each leg's root-to-tip length: the sum of its links, median over frames ``(legs,)``.

    NaN for a leg without a known frame (or without links).
    """
    if joints.shape[2] < 2:
        return np.full(joints.shape[1], np.nan)
    links = np.sum(np.linalg.norm(np.diff(joints, axis=2), axis=-1), axis=2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a leg never known
        return np.nanmedian(links, axis=0)


def _size(tips: np.ndarray, leg_length: float | np.ndarray | None) -> np.ndarray:
    """The length unit of each leg's floors ``(legs,)``: its leg length where known (a leg
    without one takes the median of the others), else the animal's size from the tips (see
    :func:`detect_contacts`); NaN where none can be told."""
    legs = tips.shape[1]
    size = np.full(legs, np.nan)
    if leg_length is not None:
        size = np.broadcast_to(np.asarray(leg_length, float), (legs,)).copy()
        size[~(size > 0)] = np.nan
    if np.any(np.isfinite(size)):
        return np.where(np.isfinite(size), size, np.nanmedian(size))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # frames or legs never known
        if legs >= 2:
            # the typical distance between two feet (RMS over the pairs, median over frames)
            i, j = np.triu_indices(legs, 1)
            apart = np.sum((tips[:, i] - tips[:, j]) ** 2, axis=-1)
            animal = float(np.nanmedian(np.sqrt(np.nanmean(apart, axis=1))))
        else:
            lo, hi = np.nanpercentile(tips[:, 0], [5, 95], axis=0)
            animal = float(np.linalg.norm(hi - lo))
    return np.full(legs, animal if animal > 0 else np.nan)


def detect_contacts(
    tips: np.ndarray,
    fps: float,
    plane: GroundPlane | None = None,
    thresholds: GaitThresholds = GaitThresholds(),
    body: np.ndarray | None = None,
    *,
    leg_length: float | np.ndarray | None = None,
) -> np.ndarray:
    """Stance (True) or swing per frame and leg from tip positions ``(frames, legs, 3)``.

    A frame is stance where the tip's height above the ground plane (5-frame smoothed) is below
    the height threshold and its speed below the speed threshold. Defaults adapt to each leg:

    - height: 20% of the way from the leg's low to its high tips (5th and 95th percentile of
      its height), so a tip is down while it is nearer its footholds than its swing's top; at
      least ``HEIGHT_FLOOR_LEGS`` (0.01) leg lengths above the plane;
    - speed: 25% of the leg's 95th-percentile speed (its swing), so a tip is still while it
      moves at under a quarter of its swing speed; at least ``SPEED_FLOOR_LEGS_S`` (0.1) leg
      lengths per second.

    The floors (see their constants) keep a leg that does not step in stance; in leg lengths
    they are free of the scene's scale. ``GaitThresholds.height_mm`` / ``speed_mm_s`` fix a
    threshold in the tips' units instead. Runs of stance or swing shorter than ``min_frames``
    are merged into their neighbours, and each swing's lift-off and touchdown are then moved to
    where the tip leaves / reaches its foothold (:func:`_refine_edges`). Frames with an unknown
    tip are False.

    Args:
        leg_length: the floors' unit, each leg's root-to-tip length in the tips' units (one for
            all legs or ``(legs,)``; :func:`leg_lengths` of the joints). Without it, the
            animal's size from the tips stands in: the typical distance between two of its
            feet (RMS over the pairs of tips, median over frames; about 1.5 leg lengths on the
            synthetic spider), or with one leg the tip's own excursion (5th-95th percentile).
    """
    if plane is None:
        plane = fit_ground_plane(tips, body)
    height = plane.height(_smooth(tips, thresholds.smooth_frames))
    speed = tip_speed(tips, fps, thresholds.smooth_frames)
    size = _size(tips, leg_length)
    contacts = np.zeros(height.shape, bool)
    for leg in range(height.shape[1]):
        h, v = height[:, leg], speed[:, leg]
        ok = np.isfinite(h) & np.isfinite(v)
        if ok.sum() < 2:
            continue
        # no size can be told (no finite tip spread): no floor
        unit = float(size[leg]) if np.isfinite(size[leg]) else 0.0
        h_thr = thresholds.height_mm
        if h_thr is None:
            lo, hi = np.percentile(h[ok], [5, 95])
            h_thr = max(HEIGHT_FLOOR_LEGS * unit, lo + 0.2 * (hi - lo))
        v_thr = thresholds.speed_mm_s
        if v_thr is None:
            v_thr = max(SPEED_FLOOR_LEGS_S * unit, 0.25 * float(np.percentile(v[ok], 95)))
        leg_contact = ok & (h < h_thr) & (v < v_thr)
        leg_contact = _merge_short_runs(leg_contact, thresholds.min_frames)
        contacts[:, leg] = _refine_edges(leg_contact, tips[:, leg], fps)
    return contacts


# the share of a swing (in frames) the edge fit takes on each side of an edge, and its least
# number of frames a side
EDGE_WINDOW_SWING = 0.3
EDGE_WINDOW_MIN = 4


def _refine_edges(contact: np.ndarray, tip: np.ndarray, fps: float, margin: int = 4) -> np.ndarray:
    """Move each swing's lift-off and touchdown to where the tip leaves / reaches its foothold.

    The smoothed thresholds find every swing but see the tip move only once it is well off the
    ground, so stance came out long at both ends. Each edge is moved to the instant
    :func:`_edge_instant` fits to the tip's positions on both sides of it. A frame at or after
    the lift-off instant is swing, a frame at or after the touchdown instant stance again (the
    generator's and a frame clock's convention). An edge moves by at most ``margin`` frames
    either way; where the fit cannot be made (too few known tips), it stays. Swings cut by the
    ends of the record keep that end.
    """
    n = len(contact)
    if n < 3:
        return contact
    runs = _runs(contact)
    half = _edge_half(runs)
    out = contact.copy()
    for r, (a, b, stance) in enumerate(runs):
        if stance:
            continue
        start, stop = a, b
        if r > 0:
            t0 = _edge_instant(
                tip, runs[r - 1][:2], (a, b), True, (a - margin - 1, a + margin), half
            )
            if t0 is not None:
                start = int(np.ceil(t0))
        if r + 1 < len(runs):
            t1 = _edge_instant(
                tip, runs[r + 1][:2], (a, b), False, (b - margin - 1, b + margin), half
            )
            if t1 is not None:
                stop = int(np.ceil(t1))
        start = int(np.clip(start, a - margin, a + margin))
        stop = int(np.clip(stop, b - margin, b + margin))
        if start < stop:
            out[a:b] = True
            out[max(start, 0) : min(stop, n)] = False
    return out


def _edge_half(runs: list[tuple[int, int, bool]]) -> int:
    """The edge fit's frames a side: ``EDGE_WINDOW_SWING`` of the leg's swing (the median of its
    swings not cut by the record's ends, else its longest), at least ``EDGE_WINDOW_MIN``."""
    inner = [b - a for i, (a, b, v) in enumerate(runs) if not v and 0 < i < len(runs) - 1]
    swings = inner or [b - a for a, b, v in runs if not v] or [0]
    length = float(np.median(inner)) if inner else float(max(swings))
    return max(EDGE_WINDOW_MIN, int(round(EDGE_WINDOW_SWING * length)))


def _edge_instant(
    tip: np.ndarray,
    stance: tuple[int, int],
    swing: tuple[int, int],
    rising: bool,
    bounds: tuple[float, float],
    half: int,
    step: float = 0.01,
) -> float | None:
    """The instant (in frames) a tip leaves (``rising``) or reaches its foothold.

    ``stance`` and ``swing`` are the frame runs ``(start, stop)`` on either side of the edge
    (the stance before a lift-off, after a touchdown); the instant is sought within ``bounds``
    (frames, ends included).

    A tip leaves and reaches its foothold from rest, so near the edge its position is
    ``f + c2 tau**2 + c3 tau**3``, ``tau`` the time into the swing from the instant ``t0``
    (0 on the stance side): still on the foothold ``f``, then a smooth start (no velocity, a
    finite jerk; the terms of any motion from rest, which a smoothstep swing is exactly). The
    model is fitted by least squares to the tip's positions on both sides of the edge, over
    ``half`` frames on each side (:func:`_edge_half`: a share of the leg's swing), for
    each ``t0`` on a grid of ``step`` frames (``f``, ``c2``, ``c3`` linear, per coordinate); the
    best ``t0`` re-centres the window and is sought again, then refined between its grid
    neighbours. The stance side pins the foothold and the swing side the ramp, so no noise
    level or gate is needed, and the noise on the positions is not turned into a bias of the
    distance; the instant is free of the scene's scale (the positions' units drop out).

    None where there are too few known tips on either side to fit.
    """
    n = len(tip)
    s0, s1 = stance
    w0, w1 = swing
    lo, hi = bounds
    t = float(np.clip((w0 - 0.5) if rising else (w1 - 0.5), lo, hi))
    for _ in range(3):
        # the window: ``half`` frames either side of the first frame at or after t (the first
        # swing frame of a lift-off, the first stance frame of a touchdown), within the runs
        first, last = (s0, w1) if rising else (w0, s1)
        c = int(np.clip(np.ceil(t), first + 1, last - 1))  # a frame of each run at least
        idx = np.arange(max(first, c - half, 0), min(last, c + half, n))
        idx = idx[np.all(np.isfinite(tip[idx]), axis=1)]
        after = idx >= c
        swing_side = after if rising else ~after
        if np.sum(swing_side) < 3 or np.sum(~swing_side) < 1 or len(idx) < 5:
            return None
        grid = np.arange(max(t - 1.5, lo), min(t + 1.5, hi) + step / 2, step)
        rss = _edge_rss(tip[idx], idx, grid, rising, half)
        best = int(np.argmin(rss))
        t_new = float(grid[best])
        if 0 < best < len(grid) - 1:  # the parabola's vertex through the best and its neighbours
            y0, y1, y2 = rss[best - 1 : best + 2]
            curve = y0 - 2 * y1 + y2
            if curve > 0:
                t_new += 0.5 * step * (y0 - y2) / curve
        if abs(t_new - t) < step:
            return t_new
        t = t_new
    return t


def _edge_rss(y: np.ndarray, frames: np.ndarray, grid: np.ndarray, rising: bool, unit: float):
    """Residual sum of squares of the from-rest model (see :func:`_edge_instant`) per ``t0``."""
    tau = frames[None, :] - grid[:, None] if rising else grid[:, None] - frames[None, :]
    tau = np.maximum(tau, 0.0) / unit
    design = np.stack([np.ones_like(tau), tau**2, tau**3], axis=-1)
    yc = y - y.mean(axis=0)
    beta = np.linalg.pinv(design) @ yc
    return np.sum((yc - design @ beta) ** 2, axis=(1, 2))


def _runs(x: np.ndarray) -> list[tuple[int, int, bool]]:
    """(start, stop, value) runs of a boolean vector."""
    if len(x) == 0:
        return []
    edges = np.flatnonzero(np.diff(x.astype(np.int8))) + 1
    starts = np.concatenate([[0], edges])
    stops = np.concatenate([edges, [len(x)]])
    return [(int(a), int(b), bool(x[a])) for a, b in zip(starts, stops, strict=True)]


def _merge_short_runs(x: np.ndarray, min_frames: int) -> np.ndarray:
    x = x.copy()
    if min_frames <= 1:
        return x
    changed = True
    while changed:
        changed = False
        runs = _runs(x)
        if len(runs) <= 1:
            break
        # flip the shortest interior run below the limit, then look again
        interior = [(b - a, a, b, v) for i, (a, b, v) in enumerate(runs) if 0 < i < len(runs) - 1]
        short = [r for r in interior if r[0] < min_frames]
        if short:
            _, a, b, v = min(short)
            x[a:b] = not v
            changed = True
    return x


@dataclass(frozen=True)
class LegGait:
    """Step statistics of one leg."""

    steps: int
    step_frequency_hz: float
    stride_length_mm: float
    duty_factor: float
    stance_onsets: tuple[int, ...]


def edge_instants(contact: np.ndarray, tip: np.ndarray) -> dict[int, float]:
    """The sub-frame instant of each change of a leg's contacts ``(frames,)``, by its frame.

    A change at frame ``k`` (frame ``k - 1`` one phase, frame ``k`` the other) happened in
    ``(k - 1, k]`` (a frame at or after a lift-off instant is swing, at or after a touchdown
    stance): it is placed there where the tip ``(frames, 3)`` leaves or reaches its foothold
    (:func:`_edge_instant`, within that frame interval), at ``k - 0.5`` where the tip cannot
    tell (too few known tips about it). So the stance and swing durations are not counted in
    whole frames: a frame count is off by up to a frame per edge (1/64 of the duty factor on a
    64-frame cycle), for the generator's own contact flags too.
    """
    runs = _runs(np.asarray(contact, bool))
    half = _edge_half(runs)
    out = {}
    for r in range(1, len(runs)):
        k, stop, stance = runs[r]
        before = runs[r - 1][:2]
        rising = not stance  # stance to swing: a lift-off
        held, moving = (before, (k, stop)) if rising else ((k, stop), before)
        t = _edge_instant(tip, held, moving, rising, (k - 0.99, float(k)), half)
        out[k] = float(k - 0.5) if t is None else float(np.clip(t, k - 0.99, k))
    return out


def leg_gait(contact: np.ndarray, tip: np.ndarray, fps: float) -> LegGait:
    """Steps of one leg from its contacts ``(frames,)`` and tip ``(frames, 3)``.

    Step frequency = 1 / median time between stance onsets (or lift-offs, as for the duty
    factor); stride length = median distance
    between consecutive footholds (median tip position of a stance phase: the tip stands still
    on its foothold, so a phase cut by the record's ends gives its foothold too); duty factor =
    stance share of the complete cycles, onset to onset, or lift-off to lift-off where the
    record holds two lift-offs but not two onsets (a 100-frame record of a 64-frame cycle often
    does: swing, stance, then the next swing begun); without either, the record's stance share.
    The cycles' times are taken between the sub-frame instants of the contacts' changes
    (:func:`edge_instants`), not counted in whole frames; a stance cut by the record's ends ends
    there (half a frame outside its first and last frames).
    """
    contact = np.asarray(contact, bool)
    n = len(contact)
    runs = _runs(contact)
    onsets = [a for i, (a, _, v) in enumerate(runs) if v and i > 0]
    liftoffs = [a for i, (a, _, v) in enumerate(runs) if not v and i > 0]
    stances = [(a, b) for a, b, v in runs if v]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a stance of unknown tips only
        footholds = [np.nanmedian(tip[a:b], axis=0) for a, b in stances]
    instant = edge_instants(contact, tip)
    spans = [(instant.get(a, a - 0.5), instant.get(b, b - 0.5)) for a, b in stances]
    frequency = float("nan")
    if len(onsets) >= 2 or len(liftoffs) >= 2:
        edges = np.array([instant[a] for a in (onsets if len(onsets) >= 2 else liftoffs)])
        frequency = float(1.0 / np.median(np.diff(edges) / fps))
        window = (edges[0], edges[-1])
    else:
        window = (-0.5, n - 0.5)
    held = sum(max(0.0, min(e, window[1]) - max(s, window[0])) for s, e in spans)
    duty = float(held / (window[1] - window[0])) if n else float("nan")
    known = [f for f in footholds if np.all(np.isfinite(f))]
    if len(known) >= 2:
        stride = float(np.median(np.linalg.norm(np.diff(np.array(known), axis=0), axis=-1)))
    else:
        stride = float("nan")
    return LegGait(len(onsets), frequency, stride, duty, tuple(onsets))


def gait_summary(
    joints: np.ndarray,
    fps: float,
    legs: tuple[str, ...],
    thresholds: GaitThresholds = GaitThresholds(),
) -> dict:
    """Contacts and per-leg step figures from joints ``(frames, legs, J, 3)``.

    The contact thresholds' floors are in each leg's own length (:func:`leg_lengths`), so the
    figures do not depend on the scene's scale.

    Returns:
        ``{"contacts": bool (frames, legs), "plane": GroundPlane, "tip_height": (frames, legs),
        "legs": {leg: LegGait}}``.
    """
    tips = joints[:, :, -1]
    plane = fit_ground_plane(tips, body=joints[:, :, 0])
    contacts = detect_contacts(tips, fps, plane, thresholds, leg_length=leg_lengths(joints))
    per_leg = {leg: leg_gait(contacts[:, i], tips[:, i], fps) for i, leg in enumerate(legs)}
    return {
        "contacts": contacts,
        "plane": plane,
        "tip_height": plane.height(tips),
        "legs": per_leg,
    }


def gait_json(summary: dict) -> dict:
    """The JSON-able part of :func:`gait_summary` (NaN as None)."""

    def num(v: float) -> float | None:
        return None if not np.isfinite(v) else round(float(v), 4)

    legs = {
        leg: {
            "steps": g.steps,
            "step_frequency_hz": num(g.step_frequency_hz),
            "stride_length_mm": num(g.stride_length_mm),
            "duty_factor": num(g.duty_factor),
            "stance_onsets": list(g.stance_onsets),
        }
        for leg, g in summary["legs"].items()
    }
    freq = [g.step_frequency_hz for g in summary["legs"].values()]
    stride = [g.stride_length_mm for g in summary["legs"].values()]
    return {
        "legs": legs,
        "mean_step_frequency_hz": num(np.nanmean(freq)) if np.any(np.isfinite(freq)) else None,
        "mean_stride_length_mm": num(np.nanmean(stride)) if np.any(np.isfinite(stride)) else None,
        "ground_normal": [round(float(v), 6) for v in summary["plane"].normal],
        "ground_offset_mm": round(summary["plane"].offset, 4),
    }


# a spider's leg root to tip (the synthetic animal's links; patella and metatarsus-tarsus are
# folded into the tibia and metatarsus)
SEGMENTS = ("coxa", "femur", "tibia", "metatarsus")


def segment_names(n_joints: int) -> tuple[str, ...]:
    """Names of the ``n_joints - 1`` segments of a leg, root to tip."""
    n = n_joints - 1
    if n <= len(SEGMENTS):
        return SEGMENTS[:n]
    return tuple(f"segment{k + 1}" for k in range(n))


def angle_names(n_joints: int) -> tuple[str, ...]:
    """Names of the middle joints' angles by the segments they join: ``"coxa-femur"``, ..."""
    seg = segment_names(n_joints)
    return tuple(f"{a}-{b}" for a, b in zip(seg[:-1], seg[1:], strict=True))


def joint_angles(joints: np.ndarray) -> np.ndarray:
    """Interior angle (deg) at each middle joint: ``(frames, legs, J, 3) -> (frames, legs, J-2)``.

    180° = straight; NaN where a neighbouring joint is unknown.
    """
    a = joints[:, :, :-2] - joints[:, :, 1:-1]
    b = joints[:, :, 2:] - joints[:, :, 1:-1]
    na, nb = np.linalg.norm(a, axis=-1), np.linalg.norm(b, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.sum(a * b, axis=-1) / (na * nb)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
