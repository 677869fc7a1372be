"""Time of the image front end split across worker processes against one process (same frames).

One process: ``FrontEnd.process`` on every frame in order, every camera's images read here, as
the tracking loop runs it (``[frontend] workers = --threads`` threads for the views). Split:
the views of chunks of ``--chunk`` frames computed by ``jaxpose.track.views.compute_views`` on
``--workers`` spawned worker processes (``[frontend] workers = 1`` each; at most two chunks
per worker in flight), associated in frame order here (``FrontEnd.associate``: the distance
maps with ``--threads`` threads, then the marks and tips; only the root cameras' images are
read here). The workers are started and have computed a frame (imports, numba's cache) before
the clock starts; so has this process. The tips, roots, reference marks, usable views and
flags of the two runs are compared (they must be equal; tests/test_frontend_split.py compares
the maps too).

    python experiments/bench_frontend_split.py [--frames 1000] [--workers 2] [--chunk 16]
        [--threads 2] [--out out/bench_frontend_split]

The last line printed is the ratio of the times (one process / split).
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import pickle
import time
from collections import deque
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

# one thread per worker process (set before the workers are spawned: they inherit it)
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402


def _worker_init(session_dir: str, calibration: str, config, backgrounds) -> None:
    """Each worker: imports, numba's compiled loops, its reader of the session. (OpenCV keeps
    its threads: single-threaded it takes other code paths, not bit-equal to this process's.)"""
    from jaxpose.track.views import compute_views

    compute_views(session_dir, calibration, config, range(0, 1), backgrounds)


def _pid() -> int:
    time.sleep(0.2)
    return os.getpid()


def _chunk(session_dir, calibration, config, frames, backgrounds):
    """compute_views of one chunk, and its wall time in the worker (s)."""
    from jaxpose.track.views import compute_views

    t0 = time.perf_counter()
    views = compute_views(session_dir, calibration, config, frames, backgrounds)
    return views, time.perf_counter() - t0


def _summary(obs) -> dict:
    """What the two runs are compared on (not the observations' maps: ~18 MB a frame)."""
    return {
        "tips": obs.tips.copy(),
        "roots": obs.roots.copy(),
        "reference": obs.reference.copy(),
        "view_ok": obs.view_ok.copy(),
        "tip_found": obs.tip_found.copy(),
        "flags": list(obs.flags),
    }


def one_process(session, rig, clicks, config, n: int):
    from jaxpose.track import adapters
    from jaxpose.track.views import shared_backgrounds
    from jaxpose.vision.frontend import FrontEnd

    frames = adapters.open_frames(session)
    front = FrontEnd(session, rig, config, clicks)
    shared_backgrounds(front, frames._reader)  # as adapters.make_frontend fits them
    front.observe_views(0, frames.read(0)[0])  # warm: numba's cache, OpenCV
    out, read, process, stages = [], 0.0, 0.0, {"views": 0.0, "roots": 0.0, "tips": 0.0}
    t0 = time.perf_counter()
    for t in range(n):
        t1 = time.perf_counter()
        images = frames.read(t)[0]
        t2 = time.perf_counter()
        obs = front.process(t, images)
        t3 = time.perf_counter()
        read, process = read + t2 - t1, process + t3 - t2
        for k in stages:
            stages[k] += obs.timings_ms[k]
        out.append(_summary(obs))
    total = time.perf_counter() - t0
    front.close()
    frames.close()
    times = {"read": read / n * 1e3, "process": process / n * 1e3}
    times.update({f"  of which {k}": v / n for k, v in stages.items()})
    return out, total, times


def split(session, rig, clicks, calibration, config, worker_config, n, workers, chunk):
    from jaxpose.track.views import RootFrames, shared_backgrounds
    from jaxpose.vision.frames import FrameReader
    from jaxpose.vision.frontend import FrontEnd

    front = FrontEnd(session, rig, config, clicks)
    with FrameReader(session) as reader:
        backgrounds = shared_backgrounds(front, reader)
    root = str(session.root)
    chunks = deque(range(a, min(a + chunk, n)) for a in range(0, n, chunk))
    context = multiprocessing.get_context("spawn")
    init = (root, str(calibration), worker_config, backgrounds)
    with (
        ProcessPoolExecutor(
            workers, mp_context=context, initializer=_worker_init, initargs=init
        ) as pool,
        RootFrames(session) as roots,
    ):
        pids: set[int] = set()
        while len(pids) < workers:  # every worker started and warm
            pids |= {f.result() for f in [pool.submit(_pid) for _ in range(workers)]}
        roots.read(0)
        args = (root, str(calibration), worker_config)
        out, size = [], None
        wait = read = associate = maps = worker_wall = observe = 0.0
        t0 = time.perf_counter()
        flight = deque()
        while chunks or flight:
            while chunks and len(flight) < 2 * workers:
                flight.append(pool.submit(_chunk, *args, chunks.popleft(), backgrounds))
            t1 = time.perf_counter()
            views_list, seconds = flight.popleft().result()
            wait += time.perf_counter() - t1
            worker_wall += seconds
            for views in views_list:
                observe += views.timings_ms["views"] + views.timings_ms["candidates"]
                t2 = time.perf_counter()
                images = roots.read(views.frame)[0]
                t3 = time.perf_counter()
                obs = front.associate(views.frame, images, views)
                t4 = time.perf_counter()
                read, associate = read + t3 - t2, associate + t4 - t3
                maps += obs.timings_ms["views"] - views.timings_ms["views"]
                out.append(_summary(obs))
                if size is None:
                    size = len(pickle.dumps(views, protocol=pickle.HIGHEST_PROTOCOL))
        total = time.perf_counter() - t0
    front.close()
    times = {
        "workers: compute_views (read + observe_views)": worker_wall / n * 1e3,
        "workers:   of which observe_views": observe / n,
        "here: waiting for views": wait / n * 1e3,
        "here: read root images": read / n * 1e3,
        "here: associate": associate / n * 1e3,
        "here:   of which distance maps": maps / n,
    }
    return out, total, times, size


def compare(a: list[dict], b: list[dict]) -> tuple[float, bool]:
    """Largest difference of tips, roots and reference (mm; inf where NaNs differ), and
    whether usable views, found tips and flags are all equal."""
    worst, same = 0.0, len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        for key in ("tips", "roots", "reference"):
            if not np.array_equal(np.isnan(x[key]), np.isnan(y[key])):
                worst = np.inf
            else:
                worst = max(worst, float(np.nanmax(np.abs(x[key] - y[key]), initial=0.0)))
        same &= np.array_equal(x["view_ok"], y["view_ok"])
        same &= np.array_equal(x["tip_found"], y["tip_found"]) and x["flags"] == y["flags"]
    return worst, same


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=1000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--chunk", type=int, default=16, help="frames per worker task")
    parser.add_argument(
        "--threads", type=int, default=2, help="[frontend] workers of the one-process run"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("out/bench_frontend_split"))
    args = parser.parse_args()

    from jaxpose.io.init_file import read_init
    from jaxpose.io.rigfile import read_rig
    from jaxpose.io.session import load_session
    from jaxpose.synth.writer import write_synthetic_session
    from jaxpose.vision.config import FrontendConfig

    root = args.out / f"session-{args.frames}-seed{args.seed}"
    if not (root / "session.toml").is_file():
        # no board images: the true rig is written as calibration.toml
        overrides = {"output": {"boards": False}}
        write_synthetic_session(root, frames=args.frames, seed=args.seed, overrides=overrides)
    session = load_session(root.resolve())
    calibration = session.calibration_toml
    rig, _ = read_rig(calibration)
    clicks = read_init(session.init_toml, session)
    n = args.frames
    w, h = rig.sizes[0]
    print(f"synthetic session of {n} frames, {session.n_cams} cameras of {w}x{h} px: {root}")

    config = FrontendConfig(workers=args.threads)
    worker_config = FrontendConfig(workers=1)
    ref, t_one, times_one = one_process(session, rig, clicks, config, n)
    print(f"one process ({args.threads} threads): {t_one:.2f} s, {t_one / n * 1e3:.1f} ms/frame")
    for k, v in times_one.items():
        print(f"  {k}: {v:.1f} ms/frame")
    got, t_split, times_split, nbytes = split(
        session, rig, clicks, calibration, config, worker_config, n, args.workers, args.chunk
    )
    print(
        f"split ({args.workers} worker processes of 1 thread, chunks of {args.chunk}): "
        f"{t_split:.2f} s, {t_split / n * 1e3:.1f} ms/frame"
    )
    for k, v in times_split.items():
        print(f"  {k}: {v:.1f} ms/frame")
    print(f"  views of a frame, pickled: {nbytes / 1e6:.1f} MB")
    worst, same = compare(ref, got)
    print(f"largest difference of tips/roots/reference: {worst:.3g} mm; flags equal: {same}")
    if not (worst <= 1e-9 and same):
        raise SystemExit("the split front end differs from the one-process one")
    print(f"time ratio (one process / split): {t_one / t_split:.2f}")


if __name__ == "__main__":
    main()
