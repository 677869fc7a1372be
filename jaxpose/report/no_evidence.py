"""The plots' side of a run's evidence: no gait from leg-frames the priors alone placed.

A pose held still by the priors (no detection, no image feature) looks like a leg standing:
its tip is low and does not move. The gait figures and ``gait.json`` therefore leave such
leg-frames out (their tips as unknown) and draw them as hatched grey "no evidence" spans
(:mod:`jaxpose.record.evidence` says which they are).
"""

from __future__ import annotations

import numpy as np

from jaxpose.record import evidence as ev
from jaxpose.record.poses import Poses

HATCH, COLOUR = "////", "#bbbbbb"
LABEL = "no evidence (placed by the priors alone)"


def prior_only_mask(poses: Poses) -> np.ndarray | None:
    """``(frames, legs)`` True where the priors alone placed a leg; None: not kept (an older
    run)."""
    if poses.evidence is None or poses.evidence.shape != poses.joints.shape[:2]:
        return None
    return ev.prior_only(poses.evidence)


def without_prior_only(joints: np.ndarray, prior: np.ndarray | None) -> np.ndarray:
    """The joints with the prior-only leg-frames unknown (NaN), for the gait."""
    if prior is None or not prior.any():
        return joints
    return np.where(prior[:, :, None, None], np.nan, joints)


def draw_spans(ax, prior: np.ndarray, tt: np.ndarray, dt: float, y: float) -> bool:
    """Hatched grey bars over one row's prior-only frames ``prior`` ``(frames,)`` at times
    ``tt``; whether any was drawn."""
    x = np.asarray(prior, np.int8)
    starts = np.flatnonzero(np.diff(np.concatenate([[0], x])) == 1)
    stops = np.flatnonzero(np.diff(np.concatenate([x, [0]])) == -1) + 1
    spans = [(tt[a] - dt / 2, (b - a) * dt) for a, b in zip(starts, stops, strict=True)]
    if spans:
        ax.broken_barh(
            spans, (y - 0.35, 0.7), facecolor="none", edgecolor=COLOUR, hatch=HATCH, linewidth=0
        )
    return bool(spans)


def gait_json_evidence(gait_out: dict, prior: np.ndarray | None, legs) -> dict:
    """``gait.json`` with each leg's frames without evidence; a leg with none at all has no
    step figures (its entries None)."""
    if prior is None:
        return gait_out
    counts = {leg: int(prior[:, i].sum()) for i, leg in enumerate(legs)}
    gait_out["frames_without_evidence"] = counts
    for i, leg in enumerate(legs):
        entry = gait_out.get("legs", {}).get(leg)
        if isinstance(entry, dict) and prior[:, i].all():
            for key in entry:
                entry[key] = None
    return gait_out
