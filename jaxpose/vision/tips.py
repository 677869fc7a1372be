"""Leg tips in 3D from the skeleton endpoints of every view, matched to the previous frame's.

1. Endpoints of every pair of views that lie on each other's epipolar lines are triangulated.
2. A candidate is kept when at least ``min_views`` views have an endpoint near its projection;
   it is re-triangulated from all of them.
3. Candidates closer than ``cluster_mm`` merge (the best-supported ones give the centroid).
4. Candidates are assigned to the legs' predicted tips (constant velocity) by
   ``linear_sum_assignment``, gated by the largest plausible motion; a leg without a tip
   within that gate may take a left-over one in its own sector around the body
   (:class:`TipTracker`). Candidates left
   over (abdomen end, pedipalps, noise) are rejected; legs left over are flagged and
   predicted.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from jaxpose.geometry.align import Similarity, umeyama
from jaxpose.geometry.numpy_twin import RigArrays, epipolar_distances, triangulate_views


@dataclass(frozen=True)
class TipCandidates:
    """3D candidates of one frame.

    Attributes:
        points: (n, 3) mm.
        support: (n,) number of views supporting each.
        error_px: (n,) mean reprojection error over the supporting views.
        members: (n, cams) index of the supporting endpoint in each view (-1 = none).
    """

    points: np.ndarray
    support: np.ndarray
    error_px: np.ndarray
    members: np.ndarray


def _empty(n_cams: int) -> TipCandidates:
    return TipCandidates(
        np.zeros((0, 3)), np.zeros(0, int), np.zeros(0), np.zeros((0, n_cams), int)
    )


def _supporters(
    rig: RigArrays,
    points: np.ndarray,
    endpoints: list[np.ndarray],
    usable: np.ndarray,
    radius: float,
) -> tuple[np.ndarray, np.ndarray]:
    """For each point and view: the nearest endpoint index (or -1) and its distance."""
    n, n_cams = len(points), rig.n_cams
    idx = np.full((n, n_cams), -1)
    dist = np.full((n, n_cams), np.inf)
    for c in range(n_cams):
        if not usable[c] or len(endpoints[c]) == 0:
            continue
        in_front = rig.depth(c, points) > 0
        proj = rig.project(c, points)
        d = np.linalg.norm(proj[:, None, :] - endpoints[c][None, :, :], axis=-1)
        j = np.argmin(d, axis=1)
        dj = d[np.arange(n), j]
        ok = in_front & (dj <= radius)
        idx[ok, c] = j[ok]
        dist[ok, c] = dj[ok]
    return idx, dist


def tip_candidates(
    rig: RigArrays,
    endpoints: list[np.ndarray | None],
    view_ok: np.ndarray,
    epipolar_px: float = 4.0,
    support_px: float = 4.0,
    min_views: int = 3,
    cluster_mm: float = 2.5,
) -> TipCandidates:
    """3D tip candidates from per-view endpoints (distorted px).

    Args:
        rig: the cameras.
        endpoints: per view a (k, 2) array of endpoints (None or empty = none).
        view_ok: (cams,) views that may be used.
        epipolar_px: pairing gate (px, on undistorted points).
        support_px: a view supports a candidate with an endpoint this near its projection.
        min_views: fewest supporting views.
        cluster_mm: merge radius.
    """
    n_cams = rig.n_cams
    eps = [
        np.zeros((0, 2)) if e is None or not view_ok[c] else np.asarray(e, float).reshape(-1, 2)
        for c, e in enumerate(endpoints)
    ]
    usable = np.array([bool(view_ok[c]) and len(eps[c]) > 0 for c in range(n_cams)])
    if usable.sum() < max(min_views, 2):
        return _empty(n_cams)
    und = [rig.undistort(c, eps[c]) if usable[c] else eps[c] for c in range(n_cams)]
    seeds = []
    for a in range(n_cams):
        for b in range(a + 1, n_cams):
            if not (usable[a] and usable[b]):
                continue
            d_b, d_a = epipolar_distances(rig.fundamental(a, b), und[a], und[b])
            ia, ib = np.nonzero((d_b <= epipolar_px) & (d_a <= epipolar_px))
            if len(ia) == 0:
                continue
            P = np.broadcast_to(rig.P[[a, b]], (len(ia), 2, 3, 4))
            x = np.stack([und[a][ia], und[b][ib]], axis=1)
            seeds.append(triangulate_views(P, x))
    if not seeds:
        return _empty(n_cams)
    points = np.concatenate(seeds)
    points = points[np.all(np.isfinite(points), axis=1)]
    idx, _ = _supporters(rig, points, eps, usable, support_px)
    keep = (idx >= 0).sum(axis=1) >= min_views
    if not keep.any():
        return _empty(n_cams)
    # identical support sets give identical refined points: refine each set once
    members = np.unique(idx[keep], axis=0)
    refined = _refine(rig, members, und)
    # a second pass: the refined point may gain views it missed at first
    idx2, dist2 = _supporters(rig, refined, eps, usable, support_px)
    members = np.where(
        (idx2 >= 0).sum(1, keepdims=True) >= (members >= 0).sum(1, keepdims=True), idx2, members
    )
    members = np.unique(members, axis=0)
    refined = _refine(rig, members, und)
    _, dist = _supporters(rig, refined, eps, usable, support_px)
    support = (members >= 0).sum(axis=1)
    err = np.array(
        [
            np.mean(dist[i][members[i] >= 0])
            if np.isfinite(dist[i][members[i] >= 0]).all()
            else np.inf
            for i in range(len(members))
        ]
    )
    good = np.isfinite(refined).all(axis=1) & (support >= min_views) & np.isfinite(err)
    return _cluster(refined[good], support[good], err[good], members[good], cluster_mm)


def _refine(rig: RigArrays, members: np.ndarray, und: list[np.ndarray]) -> np.ndarray:
    n, n_cams = members.shape
    x = np.full((n, n_cams, 2), np.nan)
    for c in range(n_cams):
        has = members[:, c] >= 0
        if has.any():
            x[has, c] = und[c][members[has, c]]
    P = np.broadcast_to(rig.P, (n, n_cams, 3, 4))
    return triangulate_views(P, x)


def _cluster(
    points: np.ndarray, support: np.ndarray, err: np.ndarray, members: np.ndarray, radius: float
) -> TipCandidates:
    """Greedy merge: best (most views, then smallest error) first; centroid of its best peers."""
    order = np.lexsort((err, -support))
    taken = np.zeros(len(points), bool)
    out_p, out_s, out_e, out_m = [], [], [], []
    for i in order:
        if taken[i]:
            continue
        near = (~taken) & (np.linalg.norm(points - points[i], axis=1) <= radius)
        taken |= near
        best = near & (support == support[i])
        out_p.append(points[best].mean(axis=0))
        out_s.append(support[i])
        out_e.append(err[i])
        out_m.append(members[i])
    n_cams = members.shape[1]
    if not out_p:
        return _empty(n_cams)
    return TipCandidates(np.array(out_p), np.array(out_s), np.array(out_e), np.array(out_m))


def up_axis(roots: np.ndarray, tips: np.ndarray) -> np.ndarray:
    """The body's up axis: the normal of the plane that best fits the tips (the feet stand on
    the ground, the body level above it), on the side of the roots. World z with fewer than
    three legs.

    (The roots' own plane would do for a body-fixed axis, but the roots are hidden under the
    body and triangulated from few views: their plane tilts by degrees; the tips' does not.)
    """
    if len(tips) < 3:
        return np.array([0.0, 0.0, 1.0])
    _, _, vt = np.linalg.svd(tips - tips.mean(axis=0))
    n = vt[-1]
    return -n if np.dot(n, np.mean(roots - tips, axis=0)) < 0 else n


def _azimuth(v: np.ndarray, up: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Signed angle (rad) of ``v`` (..., 3) about ``up`` from ``ref`` (..., 3)."""
    v = v - (v @ up)[..., None] * up
    ref = ref - (ref @ up)[..., None] * up
    return np.arctan2(np.cross(ref, v) @ up, np.sum(ref * v, axis=-1))


@dataclass(frozen=True)
class TipTrackerState:
    """What a :class:`TipTracker` carries from frame to frame (everything else it derives from
    the first frame's tips and roots).

    Attributes:
        position: (legs, 3) mm, the last tips.
        velocity: (legs, 3) mm per frame.
        missed: (legs,) int, frames since each tip was last seen.
        body_scale, body_rotation (3, 3), body_translation (3,): the body's motion from the
            first roots to the last frame's (identity when the tracker follows no roots).
    """

    position: np.ndarray
    velocity: np.ndarray
    missed: np.ndarray
    body_scale: float = 1.0
    body_rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    body_translation: np.ndarray = field(default_factory=lambda: np.zeros(3))


@dataclass
class TipTracker:
    """Keeps each leg's tip over frames: last position, velocity, frames since last seen.

    Each frame the candidates are first assigned to the predicted tips (constant velocity),
    gated by ``max_motion_mm``. With the legs' roots (``roots``, ``reach``), two more things:
    a tip not seen rides with the body (it keeps its place relative to the roots, so a leg
    hidden for a while is looked for where the body took it), and a leg without a tip may
    take a left-over candidate however far it moved, if that candidate lies within the leg's
    reach of its root (between ``min_reach`` and 1.05 times the reach) and within
    ``reacquire_deg`` of the tip's predicted direction about the body's up axis — the legs
    of an animal fan out around its body and do not cross, so a leg re-appearing after an
    occlusion is found again while neighbours' tips and the abdomen or pedipalps are not.

    Args:
        initial: (legs, 3) mm tips of the first frame (from the init clicks).
        max_motion_mm: gate of the assignment (largest plausible motion per frame).
        lost_frames: after this many unmatched frames the velocity is reset to zero.
        roots: (legs, 3) mm roots of the first frame (None: no body carry, no re-acquisition).
        reach: (legs,) mm, each leg stretched straight.
        reacquire_deg: the re-acquisition gate about the body's up axis (0 = off).
        min_reach: nearest a re-acquired tip may lie to its root, as a share of the reach.
    """

    initial: np.ndarray
    max_motion_mm: float = 10.0
    lost_frames: int = 5
    roots: np.ndarray | None = None
    reach: np.ndarray | None = None
    reacquire_deg: float = 18.0
    min_reach: float = 0.5

    def __post_init__(self):
        self.position = np.array(self.initial, float)
        self.velocity = np.zeros_like(self.position)
        self.missed = np.zeros(len(self.position), int)
        # with roots: the first ones, the body's up axis then, and the body's motion from the
        # first roots to the latest ones (the one state every frame's carry derives from)
        self._roots0 = None
        if self.roots is not None and len(self.roots) >= 3:
            if self.reach is None:
                raise ValueError("TipTracker: roots given without the legs' reach")
            self._roots0 = np.array(self.roots, float)
            self._up0 = up_axis(self._roots0, self.position)
            self._body = Similarity(1.0, np.eye(3), np.zeros(3))

    def state(self) -> TipTrackerState:
        """The state after the last :meth:`update` (copies)."""
        body = getattr(self, "_body", None) or Similarity(1.0, np.eye(3), np.zeros(3))
        return TipTrackerState(
            self.position.copy(),
            self.velocity.copy(),
            self.missed.copy(),
            float(body.scale),
            np.array(body.rotation, float),
            np.array(body.translation, float),
        )

    def load_state(self, state: TipTrackerState) -> None:
        """Continue from ``state`` (taken from a tracker made with the same arguments)."""
        if np.shape(state.position) != self.position.shape:
            raise ValueError(
                f"TipTracker: a state of {np.shape(state.position)} tips for {self.position.shape}"
            )
        self.position = np.array(state.position, float)
        self.velocity = np.array(state.velocity, float)
        self.missed = np.array(state.missed, int)
        if self._roots0 is not None:
            self._body = Similarity(
                float(state.body_scale),
                np.array(state.body_rotation, float),
                np.array(state.body_translation, float),
            )

    def predict(self) -> np.ndarray:
        """Constant-velocity prediction of every tip for the next frame."""
        return self.position + self.velocity

    def update(
        self, candidates: np.ndarray, roots: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Assign this frame's candidates; returns tips (legs, 3), found (legs,), used (n,).

        ``roots``: this frame's roots (legs, 3), when the tracker was given the first ones.
        """
        candidates = np.asarray(candidates, float).reshape(-1, 3)
        pred = self.predict()
        body = self._body_motion(roots)
        if body is not None:
            last, now = body
            # a tip not seen last frame rides with the body: back into the first frame's body,
            # then out with this frame's (no drift frame to frame)
            lost = self.missed > 0
            first = (self.position[lost] - last.translation) @ last.rotation
            pred[lost] = now.apply(first)
        n_legs = len(pred)
        found = np.zeros(n_legs, bool)
        used = np.zeros(len(candidates), bool)
        tips = pred.copy()
        known = np.all(np.isfinite(pred), axis=1)
        if len(candidates) and known.any():
            cost = np.linalg.norm(pred[:, None, :] - candidates[None, :, :], axis=-1)
            cost = np.where(known[:, None], cost, np.inf)
            self._assign(
                np.where(cost <= self.max_motion_mm, cost, np.inf), candidates, tips, found, used
            )
        near = found.copy()
        if body is not None and self.reacquire_deg > 0 and (~found).any() and (~used).any():
            roots, up = np.asarray(roots, float), self._up0 @ body[1].rotation.T
            self._reacquire(pred, candidates, roots, up, tips, found, used)
        new_velocity = np.where(found[:, None], tips - self.position, self.velocity)
        # a tip seen again after a gap, or taken far from its prediction, has no velocity yet
        fresh = found & ((self.missed > 0) | ~near)
        new_velocity = np.where(fresh[:, None], 0.0, new_velocity)
        # a lost leg keeps moving a little, then stops (prediction = last position)
        self.missed = np.where(found, 0, self.missed + 1)
        stale = self.missed >= self.lost_frames
        self.velocity = np.where(stale[:, None], 0.0, new_velocity)
        self.position = tips
        return tips.copy(), found, used

    def _body_motion(self, roots) -> tuple[Similarity, Similarity] | None:
        """The body's motion from the first roots to the last frame's and to these, or None
        (no roots to follow)."""
        if roots is None or self._roots0 is None:
            return None
        roots = np.asarray(roots, float)
        if not np.all(np.isfinite(roots)):
            return None
        last, self._body = self._body, umeyama(self._roots0, roots, with_scale=False)
        return last, self._body

    @staticmethod
    def _assign(cost, candidates, tips, found, used) -> None:
        """Optimal assignment of finite-cost pairs (rows = legs not yet found)."""
        rows_free = np.flatnonzero(~found)
        cols_free = np.flatnonzero(~used)
        if not len(rows_free) or not len(cols_free):
            return
        sub = cost[np.ix_(rows_free, cols_free)]
        big = 1e6
        r, c = linear_sum_assignment(np.where(np.isfinite(sub), sub, big))
        for i, j in zip(r, c, strict=True):
            if sub[i, j] < big and np.isfinite(sub[i, j]):
                found[rows_free[i]] = True
                used[cols_free[j]] = True
                tips[rows_free[i]] = candidates[cols_free[j]]

    def _reacquire(self, pred, candidates, roots, up, tips, found, used) -> None:
        reach = np.asarray(self.reach, float)
        to_cand = candidates[None, :, :] - roots[:, None, :]  # legs, n, 3
        dist = np.linalg.norm(to_cand, axis=-1)
        ok = (dist <= 1.05 * reach[:, None]) & (dist >= self.min_reach * reach[:, None])
        angle = np.abs(_azimuth(to_cand, up, (pred - roots)[:, None, :]))
        ok &= angle <= np.radians(self.reacquire_deg)
        ok &= ~found[:, None] & ~used[None, :]
        self._assign(np.where(ok, angle, np.inf), candidates, tips, found, used)


__all__ = ["TipCandidates", "TipTracker", "TipTrackerState", "tip_candidates", "up_axis"]
