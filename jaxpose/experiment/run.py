"""`jaxpose run CONFIG`: synthesize (if asked), calibrate, track, evaluate, report.

Steps whose inputs have not changed are not redone: a synthetic session is kept when a stamp
beside it (``.<session>.synth.json``) records the same generator settings, a board calibration
when its stamp records the same calibration settings and the calibration.toml it wrote is still
there; the tracking run resumes or is reused through its own manifest.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import time
from collections.abc import Iterator
from pathlib import Path

from jaxpose.config import to_dict
from jaxpose.errors import JaxposeError
from jaxpose.experiment.config import ExperimentConfig, load_experiment
from jaxpose.experiment.report import markdown_report
from jaxpose.io.atomic import write_text
from jaxpose.record.report import json_ready, read_report, write_report
from jaxpose.track.store import file_digest


def _stamp_path(session: Path, what: str) -> Path:
    return session.parent / f".{session.name}.{what}.json"


def _read_stamp(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def ensure_synthetic(cfg: ExperimentConfig) -> bool:
    """Write the synthetic session unless an identical one is already there. True if written.

    A generator setting added since the session was written counts as no change where its
    value is its default (a new setting's default reproduces what the generator did before
    it existed); the stamp is then brought up to date.
    """
    from jaxpose.synth.config import SynthConfig, load_config
    from jaxpose.synth.writer import write_synthetic_session
    from jaxpose.track.store import manifest_differences

    spec = cfg.experiment
    session = spec.session
    want = json_ready(
        {
            "frames": spec.frames,
            "seed": spec.seed,
            "config": None if spec.synth_config is None else file_digest(spec.synth_config),
            "overrides": spec.synth_overrides,
            # the generator's defaults too: a new default makes a new session
            "resolved": to_dict(load_config(spec.synth_config, spec.synth_overrides or None)),
        }
    )
    want = json.loads(json.dumps(want))  # as a stamp reads back
    stamp_file = _stamp_path(session, "synth")
    old = _read_stamp(stamp_file)
    # a stamp without the resolved settings predates them: its defaults are unknown
    known = isinstance(old, dict) and isinstance(old.get("resolved"), dict)
    if known and (session / "session.toml").is_file():
        defaults = json.loads(json.dumps({"resolved": json_ready(to_dict(SynthConfig()))}))
        if not manifest_differences(old, want, defaults):
            if old != want:
                write_text(stamp_file, json.dumps(want))
            return False
    stamp_file.unlink(missing_ok=True)
    # a board calibration of the old session must not be reused for the new one
    _stamp_path(session, "calibration").unlink(missing_ok=True)
    # force: replace what the generator wrote there before (it deletes nothing else, and
    # refuses any folder that is not a synthetic session)
    write_synthetic_session(
        session,
        frames=spec.frames,
        seed=spec.seed,
        config=spec.synth_config,
        overrides=spec.synth_overrides or None,
        force=True,
    )
    write_text(stamp_file, json.dumps(want))
    return True


def ensure_calibration(cfg: ExperimentConfig, *, progress: bool = False) -> str:
    """Provide SESSION/calibration.toml as the config asks; returns what was done.

    ``progress``: show the board detection's progress bar whatever ``[calibration] progress``
    says (the setting is no part of the calibration's stamp either way).
    """
    session = cfg.experiment.session
    target = session / "calibration.toml"
    source = cfg.experiment.calibration_source
    if source == "existing":
        if not target.is_file():
            raise JaxposeError(
                "calibration.toml is missing.",
                file=target,
                fix='Run `jaxpose calibrate` first, or set calibrate = "board".',
            )
        return "existing"
    if source == "truth":
        truth = session / "truth" / "calibration.toml"
        if not truth.is_file():
            raise JaxposeError(
                "the session has no true calibration.",
                file=truth,
                key="experiment.calibrate",
                fix='Use calibrate = "board" for recordings without truth/.',
            )
        if file_digest(target) != file_digest(truth):
            write_text(target, truth.read_text())
        return "truth"
    stamp_file = _stamp_path(session, "calibration")
    want = json_ready({"config": to_dict(cfg.calibration)})
    stamp = _read_stamp(stamp_file)
    if stamp and stamp.get("want") == want and stamp.get("digest") == file_digest(target):
        return "board (reused)"
    from jaxpose.calib.pipeline import calibrate_session

    calib_cfg = dataclasses.replace(cfg.calibration, progress=True) if progress else cfg.calibration
    calibrate_session(session, config=calib_cfg)
    write_text(stamp_file, json.dumps({"want": want, "digest": file_digest(target)}))
    return "board"


@contextlib.contextmanager
def _step(show: bool, number: int, total: int, label: str, spinner: bool) -> Iterator[None]:
    """Say which step runs and, once it ends, how long it took (stderr); a spinner with the
    time elapsed where the step shows no progress of its own."""
    if not show:
        yield
        return
    from rich.console import Console

    console = Console(stderr=True, highlight=False)
    t0 = time.perf_counter()
    if spinner:
        from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

        columns = (SpinnerColumn(), TextColumn(f"[{number}/{total}] {label}"), TimeElapsedColumn())
        with Progress(*columns, console=console, transient=True) as bar:
            bar.add_task(label, total=None)
            yield
    else:
        console.print(f"[{number}/{total}] {label}")
        yield
    console.print(f"[{number}/{total}] {label}: done in {time.perf_counter() - t0:.1f} s")


def run_experiment(
    config_path: str | Path,
    *,
    force: bool = False,
    progress: bool = False,
    plots: bool | None = None,
) -> Path:
    """Run the experiment of one config file; returns the folder holding report.json/report.md.

    ``force`` (or ``[experiment] force``): track afresh, the finished chunks too, even if the
    run folder holds a run made with other settings. ``progress``: say each step on stderr as
    it runs (a spinner with the time elapsed while the session is synthesized, the board
    detection's bar, the tracking bar). ``plots`` (default ``[experiment] plots``): draw the
    run's figures after it.
    """
    from jaxpose.experiment.evaluate import evaluate_run
    from jaxpose.track.pipeline import track_session

    cfg = load_experiment(config_path)
    spec = cfg.experiment
    plots = spec.plots if plots is None else plots
    has_truth = spec.synth or (spec.session / "truth" / "joints.npz").is_file()
    n_steps = int(spec.synth) + 2 + int(has_truth) + int(plots)
    step = 1
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    synthesized = False
    if spec.synth:
        label = f"synthetic session ({spec.frames} frames, seed {spec.seed}): {spec.session}"
        with _step(progress, step, n_steps, label, spinner=True):
            synthesized = ensure_synthetic(cfg)
        step += 1
    elif not (spec.session / "session.toml").is_file():
        raise JaxposeError(
            "the session folder has no session.toml.",
            file=spec.session,
            key="experiment.session",
            fix="Fix the path, or set synth = true to generate one.",
        )
    timings["synth"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    label = f"calibration ({spec.calibration_source})"
    # the board detection shows its own bar; the bundle adjustment after it is quick
    with _step(progress, step, n_steps, label, spinner=False):
        calibration = ensure_calibration(cfg, progress=progress)
    step += 1
    timings["calibrate"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    # a freshly written session makes any run left in it stale
    fresh = force or spec.force or synthesized
    with _step(progress, step, n_steps, f"tracking run '{spec.run}'", spinner=False):
        run_dir = track_session(spec.session, cfg, run_name=spec.run, force=fresh, restart=fresh)
    timings["track"] = time.perf_counter() - t0
    step += 1
    if (spec.session / "truth" / "joints.npz").is_file():
        t0 = time.perf_counter()
        with _step(progress, step, n_steps, "evaluation against the truth", spinner=True):
            evaluate_run(spec.session, spec.run)
        timings["evaluate"] = time.perf_counter() - t0
        step += 1
    if plots:
        from jaxpose.report.plots import plot_run

        t0 = time.perf_counter()
        what = "figures and overlays" if spec.overlays else "figures"
        with _step(progress, step, n_steps, f"{what}: {run_dir / 'plots'}", spinner=True):
            plot_run(spec.session, spec.run, overlays=spec.overlays)
        timings["plots"] = time.perf_counter() - t0
    experiment = {
        "name": spec.name,
        "config": str(cfg.source),
        "session": str(spec.session),
        "session_name": spec.session.name,
        "run": spec.run,
        "synthesized": synthesized,
        "calibration_source": calibration,
        "methods": list(spec.methods),
        "variants": [v.name for v in spec.variants],
        "timings_s": timings,
    }
    report = read_report(run_dir).replace(experiment=experiment)
    write_report(run_dir, report)
    out = spec.output or run_dir
    md = markdown_report(report.to_dict(), title=f"Experiment {spec.name}")
    write_text(run_dir / "report.md", md)
    if out != run_dir:
        write_report(out, report)
        write_text(out / "report.md", md)
    return out
