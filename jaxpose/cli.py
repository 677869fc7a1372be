"""The ``jaxpose`` command line. Every command is a thin shell over one library function.

Exit codes: 0 success; 2 bad input (a :class:`~jaxpose.errors.JaxposeError`, or a session that
``check`` finds unusable); 1 an unexpected error (a bug: the traceback is shown with
``--debug`` or ``JAXPOSE_DEBUG=1``); 130 interrupted.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import json
import os
import sys
import traceback
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import typer

from jaxpose.errors import JaxposeError

app = typer.Typer(
    name="jaxpose",
    help=(
        "Multi-view 3D pose tracking of small articulated animals, differentiable, in JAX.\n\n"
        "A typical session: jaxpose synth demo; jaxpose check demo; jaxpose calibrate demo; "
        "jaxpose annotate demo; jaxpose track demo; jaxpose evaluate demo; jaxpose plot demo."
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

_state: dict[str, Any] = {"debug": False, "command": "", "cache_dir": None}


def _switch(default: bool, name: str, help: str) -> Any:
    """A boolean option read ``--name/--no-name`` (no value to type, none shown in --help)."""
    return typer.Option(default, f"--{name}/--no-{name}", help=help, metavar="")


# OSErrors of the user's setup, not of jaxpose: no permission, read-only, disk or quota full
_SETUP_ERRNOS = (errno.EACCES, errno.EPERM, errno.EROFS, errno.ENOSPC, errno.EDQUOT)


def _debug() -> bool:
    return _state["debug"] or os.environ.get("JAXPOSE_DEBUG", "") not in ("", "0")


def _console(stderr: bool = False):
    from rich.console import Console

    return Console(stderr=stderr, highlight=False, soft_wrap=True)


@app.callback()
def _main(
    debug: bool = _switch(
        False, "debug", "Show the full traceback of unexpected errors (or JAXPOSE_DEBUG=1)."
    ),
    cache: bool = _switch(
        True,
        "cache",
        "Reuse the fits compiled by earlier runs (in JAXPOSE_CACHE_DIR, else the per-user "
        "cache folder); --no-cache compiles afresh (or JAXPOSE_NO_CACHE=1).",
    ),
) -> None:
    """Multi-view 3D pose tracking of small articulated animals, differentiable, in JAX."""
    from jaxpose import compile_cache

    _state["debug"] = debug
    _state["cache_dir"] = compile_cache.enable() if cache else compile_cache.disable()


def _compile_notice(command: str) -> contextlib.AbstractContextManager:
    """Says once per machine (and JAX version) that `command` compiles, and for how long."""
    from jaxpose.compile_cache import compile_notice

    say = _console(stderr=True).print
    return compile_notice(command, _state.get("cache_dir"), lambda m: say(f"[dim]{_escape(m)}[/]"))


@contextlib.contextmanager
def _guard(command: str) -> Iterator[None]:
    """Turn errors into one paragraph and an exit code (see the module docstring)."""
    try:
        yield
    except typer.Exit:
        raise
    except JaxposeError as e:
        _console(stderr=True).print(f"[bold red]error:[/] {_escape(e.message)}")
        if _debug():
            traceback.print_exc()
        raise typer.Exit(code=2) from None
    except KeyboardInterrupt:
        _console(stderr=True).print(
            f"[yellow]interrupted:[/] `jaxpose {command}` stopped. Finished work is kept; "
            "run the same command again to continue where it stopped."
        )
        raise typer.Exit(code=130) from None
    except Exception as e:  # noqa: BLE001 - the last line of defence: one paragraph, exit 1
        if isinstance(e, OSError) and e.errno in _SETUP_ERRNOS:
            # a folder the user cannot write (read-only session, full disk): not a bug
            where = f"{e.filename}: " if e.filename else ""
            _console(stderr=True).print(
                f"[bold red]error:[/] {_escape(where)}cannot be written ({_escape(e.strerror)}). "
                "Make it writable (or free space), or work on a copy in a folder you can write."
            )
            raise typer.Exit(code=2) from None
        if _debug():
            traceback.print_exc()
            advice = "please report it with the traceback above."
        else:
            advice = (
                "run it again with --debug (or JAXPOSE_DEBUG=1) to see the traceback, "
                "and please report it."
            )
        _console(stderr=True).print(
            f"[bold red]unexpected error[/] in `jaxpose {command}`: {type(e).__name__}: "
            f"{_escape(_one_line(str(e)))}. This is most likely a bug in jaxpose, not a "
            f"problem with your data: {advice}"
        )
        raise typer.Exit(code=1) from None


def _escape(text: str) -> str:
    from rich.markup import escape

    return escape(text)


def _one_line(text: str, limit: int = 300) -> str:
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


@contextlib.contextmanager
def _progress(label: str) -> Iterator[Any]:
    """A rich progress bar; yields ``advance(done, total)`` for the library's callbacks."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    columns = (
        f"[progress.description]{label}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
    )
    with Progress(*columns, console=_console(stderr=True), transient=True) as bar:
        task = bar.add_task(label, total=None)

        def advance(done: int, total: int) -> None:
            bar.update(task, completed=done, total=total)

        yield advance


def _table(title: str, columns: list[str], rows: list[list[Any]]) -> None:
    from rich.table import Table

    table = Table(title=title, title_justify="left")
    for i, col in enumerate(columns):
        table.add_column(col, justify="left" if i == 0 else "right")
    for row in rows:
        table.add_row(*(_fmt(v) for v in row))
    _console().print(table)


def _fmt(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.3g}" if abs(value) >= 1000 or abs(value) < 0.01 else f"{value:.3f}"
    return _escape(str(value))


# -- commands -------------------------------------------------------------------------------


@app.command()
def synth(
    out: Path = typer.Argument(..., help="Folder to write the synthetic session into."),
    frames: int = typer.Option(100, min=1, help="Number of video frames."),
    seed: int = typer.Option(0, help="Random seed."),
    config: Path | None = typer.Option(None, help="Generator config (TOML)."),
    keypoints: bool | None = typer.Option(
        None,
        "--keypoints/--no-keypoints",
        metavar="",
        help="Write keypoints/<camera>.csv (DeepLabCut layout) with a network's errors.",
    ),
    videos: bool | None = typer.Option(
        None,
        "--videos/--no-videos",
        metavar="",
        help="Render the video frames (off: keypoints only).",
    ),
    boards: bool | None = typer.Option(
        None,
        "--boards/--no-boards",
        metavar="",
        help="Render board images (off: the true rig is written as calibration.toml).",
    ),
    init: bool | None = typer.Option(
        None, "--init/--no-init", metavar="", help="Write init.toml (frame 0 clicked by hand)."
    ),
    scale: float | None = typer.Option(
        None,
        help="Shrink animal, rig and board together (0.05: a fly-sized rig, 20x the px per mm).",
    ),
    force: bool = typer.Option(
        False,
        "--force/--no-force",
        metavar="",
        help="Replace a synthetic session in OUT (only the files synth wrote are deleted).",
    ),
) -> None:
    """Write a complete synthetic session with ground truth.

    Example: jaxpose synth demo --frames 20
    (keypoints only, fly-sized: jaxpose synth fly --keypoints --no-videos --no-boards --scale 0.05)
    """
    from jaxpose.synth.writer import write_synthetic_session

    given = {"keypoints": keypoints, "videos": videos, "boards": boards, "init": init}
    output = {k: v for k, v in given.items() if v is not None}
    overrides: dict = {"output": output} if output else {}
    if scale is not None:
        overrides["scale"] = scale
    with _guard("synth"):
        with _console().status(f"writing a {frames}-frame synthetic session to {out} ..."):
            path = write_synthetic_session(
                out, frames=frames, seed=seed, config=config, overrides=overrides, force=force
            )
        _session_summary(Path(path), "synthetic session written")


def _session_summary(path: Path, title: str) -> None:
    from jaxpose.io.session import load_session

    session = load_session(path)
    rows = []
    for cam in session.cameras:
        source = session.video_source(cam)
        n = "-"
        if source is not None and source.is_dir():
            n = sum(1 for _ in source.iterdir())
        rows.append([cam, "" if source is None else source.relative_to(path).as_posix(), n])
    _table(f"{title}: {path}", ["camera", "video", "frames"], rows)


@app.command()
def check(session: Path = typer.Argument(..., help="Session folder.")) -> None:
    """Validate a session folder and list every problem (exit 0 only when it is usable).

    Example: jaxpose check demo
    """
    from jaxpose.check import blocking, check_session

    with _guard("check"):
        problems = check_session(session)
        console = _console()
        for p in problems:
            style = "red" if p.severity == "error" else "yellow"
            console.print(f"[{style}]{_escape(str(p))}[/]")
        bad = blocking(problems)  # the verdict `track` and the other commands follow too
        if bad:
            _console(stderr=True).print(
                f"[bold red]{len(bad)} problem(s):[/] {_escape(str(session))} is not usable; "
                "fix the files named above and run `jaxpose check` again."
            )
            raise typer.Exit(code=2)
        kinds = (
            ("defect", "damaged-frame problem(s): tracking leaves those views out of those frames"),
            ("warning", "warning(s)"),
            ("advice", "advice note(s)"),
        )
        counts = [
            f"{n} {label}"
            for kind, label in kinds
            if (n := sum(p.severity == kind for p in problems))
        ]
        notes = f" ({', '.join(counts)})" if counts else ""
        console.print(f"observation sources: {_sources_line(session)}")
        console.print(f"[green]{_escape(str(session))}: OK[/]{notes}")


def _sources_line(session: Path) -> str:
    """What `track` will observe: the videos (image front end), the keypoints, or both."""
    from jaxpose.check import keypoint_files, observation_sources
    from jaxpose.io.session import load_session

    parsed = load_session(session)
    sources = observation_sources(parsed)
    parts = []
    if "videos" in sources:
        parts.append("videos (the image front end)")
    if "keypoints" in sources:
        cams = list(keypoint_files(parsed))
        parts.append(f"keypoints ({len(cams)} of {parsed.n_cams} cameras: {', '.join(cams)})")
    return " + ".join(parts) or "none"


# what `jaxpose track` reads: board images and truth/ do not stop it
_TRACK_AREAS = ("session", "videos", "rig", "init", "keypoints")


def _refuse_unusable(session: Path, *, areas: tuple[str, ...], need: tuple[str, ...]) -> None:
    """Check the session first, so that every problem is listed at once and nothing is written.

    Errors in ``areas`` stop the command, as do warnings about the files in ``need`` (not made
    yet); damaged frames are listed and the command goes on (those views are left out).
    """
    from jaxpose.check import blocking, check_session

    problems = check_session(session)
    bad = blocking(problems, areas) + [
        dataclasses.replace(p, severity="error")
        for p in problems
        if p.severity == "warning" and p.file.name in need
    ]
    console = _console(stderr=True)
    damaged = [p for p in problems if p.severity == "defect" and p.area in areas]
    for p in damaged:
        console.print(f"[yellow]{_escape(str(p))}[/]")
    if bad:
        for p in bad:
            console.print(f"[red]{_escape(str(p))}[/]")
        raise JaxposeError(
            f"{len(bad)} problem(s) listed above; nothing was written.",
            file=session,
            fix="Fix them (`jaxpose check` lists them again) and rerun.",
        )
    advice = [p for p in problems if p.severity == "advice" and p.area in areas]
    if advice:
        console.print(
            f"[yellow]{len(advice)} advice note(s) on the input ({advice[0].message.split(':')[0]}"
            f"{', ...' if len(advice) > 1 else ''}): `jaxpose check` lists them.[/]"
        )
    if damaged:
        console.print(
            f"[yellow]{len(damaged)} damaged-frame problem(s): tracking goes on without "
            "those views in those frames (they are flagged in the report).[/]"
        )


@app.command()
def calibrate(
    session: Path = typer.Argument(..., help="Session folder with calibration/<camera>/ images."),
    # help texts are rich markup: a literal [table] needs its bracket escaped
    config: Path | None = typer.Option(
        None, help=r"Experiment config with a \[calibration] table."
    ),
) -> None:
    """Calibrate the rig from board images; writes SESSION/calibration.toml.

    Example: jaxpose calibrate demo
    """
    from jaxpose import compile_cache
    from jaxpose.calib.config import load_calibration_config
    from jaxpose.calib.pipeline import calibrate_session

    with _guard("calibrate"):
        cfg = load_calibration_config(config)
        compile_cache.enable(cfg.compilation_cache_dir)
        with (
            _compile_notice("calibrate"),
            _console().status("calibrating (board detection, then bundle adjustment) ..."),
        ):
            result = calibrate_session(session, config=cfg)
        _calibration_summary(Path(session), result)


def _calibration_summary(session: Path, result: Any) -> None:
    from jaxpose.io.rigfile import read_rig

    path = session / "calibration.toml"
    if not path.is_file():
        return
    rig, metadata = read_rig(path)
    columns, per_camera = _per_camera_metadata(metadata, rig.names)
    rows = [[cam] + [per_camera[c].get(cam) for c in columns] for cam in rig.names]
    _table(f"calibration written: {path}", ["camera", *columns], rows)
    scalars = {
        k: v
        for k, v in metadata.items()
        if isinstance(v, (int, float)) and not isinstance(v, bool) or k == "reference_camera"
    }
    if scalars:
        _console().print(", ".join(f"{k} = {_fmt(v)}" for k, v in scalars.items()))
    worst = metadata.get("board_worst_instants")
    if worst:
        _console().print(f"worst board instants: {_escape('; '.join(worst))}")


def _per_camera_metadata(metadata: dict, cameras: tuple[str, ...]):
    """Metadata entries that hold one value per camera (a table keyed by camera, or a list)."""
    columns: list[str] = []
    values: dict[str, dict[str, Any]] = {}
    for key, value in metadata.items():
        if isinstance(value, dict) and set(value) & set(cameras):
            flat = {c: v for c, v in value.items() if isinstance(v, (int, float, str))}
            if flat:
                columns.append(key)
                values[key] = flat
        elif (
            isinstance(value, list)
            and len(value) == len(cameras)
            and all(isinstance(v, (int, float)) for v in value)
        ):
            columns.append(key)
            values[key] = dict(zip(cameras, value, strict=True))
    for cam in cameras:
        table = metadata.get(cam)
        if isinstance(table, dict):
            for key, v in table.items():
                if isinstance(v, (int, float, str)):
                    if key not in values:
                        columns.append(key)
                        values[key] = {}
                    values[key][cam] = v
    return columns, values


@app.command()
def track(
    session: Path = typer.Argument(..., help="Session folder."),
    config: Path | None = typer.Option(None, help="Experiment config (TOML)."),
    run: str = typer.Option("default", help="Run name: output goes to SESSION/runs/RUN/."),
    force: bool = _switch(
        False,
        "force",
        "Start afresh, its finished chunks too, even if RUN holds a run made with other settings.",
    ),
    allow_degraded: bool = typer.Option(
        False,
        "--allow-degraded/--no-allow-degraded",
        metavar="",
        help="Write the poses even when the run could not do its job (most legs failed or "
        "every frame flagged); without it such a run exits 2 naming the causes.",
    ),
) -> None:
    """Track every joint through the recording (resumes an interrupted run).

    From the videos (the image front end), from 2D keypoints (keypoints/, DeepLabCut or
    SLEAP; no videos needed, no init.toml needed), or from both.

    Example: jaxpose track demo --run first
    """
    from jaxpose.experiment.config import resolve_config
    from jaxpose.io.session import check_run_name
    from jaxpose.track.pipeline import track_session

    with _guard("track"):
        # the run name and the config first: a typo in them is told before the session check
        check_run_name(run)
        if config is not None:
            config = resolve_config(config, session)
        _refuse_unusable(session, areas=_TRACK_AREAS, need=_track_needs(session))
        with _compile_notice("track"):
            run_dir = track_session(
                session,
                config=config,
                run_name=run,
                force=force,
                restart=force,
                allow_degraded=True if allow_degraded else None,
            )
        _track_summary(Path(run_dir))


def _track_needs(session: Path) -> tuple[str, ...]:
    """The files whose absence stops `track`: a keypoints session without videos needs
    neither videos nor init.toml (the animal is measured on the detections)."""
    from jaxpose.check import observation_sources
    from jaxpose.io.session import load_session

    try:
        sources = observation_sources(load_session(session))
    except JaxposeError:
        sources = []  # session.toml's own error is listed by the check
    if sources == ["keypoints"]:
        return ("calibration.toml",)
    # the image front end starts from the clicked reference marks
    return ("videos", "init.toml", "calibration.toml")


def _track_summary(run_dir: Path) -> None:
    report_file = run_dir / "report.json"
    if not report_file.is_file():
        _console().print(f"run folder: {_escape(str(run_dir))}")
        return
    report = json.loads(report_file.read_text())
    ms = report.get("ms_per_frame") or {}
    convergence = report.get("convergence") or {}
    rows = [["frames", report.get("n_frames")], ["frames lost", report.get("frames_lost")]]
    for name, value in ms.items():
        rows.append([f"ms/frame ({name})", value])
    for name, c in convergence.items():
        if isinstance(c, dict) and c.get("total"):
            rows.append([f"solved legs ({name})", f"{c.get('solved')}/{c.get('total')}"])
            rows.append([f"mean solver steps ({name})", c.get("mean_steps")])
            rows.append([f"leg-frames at the step budget ({name})", c.get("at_step_budget")])
    if report.get("resumed"):
        rows.append(["resumed after chunks", report.get("chunks_finished_before_this_call")])
    rows.append(["flagged frames", len(report.get("flagged_frames") or [])])
    seq = report.get("sequence") or {}
    shares = [v["frames_share"] for v in (seq.get("per_leg") or {}).values() if "frames_share" in v]
    if shares:
        import numpy as np

        from jaxpose.track.sequence import span

        # how much of the anatomy the frames placed (the rest is the clicks')
        height = np.array([s["root_height"] for s in shares])
        across = np.array([sum(s["root_horizontal"]) / 2 for s in shares])
        rows.append(["roots' place from the frames, horizontal", span(across, ".0%")])
        rows.append(["roots' height from the frames", span(height, ".0%")])
    _table(f"run written: {run_dir}", ["", "value"], rows)
    from jaxpose.track.node_support import unplaced_lines

    for line in unplaced_lines(report.get("nodes")):
        _console().print(f"warning: {_escape(line)}")
    if seq.get("note"):
        _console().print(f"note (sequence): {_escape(seq['note'])}")


@app.command()
def evaluate(
    session: Path = typer.Argument(..., help="Session folder."),
    run: str = typer.Option("default", help="Run name."),
    leave_one_out: bool = _switch(
        True, "leave-one-out", "Refit without each camera in turn and score it (truth-free)."
    ),
) -> None:
    """Evaluate a run: against truth/ where the session has it, and, truth-free, each camera
    left out of the fit and the edges' length spreads; into its report.json and report.md.

    Example: jaxpose evaluate demo --run first
    """
    from jaxpose.experiment.evaluate import evaluate_run

    with _guard("evaluate"):
        evaluate_run(session, run, leave_one_out=leave_one_out)


def _run_batch(config: Path, scheduler: str | None, workers: int | None, force: bool) -> None:
    """A batch config (``[experiment] sessions``): every session on Dask, one summary table."""
    from jaxpose.experiment.batch import run_batch

    out, results = run_batch(config, scheduler=scheduler, workers=workers, force=force)
    rows = [
        [
            Path(r.session).name,
            "ok" if r.ok else f"failed ({r.step})",
            r.frames,
            r.mean_mm,
            r.seconds,
            r.message or "",
        ]
        for r in results
    ]
    columns = ["session", "result", "frames", "mean error (mm)", "s", "message"]
    _table(f"batch: {sum(r.ok for r in results)} of {len(results)} sessions", columns, rows)
    _console().print(f"summary: {_escape(str(out / 'batch.md'))}")
    if not all(r.ok for r in results):
        raise typer.Exit(1)


@app.command(name="run")
def run_cmd(
    config: Path = typer.Argument(..., help="Experiment config (TOML)."),
    scheduler: str | None = typer.Option(
        None,
        "--scheduler",
        metavar="ADDRESS",
        help="Run a batch ([experiment] sessions) on this Dask scheduler (default: a "
        "LocalCluster on this machine).",
    ),
    workers: int | None = typer.Option(
        None, "--workers", min=1, help="A batch's LocalCluster workers (default: one per core)."
    ),
    force: bool = _switch(
        False,
        "force",
        "Track afresh (the finished chunks too), even if the run holds a run made with other "
        "settings; a batch's sessions only start afresh where their settings changed (a "
        "task restarted after a worker died resumes).",
    ),
    progress: bool = _switch(True, "progress", "Say each step as it runs, with progress bars."),
    plots: bool | None = typer.Option(
        None,
        "--plots/--no-plots",
        metavar="",
        help="Draw the run's figures after it (default: \\[experiment] plots, true).",
    ),
) -> None:
    """Run a whole experiment from one config: synth, calibrate, track, evaluate.

    Example: jaxpose run configs/default.toml --force
    """
    from jaxpose.experiment.run import run_experiment

    with _guard("run"):
        if not config.is_file():
            raise JaxposeError("config file not found.", file=config, fix="Check the path.")
        from jaxpose.experiment.batch import is_batch

        if is_batch(config):
            return _run_batch(config, scheduler, workers, force)
        with _compile_notice("run"):
            out = run_experiment(config, force=force, progress=progress, plots=plots)
        _track_summary(Path(out))
        report = Path(out) / "report.md"
        if report.is_file():
            _console().print(f"report: {_escape(str(report))}")


@app.command()
def plot(
    session: Path = typer.Argument(..., help="Session folder."),
    run: str = typer.Option("default", help="Run name."),
    overlays: bool = _switch(True, "overlays", "Also draw the reprojected skeletons (overlays/)."),
    ellipses: bool = _switch(
        False,
        "ellipses",
        "Ring each joint in the overlays with the outline of its 90% ellipsoid (joints_cov).",
    ),
) -> None:
    """Draw the figures (plots/) and overlays (overlays/) of a run, with gait figures.

    Example: jaxpose plot demo --run first
    """
    from jaxpose.report.plots import plot_run

    with _guard("plot"):
        with _progress("drawing figures and overlays") as advance:
            paths = plot_run(session, run, overlays=overlays, ellipses=ellipses, progress=advance)
        _plot_summary(Path(session), run, paths)


def _plot_summary(session: Path, run: str, paths: list[Path]) -> None:
    gait_file = session / "runs" / run / "plots" / "gait.json"
    if gait_file.is_file():
        gait = json.loads(gait_file.read_text())
        rows = [
            [
                leg,
                g.get("steps"),
                g.get("step_frequency_hz"),
                g.get("stride_length_mm"),
                g.get("duty_factor"),
            ]
            for leg, g in gait.get("legs", {}).items()
        ]
        _table(f"gait of {run}", ["leg", "steps", "step freq (Hz)", "stride (mm)", "duty"], rows)
    folders = sorted({p.parent for p in paths})
    _console().print(
        f"wrote {len(paths)} file(s) in " + ", ".join(_escape(str(f)) for f in folders)
    )


@app.command()
def export(
    session: Path = typer.Argument(..., help="Session folder."),
    run: str = typer.Option("default", help="Run name."),
    to: list[str] = typer.Option(
        ...,
        "--to",
        help="Format: nwb, c3d, netcdf (movement) or angles (CSV); repeat or comma-separate.",
    ),
    out: Path | None = typer.Option(
        None, help="Folder for the files (default SESSION/runs/RUN/export)."
    ),
    method: str = typer.Option("joints", help="Which poses.npz array (joints = the run's result)."),
) -> None:
    """Export a run's poses to NWB, C3D, a movement netCDF and a joint-angle CSV.

    Example: jaxpose export demo --run first --to nwb --to c3d,netcdf,angles
    """
    from jaxpose.export import export_files

    with _guard("export"):
        result = export_files(session, run, to, out_dir=out, method=method)
        _table(
            f"exported run {run}",
            ["file", "bytes"],
            [[_escape(str(p)), p.stat().st_size] for p in result.written],
        )
        folder = _escape(str(result.written[0].parent))
        if result.replaced:
            names = ", ".join(p.name for p in result.replaced)
            _console().print(f"replaced the earlier export's {names} in {folder}")
        if result.left:
            names = ", ".join(p.name for p in result.left)
            _console().print(
                f"[yellow]note:[/] {folder} also holds {names} of an earlier export, "
                "not rewritten now (it may be of another run or method)"
            )


@app.command()
def annotate(
    session: Path = typer.Argument(..., help="Session folder (needs calibration.toml)."),
    port: int = typer.Option(0, help="Port on 127.0.0.1 (0 = any free port)."),
    browser: bool = _switch(True, "browser", "Open the page in a browser."),
) -> None:
    """Click the first frame's joints in a local web page; writes SESSION/init.toml.

    Example: jaxpose annotate demo
    """
    from jaxpose.annotate.server import serve

    with _guard("annotate"):
        serve(session, port=port, open_browser=browser)


@app.command(name="import")
def import_(
    kind: str = typer.Argument(..., help="dannce, sleap-anipose or anipose."),
    src: Path = typer.Argument(..., help="The lab's files (read only, never modified)."),
    dest: Path = typer.Argument(..., help="The new session folder."),
    size: tuple[int, int] | None = typer.Option(
        None, help="dannce: the images' width and height (the .mat does not hold them)."
    ),
    skeleton: Path | None = typer.Option(None, help="dannce: the skeleton .mat to use."),
    noise_seed: int | None = typer.Option(
        None, help="dannce: add 1 px noise, 5% missing, 2% outliers to the 2D with this seed."
    ),
    trial: str | None = typer.Option(None, help="anipose: the trial (video name) to import."),
    videos: bool = _switch(False, "videos", "Copy the recording's videos too."),
    fps: float | None = typer.Option(None, help="The recording's frame rate."),
    force: bool = _switch(False, "force", "Replace DEST if it holds files."),
) -> None:
    """Make a jaxpose session from a lab's layout (DANNCE, sleap-anipose, anipose).

    Example: jaxpose import dannce dannce-mouse/label3d_dannce.mat mouse --size 1152 1024
    """
    from jaxpose.importers import import_session, print_import_summary

    with _guard("import"):
        notes = import_session(
            kind, src, dest, force=force, size=size, skeleton_file=skeleton,
            noise_seed=noise_seed, trial=trial, videos=videos, fps=fps,
        )  # fmt: skip
        print_import_summary(kind, dest, notes)


def main() -> None:  # pragma: no cover
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
