"""`FrameFitter`: the per-frame fit that the tracking loop calls, jitted once for all frames.

Per leg (vmapped over the legs): FABRIK from the previous pose to the tip target; from it the
paper's skeleton-snapping correction and least squares on the configured loss terms. Which of
these run is ``FitConfig.methods``; every method's joints come back, so runs can compare them.
"""

from __future__ import annotations

import itertools

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from jaxpose.fit.buckets import first_frames, frame_bucket, pad_frames
from jaxpose.fit.config import FitConfig
from jaxpose.fit.data import FrameData, LegContext, leg_axes, leg_contexts
from jaxpose.fit.fabrik import JointLimit, fabrik, hinge_normal
from jaxpose.fit.model import AnimalModel, anchor_covariance
from jaxpose.fit.paper import paper_correct
from jaxpose.fit.solve import SolveResult, least_squares
from jaxpose.fit.terms import WeightedSum, build_loss
from jaxpose.geometry.camera import Camera
from jaxpose.solvers.covariance import gauss_newton_covariance, inherited_covariance


class FitResult(eqx.Module):
    """The fit of one frame (or, from ``fit_batch``, of many: a leading frame axis).

    Attributes:
        joints: ``(legs, J, 3)`` mm, the last configured method's pose (the run's answer).
        by_method: method name → ``(legs, J, 3)`` pose, for every configured method.
        status: ``(legs,)`` int, 0 = solved (codes: ``jaxpose.fit.solve.STATUS_NAMES``); from
            the least-squares solve, or 0 when no ``joint`` method ran.
        steps: ``(legs,)`` solver steps (FABRIK iterations when no solve ran).
        cost: ``(legs,)`` final ½|r|² of the loss (evaluated also when no solve ran).
        fabrik_iterations: ``(legs,)`` iterations of the first FABRIK.
        joints_cov: ``(legs, J, 3, 3)`` mm², each joint's covariance from the joint solve's
            normal equations at its solution (Gauss–Newton, robust weights included, noise
            scale from the residuals: :func:`jaxpose.solvers.gauss_newton_covariance`); NaN
            when no ``joint`` method ran.
    """

    joints: Float[Array, "legs J 3"]
    by_method: dict[str, Float[Array, "legs J 3"]]
    status: Int[Array, " legs"]
    steps: Int[Array, " legs"]
    cost: Float[Array, " legs"]
    fabrik_iterations: Int[Array, " legs"]
    joints_cov: Float[Array, "legs J 3 3"]


def _joint_blocks(cov: Float[Array, "*b n n"], n_joints: int) -> Float[Array, "*b J 3 3"]:
    """The 3x3 diagonal blocks of a covariance over ``(J, 3)`` joints flattened row-major."""
    c = cov.reshape(*cov.shape[:-2], n_joints, 3, n_joints, 3)
    idx = jnp.arange(n_joints)
    return jnp.moveaxis(c[..., idx, :, idx, :], 0, -3)


def _anchor_covariance(model, loss, joints, ctx, roots) -> Float[Array, "legs n n"]:
    """Each leg's joint covariance inherited from its clicked root and link lengths (NaN
    clicks' covariance = nothing known: nothing added)."""
    inputs_cov = anchor_covariance(model, roots)
    inputs_cov = jnp.where(jnp.isfinite(inputs_cov), inputs_cov, 0.0)

    def one(j, c, sigma):
        def res(params, theta):
            c2 = eqx.tree_at(lambda x: (x.root, x.lengths), c, (theta[:3], theta[3:]))
            return loss(params, c2)

        theta = jnp.concatenate([c.root, c.lengths])
        return inherited_covariance(res, j, theta, sigma)

    return jax.vmap(one, in_axes=(0, leg_axes(), 0))(joints, ctx, inputs_cov)


def _blind(c: LegContext, predicted) -> LegContext:
    """A leg's context without its image evidence where its tip is predicted: the skeleton,
    silhouette and keypoint terms (all weighted by the views' weights) then hold nothing."""
    return eqx.tree_at(lambda x: x.view_weight, c, c.view_weight * (1.0 - predicted))


def _evidence_covariance(loss, joints, ctx, predicted) -> Float[Array, "legs n n"]:
    """Each leg's Gauss–Newton covariance; where its tip is predicted (``predicted`` 1), of
    its priors alone (the noise factor still that of all its residuals). A leg whose tip is
    not found may be hidden, and the skeleton its image terms lie on another part's: that is
    no evidence of where it is."""

    seen = jax.vmap(lambda j, c: gauss_newton_covariance(loss, j, c), in_axes=(0, leg_axes()))(
        joints, ctx
    )

    def doubted():
        def one(j, c, pred, sigma2):
            return gauss_newton_covariance(loss, j, _blind(c, pred), sigma2=sigma2).cov

        blind = jax.vmap(one, in_axes=(0, leg_axes(), 0, 0))(joints, ctx, predicted, seen.sigma2)
        return jnp.where(predicted[:, None, None] > 0, blind, seen.cov)

    # most frames find every tip: no second covariance then
    return jax.lax.cond(jnp.any(predicted > 0), doubted, lambda: seen.cov)


def _previous_covariance(loss, joints, ctx, prev_cov, predicted) -> Float[Array, "legs n n"]:
    """Each leg's joint covariance inherited from the previous pose's (``prev_cov`` ``(legs,
    J, 3, 3)``, its joints' blocks), through the terms that read the previous pose: the
    smoothness prior, and a predicted tip target (``predicted`` 1), which moves one to one
    with the previous tip. Where the images hold the leg the solution barely depends on the
    previous pose and little is added; where its tip is predicted, its image terms count for
    nothing (:func:`_evidence_covariance`), it follows the previous pose, and its covariance
    grows frame by frame like a random walk's."""
    n_joints = joints.shape[1]

    def one(j, c, blocks, pred):
        c = _blind(c, pred)
        # block diagonal: the blocks joints_cov keeps
        sigma = jax.scipy.linalg.block_diag(*(blocks[i] for i in range(n_joints)))

        def res(params, theta):
            prev = theta.reshape(n_joints, 3)
            tip = c.tip + pred * (prev[-1] - c.prev_joints[-1])
            c2 = eqx.tree_at(lambda x: (x.prev_joints, x.tip), c, (prev, tip))
            return loss(params, c2)

        return inherited_covariance(res, j, c.prev_joints.reshape(-1), sigma)

    return jax.vmap(one, in_axes=(0, leg_axes(), 0, 0))(joints, ctx, prev_cov, predicted)


def _limit(config: FitConfig, prev: Float[Array, "J 3"]) -> JointLimit:
    if config.joint_limit == "cone":
        return JointLimit("cone", jnp.deg2rad(config.max_bend_deg))
    if config.joint_limit == "plane":
        return JointLimit("plane", normal=hinge_normal(prev))
    return JointLimit()


def _solve(config: FitConfig, residuals, start, args) -> SolveResult:
    return least_squares(
        residuals,
        start,
        args,
        solver=config.solver,
        max_steps=config.max_steps,
        rtol=config.rtol,
        atol=config.atol,
        damping=config.damping,
    )


def fit_frame(
    model: AnimalModel, rig: Camera, loss: WeightedSum, data: FrameData, config: FitConfig
) -> FitResult:
    """Fit one frame (pure; :class:`FrameFitter` jits it). See :class:`FrameFitter`."""
    ctx = leg_contexts(data, rig, model)
    nearest = data.skeleton_nearest
    methods = config.per_frame_methods

    def per_leg(c: LegContext):
        prev = c.prev_joints
        # without a tip observation the tip keeps its place relative to the moving root
        target = jnp.where(c.tip_weight > 0, c.tip, prev[-1] + (c.root - prev[0]))
        limit = _limit(config, prev)
        fab = fabrik(
            prev,
            c.lengths,
            c.root,
            target,
            tol=config.fabrik_tol,
            max_iter=config.fabrik_max_iter,
            limit=limit,
        )
        out = {"fabrik": fab.joints}
        if "paper" in methods:
            out["paper"] = paper_correct(
                fab.joints,
                c,
                nearest,
                iterations=config.paper_iterations,
                max_snap_px=config.paper_max_snap_px,
                fabrik_tol=config.fabrik_tol,
                fabrik_max_iter=config.fabrik_max_iter,
                limit=limit,
            )
        # the joint solve starts from FABRIK: the correction's snapping, started far off
        # (a leg found again after an occlusion), can land on a neighbour's skeleton
        return out, fab.joints, fab.iterations

    poses, start, fab_it = jax.vmap(per_leg, in_axes=(leg_axes(),))(ctx)
    n_legs = start.shape[0]
    leg_cost = jax.vmap(lambda j, c: 0.5 * jnp.sum(loss(j, c) ** 2), in_axes=(0, leg_axes()))

    if "joint" in methods and config.mode == "per_leg":
        sol = jax.vmap(lambda j, c: _solve(config, loss, j, c), in_axes=(0, leg_axes()))(start, ctx)
        poses["joint"] = sol.params
        status, steps, cost = sol.status, sol.steps, sol.cost
        if data.prev_cov is None:
            cov = jax.vmap(
                lambda j, c: gauss_newton_covariance(loss, j, c).cov, in_axes=(0, leg_axes())
            )
            full = cov(sol.params, ctx)
        else:
            pred = jnp.zeros(n_legs) if data.tip_predicted is None else data.tip_predicted
            full = _evidence_covariance(loss, sol.params, ctx, pred)
            full = full + _previous_covariance(loss, sol.params, ctx, data.prev_cov, pred)
        if model.rest_cov is not None or model.anchor_cov is not None:
            full = full + _anchor_covariance(model, loss, sol.params, ctx, data.roots)
        joints_cov = _joint_blocks(full, start.shape[1])
    elif "joint" in methods:
        rest_roots = model.rest_joints[:, 0]
        pairs = list(itertools.combinations(range(n_legs), 2))
        ia = jnp.array([a for a, _ in pairs])
        ib = jnp.array([b for _, b in pairs])
        rest_d = jnp.linalg.norm(rest_roots[ia] - rest_roots[ib], axis=-1)
        body_w = jnp.sqrt(config.term_weights().get("length", 1.0))

        def whole(joints, c):
            legs = jax.vmap(loss, in_axes=(0, leg_axes()))(joints, c).ravel()
            roots = joints[:, 0]
            d = jnp.linalg.norm(roots[ia] - roots[ib], axis=-1)
            return jnp.concatenate([legs, body_w * (d - rest_d)])

        sol = _solve(config, whole, start, ctx)
        poses["joint"] = sol.params
        cov = gauss_newton_covariance(whole, sol.params, ctx).cov
        joints_cov = _joint_blocks(cov, n_legs * start.shape[1]).reshape(*start.shape, 3)
        status = jnp.full(n_legs, sol.status)
        steps = jnp.full(n_legs, sol.steps)
        cost = leg_cost(sol.params, ctx)
    else:
        status = jnp.zeros(n_legs, jnp.int32)
        steps = fab_it.astype(jnp.int32)
        cost = leg_cost(poses[methods[-1]], ctx)
        joints_cov = jnp.full((*start.shape, 3), jnp.nan)

    by_method = {m: poses[m] for m in methods}
    return FitResult(by_method[methods[-1]], by_method, status, steps, cost, fab_it, joints_cov)


@eqx.filter_jit
def _fit_one(model, rig, loss, data, config: FitConfig) -> FitResult:
    return fit_frame(model, rig, loss, data, config)


@eqx.filter_jit
def _fit_many(model, rig, loss, data, config: FitConfig) -> FitResult:
    return jax.vmap(lambda d: fit_frame(model, rig, loss, d, config))(data)


@eqx.filter_jit
def _track(model, rig, loss, data, config: FitConfig, follow_roots: bool) -> FitResult:
    def step(prev, frame):
        roots = prev[:, 0] if follow_roots else frame.roots
        frame = eqx.tree_at(lambda d: (d.prev_joints, d.roots), frame, (prev, roots))
        res = fit_frame(model, rig, loss, frame, config)
        ok = jnp.all(jnp.isfinite(res.joints), axis=(-1, -2))
        return jnp.where(ok[:, None, None], res.joints, prev), res

    _, out = jax.lax.scan(step, data.prev_joints[0], data)
    return out


class FrameFitter:
    """Fits frames of one session: FABRIK, the paper's correction, and the joint solve.

    Build once per run and call :meth:`fit` once per frame; the first call compiles (a few
    seconds, cached on disk for later processes where the entry point turned the cache on
    with :func:`jaxpose.fit.solve.enable_compilation_cache`), the following ones reuse it as
    long as the FrameData shapes stay the same. The compiled fits are module-level, keyed on
    the shapes and the (hashable) config: a second FrameFitter of the same shapes and
    settings, in the same process, reuses the first one's compiled code.

    Args:
        model: the animal (link lengths) from :func:`jaxpose.fit.model.load_model`.
        rig: the calibrated cameras, in the session's camera order.
        config: the ``[fit]`` settings.

    Example::

        fitter = FrameFitter(model, rig, FitConfig())
        prev = model.rest_joints
        for obs in observations:
            result = fitter.fit(from_observations(obs, prev))
            prev = result.joints
    """

    def __init__(self, model: AnimalModel, rig: Camera, config: FitConfig | None = None):
        self.model = model
        self.rig = rig
        self.config = FitConfig() if config is None else config
        self.loss = build_loss(self.config)

    def fit(self, data: FrameData) -> FitResult:
        """Fit one frame. ``data.prev_joints`` is the start (the previous frame's result)."""
        return _fit_one(self.model, self.rig, self.loss, data, self.config)

    def fit_batch(self, data: FrameData) -> FitResult:
        """Fit independent frames at once: every FrameData field has a leading frame axis.

        Each frame starts from its own ``prev_joints`` (e.g. a first pass's poses), so this is
        for re-fitting or for frames whose starts are known, not for sequential tracking.
        """
        return _fit_many(self.model, self.rig, self.loss, data, self.config)

    def track(self, data: FrameData, follow_roots: bool = False, bucket: bool = True) -> FitResult:
        """Track a sequence in one compiled loop: every FrameData field has a leading frame
        axis; frame t starts from frame t-1's result (frame 0 from ``data.prev_joints[0]``; the
        other frames' ``prev_joints`` are not read), a leg whose fit is not finite keeps its
        last pose; with ``follow_roots`` each frame's roots are the previous pose's (when no
        roots are observed, as with keypoints alone). For sequences held in
        memory whole, such as 2D keypoints without images (give ``skeleton_dt`` a tiny blank
        image per camera and no skeleton or silhouette term); the image tracking loop
        (``jaxpose track``) fits frame by frame instead.

        ``bucket``: the frame axis is padded to :func:`jaxpose.fit.buckets.frame_bucket`'s
        length (the last frame repeated, its results dropped), so sequences of other lengths
        reuse one compiled loop; the poses are those of the unpadded loop.
        """
        n_frames = data.prev_joints.shape[0]
        if bucket:
            data = pad_frames(data, frame_bucket(n_frames))
        out = _track(self.model, self.rig, self.loss, data, self.config, bool(follow_roots))
        return first_frames(out, n_frames) if bucket else out
