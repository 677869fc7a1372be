"""The board as referee: a truth-free score of a calibrated rig, in mm.

Reprojection RMS says how well a rig explains its own corners, not whether its 3D is right (a
wrong lens model can trade one error for another and keep the RMS low). The printed board is
a ruler: every instant seen by two cameras or more is triangulated with the rig, the known
board is fitted to it rigidly (no scale), and what is left over, in mm, is the rig's error
as a real recording sees it. Adjacent corners must also lie ``square_mm`` apart.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from jaxpose.geometry.align import umeyama
from jaxpose.geometry.camera import Camera
from jaxpose.geometry.triangulate import triangulate

_triangulate = jax.jit(triangulate)


@dataclass(frozen=True)
class InstantScore:
    """One board instant: its RMS (mm) after the rigid fit and the cameras that saw it."""

    instant: str
    rms_mm: float
    max_mm: float
    cameras: tuple[str, ...]


@dataclass(frozen=True)
class BoardScore:
    """The board fitted to every triangulated instant.

    Attributes:
        rms_mm, median_mm, p95_mm, max_mm: distances of the triangulated corners from the
            rigidly fitted board, over all corners of all instants.
        square_error_mm: RMS of (distance of adjacent triangulated corners - ``square_mm``).
        square_bias_mm: their mean (a rig that is too large or too small reads > 0 or < 0).
        instants: instants scored (seen by ≥ 2 cameras with ≥ 4 corners in common).
        corners: corners scored.
        per_instant: each scored instant, worst first.
        residuals_mm: ``(instants, n_corners)`` distance of each corner from the fitted board,
            NaN where not triangulated (instants in the order of the input).
    """

    rms_mm: float
    median_mm: float
    p95_mm: float
    max_mm: float
    square_error_mm: float
    square_bias_mm: float
    instants: int
    corners: int
    per_instant: tuple[InstantScore, ...]
    residuals_mm: np.ndarray

    def worst(self, n: int = 3) -> list[str]:
        """The ``n`` worst instants as ``"instant: rms mm (cameras)"``."""
        return [
            f"{s.instant}: {s.rms_mm:.3f} mm ({', '.join(s.cameras)})" for s in self.per_instant[:n]
        ]

    def summary(self) -> dict:
        """The scalars and the worst instants, for calibration.toml and the report."""
        return {
            "board_rms_mm": self.rms_mm,
            "board_median_mm": self.median_mm,
            "board_p95_mm": self.p95_mm,
            "board_max_mm": self.max_mm,
            "board_square_error_mm": self.square_error_mm,
            "board_square_bias_mm": self.square_bias_mm,
            "board_instants_scored": self.instants,
            "board_worst_instants": self.worst(),
        }


def adjacent_pairs(board_points: np.ndarray, square_mm: float) -> np.ndarray:
    """``(pairs, 2)`` indices of corners one square apart on the board."""
    d = np.linalg.norm(board_points[:, None] - board_points[None], axis=-1)
    i, j = np.nonzero(np.triu(np.abs(d - square_mm) < 1e-6 * square_mm, 1))
    return np.stack([i, j], axis=1)


def board_score(
    rig: Camera,
    corners: np.ndarray,
    board_points: np.ndarray,
    square_mm: float,
    instants: tuple[str, ...] | None = None,
    min_corners: int = 4,
) -> BoardScore:
    """Score a rig by the board: triangulate each instant, fit the board rigidly, measure.

    Args:
        rig: the cameras (leading camera axis).
        corners: ``(cams, instants, n_corners, 2)`` distorted pixels, NaN where unseen; the
            corners of one instant labelled alike in every camera (orientation-corrected).
        board_points: ``(n_corners, 3)`` mm.
        square_mm: the board's square side.
        instants: names of the instants (for the worst-instant list).
        min_corners: fewest triangulated corners for an instant to be scored.
    """
    corners = np.asarray(corners, dtype=float)
    n_cams, n_inst, n_corners, _ = corners.shape
    names = instants or tuple(str(i) for i in range(n_inst))
    cams = rig.names or tuple(f"cam{c}" for c in range(n_cams))
    points = np.asarray(_triangulate(rig, jnp.asarray(corners)))  # (instants, corners, 3)
    residuals = np.full((n_inst, n_corners), np.nan)
    pairs = adjacent_pairs(board_points, square_mm)
    square_errors = []
    per_instant = []
    for b in range(n_inst):
        ok = np.all(np.isfinite(points[b]), axis=1)
        if ok.sum() < max(min_corners, 3):
            continue
        fit = umeyama(board_points[ok], points[b][ok], with_scale=False)
        placed = board_points[ok] @ fit.rotation.T + fit.translation
        residuals[b, ok] = np.linalg.norm(points[b][ok] - placed, axis=1)
        both = ok[pairs[:, 0]] & ok[pairs[:, 1]]
        p = pairs[both]
        square_errors.append(np.linalg.norm(points[b][p[:, 0]] - points[b][p[:, 1]], axis=1))
        seen = np.any(np.all(np.isfinite(corners[:, b]), axis=-1), axis=-1)
        r = residuals[b, ok]
        per_instant.append(
            InstantScore(
                names[b],
                float(np.sqrt(np.mean(r**2))),
                float(r.max()),
                tuple(cams[c] for c in np.nonzero(seen)[0]),
            )
        )
    all_r = residuals[np.isfinite(residuals)]
    sq = np.concatenate(square_errors) - square_mm if square_errors else np.zeros(0)
    nan = float("nan")
    return BoardScore(
        rms_mm=float(np.sqrt(np.mean(all_r**2))) if all_r.size else nan,
        median_mm=float(np.median(all_r)) if all_r.size else nan,
        p95_mm=float(np.percentile(all_r, 95)) if all_r.size else nan,
        max_mm=float(all_r.max()) if all_r.size else nan,
        square_error_mm=float(np.sqrt(np.mean(sq**2))) if sq.size else nan,
        square_bias_mm=float(np.mean(sq)) if sq.size else nan,
        instants=len(per_instant),
        corners=int(all_r.size),
        per_instant=tuple(sorted(per_instant, key=lambda s: -s.rms_mm)),
        residuals_mm=residuals,
    )
