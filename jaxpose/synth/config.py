"""Settings of the synthetic-session generator: frozen dataclasses parsed from TOML.

The defaults live in the packaged ``default.toml`` (identical to
``configs/synthetic_tarantula.toml``); every key of a user config or of ``overrides`` must be
one of the fields below, or parsing fails with an error naming the key.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Literal

from jaxpose.config import deep_merge, parse_section, read_toml
from jaxpose.errors import JaxposeError

LEGS = ("L1", "L2", "L3", "L4", "R1", "R2", "R3", "R4")


@dataclass(frozen=True)
class RigConfig:
    """The six cameras: two below the transparent floor, four around the box.

    ``lens = "fisheye"`` gives every camera OpenCV's fisheye lens with its four terms drawn
    from ``fisheye_k`` (the pinhole terms ``k1``..``k3``, ``tangential`` then unused).
    """

    image_size: tuple[int, int] = (659, 494)
    floor_cameras: int = 2
    lateral_cameras: int = 4
    floor_distance_mm: float = 290.0
    floor_offset_mm: float = 45.0
    lateral_distance_mm: float = 250.0
    lateral_elevation_deg: float = 28.0
    lateral_azimuth_deg: tuple[float, ...] = (35.0, 125.0, 215.0, 305.0)
    target_mm: tuple[float, float, float] = (0.0, 0.0, 10.0)
    pose_jitter_deg: float = 3.0
    focal_px: tuple[float, float] = (700.0, 900.0)
    aspect_jitter: float = 0.005
    center_offset_px: float = 8.0
    k1: tuple[float, float] = (-0.25, -0.1)
    k2: tuple[float, float] = (0.05, 0.15)
    tangential: float = 0.0005
    k3: tuple[float, float] = (0.0, 0.0)
    lens: Literal["pinhole", "fisheye"] = "pinhole"
    fisheye_k: tuple[
        tuple[float, float], tuple[float, float], tuple[float, float], tuple[float, float]
    ] = ((0.0, 0.0), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0))


@dataclass(frozen=True)
class AnimalConfig:
    """Body and leg geometry (mm), in the body frame: x forward, y left, z up.

    ``kind``: the spider (these fields' geometry) or the ``rodent`` (DANNCE's 22-node mouse,
    :mod:`jaxpose.synth.rodent`; its settings in ``rodent.toml``, the spider's fields unused).
    """

    kind: Literal["spider", "rodent"] = "spider"
    body_height_mm: float = 12.0
    cephalothorax_center_mm: tuple[float, float, float] = (9.0, 0.0, 0.0)
    cephalothorax_axes_mm: tuple[float, float, float] = (12.0, 10.5, 5.0)
    abdomen_center_mm: tuple[float, float, float] = (-15.0, 0.0, 1.5)
    abdomen_axes_mm: tuple[float, float, float] = (14.0, 11.0, 9.0)
    abdomen_pitch_deg: float = 8.0
    root_radius_mm: float = 7.5
    root_angles_deg: tuple[float, float, float, float] = (38.0, 72.0, 105.0, 140.0)
    foot_angles_deg: tuple[float, float, float, float] = (32.0, 72.0, 112.0, 152.0)
    foot_reach_mm: tuple[float, float, float, float] = (49.0, 43.0, 41.0, 50.0)
    link_lengths_mm: tuple[
        tuple[float, float, float, float],
        tuple[float, float, float, float],
        tuple[float, float, float, float],
        tuple[float, float, float, float],
    ] = (
        (5.5, 17.0, 18.0, 16.0),
        (5.0, 15.5, 16.0, 14.0),
        (5.0, 14.5, 15.0, 14.0),
        (5.5, 17.5, 18.5, 17.0),
    )
    coxa_elevation_deg: float = 15.0
    metatarsus_angle_deg: float = 62.0
    thickness_root_mm: float = 4.0
    thickness_tip_mm: float = 1.5
    # marks on the underside (x, y body frame); [] = none (``reference_points = 0``)
    reference_mm: tuple[tuple[float, float], ...] = ((13.0, 0.0), (4.0, 0.0))
    reference_radius_mm: float = 1.6
    pedipalps: bool = True
    pedipalp_lengths_mm: tuple[float, float, float] = (6.0, 6.0, 5.0)


@dataclass(frozen=True)
class HideSpec:
    """A stretch of frames in which one leg is not rendered in any view (truth stays)."""

    leg: str
    start: int
    stop: int


@dataclass(frozen=True)
class GaitConfig:
    """Alternating tetrapod gait; the body walks a slow circle around the origin."""

    fps: float = 70.0
    speed_mm_s: float = 10.0
    path_radius_mm: float = 20.0
    stride_period_s: float = 0.9
    duty_factor: float = 0.6
    swing_height_mm: float = 6.0
    body_bob_mm: float = 0.4
    start_angle_deg: float = -90.0
    hide: tuple[HideSpec, ...] = ()


@dataclass(frozen=True)
class BoardConfig:
    """The calibration board and the instants it is shown."""

    inner_corners: tuple[int, int] = (9, 6)
    square_mm: float = 12.0
    margin_squares: float = 0.8
    instants: int = 110
    max_tilt_deg: float = 40.0
    region_mm: tuple[float, float, float] = (90.0, 90.0, 80.0)
    both_sides: bool = True


@dataclass(frozen=True)
class RenderConfig:
    """Colours (BGR, 0..255), lighting and anti-aliasing."""

    supersample: int = 2
    workers: int = 2
    background_bgr: tuple[float, float, float] = (185.0, 95.0, 25.0)
    background_gradient: float = 0.12
    vignetting: float = 0.35
    body_bgr: tuple[float, float, float] = (30.0, 40.0, 56.0)
    leg_bgr: tuple[float, float, float] = (27.0, 35.0, 48.0)
    band_bgr: tuple[float, float, float] = (90.0, 125.0, 160.0)
    reference_bgr: tuple[tuple[float, float, float], ...] = (
        (240.0, 240.0, 240.0),
        (165.0, 200.0, 215.0),
    )
    texture: float = 0.45
    ambient: float = 0.35
    specular: float = 0.08
    blur_px: float = 0.5


@dataclass(frozen=True)
class BadFrames:
    """A defect of one view for a stretch of frames: ``black`` images or ``missing`` files."""

    camera: str
    start: int
    stop: int
    kind: Literal["black", "missing"] = "black"


@dataclass(frozen=True)
class NoiseConfig:
    """Sensor noise, outline noise for silhouette tests, and the hand clicks of init.toml.

    The annotator is a careful one: visible joints clicked with ``click_px`` of noise, hidden
    ones guessed with ``hidden_click_px`` in every view where they fall inside the image
    (0: a joint fewer than two views show is clicked in the two that show it best only, the
    annotator of ``configs/floor_clicks.toml``).
    """

    sensor_sigma: float = 2.0
    boundary_px: float = 0.0
    boundary_scale_px: float = 1.0
    hairs: int = 0
    hair_length_px: tuple[float, float] = (3.0, 9.0)
    click_px: float = 1.0
    hidden_click_px: float = 2.0
    bad_frames: tuple[BadFrames, ...] = ()


@dataclass(frozen=True)
class KeypointNoise:
    """The errors of a pose network's 2D detections (``keypoints/<camera>.csv``).

    Each detection of a joint inside the image gets Gaussian jitter; a ``missing`` fraction is
    written with a low likelihood (below the reader's 0.5); an ``outliers`` fraction lands
    ``outlier_px`` away, as confident as a good detection; in a ``swap`` fraction of the
    (frame, view, leg pair) cases the left and right legs trade places (a network's usual
    mix-up). Joints outside the image are written at its border with a low likelihood.
    """

    jitter_px: float = 0.5
    missing: float = 0.10
    outliers: float = 0.03
    outlier_px: tuple[float, float] = (20.0, 60.0)
    swap: float = 0.01
    likelihood: tuple[float, float] = (0.8, 1.0)


@dataclass(frozen=True)
class OutputConfig:
    """What the writer writes (the truth/ folder always)."""

    videos: bool = True
    boards: bool = True
    init: bool = True
    keypoints: bool = False


@dataclass(frozen=True)
class SynthConfig:
    """Everything the generator needs."""

    scale: float = 1.0
    rig: RigConfig = RigConfig()
    animal: AnimalConfig = AnimalConfig()
    gait: GaitConfig = GaitConfig()
    board: BoardConfig = BoardConfig()
    render: RenderConfig = RenderConfig()
    noise: NoiseConfig = NoiseConfig()
    keypoints: KeypointNoise = KeypointNoise()
    output: OutputConfig = OutputConfig()


def default_toml_text(name: str = "default.toml") -> str:
    """The text of the packaged default config (or of ``rodent.toml``, the rodent's overlay)."""
    return resources.files("jaxpose.synth").joinpath(name).read_text(encoding="utf-8")


def load_config(
    config: str | Path | dict[str, Any] | SynthConfig | None = None,
    overrides: dict[str, Any] | None = None,
) -> SynthConfig:
    """The generator config: packaged defaults, then ``config`` (file or dict), then overrides."""
    import tomllib

    base = tomllib.loads(default_toml_text())
    file: Path | None = None
    layers: list[dict[str, Any]] = []
    if isinstance(config, SynthConfig):
        if overrides:
            from jaxpose.config import to_dict

            base = to_dict(config)
        else:
            return config
    elif isinstance(config, (str, Path)):
        file = Path(config)
        layers.append(read_toml(file))
    elif isinstance(config, dict):
        layers.append(config)
    elif config is not None:
        raise JaxposeError(f"config must be a path, a dict or a SynthConfig, got {type(config)}.")
    if overrides:
        if not isinstance(overrides, dict):
            raise JaxposeError("overrides must be a nested dict, e.g. {'noise': {'hairs': 300}}.")
        layers.append(overrides)
    data = base
    for layer in layers:
        data = deep_merge(data, layer)
    if not isinstance(config, SynthConfig) and _kind(data) == "rodent":
        # the rodent's settings under the user's: its rig, walk and keypoints-only output
        data = deep_merge(base, tomllib.loads(default_toml_text("rodent.toml")))
        for layer in layers:
            data = deep_merge(data, layer)
    cfg = parse_section(SynthConfig, data, file=file, section="")
    _validate(cfg, file)
    return cfg


def _kind(data: dict[str, Any]) -> Any:
    animal = data.get("animal")
    return animal.get("kind") if isinstance(animal, dict) else None


def _validate_rodent(cfg: SynthConfig, file: Path | None) -> None:
    out = cfg.output
    drawn = [name for name in ("videos", "boards", "init") if getattr(out, name)]
    if drawn:
        raise JaxposeError(
            f"the rodent is not rendered (it is a keypoint session: keypoints/, the true rig "
            f"as calibration.toml, truth/), but {', '.join(drawn)} were asked for.",
            file=file,
            key=f"output.{drawn[0]}",
            fix="Leave out --videos, --boards and --init (or set them false in [output]).",
        )
    if not out.keypoints:
        raise JaxposeError(
            "the rodent is a keypoint session: output.keypoints must be true.",
            file=file,
            key="output.keypoints",
            fix="Leave out --no-keypoints.",
        )
    if cfg.gait.hide:
        raise JaxposeError(
            "gait.hide hides spider legs; the rodent has none.",
            file=file,
            key="gait.hide",
            fix="Remove [[gait.hide]] from the config.",
        )


def _validate(cfg: SynthConfig, file: Path | None) -> None:
    def bad(key: str, problem: str) -> JaxposeError:
        return JaxposeError(problem, file=file, key=key, fix="Correct the generator config.")

    if cfg.rig.floor_cameras + cfg.rig.lateral_cameras < 2:
        raise bad("rig", "needs at least two cameras.")
    if len(cfg.rig.lateral_azimuth_deg) != cfg.rig.lateral_cameras:
        raise bad("rig.lateral_azimuth_deg", "needs one azimuth per lateral camera.")
    if min(cfg.rig.image_size) < 16:
        raise bad("rig.image_size", "is too small.")
    for key in ("k1", "k2", "k3"):
        lo, hi = getattr(cfg.rig, key)
        if not lo <= hi:
            raise bad(f"rig.{key}", f"is a range [low, high]; got [{lo}, {hi}].")
    for i, (lo, hi) in enumerate(cfg.rig.fisheye_k):
        if not lo <= hi:
            raise bad(f"rig.fisheye_k[{i}]", f"is a range [low, high]; got [{lo}, {hi}].")
    if cfg.rig.tangential < 0:
        raise bad("rig.tangential", "is a bound |p1|, |p2| <= tangential: needs >= 0.")
    if not 0.0 < cfg.gait.duty_factor < 1.0:
        raise bad("gait.duty_factor", "must lie strictly between 0 and 1.")
    if cfg.gait.fps <= 0 or cfg.gait.stride_period_s <= 0:
        raise bad("gait", "fps and stride_period_s must be positive.")
    if cfg.animal.kind == "rodent":
        _validate_rodent(cfg, file)
    for i, h in enumerate(cfg.gait.hide):
        if h.leg not in LEGS:
            raise bad(f"gait.hide[{i}].leg", f"'{h.leg}' is not one of {list(LEGS)}.")
        if h.stop < h.start:
            raise bad(f"gait.hide[{i}]", "stop must not be before start.")
    if cfg.board.instants < 1 or min(cfg.board.inner_corners) < 2 or cfg.board.square_mm <= 0:
        raise bad("board", "needs instants >= 1, inner_corners >= 2 and square_mm > 0.")
    if cfg.render.supersample < 1 or cfg.render.workers < 1:
        raise bad("render", "supersample and workers must be >= 1.")
    cams = camera_names(cfg)
    for i, b in enumerate(cfg.noise.bad_frames):
        if b.camera not in cams:
            raise bad(f"noise.bad_frames[{i}].camera", f"'{b.camera}' is not one of {list(cams)}.")
    n = cfg.noise
    if n.boundary_scale_px <= 0:
        raise bad("noise.boundary_scale_px", "must be > 0.")
    if min(n.boundary_px, n.hairs, n.sensor_sigma, n.hidden_click_px) < 0:
        raise bad("noise", "noise settings must not be negative.")
    if not cfg.scale > 0:
        raise bad("scale", f"must be > 0, got {cfg.scale}.")
    if len(cfg.render.reference_bgr) < len(cfg.animal.reference_mm):
        raise bad("render.reference_bgr", "needs one colour per mark of animal.reference_mm.")
    k = cfg.keypoints
    for name in ("missing", "outliers", "swap"):
        if not 0.0 <= getattr(k, name) <= 1.0:
            raise bad(f"keypoints.{name}", "is a fraction: it must lie in [0, 1].")
    if k.jitter_px < 0 or not 0 <= k.outlier_px[0] <= k.outlier_px[1]:
        raise bad("keypoints", "jitter_px and outlier_px must be >= 0 (outlier_px low, high).")
    if not 0.5 <= k.likelihood[0] <= k.likelihood[1] <= 1.0:
        raise bad("keypoints.likelihood", "must be a range within [0.5, 1] (low, high).")


def camera_names(cfg: SynthConfig) -> tuple[str, ...]:
    """``cam0 .. camN``: floor cameras first."""
    return tuple(f"cam{i}" for i in range(cfg.rig.floor_cameras + cfg.rig.lateral_cameras))


__all__ = [
    "AnimalConfig",
    "BadFrames",
    "BoardConfig",
    "GaitConfig",
    "HideSpec",
    "KeypointNoise",
    "LEGS",
    "NoiseConfig",
    "OutputConfig",
    "RenderConfig",
    "RigConfig",
    "SynthConfig",
    "camera_names",
    "default_toml_text",
    "load_config",
]
