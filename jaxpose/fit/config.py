"""``[fit]``: which methods run, which loss terms with which weights, and the solver."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from jaxpose.config import parse_section, unknown_key_error
from jaxpose.errors import JaxposeError

METHODS = ("fabrik", "paper", "joint")
"""The per-frame methods (and the default ``methods``)."""

ALL_METHODS = (*METHODS, "sequence")
"""Every method a run may list: the per-frame ones, then ``sequence`` (the anatomy estimated
from frames spread over the whole run, then the run tracked again with it; the main fit only,
see :mod:`jaxpose.track.sequence`)."""

DEFAULT_TERMS: dict[str, float] = {
    "skeleton": 1.0,
    "silhouette": 0.5,
    "length": 1800.0,
    "tip": 3600.0,
    "root": 18000.0,
    "smooth": 18.0,
    "keypoints": 1.0,
    "angle_limits": 0.0,
    "plane": 1800.0,
    "coxa": 1800.0,
}
"""Default weights, in units free of the scene's scale (see :mod:`jaxpose.fit.terms`).

A term's cost is its weight times its squared residuals; the image terms (``skeleton``,
``silhouette``) and ``keypoints`` are in px, every 3D term in fractions of the animal's mean
link length. So ``length = 1800`` prices a link 1% too long (0.01² x 1800 = 0.18) like a joint
0.42 px off its skeleton; ``root = 18000``: a root 1% of a link away costs 1.8 px²; ``smooth =
18``: a joint that moved 10% of a link since the last frame costs 0.18 px². The weights were
tuned (as 10, 20, 100, 0.1, 10, 10 in mm) on the synthetic spider, whose mean link is 13.4 mm;
expressed as fractions of a link they serve any scale. Terms without data cost nothing (no
keypoints: the keypoint term is 0), and a session without videos drops the image terms.
"""

IMAGE_TERMS = ("skeleton", "silhouette", "tip", "root")
"""Terms fed by the image front end (the tips and roots are its output)."""

KEYPOINT_TERMS: dict[str, float] = {"length": 1e5}
"""Defaults of a session without videos, where they differ from :data:`DEFAULT_TERMS`.

Its link lengths are medians over every frame's triangulation, not one frame's clicks, so
the length prior is stiff: a link 1% off costs 10 px². Measured on 100-frame synthetic
keypoint sessions (experiments/bench_keypoint_sessions.py) at 3 and 62 px/mm alike: length
1800 gives 0.117 mm mean error and a link-length CV of 0.0059, 1e5 gives 0.110 mm and 0.0003.
"""


@dataclass(frozen=True)
class FitConfig:
    """Settings of the per-frame fit (the ``[fit]`` table of an experiment config).

    Attributes:
        methods: what to compute, in order: ``fabrik`` (tip-driven IK), ``paper`` (FABRIK plus
            the skeleton-snapping correction), ``joint`` (least squares on the loss terms,
            started from FABRIK's pose), ``sequence`` (last: after the run, the anatomy
            estimated from ``sequence_frames`` frames spread over it and the run tracked again
            with that anatomy; see :mod:`jaxpose.track.sequence`).
        terms: loss-term weights (``[fit.terms]``); missing names keep their default, 0 drops
            a term. Names: see ``jaxpose.fit.terms.REGISTRY``.
        robust: robust loss on the image and keypoint residuals.
        robust_scale: where the robust loss starts to down-weight (px).
        samples_per_link: points sampled inside each link for the skeleton term.
        silhouette_samples_per_link: the same for the silhouette term (0 = joints only: it
            is a guard against leaving the animal, and halving its points halves its cost).
        interpolation: how the skeleton distance transform is read between pixel centres.
        max_bend_deg: the largest bend between consecutive links (``angle_limits`` term and
            the ``cone`` joint limit of FABRIK).
        solver: ``gauss_newton`` (damped Gauss–Newton, stops once converged; the default) or
            ``optimistix_lm`` (optimistix's Levenberg–Marquardt).
        mode: ``per_leg`` (legs independent, roots anchored) or ``whole_body`` (all legs as one
            problem with the roots held rigid to one another rather than anchored). Only
            ``per_leg`` joint covariances inherit the clicked roots' and link lengths'
            uncertainty; ``whole_body`` ones are the fit's alone (narrower than the truth).
        max_steps, rtol, atol: convergence tolerances and a step budget that is a safeguard,
            not a stopping rule (the solve stops once converged; a run reports the leg-frames
            that reached the budget).
        damping: the Levenberg–Marquardt damping the ``gauss_newton`` solve starts from (λ,
            relative to the normal matrix's diagonal; 1 = a cautious first step, near 0 = a
            plain Gauss–Newton step); ``optimistix_lm`` keeps its own.
        fabrik_tol, fabrik_max_iter, joint_limit: FABRIK's settings.
        paper_iterations, paper_max_snap_px: the correction's rounds and the largest snap
            (px) a view may make before it is ignored for that joint.
        compilation_cache_dir: JAX's persistent compilation cache ("" = off).
        image_first_joint: the image terms (skeleton, silhouette) leave out the joints
            before this one and their links (1: the root and the coxa, which sit under the
            body, where the distance maps are the body's).
        sequence_frames: how many frames, spread evenly over the run, the ``sequence``
            method estimates the anatomy from (their distance maps stay in memory: ~16 MB a
            frame for 6 cameras of 659x494 px).
        sequence_prior: the anatomy's prior is the clicks' own Gaussian (their covariance of
            each root and link length) with its information times this: 1 as measured,
            higher keeps the anatomy nearer the clicks'.
        sequence_max_steps: the sequence solve's step budget.
        sequence_lengths: which link lengths the sequence solve estimates beside the roots:
            ``coxa`` (the first link, whose root end is hidden; the others are measured
            between joints the clicks saw), ``all`` or ``none``.
        sequence_roots: which components of the roots' offsets it estimates: ``all``,
            ``horizontal`` (in the body's plane; the height trades with the coxa's length,
            see :func:`jaxpose.fit.sequence.fit_sequence`) or ``none``.
        keypoint_threshold_px: without init.toml, the animal is measured on the detections
            triangulated frame by frame; a view whose reprojection error exceeds this (px)
            disagrees with the others and is left out of that joint's triangulation.
    """

    methods: tuple[str, ...] = METHODS
    terms: dict[str, float] = field(default_factory=dict)
    robust: Literal["huber", "cauchy", "none"] = "cauchy"
    robust_scale: float = 1.5
    samples_per_link: int = 2
    silhouette_samples_per_link: int = 0
    interpolation: Literal["linearized", "bilinear"] = "linearized"
    max_bend_deg: float = 150.0
    solver: Literal["gauss_newton", "optimistix_lm"] = "gauss_newton"
    mode: Literal["per_leg", "whole_body"] = "per_leg"
    max_steps: int = 50
    rtol: float = 1e-3
    atol: float = 1e-4
    damping: float = 1.0
    fabrik_tol: float = 0.01
    fabrik_max_iter: int = 30
    joint_limit: Literal["none", "cone", "plane"] = "none"
    paper_iterations: int = 3
    paper_max_snap_px: float = 15.0
    compilation_cache_dir: str = "~/.cache/jaxpose/jax"
    keypoint_threshold_px: float = 8.0
    image_first_joint: int = 0
    sequence_frames: int = 20
    sequence_prior: float = 1.0
    sequence_max_steps: int = 60
    sequence_lengths: Literal["coxa", "all", "none"] = "coxa"
    sequence_roots: Literal["all", "horizontal", "none"] = "all"

    @property
    def per_frame_methods(self) -> tuple[str, ...]:
        """The methods the per-frame fitter computes (``sequence`` is a stage of the run)."""
        return tuple(m for m in self.methods if m != "sequence")

    @property
    def sequence(self) -> bool:
        """Whether the run ends with the ``sequence`` method."""
        return "sequence" in self.methods

    def term_weights(self) -> dict[str, float]:
        """Defaults updated by the configured weights."""
        return {**DEFAULT_TERMS, **self.terms}

    def for_keypoints_only(self) -> FitConfig:
        """The settings of a session without videos: no image terms (they would see blank
        images), the joint solve alone (FABRIK and the skeleton snapping need the image front
        end's tips and skeletons), the keypoint defaults of :data:`KEYPOINT_TERMS` beneath the
        configured weights, a solve converged to ``rtol`` at most 1e-5 (with stiff link
        lengths a looser relative test stops the solve while it still creeps downhill: 1e-3
        did), and a ``damping`` of at most 0.01: each frame starts from the previous frame's
        pose, near the answer, where near-Gauss–Newton steps converge at once. Measured on
        100-frame synthetic keypoint sessions at 3 and 62 px/mm (with and without swaps):
        5.3-5.8 steps per frame instead of 7.0-8.9 (rtol 1e-7, damping 1), the same errors
        to 0.1 µm and the same link-length CV."""
        import dataclasses

        terms = {**KEYPOINT_TERMS, **self.terms, **{name: 0.0 for name in IMAGE_TERMS}}
        return dataclasses.replace(
            self,
            terms=terms,
            methods=("joint",),
            rtol=min(self.rtol, 1e-5),
            damping=min(self.damping, 0.01),
        )

    def __hash__(self) -> int:
        return hash(
            tuple((k, v) for k, v in vars(self).items() if k != "terms")
            + tuple(sorted(self.terms.items()))
        )


def parse_fit_config(table: dict | None, *, file=None, section: str = "fit") -> FitConfig:
    """Parse and check a ``[fit]`` table (unknown keys, term names and methods are errors)."""
    config = parse_section(FitConfig, table, file=file, section=section)
    from jaxpose.fit.terms import REGISTRY

    for name, weight in config.terms.items():
        if name not in REGISTRY:
            raise unknown_key_error(name, list(REGISTRY), file, f"{section}.terms")
        if weight < 0:
            raise JaxposeError(
                f"weight must be >= 0, got {weight}.", file=file, key=f"{section}.terms.{name}"
            )
    for m in config.methods:
        if m not in ALL_METHODS:
            raise JaxposeError(
                f"unknown method '{m}'; choose from {', '.join(ALL_METHODS)}.",
                file=file,
                key=f"{section}.methods",
            )
    if not config.per_frame_methods:
        raise JaxposeError(
            "lists no per-frame method (sequence starts from one: add joint before it).",
            file=file,
            key=f"{section}.methods",
        )
    if config.sequence and config.methods[-1] != "sequence":
        raise JaxposeError(
            "sequence runs after the per-frame methods: list it last.",
            file=file,
            key=f"{section}.methods",
        )
    if config.sequence_frames < 2 or config.sequence_max_steps < 1 or config.sequence_prior <= 0:
        raise JaxposeError(
            "sequence_frames must be >= 2, sequence_max_steps >= 1, sequence_prior > 0.",
            file=file,
            key=section,
        )
    if (
        config.max_steps < 1
        or min(config.samples_per_link, config.silhouette_samples_per_link) < 0
        or config.paper_iterations < 0
        or config.image_first_joint < 0
    ):
        raise JaxposeError(
            "max_steps must be >= 1, samples_per_link, paper_iterations and image_first_joint "
            ">= 0.",
            file=file,
            key=section,
        )
    return config
