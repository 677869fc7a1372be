"""Experiment configs: one TOML that says what to synthesize, calibrate, track and evaluate.

```toml
extends = "../default.toml"      # optional: deep-merged under this file, paths stay its own
[experiment]                     # ExperimentSpec
[calibration]                    # jaxpose.calib.config.CalibrationConfig
[frontend]                       # jaxpose.vision.config.FrontendConfig
[fit]                            # jaxpose.fit.config.FitConfig
[track]                          # jaxpose.track.config.TrackConfig
[[experiment.variants]]          # extra fits on the same front-end output
name = "no_silhouette"
fit = { ... }                    # overrides deep-merged onto [fit]
```
Unknown sections or keys are errors naming the file and the key. Relative paths resolve against
the file that wrote them, also through ``extends``.
"""

from __future__ import annotations

import re
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from jaxpose.calib.config import CalibrationConfig, check_config
from jaxpose.config import deep_merge, parse_section, read_toml, to_dict, unknown_key_error
from jaxpose.errors import JaxposeError
from jaxpose.fit.config import ALL_METHODS, FitConfig, parse_fit_config
from jaxpose.fit.config import METHODS as FIT_METHODS
from jaxpose.io.session import check_run_name
from jaxpose.track.config import TrackConfig
from jaxpose.vision.config import FrontendConfig, frontend_config

METHODS = FIT_METHODS


@dataclass(frozen=True)
class VariantSpec:
    """``[[experiment.variants]]``: one more fit of the same front-end output.

    Attributes:
        name: the method name in reports and poses.npz (``joints_<name>``).
        fit: overrides deep-merged onto ``[fit]``.
    """

    name: str
    fit: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class ExperimentSpec:
    """``[experiment]``: what the experiment does.

    Attributes:
        session: the session folder (written there first when ``synth`` is true).
        name: experiment name (reports, figure titles).
        output: folder for report.json and report.md (default: the run folder).
        synth: write a synthetic session into ``session`` first.
        frames, seed: of the synthetic session.
        synth_config: the generator's config TOML (default: its built-in one).
        synth_overrides: generator settings overriding ``synth_config`` (deep-merged).
        calibrate: "board" = calibrate from the board images (true), "truth" = copy
            truth/calibration.toml, "existing" = use the session's calibration.toml (false).
        methods: the methods to compare in the report (variants are added to them).
        run: the run name (``SESSION/runs/RUN/``).
        force: compute the run afresh, its finished chunks too, whatever its folder holds
            (as ``--force``).
        variants: extra fits with other fit settings on the same front-end output.
        plots: draw the run's figures (``runs/RUN/plots/``, as `jaxpose plot`) after it.
        overlays: with ``plots``, also the reprojected skeletons (``runs/RUN/overlays/``).
    """

    session: Path
    name: str = "experiment"
    output: Path | None = None
    synth: bool = False
    frames: int = 100
    seed: int = 0
    synth_config: Path | None = None
    synth_overrides: dict[str, Any] = field(default_factory=dict)
    calibrate: bool | Literal["board", "truth", "existing"] = "board"
    methods: tuple[str, ...] = METHODS
    run: str = "default"
    force: bool = False
    variants: tuple[VariantSpec, ...] = ()
    plots: bool = True
    overlays: bool = False

    @property
    def calibration_source(self) -> str:
        if self.calibrate is True:
            return "board"
        if self.calibrate is False:
            return "existing"
        return self.calibrate


@dataclass(frozen=True)
class ExperimentConfig:
    """A parsed experiment config: one attribute per section.

    ``calibration``, ``frontend`` and ``fit`` are the owning subsystems' frozen dataclasses.
    """

    experiment: ExperimentSpec
    calibration: CalibrationConfig
    frontend: FrontendConfig
    fit: FitConfig
    track: TrackConfig
    source: Path | None = None
    raw_fit: dict[str, Any] = field(default_factory=dict)

    @property
    def variants(self) -> tuple[VariantSpec, ...]:
        """``[[experiment.variants]]`` (what the tracking loop reads of ``[experiment]``)."""
        return self.experiment.variants

    def variant_fit(self, variant: VariantSpec) -> FitConfig:
        """The fit config of one variant: its overrides deep-merged onto ``[fit]``."""
        merged = deep_merge(self.raw_fit, variant.fit)
        return _section("fit", merged, self.source)

    def fit_configs(self) -> dict[str, FitConfig]:
        """Name → fit config: the main fit (``""``) and each variant."""
        out = {"": self.fit}
        for v in self.experiment.variants:
            out[v.name] = self.variant_fit(v)
        return out

    def to_dict(self) -> dict[str, Any]:
        """The full resolved config as TOML-able data (``extends`` already applied)."""
        out = {
            "experiment": to_dict(self.experiment),
            "calibration": to_dict(self.calibration),
            "frontend": to_dict(self.frontend),
            "fit": to_dict(self.fit),
            "track": to_dict(self.track),
        }
        return out


SECTIONS = {
    "experiment": ExperimentSpec,
    "calibration": CalibrationConfig,
    "frontend": FrontendConfig,
    "fit": FitConfig,
    "track": TrackConfig,
}


def _parse_calibration(table: dict, file: Path | None) -> CalibrationConfig:
    cfg = parse_section(CalibrationConfig, table, file=file, section="calibration")
    return check_config(cfg, file)


def _parse_track(table: dict, file: Path | None) -> TrackConfig:
    cfg = parse_section(TrackConfig, table, file=file, section="track")
    if cfg.chunk_size < 1:
        raise JaxposeError("must be at least 1.", file=file, key="track.chunk_size")
    if cfg.frontend_workers < 1:
        raise JaxposeError("must be at least 1.", file=file, key="track.frontend_workers")
    return cfg


PARSERS = {
    "calibration": _parse_calibration,
    "frontend": frontend_config,
    "fit": lambda table, file: parse_fit_config(table, file=file, section="fit"),
    "track": _parse_track,
}


def _is_path_type(tp: Any) -> bool:
    if tp is Path:
        return True
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return any(a is Path for a in typing.get_args(tp))
    return False


def _absolutize(data: dict[str, Any], file: Path) -> dict[str, Any]:
    """Relative path values of known sections made absolute against ``file``'s folder."""
    out = dict(data)
    for name, cls in SECTIONS.items():
        table = out.get(name)
        if cls is None or not isinstance(table, dict):
            continue
        hints = typing.get_type_hints(cls)
        table = dict(table)
        for key, value in table.items():
            if key in hints and _is_path_type(hints[key]) and isinstance(value, str):
                p = Path(value)
                table[key] = str(p if p.is_absolute() else (file.parent / p).resolve())
        out[name] = table
    return out


def load_raw(path: str | Path, _seen: tuple[Path, ...] = ()) -> dict[str, Any]:
    """Read an experiment TOML with its ``extends`` chain deep-merged (paths made absolute)."""
    path = Path(path).resolve()
    if path in _seen:
        chain = " -> ".join(str(p) for p in (*_seen, path))
        raise JaxposeError(f"'extends' forms a loop: {chain}.", file=path, key="extends")
    data = read_toml(path)
    parent = data.pop("extends", None)
    data = _absolutize(data, path)
    if parent is None:
        return data
    if not isinstance(parent, str):
        raise JaxposeError(f"must be a path string, got {parent!r}.", file=path, key="extends")
    parent_path = Path(parent)
    if not parent_path.is_absolute():
        parent_path = path.parent / parent_path
    if not parent_path.is_file():
        raise JaxposeError(
            f"the config it extends, {parent_path}, does not exist.",
            file=path,
            key="extends",
            fix="Fix the path (relative to this file).",
        )
    return deep_merge(load_raw(parent_path, (*_seen, path)), data)


def _section(name: str, table: Any, file: Path | None) -> Any:
    if table is None:
        table = {}
    if not isinstance(table, dict):
        raise JaxposeError("must be a table.", file=file, key=name)
    if name == "experiment":
        return parse_section(ExperimentSpec, table, file=file, section=name)
    return PARSERS[name](table, file)


_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")


def experiment_from_dict(data: dict[str, Any], file: str | Path | None = None) -> ExperimentConfig:
    """Build an ExperimentConfig from merged TOML data (see :func:`load_raw`)."""
    file = None if file is None else Path(file)
    for key in data:
        if key not in SECTIONS:
            raise unknown_key_error(key, [*SECTIONS, "extends"], file, "")
    if "experiment" not in data:
        raise JaxposeError(
            "the [experiment] table is missing.",
            file=file,
            key="experiment",
            fix='Add [experiment] with session = "...".',
        )
    spec = _section("experiment", data["experiment"], file)
    for i, m in enumerate(spec.methods):
        if m not in ALL_METHODS:
            raise JaxposeError(
                f"unknown method '{m}'; choose from {', '.join(ALL_METHODS)}.",
                file=file,
                key=f"experiment.methods[{i}]",
            )
    for i, v in enumerate(spec.variants):
        if "sequence" in ((v.fit or {}).get("methods") or ()):
            raise JaxposeError(
                f"variant '{v.name}' lists the sequence method: a variant is one more "
                "per-frame fit of the same front-end output, and the sequence method is a "
                "stage of the run (it tracks the run again).",
                file=file,
                key=f"experiment.variants[{i}].fit.methods",
                fix='List "sequence" in [fit] methods instead.',
            )
    names = [v.name for v in spec.variants]
    for i, n in enumerate(names):
        if not _NAME.match(n) or n in ALL_METHODS or names.count(n) > 1:
            raise JaxposeError(
                f"variant name '{n}' must be unique, differ from {', '.join(ALL_METHODS)} and use "
                "letters, digits, '_', '-', '.'.",
                file=file,
                key=f"experiment.variants[{i}].name",
            )
    check_run_name(spec.run, file=file, key="experiment.run")
    raw_fit = data.get("fit") or {}
    cfg = ExperimentConfig(
        experiment=spec,
        calibration=_section("calibration", data.get("calibration"), file),
        frontend=_section("frontend", data.get("frontend"), file),
        fit=_section("fit", raw_fit, file),
        track=_section("track", data.get("track"), file),
        source=file,
        raw_fit=dict(raw_fit),
    )
    for i, v in enumerate(spec.variants):  # check the overrides now, not mid-run
        try:
            cfg.variant_fit(v)
        except JaxposeError as e:
            raise JaxposeError(
                f"variant '{v.name}': {e.problem}",
                file=file,
                key=f"experiment.variants[{i}].{e.key or 'fit'}",
                fix=e.fix,
            ) from None
    return cfg


def load_experiment(path: str | Path) -> ExperimentConfig:
    """Read an experiment config file (with ``extends``) and check every section."""
    path = Path(path).resolve()
    return experiment_from_dict(load_raw(path), path)


def default_config(session: str | Path = ".") -> ExperimentConfig:
    """The built-in defaults of every section, for a session folder."""
    return experiment_from_dict({"experiment": {"session": str(session)}})


def resolve_config(config: Any, session_dir: Path) -> ExperimentConfig:
    """An ExperimentConfig from None (defaults), a config file path, or one already parsed."""
    if config is None:
        return default_config(session_dir)
    if isinstance(config, ExperimentConfig):
        return config
    if isinstance(config, (str, Path)):
        # a config for `jaxpose track SESSION --config C` need not name the session
        path = Path(config).resolve()
        data = load_raw(path)
        experiment = data.setdefault("experiment", {})
        if isinstance(experiment, dict):
            experiment.setdefault("session", str(Path(session_dir).resolve()))
        return experiment_from_dict(data, path)
    raise TypeError(f"config must be a path or an ExperimentConfig, got {type(config).__name__}")


__all__ = [
    "ExperimentConfig",
    "ExperimentSpec",
    "VariantSpec",
    "deep_merge",
    "default_config",
    "resolve_config",
    "experiment_from_dict",
    "load_experiment",
    "load_raw",
]
