"""Body points: detected body parts on no leg (head, abdomen marks, antenna bases) that move
rigidly with the body.

Each body point is triangulated robustly in every frame from its detections. Its place on the
body is measured over the whole recording: in each frame the body's rigid transform from the
rest pose is the one that takes the model's rest roots onto that frame's roots, and the body
point's rest position is the median over frames of its triangulation taken back through that
transform. Every frame's body pose is then the rigid transform that best takes the rest roots
and rest body points onto the frame's fitted roots and the body points triangulated in it (a
body point that frame's detections put farther than :data:`GATE_LINKS` mean link lengths from
where the roots alone carry it is left out of that frame's transform); each body point is
reported where that transform carries it, so it moves rigidly with the body, also in frames
where it is not seen.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from jaxpose.errors import JaxposeError
from jaxpose.geometry.align import umeyama
from jaxpose.geometry.triangulate import triangulate_robust_many

GATE_LINKS = 0.5
"""A frame's body-point triangulation farther than this many mean link lengths from its
rigidly carried place is taken for a wrong detection and left out of that frame's pose."""


@dataclass(frozen=True)
class BodyObservations:
    """The body points' triangulations: ``names`` (B,), ``points`` ``(frames, B, 3)`` (NaN
    where no two views agree), ``errors`` ``(frames, B)`` mean reprojection error (px)."""

    names: tuple[str, ...]
    points: np.ndarray
    errors: np.ndarray


def triangulate_body(
    points_2d, confidence, rig, names, *, threshold_px: float, min_frames: int = 3, file=None
) -> BodyObservations:
    """Triangulate every body point in every frame (view subsets, reprojection gating).

    Args:
        points_2d: ``(frames, cams, B, 2)`` px, NaN = not detected.
        confidence: ``(frames, cams, B)``, 0 = not detected.
        rig: the calibrated cameras.
        names: the body points' names (``[keypoints] body``).
        threshold_px: reprojection error above which a view disagrees.
        min_frames: a body point triangulated in fewer frames is an error.
        file: what to name in messages (the keypoints folder).
    """
    pts = np.asarray(points_2d, float)
    n_frames, n_cams, n_body, _ = pts.shape
    uv = np.moveaxis(pts, 1, 0).reshape(n_cams, -1, 2)
    w = np.moveaxis(np.asarray(confidence, float), 1, 0).reshape(n_cams, -1)
    tri = triangulate_robust_many(rig, uv, w, threshold_px=threshold_px)
    points = np.asarray(tri.points).reshape(n_frames, n_body, 3)
    counts = np.sum(np.all(np.isfinite(points), axis=-1), axis=0)
    for b in np.flatnonzero(counts < min_frames):
        raise JaxposeError(
            f"body point '{names[b]}' is triangulated in only {counts[b]} of {n_frames} "
            f"frames (two views that agree within {threshold_px:g} px are needed): its place "
            "on the body cannot be measured.",
            file=file,
            key="keypoints.body",
            fix="Check that those body parts are detected in at least two cameras, lower "
            "min_likelihood, or leave them out of [keypoints] body.",
        )
    return BodyObservations(tuple(names), points, np.asarray(tri.error).reshape(n_frames, n_body))


def _rigid(source, target):
    """The rigid transform taking ``source`` rows onto ``target`` rows (NaN rows ignored), or
    None with fewer than 3 finite pairs."""
    ok = np.all(np.isfinite(source), axis=1) & np.all(np.isfinite(target), axis=1)
    if ok.sum() < 3:
        return None
    return umeyama(source[ok], target[ok], with_scale=False)


def rest_body_points(obs: BodyObservations, rest_roots, roots) -> np.ndarray:
    """Each body point's place in the rest pose ``(B, 3)``: the median over frames of its
    triangulation taken back through the frame's transform (rest roots → ``roots``
    ``(frames, legs, 3)``); NaN for a point seen in no frame with a body pose."""
    rest_roots = np.asarray(rest_roots, float)
    back = np.full(obs.points.shape, np.nan)
    for t in range(obs.points.shape[0]):
        tf = _rigid(rest_roots, np.asarray(roots[t], float))
        if tf is not None:
            back[t] = (obs.points[t] - tf.translation) @ tf.rotation
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN column stays NaN
        return np.nanmedian(back, axis=0)


def carry_body_points(
    obs: BodyObservations, rest_body, rest_roots, roots, link_length: float
) -> tuple[np.ndarray, np.ndarray]:
    """Every frame's body points ``(frames, B, 3)`` and which frames' observations were used
    ``(frames, B)`` bool: the rigid transform from the rest roots and ``rest_body`` onto the
    frame's ``roots`` and its triangulated body points (gated, see the module); NaN in frames
    without 3 finite roots and points."""
    rest_roots = np.asarray(rest_roots, float)
    rest_body = np.asarray(rest_body, float)
    n_frames, n_body = obs.points.shape[:2]
    out = np.full((n_frames, n_body, 3), np.nan)
    used = np.zeros((n_frames, n_body), bool)
    source = np.concatenate([rest_roots, rest_body])
    for t in range(n_frames):
        frame_roots = np.asarray(roots[t], float)
        seen = obs.points[t]
        first = _rigid(rest_roots, frame_roots) or _rigid(
            source, np.concatenate([frame_roots, seen])
        )
        if first is None:
            continue
        near = np.linalg.norm(first.apply(rest_body) - seen, axis=-1) <= GATE_LINKS * link_length
        kept = np.where(near[:, None], seen, np.nan)
        tf = _rigid(source, np.concatenate([frame_roots, kept]))
        if tf is not None:
            out[t] = tf.apply(rest_body)
            used[t] = near
    return out, used
