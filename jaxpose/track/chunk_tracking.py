"""The frames of a run's chunks tracked: each fit of the run over the same front-end output
(or, in a session of keypoints alone, over the detections), gathered into a
:class:`~jaxpose.record.chunks.Chunk` and written as each chunk finishes."""

from __future__ import annotations

import time

import numpy as np

from jaxpose.record import evidence as ev
from jaxpose.record.chunks import (
    FINAL,
    KEYPOINTS,
    SKELETON,
    STAGE_TIMES,
    Chunk,
    FitChunk,
    Residuals,
    write_chunk,
)
from jaxpose.track import adapters

MAIN_METHODS = ("fabrik", "paper", "joint")


def track_chunks(
    run_dir, todo, first_index, fits, frontend, reader, reproj, keypoints, show, stage=""
) -> None:
    """Track the chunks ``todo`` (``(a, b)`` frame ranges, the first of index ``first_index``)
    with ``fits``; each is written as it finishes. ``frontend`` None: from ``keypoints``
    alone."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    total = sum(b - a for a, b in todo)
    columns = (
        TextColumn(f"tracking again ({stage})" if stage else "tracking"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
    )
    with Progress(*columns, disable=not show, transient=False) as bar:
        task = bar.add_task("frames", total=total)
        size = max(b - a for a, b in todo)
        for k, (a, b) in enumerate(todo, start=first_index):
            if frontend is None:
                chunk = _keypoint_chunk(a, b, fits, keypoints, size)
                bar.advance(task, b - a)
            else:
                chunk = _track_chunk(a, b, fits, frontend, reader, reproj, keypoints, bar, task)
            write_chunk(run_dir, k, chunk, stage)


def _keypoint_chunk(a, b, fits, keypoints, size) -> Chunk:
    """Frames ``a..b`` of a session without videos: each fit tracks them from the detections
    in one compiled loop (frame t starts from t-1; the roots are the chains' first joints)."""
    n = b - a
    fit_chunks: dict[str, FitChunk] = {}
    methods: dict[str, np.ndarray] = {}
    residuals: dict[str, Residuals] = {}
    joints = cov = None
    for f in fits:
        t0 = time.perf_counter()
        res = adapters.track_keypoints(f.fitter, f.prev, keypoints, a, b, size)
        time_s = np.full(n, (time.perf_counter() - t0) / n)
        final = res["joints"]
        if f.name:
            methods[f.name] = final
            scored = {f.name: final}
        else:
            joints, cov = final, res["joints_cov"]
            for m in MAIN_METHODS:
                methods[m] = final if m == "joint" else np.full_like(final, np.nan)
            scored = {"joint": final, FINAL: final}
        # every scored pose is this fit's final one: its residuals once, under each name
        sq, cnt = adapters.keypoint_residuals(f.fitter.rig, final, keypoints, a, b)
        for m in scored:
            residuals[m] = Residuals(sq, cnt, KEYPOINTS)
        ok = np.all(np.isfinite(final[-1]), axis=(-1, -2))
        f.prev = np.where(ok[:, None, None], final[-1], f.prev)
        fit_chunks[f.tag] = FitChunk(res["status"], res["steps"], res["cost"], time_s, f.prev)
    return Chunk(
        frames=np.arange(a, b),
        fits=fit_chunks,
        methods=methods,
        residuals=residuals,
        joints=joints,
        cov=cov,
        times_s={k: np.zeros(n) for k in STAGE_TIMES},
        evidence=ev.keypoint_evidence(ev.detection_views(keypoints.confidence[a:b])),
    )


class _ChunkFrames:
    """What :func:`_track_chunk` gathers frame by frame, stacked into a :class:`Chunk`."""

    def __init__(self, fits, n: int):
        self.solves = {f.tag: {"status": [], "steps": [], "cost": []} for f in fits}
        self.poses: dict[str, list] = {}  # method -> joints per frame ("": the main fit's final)
        self.covs: dict[str, list] = {}  # the same for their covariances
        self.scores: dict[str, tuple[list, list]] = {}  # scored pose -> (sq, count) per frame
        self.times = {k: np.zeros(n) for k in STAGE_TIMES}
        self.fit_times = {f.tag: np.zeros(n) for f in fits}
        self.only_times = {f.tag: {m: np.zeros(n) for m in f.timers} for f in fits}
        self.evidence: list[np.ndarray] = []

    def add(self, store: dict[str, list], key: str, value) -> None:
        store.setdefault(key, []).append(np.asarray(value))

    def chunk(self, a: int, b: int, fits, flags, frontend) -> Chunk:
        fit_chunks = {
            f.tag: FitChunk(
                status=np.stack(self.solves[f.tag]["status"]),
                steps=np.stack(self.solves[f.tag]["steps"]),
                cost=np.stack(self.solves[f.tag]["cost"]),
                time_s=self.fit_times[f.tag],
                carry=f.prev,
                carry_cov=f.prev_cov,
                time_only_s=self.only_times[f.tag],
            )
            for f in fits
        }
        main = "" in self.poses
        return Chunk(
            frames=np.arange(a, b),
            fits=fit_chunks,
            methods={m: np.stack(v) for m, v in self.poses.items() if m},
            method_covs={m: np.stack(v) for m, v in self.covs.items() if m},
            residuals={
                m: Residuals(np.stack(sq), np.stack(cnt), SKELETON)
                for m, (sq, cnt) in self.scores.items()
            },
            joints=np.stack(self.poses[""]) if main else None,
            cov=np.stack(self.covs[""]) if main else None,
            times_s=self.times,
            flags=flags,
            frontend=adapters.frontend_state(frontend),
            evidence=np.stack(self.evidence) if self.evidence else None,
        )


def _track_chunk(a, b, fits, frontend, reader, reproj, keypoints, bar, task) -> Chunk:
    got = _ChunkFrames(fits, b - a)
    flags: dict[int, list[str]] = {}
    for i, t in enumerate(range(a, b)):
        t0 = time.perf_counter()
        images, problems = reader.read(t)
        t1 = time.perf_counter()
        obs = frontend.process(t, images)
        t2 = time.perf_counter()
        kp = None if keypoints is None else (keypoints.points[t], keypoints.confidence[t])
        starts = [adapters.start_pose(f.fitter, f.prev, obs) for f in fits]
        start_covs = [adapters.start_cov(f.prev_cov, obs) for f in fits]
        data = adapters.frame_data(obs, starts[0], kp, start_covs[0])
        got.times["read"][i], got.times["frontend"][i] = t1 - t0, t2 - t1
        got.times["prepare"][i] = time.perf_counter() - t2
        frame_flags = [*problems, *(str(s) for s in (getattr(obs, "flags", None) or []))]
        if frame_flags:
            flags[t] = frame_flags
        for f, start, start_cov in zip(fits, starts, start_covs, strict=True):
            d = data if f is fits[0] else adapters.with_prev(data, start, start_cov)
            for m, timer in f.timers.items():  # the same frame, stopping after method m
                t3 = time.perf_counter()
                adapters.fit_data(timer, d)
                got.only_times[f.tag][m][i] = time.perf_counter() - t3
            t3 = time.perf_counter()
            res = adapters.fit_data(f.fitter, d)
            got.fit_times[f.tag][i] = time.perf_counter() - t3
            final = res["joints"]
            # the next frame starts from this one; a leg without a pose keeps its last one
            ok = np.all(np.isfinite(final), axis=(-1, -2))
            f.prev = np.where(ok[:, None, None], final, f.prev)
            cov = res.get("joints_cov")
            if cov is not None:
                f.prev_cov = np.where(ok[:, None, None, None], np.nan_to_num(cov), f.prev_cov)
            for key, values in got.solves[f.tag].items():
                values.append(np.asarray(res[key]))
            got.add(got.covs, f.name, res["joints_cov"])
            if f.name:
                scored = {f.name: final}
            else:
                got.add(got.poses, "", final)
                nan = np.full_like(final, np.nan)
                scored = {m: res.get(f"joints_{m}", nan) for m in MAIN_METHODS}
            for m, joints in scored.items():
                got.add(got.poses, m, joints)
            if not f.name:
                scored[FINAL] = final
                got.evidence.append(_frame_evidence(final, obs, kp, reproj))
            for m, joints in scored.items():
                sq, cnt = reproj.residuals(joints, obs)
                got.scores.setdefault(m, ([], []))
                got.scores[m][0].append(np.asarray(sq))
                got.scores[m][1].append(np.asarray(cnt))
        bar.advance(task)
    return got.chunk(a, b, fits, flags, frontend)


def _frame_evidence(joints, obs, keypoints, reproj) -> np.ndarray:
    """What held each leg of one frame of the image front end (:mod:`jaxpose.record.evidence`):
    its tip found or its joints on the skeletons, or, with keypoints too, their detections."""
    legs = np.shape(joints)[0]
    tip_found = getattr(obs, "tip_found", None)
    if tip_found is None:  # a front end that tells no tips: nothing to judge the images by
        images = np.full(legs, ev.NOT_ASSESSED, np.int8)
    else:
        support = reproj.support_views(joints, obs, ev.SUPPORT_PX)
        images = ev.image_evidence(np.asarray(tip_found, bool), support)
    if keypoints is None:
        return images
    return ev.either(images, ev.keypoint_evidence(ev.detection_views(keypoints[1])))
