"""``[calibration]``: settings of `jaxpose calibrate`."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from jaxpose.config import parse_section, read_toml
from jaxpose.errors import JaxposeError

DISTORTION_TERMS = ("k1", "k2", "p1", "p2", "k3")


@dataclass(frozen=True)
class CalibrationConfig:
    """Settings of the rig calibration.

    Attributes:
        reference_camera: the camera whose frame is the world frame (default: the first camera).
        fallback: try the other chessboard detector where the first finds nothing.
        detector: which chessboard detector goes first: "classic" (findChessboardCorners +
            cornerSubPix) or "sb" (findChessboardCornersSB); the other is the fallback.
        lens_model: "auto": each camera's lens (pinhole or fisheye), distortion terms and
            principal point are chosen by cross-validation over its board instants
            (:mod:`jaxpose.calib.lens`); "config": ``distortion``, ``fix_principal_point`` and
            ``fisheye`` as given for every camera (the default as soon as a config sets any
            of them).
        distortion: the distortion terms left free (OpenCV names); the others are fixed at 0.
            ``p1`` and ``p2`` go together.
        fix_principal_point: keep (cx, cy) at the image centre.
        fisheye: the lens is OpenCV's fisheye (Kannala-Brandt, k1..k4 all free; ``distortion``
            is then ignored); with ``lens_model = "auto"`` it is one of the candidates.
        fix_aspect_ratio: keep fx = fy (as calibrateCamera's CALIB_FIX_ASPECT_RATIO).
        refine_intrinsics: let the bundle adjustment refine K and distortion (else extrinsics
            and board poses only).
        solver: "structured" (Schur-complement Levenberg–Marquardt) or "optimistix" (dense LM).
        loss: robust loss on the corner residual: "linear", "huber" or "soft_l1".
        loss_scale_px: the scale of the robust loss (px).
        max_iterations: iteration cap of each bundle adjustment.
        reject_view_factor: views whose RMS exceeds this times the median view RMS are dropped
            (0 turns it off) ...
        reject_view_min_px: ... and exceeds this (px). 0 by default: on rendered boards the
            views at 3x a 0.04 px median were mis-detected (border, foreshortening), and
            dropping them halved the camera errors.
        reject_corner_px: corners whose residual exceeds this are dropped (0 turns it off).
        rejection_rounds: how many times to reject and re-solve.
        min_corners: fewest corners for a view to count (ChArUco views may be partial).
        min_views: fewest board views a camera needs.
        workers: detection threads (0: one per CPU).
        compilation_cache_dir: JAX's persistent compilation cache ("" = off; turned on by
            the entry point, `jaxpose calibrate`): a second calibration compiles nothing.
        cache: keep detections in calibration/.cache/ so a re-run does not detect again.
        video_step: with calibration/<camera>.mp4, use every n-th frame.
        report_png: draw calibration_report.png.
        progress: show a progress bar while detecting.
    """

    reference_camera: str | None = None
    detector: Literal["classic", "sb"] = "classic"
    fallback: bool = True
    lens_model: Literal["auto", "config"] = "auto"
    distortion: tuple[str, ...] = DISTORTION_TERMS
    fix_principal_point: bool = False
    fisheye: bool = False
    fix_aspect_ratio: bool = False
    refine_intrinsics: bool = True
    solver: Literal["structured", "optimistix"] = "structured"
    loss: Literal["linear", "huber", "soft_l1"] = "linear"
    loss_scale_px: float = 1.0
    max_iterations: int = 100
    reject_view_factor: float = 3.0
    reject_view_min_px: float = 0.0
    reject_corner_px: float = 0.0
    rejection_rounds: int = 2
    min_corners: int = 6
    min_views: int = 3
    workers: int = 0
    compilation_cache_dir: str = "~/.cache/jaxpose/jax"
    cache: bool = True
    video_step: int = 1
    report_png: bool = True
    progress: bool = True


def check_config(config: CalibrationConfig, file: Path | None = None) -> CalibrationConfig:
    """Checks that types alone cannot express."""
    for term in config.distortion:
        if term not in DISTORTION_TERMS:
            raise JaxposeError(
                f"unknown distortion term '{term}'; allowed: {', '.join(DISTORTION_TERMS)}.",
                file=file,
                key="calibration.distortion",
            )
    if ("p1" in config.distortion) != ("p2" in config.distortion):
        raise JaxposeError(
            "p1 and p2 are freed or fixed together.",
            file=file,
            key="calibration.distortion",
            fix='List both or neither, e.g. distortion = ["k1", "k2", "p1", "p2"].',
        )
    if config.loss_scale_px <= 0 or config.max_iterations < 1 or config.workers < 0:
        raise JaxposeError(
            "loss_scale_px and max_iterations must be positive, workers 0 (one per CPU) or more.",
            file=file,
            key="calibration",
        )
    return config


def load_calibration_config(config: str | Path | CalibrationConfig | None) -> CalibrationConfig:
    """A CalibrationConfig from an experiment TOML's ``[calibration]`` table (or as given)."""
    if config is None:
        return CalibrationConfig()
    if isinstance(config, CalibrationConfig):
        return check_config(config)
    path = Path(config)
    table = dict(read_toml(path).get("calibration", {}))
    lens_keys = {"distortion", "fix_principal_point", "fisheye"}
    if "lens_model" not in table and (lens_keys & set(table)):
        table["lens_model"] = "config"  # a lens model written down is a lens model forced
    parsed = parse_section(CalibrationConfig, table, file=path, section="calibration")
    return check_config(parsed, path)
