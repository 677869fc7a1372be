"""The ``jaxpose`` command line. Every command is a thin shell over one library function.

Exit codes: 0 success; 2 bad input (a :class:`~jaxpose.errors.JaxposeError`, or a session that
``check`` finds unusable); 1 an unexpected error (a bug: the traceback is shown with
``--debug`` or ``JAXPOSE_DEBUG=1``); 130 interrupted; 143 SIGTERM (see jaxpose.command_guard).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import typer

from jaxpose.command_guard import STATE, compiling, guard
from jaxpose.console import console, escape, progress, table
from jaxpose.errors import JaxposeError
from jaxpose.summaries import (
    calibration_summary,
    plot_summary,
    session_summary,
    sources_line,
    track_summary,
)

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


def _switch(default: bool, name: str, help: str) -> Any:
    """A boolean option read ``--name/--no-name`` (no value to type, none shown in --help)."""
    return typer.Option(default, f"--{name}/--no-{name}", help=help, metavar="")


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

    STATE["debug"] = debug
    STATE["cache_dir"] = compile_cache.enable() if cache else compile_cache.disable()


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
    animal: str | None = typer.Option(
        None, help="spider (the default) or rodent (DANNCE's 22-node mouse, keypoints only)."
    ),
) -> None:
    """Write a complete synthetic session with ground truth.

    Example: jaxpose synth demo --frames 20
    (keypoints only, fly-sized: jaxpose synth fly --keypoints --no-videos --no-boards --scale 0.05;
    a mouse: jaxpose synth mouse --animal rodent [--scale 10])
    """
    from jaxpose.synth.writer import write_synthetic_session

    given = {"keypoints": keypoints, "videos": videos, "boards": boards, "init": init}
    output = {k: v for k, v in given.items() if v is not None}
    overrides: dict = {"output": output} if output else {}
    if scale is not None:
        overrides["scale"] = scale
    if animal is not None:
        overrides["animal"] = {"kind": animal}
    with guard("synth", writes=out):
        with console().status(f"writing a {frames}-frame synthetic session to {out} ..."):
            path = write_synthetic_session(
                out, frames=frames, seed=seed, config=config, overrides=overrides, force=force
            )
        session_summary(Path(path), "synthetic session written")


@app.command()
def check(session: Path = typer.Argument(..., help="Session folder.")) -> None:
    """Validate a session folder and list every problem (exit 0 only when it is usable).

    Example: jaxpose check demo
    """
    from jaxpose.check import blocking, check_session

    with guard("check"):
        problems = check_session(session)
        out = console()
        for p in problems:
            style = "red" if p.severity == "error" else "yellow"
            out.print(f"[{style}]{escape(str(p))}[/]")
        bad = blocking(problems)  # the verdict `track` and the other commands follow too
        if bad:
            console(stderr=True).print(
                f"[bold red]{len(bad)} problem(s):[/] {escape(str(session))} is not usable; "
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
        out.print(f"observation sources: {sources_line(session)}")
        out.print(f"[green]{escape(str(session))}: OK[/]{notes}")


# what `jaxpose track` reads: board images and truth/ do not stop it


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

    with guard("calibrate", writes=session):
        cfg = load_calibration_config(config)
        compile_cache.enable(cfg.compilation_cache_dir)
        with (
            compiling("calibrate"),
            console().status("calibrating (board detection, then bundle adjustment) ..."),
        ):
            result = calibrate_session(session, config=cfg)
        calibration_summary(Path(session), result)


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
    from jaxpose.stopping import command_line
    from jaxpose.track.pipeline import track_session

    again = command_line(
        "jaxpose", "track", str(session), options=[("--config", config), ("--run", run)]
    )
    with guard("track", resume=again, writes=session / "runs" / run):
        # the run name and the config first: a typo in them is told before the session check
        check_run_name(run)
        if config is not None:
            config = resolve_config(config, session)
        from jaxpose.check.before_command import TRACK_AREAS, refuse_unusable, track_needs

        refuse_unusable(session, areas=TRACK_AREAS, need=track_needs(session))
        with compiling("track"):
            run_dir = track_session(
                session,
                config=config,
                run_name=run,
                force=force,
                restart=force,
                allow_degraded=True if allow_degraded else None,
            )
        track_summary(Path(run_dir))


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

    with guard("evaluate"):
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
    table(f"batch: {sum(r.ok for r in results)} of {len(results)} sessions", columns, rows)
    console().print(f"summary: {escape(str(out / 'batch.md'))}")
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

    with guard("run"):
        if not config.is_file():
            raise JaxposeError("config file not found.", file=config, fix="Check the path.")
        from jaxpose.experiment.batch import is_batch

        if is_batch(config):
            return _run_batch(config, scheduler, workers, force)
        with compiling("run"):
            out = run_experiment(config, force=force, progress=progress, plots=plots)
        track_summary(Path(out))
        report = Path(out) / "report.md"
        if report.is_file():
            console().print(f"report: {escape(str(report))}")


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

    with guard("plot", writes=session / "runs" / run):
        with progress("drawing figures and overlays") as advance:
            paths = plot_run(session, run, overlays=overlays, ellipses=ellipses, progress=advance)
        plot_summary(Path(session), run, paths)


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

    with guard("export", writes=out or session / "runs" / run / "export"):
        result = export_files(session, run, to, out_dir=out, method=method)
        table(
            f"exported run {run}",
            ["file", "bytes"],
            [[escape(str(p)), p.stat().st_size] for p in result.written],
        )
        folder = escape(str(result.written[0].parent))
        if result.replaced:
            names = ", ".join(p.name for p in result.replaced)
            console().print(f"replaced the earlier export's {names} in {folder}")
        if result.left:
            names = ", ".join(p.name for p in result.left)
            console().print(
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

    with guard("annotate"):
        serve(session, port=port, open_browser=browser)


@app.command(name="import")
def import_(
    kind: str = typer.Argument(..., help="dannce, deepfly3d, sleap-anipose or anipose."),
    src: Path = typer.Argument(..., help="The lab's files (read only, never modified)."),
    dest: Path = typer.Argument(..., help="The new session folder."),
    size: tuple[int, int] | None = typer.Option(
        None, help="dannce, deepfly3d: the images' width and height (where the file lacks them)."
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
    """Make a jaxpose session from a lab's layout (DANNCE, DeepFly3D, sleap-anipose, anipose).

    Example: jaxpose import dannce dannce-mouse/label3d_dannce.mat mouse --size 1152 1024
    """
    from jaxpose.importers import import_session, print_import_summary

    with guard("import"):
        notes = import_session(
            kind, src, dest, force=force, size=size, skeleton_file=skeleton,
            noise_seed=noise_seed, trial=trial, videos=videos, fps=fps,
        )  # fmt: skip
        print_import_summary(kind, dest, notes)


def main() -> None:  # pragma: no cover
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
