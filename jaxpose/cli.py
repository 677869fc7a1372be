"""The ``jaxpose`` command line. Every command is a thin shell over one library function."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer

from jaxpose.errors import JaxposeError

app = typer.Typer(
    name="jaxpose",
    help="Multi-view 3D pose tracking of small articulated animals, differentiable, in JAX.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _fail(error: JaxposeError) -> None:
    typer.secho(f"error: {error.message}", err=True, fg=typer.colors.RED)
    raise typer.Exit(code=2)


@app.command()
def synth(
    out: Path = typer.Argument(..., help="Folder to write the synthetic session into."),
    frames: int = typer.Option(100, help="Number of video frames."),
    seed: int = typer.Option(0, help="Random seed."),
    config: Optional[Path] = typer.Option(None, help="Generator config (TOML)."),
) -> None:
    """Write a complete synthetic session with ground truth.

    Example: jaxpose synth demo --frames 20
    """
    from jaxpose.synth.writer import write_synthetic_session

    try:
        path = write_synthetic_session(out, frames=frames, seed=seed, config=config)
    except JaxposeError as e:
        _fail(e)
    typer.echo(f"wrote synthetic session {path}")


@app.command()
def check(session: Path = typer.Argument(..., help="Session folder.")) -> None:
    """Validate a session folder and list every problem.

    Example: jaxpose check demo
    """
    from jaxpose.io.check import check_session

    try:
        problems = check_session(session)
    except JaxposeError as e:
        _fail(e)
    for p in problems:
        typer.echo(str(p))
    if problems:
        typer.secho(f"{len(problems)} problem(s): {session} is not usable.", err=True, fg="red")
        raise typer.Exit(code=1)
    typer.echo(f"{session}: OK")


@app.command()
def calibrate(
    session: Path = typer.Argument(..., help="Session folder with calibration/<camera>/ images."),
    config: Optional[Path] = typer.Option(None, help="Experiment config with a [calibration] table."),
) -> None:
    """Calibrate the rig from board images; writes SESSION/calibration.toml.

    Example: jaxpose calibrate demo
    """
    from jaxpose.calib.pipeline import calibrate_session

    try:
        calibrate_session(session, config=config)
    except JaxposeError as e:
        _fail(e)


@app.command()
def track(
    session: Path = typer.Argument(..., help="Session folder."),
    config: Optional[Path] = typer.Option(None, help="Experiment config (TOML)."),
    run: str = typer.Option("default", help="Run name: output goes to SESSION/runs/RUN/."),
) -> None:
    """Track every joint through the recording.

    Example: jaxpose track demo --run first
    """
    from jaxpose.track.pipeline import track_session

    try:
        track_session(session, config=config, run_name=run)
    except JaxposeError as e:
        _fail(e)


@app.command()
def evaluate(
    session: Path = typer.Argument(..., help="Session folder with truth/."),
    run: str = typer.Option("default", help="Run name."),
) -> None:
    """Compare a run with the session's ground truth.

    Example: jaxpose evaluate demo --run first
    """
    from jaxpose.experiment.evaluate import evaluate_run

    try:
        evaluate_run(session, run)
    except JaxposeError as e:
        _fail(e)


@app.command(name="run")
def run_cmd(config: Path = typer.Argument(..., help="Experiment config (TOML).")) -> None:
    """Run a whole experiment from one config: synth, calibrate, track, evaluate.

    Example: jaxpose run configs/default.toml
    """
    from jaxpose.experiment.run import run_experiment

    try:
        run_experiment(config)
    except JaxposeError as e:
        _fail(e)


@app.command()
def plot(
    session: Path = typer.Argument(..., help="Session folder."),
    run: str = typer.Option("default", help="Run name."),
) -> None:
    """Draw the figures and overlays of a run.

    Example: jaxpose plot demo --run first
    """
    from jaxpose.report.plots import plot_run

    try:
        plot_run(session, run)
    except JaxposeError as e:
        _fail(e)


@app.command()
def annotate(
    session: Path = typer.Argument(..., help="Session folder."),
    port: int = typer.Option(0, help="Port on 127.0.0.1 (0 = any free port)."),
    no_browser: bool = typer.Option(False, help="Do not open a browser."),
) -> None:
    """Click the first frame's joints in a local web page; writes SESSION/init.toml.

    Example: jaxpose annotate demo
    """
    from jaxpose.annotate.server import serve

    try:
        serve(session, port=port, open_browser=not no_browser)
    except JaxposeError as e:
        _fail(e)


def main() -> None:  # pragma: no cover
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
