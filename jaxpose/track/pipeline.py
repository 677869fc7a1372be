"""`jaxpose track`: the tracking loop over a session, chunked and resumable.

Frame ``t`` is fitted starting from frame ``t-1``'s pose (the first frame from the triangulated
init.toml clicks). The front end runs once per frame; every fit of the run (the main ``[fit]``
and each ``[[experiment.variants]]``) fits that same front-end output, each carrying its own
previous pose. Frames are processed in chunks of ``[track] chunk_size``; each finished chunk is
saved atomically under ``runs/NAME/chunks/``, so the run may be killed at any instant and a
re-run resumes after the last finished chunk. A re-run whose config or inputs differ from the
folder's manifest is refused unless ``force`` (``--force``) starts it afresh.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

import jaxpose
from jaxpose.check.rig_sanity import refuse_broken_rig
from jaxpose.errors import JaxposeError
from jaxpose.fit.solve import enable_compilation_cache
from jaxpose.io.atomic import write_text
from jaxpose.io.rigfile import read_rig
from jaxpose.io.session import Session, load_session
from jaxpose.record.chunks import (
    MAIN,
    Chunk,
    chunk_path,
    finished_chunks,
    read_chunk,
)
from jaxpose.record.poses import Names, write_body_points_csv, write_poses, write_poses_csv
from jaxpose.record.report import report_path, write_report
from jaxpose.track import adapters
from jaxpose.track import sequence as seq
from jaxpose.track.chunk_tracking import MAIN_METHODS, track_chunks
from jaxpose.track.config import TrackingSettings, tracking_config
from jaxpose.track.reprojection import SkeletonReprojection
from jaxpose.track.store import file_digest, prepare_run, run_lock


def load_rig_for(session: Session):
    """The session's calibration.toml, checked against its cameras."""
    path = session.calibration_toml
    if not path.is_file():
        raise JaxposeError(
            "calibration.toml is missing: the cameras are not calibrated.",
            file=path,
            fix=f"Run `jaxpose calibrate {session.root}` first (or copy a calibration.toml there).",
        )
    rig, metadata = read_rig(path)
    if tuple(rig.names) != tuple(session.cameras):
        raise JaxposeError(
            f"calibration.toml cameras {list(rig.names)} differ from session.toml cameras "
            f"{list(session.cameras)}.",
            file=path,
            fix=f"Re-run `jaxpose calibrate {session.root}`.",
        )
    return rig, metadata


@dataclass
class _FitSlot:
    """One fit of the run: its name, its fitter, the pose it starts the next frame from and
    that pose's covariance (``joints_cov``'s blocks; zeros for the clicked first pose, whose
    uncertainty the fit inherits through the clicked roots and lengths)."""

    name: str
    fitter: Any
    prev: np.ndarray
    timers: dict[str, Any]
    prev_cov: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.prev_cov is None:
            self.prev_cov = np.zeros((*np.shape(self.prev), 3))

    @property
    def tag(self) -> str:
        return self.name or MAIN


def _config_manifest(cfg: TrackingSettings) -> dict:
    # how a run is shown, judged or spread over processes is not part of what it computes
    shown = ("progress", "allow_degraded", "frontend_workers")
    track = {k: v for k, v in cfg.to_dict()["track"].items() if k not in shown}
    variants = [{"name": v.name, "fit": v.fit} for v in cfg.variants]
    return {
        "frontend": cfg.to_dict()["frontend"],
        "fit": cfg.to_dict()["fit"],
        "track": track,
        "variants": variants,
    }


def _manifest(
    cfg: TrackingSettings, session: Session, frames: tuple[int, int], n_total: int
) -> dict:
    return {
        "version": 1,
        "jaxpose": jaxpose.__version__,
        "config": _config_manifest(cfg),
        "inputs": {
            name: file_digest(session.root / name)
            for name in ("session.toml", "calibration.toml", "init.toml", *_keypoint_files(session))
        },
        "frames": list(frames),
        "recording_frames": n_total,
    }


def _keypoint_files(session: Session) -> list[str]:
    folder = session.root / "keypoints"
    if session.keypoints is None or not folder.is_dir():
        return []
    return sorted(str(p.relative_to(session.root)) for p in folder.iterdir() if p.is_file())


def _frame_range(cfg: TrackingSettings, init_frame: int, n_total: int, session: Session):
    start = cfg.track.start_frame if cfg.track.start_frame is not None else init_frame
    end = cfg.track.end_frame if cfg.track.end_frame is not None else n_total
    end = min(end, n_total)
    if not 0 <= start < end:
        raise JaxposeError(
            f"no frames to track: start {start}, end {end}, the recording has {n_total}.",
            file=session.toml_path,
            key="track.start_frame",
            fix="Check [track] start_frame / end_frame.",
        )
    return start, end


def track_session(
    session_dir: str | Path,
    config: Any = None,
    run_name: str = "default",
    *,
    force: bool = False,
    max_chunks: int | None = None,
    progress: bool | None = None,
    allow_degraded: bool | None = None,
    restart: bool = False,
    submit=None,
) -> Path:
    """Track every joint through a session; writes ``SESSION/runs/RUN/``.

    Args:
        session_dir: the session folder (read only; output goes under its ``runs/``).
        config: a parsed config (an ExperimentConfig, or any
            :class:`~jaxpose.track.config.TrackingSettings`), or None for the defaults; its
            ``[frontend]``, ``[fit]``, ``[track]`` and variants are used. A config file is
            read by ``jaxpose.experiment.config.resolve_config`` (the CLI does).
        run_name: the run folder's name.
        force: start afresh even if the run folder holds a run of another config.
        restart: start afresh whatever the run folder holds (its finished chunks too).
        max_chunks: stop after finishing this many chunks in this call (the run stays
            resumable; poses.npz is written only once every chunk is done).
        progress: show the progress bar (default: ``[track] progress``).
        allow_degraded: write the poses of a run that could not do its job (most legs
            failed, or every frame flagged) instead of refusing (default: ``[track]
            allow_degraded``).
        submit: ``submit(fn, *args) -> future`` (a Dask client's, for instance) to compute the
            front end's per-view work on, ahead of the sequential tracking
            (:mod:`jaxpose.track.split`); None: on ``[track] frontend_workers`` processes
            started here where that is above 1, else in this process. The poses are the same.

    Returns:
        The run folder.

    Raises:
        JaxposeError: bad input, or a degraded run (its report.json is written, naming the
            causes; its poses are not).
    """
    session = load_session(session_dir)
    cfg = tracking_config(config)
    enable_compilation_cache(cfg.fit.compilation_cache_dir)
    # one run per run folder at a time: a second (--force or not) is refused, not interleaved
    with run_lock(session.run_dir(run_name)):
        from jaxpose.check.skeleton import has_skeleton

        if has_skeleton(session):  # any animal's named nodes, by SkeletonLM
            from jaxpose.track.skeleton_tracking import track_skeleton

            return track_skeleton(
                session, cfg, run_name, force=force, max_chunks=max_chunks, progress=progress,
                allow_degraded=allow_degraded, restart=restart,
            )  # fmt: skip
        return _track(
            session_dir,
            cfg,
            run_name,
            force,
            max_chunks,
            progress,
            allow_degraded,
            restart,
            submit,
        )


def _track(
    session_dir,
    config,
    run_name,
    force,
    max_chunks,
    progress,
    allow_degraded,
    restart=False,
    submit=None,
) -> Path:
    t_start = time.perf_counter()
    session_dir = Path(session_dir)
    session = load_session(session_dir)
    cfg = tracking_config(config)
    run_dir = session.run_dir(run_name)
    rig, rig_meta = load_rig_for(session)
    images = adapters.has_videos(session)
    reader = adapters.open_frames(session) if images else None
    try:
        keypoints = adapters.load_keypoints(session, reader and reader.n_frames, rig)
        # a broken camera (check's "rig" errors) stops the run before anything is fitted
        refuse_broken_rig(session, rig, keypoints)
        if reader is None and keypoints is None:
            raise JaxposeError(
                "has neither videos/ nor keypoints: there is nothing to track.",
                file=session.root,
                fix="Add videos/<camera>.mp4, or keypoints/<camera>.csv with a [keypoints] "
                "table in session.toml.",
            )
        if cfg.fit.sequence and reader is None:
            raise JaxposeError(
                f"the sequence method needs the session's videos ({session.root} has keypoints "
                "alone): it re-estimates the anatomy that init.toml's clicks gave, and a "
                "session of keypoints alone already measures its animal on every frame's "
                "detections.",
                file=getattr(cfg, "source", None),
                key="fit.methods",
                fix='Drop "sequence" from [fit] methods for this session.',
            )
        n_total = reader.n_frames if reader is not None else keypoints.n_frames
        model, clicks, triangulated = adapters.load_model(session, rig, keypoints, cfg.fit)
        body = adapters.load_body(session, rig, keypoints, model, cfg.fit)
    except BaseException:
        getattr(reader, "close", lambda: None)()
        raise
    init_frame = int(clicks.frame) if clicks is not None else 0
    start, end = _frame_range(cfg, init_frame, n_total, session)
    if cfg.fit.sequence and end - start < 2:
        getattr(reader, "close", lambda: None)()
        raise JaxposeError(
            f"the sequence method needs 2 frames or more; this run tracks frame {start} alone.",
            file=getattr(cfg, "source", None) or session.toml_path,
            key="track.end_frame",
            fix='Track more frames ([track] start_frame / end_frame), or drop "sequence" '
            "from [fit] methods.",
        )
    chunk = cfg.track.chunk_size
    bounds = [(a, min(a + chunk, end)) for a in range(start, end, chunk)]
    manifest = _manifest(cfg, session, (start, end), n_total)
    defaults = {"config": _config_manifest(tracking_config(None))}
    resumed = prepare_run(run_dir, manifest, force=force, defaults=defaults, restart=restart)
    write_text(run_dir / "config.toml", tomli_w.dumps(_toml_ready(cfg.to_dict())))
    done = finished_chunks(run_dir, len(bounds))
    t_setup = time.perf_counter() - t_start

    fits = []
    first = adapters.first_pose(model, triangulated, start)
    for name, fit_cfg in cfg.fit_configs().items():
        if reader is None:
            fit_cfg = fit_cfg.for_keypoints_only()
        timers = {}
        if cfg.track.time_methods and not name and reader is not None:
            timers = adapters.timing_fitters(model, rig, fit_cfg)
        fitter = adapters.make_fitter(model, rig, fit_cfg)
        fits.append(_FitSlot(name, fitter, first, timers))
    if done < len(bounds):
        saved = _restore(run_dir, done - 1, fits, start) if done > 0 else None
        show = cfg.track.progress if progress is None else progress
        todo = bounds[done:] if max_chunks is None else bounds[done : done + max_chunks]
        if reader is None:
            track_chunks(run_dir, todo, done, fits, None, None, None, keypoints, show)
        else:
            try:
                frontend = adapters.make_frontend(session, rig, clicks, cfg.frontend, reader, saved)
                frontend, frames = _frontend_for(session, rig, frontend, reader, cfg, todo, submit)
                try:
                    reproj = SkeletonReprojection(rig, model.n_legs, model.n_joints)
                    track_chunks(
                        run_dir, todo, done, fits, frontend, frames, reproj, keypoints, show
                    )
                finally:
                    adapters.close_frontend(frontend)
                    if frames is not reader:
                        frames.close()
            finally:
                getattr(reader, "close", lambda: None)()
        if max_chunks is not None and done + len(todo) < len(bounds):
            return run_dir
        if max_chunks is not None:
            max_chunks -= len(todo)
    elif reader is not None:
        getattr(reader, "close", lambda: None)()
    anatomy = None
    if cfg.fit.sequence:
        show = cfg.track.progress if progress is None else progress
        anatomy = _sequence(
            run_dir, session, rig, clicks, cfg, model, bounds, keypoints, show, max_chunks, submit
        )
        if anatomy is None:
            return run_dir
    _finish(
        run_dir,
        session,
        cfg,
        bounds,
        n_total,
        fits,
        rig_meta,
        {"setup": t_setup, "resumed": resumed, "chunks_before": done},
        cfg.track.allow_degraded if allow_degraded is None else allow_degraded,
        body,
        anatomy,
    )
    return run_dir


def _frontend_for(session, rig, frontend, reader, cfg, todo, submit):
    """The loop's front end and reader: ``frontend`` and ``reader`` themselves, or, with
    ``submit`` or ``[track] frontend_workers`` above 1, the split front end whose views of the
    ``todo`` chunks are computed ahead on other processes (:mod:`jaxpose.track.split`)."""
    workers = cfg.track.frontend_workers
    if submit is None and workers <= 1:
        return frontend, reader
    from jaxpose.track.split import split_frontend

    frames = range(todo[0][0], todo[-1][1])
    try:
        return split_frontend(session, rig, frontend, reader, cfg.frontend, frames, workers, submit)
    except BaseException:
        adapters.close_frontend(frontend)
        raise


def _sequence(
    run_dir, session, rig, clicks, cfg, model, bounds, keypoints, show, max_chunks, submit=None
):
    """The ``sequence`` method's stages (:mod:`jaxpose.track.sequence`) once the per-frame
    tracking has finished: the anatomy, then the run tracked again with it. Returns the
    anatomy, or None when ``max_chunks`` stopped it before its last chunk."""
    done = finished_chunks(run_dir, len(bounds), seq.STAGE)
    if done < len(bounds) and max_chunks is not None and max_chunks <= 0:
        return None  # the per-frame pass used this call's chunks up
    n_total = max(b for _, b in bounds)
    joints = None
    for k in range(len(bounds)):
        chunk = read_chunk(run_dir, k, _fit_names(cfg), MAIN_METHODS)
        if joints is None:
            joints = np.full((n_total, *chunk.joints.shape[1:]), np.nan)
        joints[chunk.frames] = chunk.joints
    anatomy = seq.ensure_anatomy(
        run_dir, session, rig, clicks, cfg, model, bounds, joints, keypoints, show
    )
    if done == len(bounds):
        return anatomy
    model2 = seq.model_with_anatomy(
        model, anatomy["lengths"], anatomy["root_offsets"], anatomy.get("anatomy_cov")
    )
    fit_cfg = dataclasses.replace(cfg.fit, methods=seq.TRACKING_METHODS)
    start = bounds[0][0]
    first = adapters.first_pose(model2, None, start)
    fits = [_FitSlot(seq.STAGE, adapters.make_fitter(model2, rig, fit_cfg), first, {})]
    saved = _restore(run_dir, done - 1, fits, start, seq.STAGE) if done > 0 else None
    todo = bounds[done:] if max_chunks is None else bounds[done : done + max_chunks]
    reader = adapters.open_frames(session)
    try:
        frontend = adapters.make_frontend(session, rig, clicks, cfg.frontend, reader, saved)
        frontend, frames = _frontend_for(session, rig, frontend, reader, cfg, todo, submit)
        shifted = seq.ShiftedRoots(
            frontend, np.asarray(model.rest_joints)[:, 0], anatomy["root_offsets"]
        )
        try:
            reproj = SkeletonReprojection(rig, model.n_legs, model.n_joints)
            track_chunks(
                run_dir, todo, done, fits, shifted, frames, reproj, keypoints, show, seq.STAGE
            )
        finally:
            shifted.close()
            if frames is not reader:
                frames.close()
    finally:
        reader.close()
    return anatomy if done + len(todo) == len(bounds) else None


def _toml_ready(data: Any) -> Any:
    if isinstance(data, dict):
        return {k: _toml_ready(v) for k, v in data.items() if v is not None}
    if isinstance(data, (list, tuple)):
        return [_toml_ready(v) for v in data]
    return data


def _restore(run_dir: Path, index: int, fits, start: int, stage: str = ""):
    """Continue from the end of chunk ``index`` (of ``stage``): sets each fit's last pose;
    returns the front end's saved state as :func:`adapters.make_frontend` takes it."""
    chunk = read_chunk(run_dir, index, [f.tag for f in fits], MAIN_METHODS, stage)
    for f in fits:
        saved = chunk.fits[f.tag]
        f.prev = saved.carry
        # chunks written before the covariance was carried: start it afresh
        f.prev_cov = saved.carry_cov
        if f.prev_cov is None:
            f.prev_cov = np.zeros((*np.shape(f.prev), 3))
    return dict(chunk.frontend), start, chunk.last_frame, chunk_path(run_dir, index, stage)


def _fit_names(cfg: TrackingSettings) -> list[str]:
    """The names of a run's fits in its chunks: the main fit's, then each variant's."""
    return [name or MAIN for name in cfg.fit_configs()]


def _with_sequence(run_dir: Path, index: int, chunk: Chunk) -> Chunk:
    """A tracking chunk with the same frames' chunk of the sequence pass folded in (the
    sequence method is the run's answer: its poses, covariances and residuals are the final
    ones)."""
    file = chunk_path(run_dir, index, seq.STAGE)
    try:
        stage = read_chunk(run_dir, index, [seq.STAGE], MAIN_METHODS, seq.STAGE)
        return chunk.with_sequence(stage, seq.STAGE)
    except ValueError:
        raise JaxposeError(
            "this chunk of the sequence pass holds other frames than the tracking's chunk.",
            file=file,
            fix="Start the run afresh (--force).",
        ) from None


def _finish(
    run_dir,
    session,
    cfg,
    bounds,
    n_total,
    fits,
    rig_meta,
    info,
    allow_degraded=False,
    body=None,
    anatomy=None,
) -> None:
    from jaxpose.track.finished_run import assemble_streamed
    from jaxpose.track.summary import degradation, run_report

    t0 = time.perf_counter()
    main_methods = list(MAIN_METHODS)
    fold = None
    if anatomy is not None:
        main_methods.append(seq.STAGE)
        fold = functools.partial(_with_sequence, run_dir)
    variant_names = [f.name for f in fits if f.name]
    names = Names.of(session.animal.legs, fits[0].prev.shape[1], session.cameras)
    tags = [f.tag for f in fits]
    poses, chunks = assemble_streamed(
        run_dir, len(bounds), tags, n_total, names, main_methods, variant_names, fold
    )
    report = run_report(chunks, poses, session, cfg, rig_meta, info)
    if anatomy is not None:
        report = report.replace(sequence=seq.anatomy_report(anatomy, session.animal.legs))
    causes = degradation(report, poses)
    report = report.replace(degraded=causes)
    if causes and not allow_degraded:
        # the diagnosis is kept (report.json), the poses that look fine but are not are not
        write_report(run_dir, report)
        raise JaxposeError(
            "the run could not do its job: " + " ".join(causes),
            file=report_path(run_dir),
            fix="Fix the leading cause (`jaxpose check` on the session; the flagged frames "
            "are listed in report.json), or rerun with --allow-degraded to write the poses "
            "anyway (the finished chunks are reused).",
        )
    if body is not None:
        points, point_names, body_report = adapters.body_outputs(body, poses.joints)
        report = report.replace(body_points=body_report)
        poses = dataclasses.replace(poses, body_points=points, body_point_names=point_names)
        write_body_points_csv(run_dir, poses)
    write_poses(run_dir, poses)
    write_poses_csv(run_dir, poses)
    report.timings_s["write"] = time.perf_counter() - t0
    write_report(run_dir, report)


__all__ = ["track_session"]
