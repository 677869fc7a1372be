"""Leg roots carried by two reference marks on the body, tracked in the root cameras.

Per root camera the two marks are found by normalized cross-correlation (``TM_CCOEFF_NORMED``,
unaffected by brightness changes) of a small template within a window about the previous
position, refined to sub-pixel by a parabola through the score peak. The 2-point similarity
transform between the previous and the new marks, one complex multiply
(``α = (b1 - a1) / (b0 - a0)``, ``β = a1 - α a0``), carries the previous 2D roots; the roots
and marks are then triangulated from the root cameras.

Drift: the template is refreshed only when the match is good and the mark has moved since the
template was taken, and a refreshed template is blended with the first frame's one, so it
cannot wander off the mark over a long run.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import cv2
import numpy as np


def _gray32(image: np.ndarray) -> np.ndarray:
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    return image.astype(np.float32)


def _parabola(left: float, mid: float, right: float) -> float:
    den = left - 2.0 * mid + right
    if den >= 0 or not np.isfinite(den):
        return 0.0
    return float(np.clip(0.5 * (left - right) / den, -0.5, 0.5))


def patch(gray: np.ndarray, center: np.ndarray, size: int) -> np.ndarray:
    """A ``size`` x ``size`` sub-pixel patch centred on ``center`` (x, y)."""
    return cv2.getRectSubPix(gray, (size, size), (float(center[0]), float(center[1])))


def match_template(
    gray: np.ndarray, template: np.ndarray, center: np.ndarray, search_px: int
) -> tuple[np.ndarray, float]:
    """Best sub-pixel position (x, y) of ``template`` near ``center`` and its correlation.

    Returns NaNs and -1 when the window leaves the image.
    """
    t = template.shape[0]
    half = search_px / 2.0
    window_size = int(search_px)
    h, w = gray.shape
    c = np.asarray(center, float)
    if not np.all(np.isfinite(c)) or not (half <= c[0] < w - half and half <= c[1] < h - half):
        return np.full(2, np.nan), -1.0
    window = patch(gray, c, window_size)
    score = cv2.matchTemplate(window, template, cv2.TM_CCOEFF_NORMED)
    _, best, _, (bx, by) = cv2.minMaxLoc(score)
    dx = dy = 0.0
    if 0 < bx < score.shape[1] - 1:
        dx = _parabola(score[by, bx - 1], score[by, bx], score[by, bx + 1])
    if 0 < by < score.shape[0] - 1:
        dy = _parabola(score[by - 1, bx], score[by, bx], score[by + 1, bx])
    # window pixel (i) sits at c - (window_size - 1) / 2 + i; a template's centre at (t - 1) / 2
    origin = c - (window_size - 1) / 2.0
    pos = origin + np.array([bx + dx, by + dy]) + (t - 1) / 2.0
    return pos, float(best)


def refine_mark(gray: np.ndarray, point: np.ndarray, radius: int = 6, steps: int = 4) -> np.ndarray:
    """Centre of the bright mark near ``point``: the centroid of the brightness above the
    window's median, re-centred a few times (a disc or a ring: both symmetric about it).

    A click is off by a pixel or so; the templates and the 3D marks inherit that offset, and
    an offset that is not the same in both root views tilts the marks' axis in 3D. The click
    stays as it is where the centroid does not settle within ``radius`` of it.
    """
    point = np.asarray(point, float)
    p = point.copy()
    size = 2 * radius + 1
    ys, xs = np.mgrid[0:size, 0:size]
    shift = np.zeros(2)
    for _ in range(steps):
        win = patch(gray, p, size)
        w = np.clip(win - np.median(win), 0.0, None)
        total = float(w.sum())
        if total <= 0:
            return point
        shift = np.array([(w * xs).sum() / total, (w * ys).sum() / total]) - radius
        p = p + shift
    if np.hypot(*shift) > 0.25 or np.linalg.norm(p - point) > radius:
        return point
    return p


def similarity(a0: complex, b0: complex, a1: complex, b1: complex) -> tuple[complex, complex]:
    """α, β of the similarity z → α z + β taking (a0, b0) to (a1, b1)."""
    alpha = (b1 - a1) / (b0 - a0)
    return alpha, a1 - alpha * a0


def to_complex(points: np.ndarray) -> np.ndarray:
    return points[..., 0] + 1j * points[..., 1]


def from_complex(z: np.ndarray) -> np.ndarray:
    return np.stack([z.real, z.imag], axis=-1)


@dataclass(frozen=True)
class MarkTrackerState:
    """What a :class:`MarkTracker` carries from frame to frame.

    Attributes:
        marks: (n_ref, 2) px, the last positions.
        first: (n_ref, t, t) float32, the first frame's templates.
        templates: (n_ref, t, t) float32, the refreshed templates.
        taken_at: (n_ref, 2) px, where each refreshed template was taken.
        velocity: (n_ref, 2) px per frame.
        correlation: (n_ref,), the last match scores.
    """

    marks: np.ndarray
    first: np.ndarray
    templates: np.ndarray
    taken_at: np.ndarray
    velocity: np.ndarray
    correlation: np.ndarray


@dataclass
class MarkTracker:
    """The reference marks of one root camera.

    Args:
        image: the first frame of this camera.
        marks: (n_ref, 2) px positions of the marks in it.
        template_px, search_px: template and search-window sides.
        min_correlation: a weaker match loses the mark for that frame (it stays put).
        refresh_correlation, refresh_shift_px, refresh_blend: the template refresh policy
            (see :meth:`track`).
        refine_px: the clicked marks are moved to the bright blob's centre within this radius
            (0 = take the clicks as they are).
    """

    image: np.ndarray
    marks: np.ndarray
    template_px: int = 8
    search_px: int = 24
    min_correlation: float = 0.5
    refresh_correlation: float = 0.9
    refresh_shift_px: float = 2.0
    refresh_blend: float = 0.5
    refine_px: int = 6
    first: list = field(init=False)

    def __post_init__(self):
        gray = _gray32(self.image)
        self.marks = np.array(self.marks, float)
        if self.refine_px > 0:
            self.marks = np.stack([refine_mark(gray, m, self.refine_px) for m in self.marks])
        self.first = [patch(gray, m, self.template_px) for m in self.marks]
        self.templates = [t.copy() for t in self.first]
        self.taken_at = self.marks.copy()
        self.velocity = np.zeros_like(self.marks)
        self.correlation = np.ones(len(self.marks))

    def state(self) -> MarkTrackerState:
        """The state after the last :meth:`track` (copies)."""
        return MarkTrackerState(
            self.marks.copy(),
            np.stack(self.first).astype(np.float32),
            np.stack(self.templates).astype(np.float32),
            self.taken_at.copy(),
            self.velocity.copy(),
            self.correlation.copy(),
        )

    @classmethod
    def from_state(cls, state: MarkTrackerState, **settings) -> MarkTracker:
        """A tracker that continues from ``state``; ``settings`` as for the constructor
        (without ``image`` and ``marks``, which the state replaces)."""
        tracker = cls.__new__(cls)
        for f in fields(cls):
            if f.init and f.name not in ("image", "marks"):
                setattr(tracker, f.name, settings.pop(f.name, f.default))
        if settings:
            raise TypeError(f"MarkTracker.from_state: unknown settings {sorted(settings)}")
        tracker.image = None
        tracker.marks = np.array(state.marks, float)
        tracker.first = [np.array(t, np.float32) for t in state.first]
        tracker.templates = [np.array(t, np.float32) for t in state.templates]
        tracker.taken_at = np.array(state.taken_at, float)
        tracker.velocity = np.array(state.velocity, float)
        tracker.correlation = np.array(state.correlation, float)
        return tracker

    def track(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """New mark positions (n_ref, 2) and whether each was found.

        The first frame's template is tried first: while it still matches well
        (``refresh_correlation``) its position is taken as is, so no drift can build up.
        Only when it no longer does (the mark turned or changed scale) the refreshed template
        is used, and refreshed again, blended with the first, once it has moved on.
        """
        gray = _gray32(image)
        new = self.marks.copy()
        found = np.zeros(len(self.marks), bool)
        for k, m in enumerate(self.marks):
            guess = m + self.velocity[k]
            pos, corr = match_template(gray, self.first[k], guess, self.search_px)
            if corr < self.refresh_correlation:
                pos2, corr2 = match_template(gray, self.templates[k], guess, self.search_px)
                if corr2 > corr:
                    pos, corr = pos2, corr2
                    moved = np.linalg.norm(pos - self.taken_at[k])
                    if corr >= self.min_correlation and moved >= self.refresh_shift_px:
                        current = patch(gray, pos, self.template_px)
                        b = self.refresh_blend
                        blended = b * self.first[k] + (1.0 - b) * current
                        self.templates[k] = blended.astype(np.float32)
                        self.taken_at[k] = pos
            self.correlation[k] = corr
            if corr < self.min_correlation or not np.all(np.isfinite(pos)):
                continue
            found[k] = True
            new[k] = pos
        self.velocity = np.where(found[:, None], new - self.marks, 0.0)
        self.marks = new
        return new.copy(), found


def carry_points(old_marks: np.ndarray, new_marks: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Move 2D points with the similarity that takes the two old marks onto the new ones."""
    a0, b0 = to_complex(old_marks[:2])
    a1, b1 = to_complex(new_marks[:2])
    if abs(b0 - a0) < 1e-9:
        return points.copy()
    alpha, beta = similarity(a0, b0, a1, b1)
    return from_complex(alpha * to_complex(points) + beta)


__all__ = [
    "MarkTracker",
    "MarkTrackerState",
    "carry_points",
    "match_template",
    "patch",
    "refine_mark",
    "similarity",
]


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
