"""What the fitter sees of one frame: `FrameData`, and its per-leg slice `LegContext`.

Built by the tracking loop from the image front end's `FrameObservations` (see
docs/ARCHITECTURE.md "Contracts"). Every array has a static shape, so one compiled fit serves
every frame: unseen keypoints are NaN (or carry confidence 0), unusable views weight 0.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from jaxpose.fit.model import AnimalModel
from jaxpose.geometry.camera import Camera
from jaxpose.geometry.rotation import kabsch


class FrameData(eqx.Module):
    """Observations of one frame, ready for the fit (all arrays, static shapes).

    Attributes:
        skeleton_dt: ``(cams, H, W)`` distance (px) to the nearest skeleton pixel of the animal.
        silhouette_dt: ``(cams, H, W)`` distance (px) to the silhouette, 0 inside it.
        view_weight: ``(cams,)`` weight of each view's image terms; 0 drops a view.
        tips: ``(legs, 3)`` mm, the tip targets (matched or predicted).
        tip_weight: ``(legs,)`` weight of each tip anchor (e.g. 1 found, 0.2 predicted, 0 none).
        roots: ``(legs, 3)`` mm, the leg roots (carried by the body's reference points).
        keypoints_2d: ``(cams, legs, J, 2)`` px detections; NaN = none.
        keypoint_conf: ``(cams, legs, J)`` confidences in [0, 1]; 0 = none.
        prev_joints: ``(legs, J, 3)`` mm, the previous frame's pose (FABRIK's start and the
            smoothness prior). Must be finite.
        skeleton_nearest: optional ``(cams, H, W, 2)`` (x, y) of the nearest skeleton pixel of
            every pixel (for the paper's snapping); without it the snap follows the gradient of
            ``skeleton_dt``.
        prev_cov: optional ``(legs, J, 3, 3)`` mm², the covariance of ``prev_joints`` (the
            previous frame's ``joints_cov``). With it, the per-leg joint solve's covariance also
            inherits the previous pose's, through the terms that read it (the smoothness
            prior, and a predicted tip, which moves with the previous tip): a leg the images
            no longer hold grows its uncertainty frame by frame instead of keeping the last.
        tip_predicted: optional ``(legs,)`` 1 where the tip target was predicted from the
            previous frames, not found (read with ``prev_cov``).
    """

    skeleton_dt: Float[Array, "cams H W"]
    silhouette_dt: Float[Array, "cams H W"]
    view_weight: Float[Array, " cams"]
    tips: Float[Array, "legs 3"]
    tip_weight: Float[Array, " legs"]
    roots: Float[Array, "legs 3"]
    keypoints_2d: Float[Array, "cams legs J 2"]
    keypoint_conf: Float[Array, "cams legs J"]
    prev_joints: Float[Array, "legs J 3"]
    skeleton_nearest: Int[Array, "cams H W 2"] | None = None
    prev_cov: Float[Array, "legs J 3 3"] | None = None
    tip_predicted: Float[Array, " legs"] | None = None

    @property
    def n_legs(self) -> int:
        return self.prev_joints.shape[-3]

    @property
    def n_joints(self) -> int:
        return self.prev_joints.shape[-2]


def make_frame_data(
    prev_joints,
    *,
    skeleton_dt,
    silhouette_dt=None,
    view_weight=None,
    tips=None,
    tip_weight=None,
    roots=None,
    keypoints_2d=None,
    keypoint_conf=None,
    skeleton_nearest=None,
    prev_cov=None,
    tip_predicted=None,
) -> FrameData:
    """Build a FrameData (on the default device) from array-likes, filling what is not given.

    Defaults: no silhouette information (zeros), every view weight 1, tips and roots taken
    from ``prev_joints`` with tip weight 0 when ``tips`` is not given (1 otherwise), no keypoints.
    NaN tips get weight 0 and are replaced by the previous tip, NaN roots by the previous
    root, NaN keypoints get confidence 0, so nothing non-finite reaches the solver.
    """
    prev = np.asarray(prev_joints, dtype=float)
    n_legs, n_joints = prev.shape[0], prev.shape[1]
    skel = np.asarray(skeleton_dt)
    n_cams = skel.shape[0]
    sil = np.zeros_like(skel) if silhouette_dt is None else np.asarray(silhouette_dt)
    vw = np.ones(n_cams) if view_weight is None else np.asarray(view_weight, dtype=float)
    if tips is None:
        tips_a, tw = prev[:, -1], np.zeros(n_legs)
    else:
        tips_a = np.asarray(tips, dtype=float)
        tw = np.ones(n_legs) if tip_weight is None else np.asarray(tip_weight, dtype=float)
    tip_ok = np.all(np.isfinite(tips_a), axis=-1)
    tw = np.where(tip_ok, tw, 0.0)
    tips_a = np.where(tip_ok[:, None], tips_a, prev[:, -1])
    roots_a = prev[:, 0] if roots is None else np.asarray(roots, dtype=float)
    # an unknown root keeps the previous pose's (a NaN one would spoil the body axis, shared
    # by every leg)
    roots_a = np.where(np.all(np.isfinite(roots_a), axis=-1, keepdims=True), roots_a, prev[:, 0])
    if keypoints_2d is None:
        kp = np.full((n_cams, n_legs, n_joints, 2), np.nan)
        conf = np.zeros((n_cams, n_legs, n_joints))
    else:
        kp = np.asarray(keypoints_2d, dtype=float)
        conf = np.ones(kp.shape[:-1]) if keypoint_conf is None else np.asarray(keypoint_conf, float)
        conf = np.where(np.all(np.isfinite(kp), axis=-1), conf, 0.0)
    nearest = None if skeleton_nearest is None else np.asarray(skeleton_nearest)
    pcov = pred = None
    if prev_cov is not None:
        pcov = np.asarray(prev_cov, dtype=float)
        pcov = np.where(np.isfinite(pcov), pcov, 0.0)  # unknown: nothing inherited
        pred = np.zeros(n_legs) if tip_predicted is None else np.asarray(tip_predicted, float)
    # one transfer of the whole pytree: later fits do not copy the images again
    return jax.device_put(
        FrameData(skel, sil, vw, tips_a, tw, roots_a, kp, conf, prev, nearest, pcov, pred)
    )


def from_observations(
    obs,
    prev_joints,
    keypoints_2d=None,
    keypoint_conf=None,
    *,
    predicted_tip_weight: float = 0.2,
    prev_cov=None,
) -> FrameData:
    """FrameData from the front end's ``FrameObservations`` (duck-typed: reads its fields).

    Args:
        obs: has ``skeleton_dt, silhouette_dt, view_ok, tips, tip_found, roots`` and optionally
            ``skeleton_nearest``.
        prev_joints: ``(legs, J, 3)`` the previous frame's fitted pose.
        keypoints_2d, keypoint_conf: this frame's 2D detections, if any.
        predicted_tip_weight: tip anchor weight of a tip that was predicted, not found.
        prev_cov: the covariance of ``prev_joints`` (see :class:`FrameData`), or None.
    """
    tip_found = np.asarray(obs.tip_found, dtype=bool)
    return make_frame_data(
        prev_joints,
        skeleton_dt=obs.skeleton_dt,
        silhouette_dt=obs.silhouette_dt,
        view_weight=np.asarray(obs.view_ok, dtype=float),
        tips=obs.tips,
        tip_weight=np.where(tip_found, 1.0, predicted_tip_weight),
        roots=obs.roots,
        keypoints_2d=keypoints_2d,
        keypoint_conf=keypoint_conf,
        skeleton_nearest=getattr(obs, "skeleton_nearest", None),
        prev_cov=prev_cov,
        tip_predicted=(~tip_found).astype(float),
    )


class LegContext(eqx.Module):
    """Everything one leg's loss terms read: the frame's images plus this leg's slice.

    The image fields and the rig are shared by all legs; the rest has no leg axis
    (``vmap`` over legs slices them).
    """

    rig: Camera
    skeleton_dt: Float[Array, "cams H W"]
    silhouette_dt: Float[Array, "cams H W"]
    view_weight: Float[Array, " cams"]
    root: Float[Array, " 3"]
    tip: Float[Array, " 3"]
    tip_weight: Float[Array, ""]
    prev_joints: Float[Array, "J 3"]
    keypoints_2d: Float[Array, "cams J 2"]
    keypoint_conf: Float[Array, "cams J"]
    lengths: Float[Array, " links"]
    body_up: Float[Array, " 3"]
    rest_coxa_up: Float[Array, ""]
    length_scale: Float[Array, ""]
    """The animal's mean link length (mm): 3D residuals are divided by it, so that the term
    weights are fractions of a link whatever the scene's scale."""


def body_up_axis(rest_joints: Float[Array, "legs J 3"]) -> Float[Array, " 3"]:
    """The body's up axis in the rest pose: the normal of the plane that best fits the tips
    (feet on the ground), on the side of the roots. World z with fewer than three legs."""
    roots, tips = rest_joints[:, 0], rest_joints[:, -1]
    if tips.shape[0] < 3:
        return jnp.array([0.0, 0.0, 1.0])
    _, _, vt = jnp.linalg.svd(tips - jnp.mean(tips, axis=0), full_matrices=False)
    normal = vt[-1]
    return jnp.where(jnp.dot(normal, jnp.mean(roots - tips, axis=0)) < 0, -normal, normal)


def leg_contexts(data: FrameData, rig: Camera, model: AnimalModel) -> LegContext:
    """All legs' contexts as one LegContext with a leading leg axis on the per-leg fields.

    From the model: the link lengths, and from its rest pose the body's up axis this frame
    (the rest axis turned as the roots turned since the rest pose) and each coxa's rest angle
    to it. Use :func:`leg_axes` as the matching ``in_axes`` of ``jax.vmap``.
    """
    rest = model.rest_joints
    lengths = model.lengths
    up0 = body_up_axis(rest)
    coxa = rest[:, 1] - rest[:, 0]
    rest_up = coxa @ up0 / jnp.linalg.norm(coxa, axis=-1)
    up = kabsch(rest[:, 0], data.roots) @ up0 if model.n_legs >= 3 else up0
    return LegContext(
        rig,
        data.skeleton_dt,
        data.silhouette_dt,
        data.view_weight,
        data.roots,
        data.tips,
        data.tip_weight,
        data.prev_joints,
        jnp.moveaxis(data.keypoints_2d, 1, 0),
        jnp.moveaxis(data.keypoint_conf, 1, 0),
        lengths,
        up,
        rest_up,
        jnp.mean(lengths),
    )


def leg_axes() -> LegContext:
    """``in_axes`` for vmapping a LegContext from :func:`leg_contexts` over legs."""
    return LegContext(None, None, None, None, 0, 0, 0, 0, 0, 0, 0, None, 0, None)


def select_leg(ctx: LegContext, leg: int) -> LegContext:
    """One leg's LegContext out of the all-legs one from :func:`leg_contexts`."""
    return LegContext(
        ctx.rig,
        ctx.skeleton_dt,
        ctx.silhouette_dt,
        ctx.view_weight,
        ctx.root[leg],
        ctx.tip[leg],
        ctx.tip_weight[leg],
        ctx.prev_joints[leg],
        ctx.keypoints_2d[leg],
        ctx.keypoint_conf[leg],
        ctx.lengths[leg],
        ctx.body_up,
        ctx.rest_coxa_up[leg],
        ctx.length_scale,
    )
