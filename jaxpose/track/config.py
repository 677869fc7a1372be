"""``[track]``: how the tracking loop walks through a recording."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from jaxpose.config import to_dict
from jaxpose.fit.config import FitConfig
from jaxpose.vision.config import FrontendConfig


@dataclass(frozen=True)
class TrackConfig:
    """Settings of the tracking loop.

    Attributes:
        chunk_size: frames per chunk; each finished chunk is saved, a re-run resumes after the
            last one saved.
        start_frame: first frame to track (default: the frame of init.toml).
        end_frame: one past the last frame to track (default: the end of the recording).
        progress: show a progress bar.
        flag_rms_px: frames whose skeleton reprojection RMS (px) exceeds this and twice the
            run's median are flagged in the report.
        time_methods: also run the fit stopped after FABRIK and after the paper's correction
            on every frame, to report each method's time per frame (costs their compiles).
        frontend_workers: processes that compute the front end's per-view work (silhouettes,
            skeletons, distance maps, tip candidates: ~all of its time) ahead of the sequential
            tracking (:mod:`jaxpose.track.split`); 1 = in the tracking's own process. The poses
            are the same either way. A batch on Dask uses its cluster's workers instead.
        allow_degraded: write the poses of a run that could not do its job (more than half
            of the leg-frames without a pose or with a failed solve, or every frame flagged)
            rather than exit non-zero with the causes (``--allow-degraded``).
    """

    chunk_size: int = 25
    start_frame: int | None = None
    end_frame: int | None = None
    progress: bool = True
    flag_rms_px: float = 3.0
    time_methods: bool = False
    allow_degraded: bool = False
    frontend_workers: int = 1


class TrackingSettings(Protocol):
    """What the tracking loop reads of a parsed config (an ExperimentConfig is one).

    ``variants``: the extra fits, each with a ``name`` and its ``fit`` overrides (recorded in
    the run's manifest); ``fit_configs()``: name -> FitConfig, the main fit under ``""``;
    ``to_dict()``: the whole config as TOML-able data (the run's config.toml).
    """

    frontend: FrontendConfig
    fit: FitConfig
    track: TrackConfig

    @property
    def variants(self) -> tuple[Any, ...]: ...

    def fit_configs(self) -> dict[str, FitConfig]: ...

    def to_dict(self) -> dict[str, Any]: ...


@dataclass(frozen=True)
class TrackingConfig:
    """The tracking loop's settings without an experiment around them (no variants)."""

    frontend: FrontendConfig = field(default_factory=FrontendConfig)
    fit: FitConfig = field(default_factory=FitConfig)
    track: TrackConfig = field(default_factory=TrackConfig)
    variants: tuple[Any, ...] = ()

    def fit_configs(self) -> dict[str, FitConfig]:
        return {"": self.fit}

    def to_dict(self) -> dict[str, Any]:
        return {
            "frontend": to_dict(self.frontend),
            "fit": to_dict(self.fit),
            "track": to_dict(self.track),
        }


def tracking_config(config: Any) -> TrackingSettings:
    """``config`` as the tracking loop takes it: None gives the defaults.

    Raises:
        TypeError: a file path (the tracking loop takes parsed configs: read the file with
            ``jaxpose.experiment.config.resolve_config``).
    """
    if config is None:
        return TrackingConfig()
    if isinstance(config, (str, Path)):
        raise TypeError(
            "track_session takes a parsed config, not a file: read it with "
            "jaxpose.experiment.config.resolve_config(path, session_dir)"
        )
    return config
