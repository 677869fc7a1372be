"""`jaxpose run` over many sessions: one Dask task graph, on a laptop or on a cluster.

An experiment config whose ``[experiment]`` table lists ``sessions`` (folders or glob patterns,
relative to the config file) instead of one ``session`` runs as a batch::

    [experiment]
    name = "archive"
    sessions = ["recordings/2026-*", "extra/spider-07"]
    calibrate = "existing"        # or "board", "truth", as for one session
    output = "out/archive"        # batch.json and batch.md (default: out/NAME beside the config)

Each session is a chain of three tasks, calibrate -> track -> evaluate (the evaluation only
where the session has truth/); the chains run in parallel, one per worker thread. With
``[track] frontend_workers`` above 1 the track task hands the front end's per-view work of its
frames to the cluster as tasks of their own (:mod:`jaxpose.track.split`), a few pieces of
frames in flight, and associates and fits them in frame order. The track
task is the resumable tracking loop: each finished chunk is saved with the front end's state,
so a task restarted after its worker died (Dask reschedules it) goes on after the last saved
chunk and recomputes none. A session that fails is reported with its message; the others
finish. ``scheduler`` attaches to a running Dask scheduler (for instance one that
``dask-jobqueue`` started on a SLURM cluster); without one a ``LocalCluster`` is started with
one single-threaded worker process per core.
"""

from __future__ import annotations

import contextlib
import copy
import glob
import json
import os
import time
import uuid
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from jaxpose.errors import JaxposeError
from jaxpose.experiment.config import ExperimentConfig, experiment_from_dict, load_raw
from jaxpose.io.atomic import write_text


@dataclass(frozen=True)
class SessionResult:
    """One session of a batch.

    Attributes:
        session: the session folder.
        ok: every step finished.
        step: the step that failed ("calibrate", "track", "evaluate"), or "done".
        message: the failure's message (None when ok).
        run_dir: the run folder (None when tracking did not finish).
        calibration: what the calibration step did.
        frames: frames tracked.
        mean_mm: the final method's mean joint error against the truth (None without truth).
        seconds: wall time of the session's steps on their workers.
    """

    session: str
    ok: bool
    step: str
    message: str | None = None
    run_dir: str | None = None
    calibration: str | None = None
    frames: int | None = None
    mean_mm: float | None = None
    seconds: float = 0.0


@dataclass(frozen=True)
class Batch:
    """A parsed batch config: one ExperimentConfig per session, and where the summary goes."""

    name: str
    source: Path
    output: Path
    sessions: tuple[ExperimentConfig, ...]


def is_batch(config_path: str | Path) -> bool:
    """Whether the config lists ``[experiment] sessions`` (a batch) rather than one session."""
    experiment = load_raw(Path(config_path).resolve()).get("experiment")
    return isinstance(experiment, dict) and "sessions" in experiment


def _expand(patterns: Any, base: Path, file: Path) -> list[Path]:
    key = "experiment.sessions"
    if isinstance(patterns, str):
        patterns = [patterns]
    if not isinstance(patterns, list) or not patterns:
        raise JaxposeError(
            "must be a non-empty list of session folders or glob patterns.", file=file, key=key
        )
    found: list[Path] = []
    for i, pattern in enumerate(patterns):
        if not isinstance(pattern, str) or not pattern:
            raise JaxposeError("must be a folder or a glob pattern.", file=file, key=f"{key}[{i}]")
        full = str(base / os.path.expanduser(pattern))
        matches = sorted(glob.glob(full)) if glob.has_magic(full) else [full]
        folders = [Path(m).resolve() for m in matches if (Path(m) / "session.toml").is_file()]
        if not folders:
            raise JaxposeError(
                f"'{pattern}' names no session folder (none with a session.toml).",
                file=file,
                key=f"{key}[{i}]",
                fix="Fix the path or pattern (relative to the config file).",
            )
        found.extend(f for f in folders if f not in found)
    return found


def load_batch(config_path: str | Path) -> Batch:
    """Read a batch config: each listed session gets the config's other settings."""
    path = Path(config_path).resolve()
    raw = load_raw(path)
    experiment = dict(raw.get("experiment") or {})
    patterns = experiment.pop("sessions", None)
    for key in ("session", "synth"):
        if experiment.get(key):
            raise JaxposeError(
                f"a batch (sessions = [...]) takes no '{key}'.",
                file=path,
                key=f"experiment.{key}",
                fix="List every session folder in sessions, or drop sessions to run one.",
            )
    sessions = _expand(patterns, path.parent, path)
    name = str(experiment.get("name", path.stem))
    output = experiment.pop("output", None)  # the batch's, not each session's report folder
    output = Path(output) if output else path.parent / "out" / name
    configs = []
    for session in sessions:
        data = copy.deepcopy(raw)
        data["experiment"] = {**experiment, "session": str(session)}
        configs.append(experiment_from_dict(data, path))
    return Batch(name, path, output, tuple(configs))


# --------------------------------------------------------------------- the tasks (on workers)
def _failure(cfg: ExperimentConfig, step: str, error: BaseException, t0: float) -> dict:
    message = error.message if isinstance(error, JaxposeError) else f"{type(error).__name__}: "
    if not isinstance(error, JaxposeError):
        message += str(error)
    return asdict(
        SessionResult(
            str(cfg.experiment.session), False, step, message, seconds=time.perf_counter() - t0
        )
    )


def calibrate_task(cfg: ExperimentConfig) -> dict:
    """The session's calibration as its config asks (see ``run.ensure_calibration``)."""
    from jaxpose.experiment.run import ensure_calibration

    t0 = time.perf_counter()
    try:
        if not (cfg.experiment.session / "session.toml").is_file():
            raise JaxposeError(
                "the session folder has no session.toml.", file=cfg.experiment.session
            )
        done = ensure_calibration(cfg)
    except Exception as e:  # reported in the summary; the other sessions go on
        return _failure(cfg, "calibrate", e, t0)
    return {"ok": True, "calibration": done, "seconds": time.perf_counter() - t0}


def track_task(cfg: ExperimentConfig, calibrated: dict) -> dict:
    """The tracking run (resumes after the last saved chunk: a restarted task redoes none)."""
    from jaxpose.track.pipeline import track_session

    if not calibrated["ok"]:
        return calibrated
    t0 = time.perf_counter()
    spec = cfg.experiment
    try:
        with contextlib.ExitStack() as stack:
            submit = None
            if cfg.track.frontend_workers > 1:
                # the views go to the cluster's workers as tasks of their own (this task
                # secedes while it waits; a worker process cannot start processes of its own)
                from distributed import worker_client

                client = stack.enter_context(worker_client())

                def submit(fn, *args):
                    return client.submit(fn, *args, pure=False)

            run_dir = track_session(
                spec.session, cfg, spec.run, force=spec.force, progress=False, submit=submit
            )
    except Exception as e:
        failed = _failure(cfg, "track", e, t0)
        failed["calibration"] = calibrated["calibration"]
        return failed
    seconds = calibrated["seconds"] + time.perf_counter() - t0
    return {**calibrated, "run_dir": str(run_dir), "seconds": seconds}


def evaluate_task(cfg: ExperimentConfig, tracked: dict) -> dict:
    """Errors against truth/ where the session has it; the session's summary row."""
    from jaxpose.experiment.evaluate import evaluate_run
    from jaxpose.record.report import read_report

    if not tracked.get("ok", True) or "run_dir" not in tracked:
        return tracked
    t0 = time.perf_counter()
    spec = cfg.experiment
    mean = None
    try:
        if (spec.session / "truth" / "joints.npz").is_file():
            evaluate_run(spec.session, spec.run)
        report = read_report(Path(tracked["run_dir"]))
        methods = (report.evaluation or {}).get("methods") or {}
        final = methods.get(cfg.fit.methods[-1]) if cfg.fit.methods else None
        if final and final.get("mean") is not None:
            mean = float(final["mean"])
    except Exception as e:
        failed = _failure(cfg, "evaluate", e, t0)
        failed.update(run_dir=tracked["run_dir"], calibration=tracked["calibration"])
        return failed
    return asdict(
        SessionResult(
            str(spec.session),
            True,
            "done",
            run_dir=tracked["run_dir"],
            calibration=tracked["calibration"],
            frames=report.n_frames,
            mean_mm=mean,
            seconds=tracked["seconds"] + time.perf_counter() - t0,
        )
    )


# --------------------------------------------------------------------- the graph (on the client)
def submit_batch(client, batch: Batch) -> list:
    """One calibrate -> track -> evaluate chain per session; returns the final futures."""
    token = uuid.uuid4().hex[:8]  # keys of two batches on one long-lived cluster never collide
    finals = []
    for i, cfg in enumerate(batch.sessions):
        tag = f"{i}-{cfg.experiment.session.name}-{token}"
        c = client.submit(calibrate_task, cfg, key=f"calibrate-{tag}")
        t = client.submit(track_task, cfg, c, key=f"track-{tag}")
        finals.append(client.submit(evaluate_task, cfg, t, key=f"evaluate-{tag}"))
    return finals


def _chunks_done(cfg: ExperimentConfig) -> tuple[int, int | None]:
    """Chunks saved so far and how many the run has (None until its manifest is written)."""
    chunks = cfg.experiment.session / "runs" / cfg.experiment.run / "chunks"
    try:
        manifest = json.loads((chunks / "manifest.json").read_text())
        start, end = manifest["frames"]
        total = -(-(end - start) // cfg.track.chunk_size)
    except (OSError, ValueError, KeyError, TypeError):
        total = None
    return len(list(chunks.glob("chunk_*.npz"))) if chunks.is_dir() else 0, total


def _gather(batch: Batch, finals: list, show: bool) -> list[SessionResult]:
    from distributed import wait
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    results: dict[int, SessionResult] = {}
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn())
    with Progress(*columns, disable=not show, transient=False) as bar:
        whole = bar.add_task(f"batch {batch.name} (sessions)", total=len(finals))
        rows = [
            bar.add_task(f"  {c.experiment.session.name} (chunks)", total=None)
            for c in batch.sessions
        ]
        pending = set(range(len(finals)))
        while pending:
            with contextlib.suppress(TimeoutError):  # wait() raises when none finished
                wait([finals[i] for i in pending], timeout=0.5, return_when="FIRST_COMPLETED")
            for i in sorted(pending):
                done, total = _chunks_done(batch.sessions[i])
                bar.update(rows[i], completed=done, total=total)
                if not finals[i].done():
                    continue
                pending.discard(i)
                cfg = batch.sessions[i]
                try:
                    results[i] = SessionResult(**finals[i].result())
                except Exception as e:  # the task itself was lost (KilledWorker, ...)
                    results[i] = SessionResult(**_failure(cfg, "lost", e, time.perf_counter()))
                bar.advance(whole)
    return [results[i] for i in range(len(finals))]


def summary_markdown(name: str, results: list[SessionResult], seconds: float) -> str:
    """The batch's summary table (one row per session)."""
    ok = sum(r.ok for r in results)
    lines = [
        f"# Batch {name}",
        "",
        f"{ok} of {len(results)} sessions finished in {seconds:.1f} s.",
        "",
        "| session | result | frames | mean error (mm) | calibration | s | message |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results:
        mean = "" if r.mean_mm is None else f"{r.mean_mm:.3f}"
        message = (r.message or "").replace("|", "\\|").replace("\n", " ")
        result = "ok" if r.ok else f"failed ({r.step})"
        lines.append(
            f"| {Path(r.session).name} | {result} | {r.frames or ''} | {mean} | "
            f"{r.calibration or ''} | {r.seconds:.1f} | {message} |"
        )
    return "\n".join(lines) + "\n"


def run_batch(
    config_path: str | Path,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    client=None,
    progress: bool = True,
    force: bool = False,
) -> tuple[Path, list[SessionResult]]:
    """Run every session of a batch config; writes OUTPUT/batch.json and OUTPUT/batch.md.

    Args:
        config_path: the batch config (``[experiment] sessions = [...]``).
        scheduler: address of a running Dask scheduler (``tcp://host:8786``); None starts a
            LocalCluster.
        workers: the LocalCluster's worker processes (default: one per core).
        client: a ``distributed.Client`` to use as it is (overrides ``scheduler``).
        progress: show the batch's and each session's progress.
        force: track every session afresh (as ``[experiment] force``).

    Returns:
        The output folder and one result per session, in the config's order.
    """
    batch = load_batch(config_path)
    if force:
        fresh = (replace(c, experiment=replace(c.experiment, force=True)) for c in batch.sessions)
        batch = replace(batch, sessions=tuple(fresh))
    t0 = time.perf_counter()
    with contextlib.ExitStack() as stack:
        if client is None:
            from distributed import Client, LocalCluster

            if scheduler:
                client = stack.enter_context(Client(scheduler))
            else:
                n = workers or os.cpu_count() or 1
                cluster = LocalCluster(
                    n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None
                )
                stack.enter_context(cluster)
                client = stack.enter_context(Client(cluster))
        results = _gather(batch, submit_batch(client, batch), progress)
    seconds = time.perf_counter() - t0
    out = batch.output
    data = {
        "name": batch.name,
        "config": str(batch.source),
        "seconds": seconds,
        "sessions": [asdict(r) for r in results],
    }
    write_text(out / "batch.json", json.dumps(data, indent=1))
    write_text(out / "batch.md", summary_markdown(batch.name, results, seconds))
    return out, results


__all__ = [
    "Batch",
    "SessionResult",
    "is_batch",
    "load_batch",
    "run_batch",
    "submit_batch",
    "summary_markdown",
]
