"""What held each leg-frame: the observations, or the priors alone.

A fit always returns a pose: where no detection or image feature holds a leg, the previous
pose, the link lengths and the smoothness prior place it, and it looks as solved as any other.
This module says, per frame and leg, from the data the fit had, whether observations held it
(:data:`OBSERVED`) or why not (a code of :data:`REASONS`); the run counts the others as
unsolved (report.json's ``evidence``, the loud failure rule) and ``plot`` draws no gait on them.

The rule, for a session of 2D keypoints: a leg-frame is observed where its tip and at least
one of its middle joints were each detected (above ``min_likelihood``) in ``MIN_VIEWS`` (2)
views or more. Two views are the fewest that place a point in 3D (one view gives a ray; the
depth along it comes from the priors); the tip fixes the leg's reach and a middle joint its
bend, while the root is shared with the body and says nothing of the leg's pose. For the
image front end: observed where the tip was found (matched across views), or where one of
the leg's joints beyond the root lies on the animal's skeleton (within ``SUPPORT_PX``) in 2
usable views or more. Both sources: observed where either says so.
"""

from __future__ import annotations

import numpy as np

MIN_VIEWS = 2
"""Views a joint needs to count as observed (a point in 3D needs two rays)."""
SUPPORT_PX = 3.0
"""A fitted joint within this distance (px) of a view's skeleton is supported by that view."""

NOT_ASSESSED = -2  # a chunk written before evidence was kept, or a path that keeps none
NOT_TRACKED = -1
OBSERVED = 0
NO_DETECTION = 1
FEW_VIEWS = 2
NO_IMAGE_SUPPORT = 3
REASONS = {
    NO_DETECTION: "no confident detection in any view",
    FEW_VIEWS: f"its tip or every middle joint detected in fewer than {MIN_VIEWS} views",
    NO_IMAGE_SUPPORT: f"tip not found and no joint on the skeleton in {MIN_VIEWS} views",
}
RULE = (
    f"a leg-frame is observed where its tip and a middle joint were each detected in "
    f"{MIN_VIEWS} views or more (keypoints), or its tip was found or a joint lies within "
    f"{SUPPORT_PX:g} px of the skeleton in {MIN_VIEWS} views (images); the others were placed "
    "by the priors alone (previous pose, link lengths, smoothness)"
)


def detection_views(confidence: np.ndarray) -> np.ndarray:
    """Per joint, the views with a usable detection: ``confidence`` ``(..., cams, legs, J)``
    (0 = none, as the keypoint reader leaves what is below ``min_likelihood``) ->
    ``(..., legs, J)``."""
    conf = np.nan_to_num(np.asarray(confidence, float), nan=0.0)
    return np.sum(conf > 0, axis=-3).astype(np.int64)


def keypoint_evidence(views: np.ndarray) -> np.ndarray:
    """Per leg-frame, :data:`OBSERVED` or the reason the detections did not hold it:
    ``views`` ``(..., legs, J)`` (:func:`detection_views`) -> ``(..., legs)`` int8."""
    views = np.asarray(views)
    tip = views[..., -1]
    middle = views[..., 1:-1] if views.shape[-1] > 2 else views[..., -1:]
    held = (tip >= MIN_VIEWS) & np.any(middle >= MIN_VIEWS, axis=-1)
    none = np.all(views == 0, axis=-1)
    code = np.where(held, OBSERVED, np.where(none, NO_DETECTION, FEW_VIEWS))
    return code.astype(np.int8)


def image_evidence(tip_found: np.ndarray, support_views: np.ndarray) -> np.ndarray:
    """Per leg of one frame of the image front end: ``tip_found`` ``(legs,)``,
    ``support_views`` ``(legs, J)`` (the usable views whose skeleton lies within
    :data:`SUPPORT_PX` of each fitted joint) -> ``(legs,)`` int8."""
    beyond_root = np.asarray(support_views)[..., 1:]
    held = np.asarray(tip_found, bool) | np.any(beyond_root >= MIN_VIEWS, axis=-1)
    return np.where(held, OBSERVED, NO_IMAGE_SUPPORT).astype(np.int8)


def either(first: np.ndarray | None, second: np.ndarray | None) -> np.ndarray | None:
    """Evidence of two sources of the same leg-frames: observed where either observed."""
    if first is None or second is None:
        return second if first is None else first
    first, second = np.asarray(first), np.asarray(second)
    # observed where either is; else the assessed source's reason
    out = np.where(first == OBSERVED, first, second)
    out = np.where((second == NOT_ASSESSED) & (first != NOT_ASSESSED), first, out)
    return out.astype(np.int8)


def prior_only(evidence: np.ndarray) -> np.ndarray:
    """Where the priors alone placed a leg (a reason code)."""
    return np.asarray(evidence) > OBSERVED


def spans(evidence: np.ndarray, frames: np.ndarray, legs) -> list[dict]:
    """The runs of prior-only leg-frames: ``{"leg", "frames": [first, end), "reason"}``, by leg
    then frame (``evidence`` ``(n, legs)`` of the consecutive ``frames``)."""
    out = []
    for i, leg in enumerate(legs):
        code = np.asarray(evidence)[:, i]
        k = 0
        while k < len(code):
            if code[k] <= OBSERVED:
                k += 1
                continue
            stop = k
            while stop < len(code) and code[stop] == code[k]:
                stop += 1
            first, end = int(frames[k]), int(frames[stop - 1]) + 1
            out.append({"leg": leg, "frames": [first, end], "reason": REASONS[int(code[k])]})
            k = stop
    return out


def evidence_report(evidence: np.ndarray, frames: np.ndarray, legs, max_spans: int = 100) -> dict:
    """report.json's ``evidence``: the rule, leg-frames observed and prior-only (per leg and
    per reason), and the prior-only spans (the first ``max_spans``)."""
    code = np.asarray(evidence)
    assessed = code >= OBSERVED
    prior = prior_only(code)
    runs = spans(code, frames, legs)
    by_reason = {REASONS[c]: int(np.sum(code == c)) for c in REASONS if np.any(code == c)}
    return {
        "rule": RULE,
        "leg_frames": int(assessed.sum()),
        "observed": int(np.sum(code == OBSERVED)),
        "prior_only": int(prior.sum()),
        "not_assessed": int(np.sum(code == NOT_ASSESSED)),
        "prior_only_by_leg": {leg: int(prior[:, i].sum()) for i, leg in enumerate(legs)},
        "prior_only_by_reason": by_reason,
        "spans": runs[:max_spans],
        "spans_left_out": max(0, len(runs) - max_spans),
    }


def frame_flags(evidence: np.ndarray, frames: np.ndarray, legs) -> dict[int, str]:
    """One flag per frame with prior-only legs, naming them and why."""
    out = {}
    code = np.asarray(evidence)
    for k in np.flatnonzero(np.any(prior_only(code), axis=1)):
        parts = []
        for c, why in REASONS.items():
            named = [legs[i] for i in np.flatnonzero(code[k] == c)]
            if named:
                who = "every leg" if len(named) == len(legs) else ",".join(named)
                parts.append(f"{who}: {why}")
        out[int(frames[k])] = "legs fitted from priors alone (" + "; ".join(parts) + ")"
    return out
