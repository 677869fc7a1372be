"""Throughput of a batch on a 2-worker LocalCluster against a 1-worker one (same run).

Four synthetic sessions (the true rig as calibration.toml, so the batch is track + evaluate)
run as one batch twice: on a LocalCluster of one single-threaded worker, then of two. Each
worker does one thing at a time with one thread (``[frontend] workers = 1``, XLA, OpenMP and
OpenCV on one thread), so a worker stands for one core; the clusters are started and their
workers have imported jaxpose before the clock starts. An untimed batch first fills a
persistent compilation cache that both timed runs load the compiled fit from (XLA's compiler
uses every core whatever the worker count, so with compiles in the clock a short session
measures the compiler). The poses of the two runs are compared (the largest difference is
printed: 0 at 12 and 48 frames, 3.6e-8 mm once at 100).

    python experiments/bench_batch.py [--frames 48] [--out out/bench_batch]

A 12-frame session is mostly its setup (the imports, the compiled fit loaded from the cache,
the fitters traced: about 14 of its 17 s on one core), which a lab's hours-long sessions pay
once; the default of 48 frames is still short of any real recording.

The last line printed is the ratio of the throughputs (2 workers / 1 worker).
"""

from __future__ import annotations

import argparse
import os
import shutil
import time
from pathlib import Path

# one thread per worker process (set before the workers are spawned: they inherit it)
os.environ.setdefault("OMP_NUM_THREADS", "1")
# OpenCV's own thread pool (distance transforms, filters) is sized by the cores, not by OMP:
# left alone, the one-worker batch would use both cores in its OpenCV calls
os.environ.setdefault("OPENCV_FOR_THREADS_NUM", "1")
os.environ.setdefault(
    "XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
)

import numpy as np  # noqa: E402

CONFIG = """
[experiment]
name = "bench-{run}"
sessions = ["session-*"]
calibrate = "existing"
run = "{run}"
output = "report-{run}"

[frontend]
workers = 1

[fit]
compilation_cache_dir = "{cache}"

[track]
chunk_size = 5
progress = false
"""


def _warm(_=None):
    import jaxpose.experiment.batch  # noqa: F401
    import jaxpose.track.pipeline  # noqa: F401

    return os.getpid()


def _batch(folder: Path, run: str, workers: int) -> tuple[float, list]:
    from distributed import Client, LocalCluster

    from jaxpose.experiment.batch import run_batch

    config = folder / f"{run}.toml"
    config.write_text(CONFIG.format(run=run, cache=(folder / "jax-cache").resolve().as_posix()))
    for session in folder.glob("session-*"):  # a run folder of the same settings would resume
        shutil.rmtree(session / "runs" / run, ignore_errors=True)
    with LocalCluster(
        n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster, Client(cluster) as client:  # fmt: skip
        client.run(_warm)
        t0 = time.perf_counter()
        _, results = run_batch(config, client=client, progress=False, force=True)
        seconds = time.perf_counter() - t0
    failed = [r for r in results if not r.ok]
    if failed:
        raise SystemExit(f"{len(failed)} sessions failed: {failed[0].message}")
    return seconds, results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=48)
    parser.add_argument("--sessions", type=int, default=4)
    parser.add_argument("--out", type=Path, default=Path("out/bench_batch"))
    parser.add_argument(
        "--no-evaluate", action="store_true", help="drop truth/joints.npz: track only"
    )
    args = parser.parse_args()

    from jaxpose.synth.writer import write_synthetic_session

    args.out.mkdir(parents=True, exist_ok=True)
    for seed in range(args.sessions):
        session = args.out / f"session-{seed}"
        if not (session / "session.toml").is_file():
            # no board images: the true rig is written as calibration.toml
            overrides = {"output": {"boards": False}}
            write_synthetic_session(session, frames=args.frames, seed=seed, overrides=overrides)
        if args.no_evaluate:
            (session / "truth" / "joints.npz").unlink(missing_ok=True)
    print(f"{args.sessions} synthetic sessions of {args.frames} frames in {args.out}")

    # an untimed run first fills the persistent compilation cache that both timed runs load
    # from (as a lab's runs do after the first): the timed runs then measure the tracking
    _batch(args.out, "warm", 2)
    times = {}
    for workers in (1, 2):
        seconds, results = _batch(args.out, f"w{workers}", workers)
        times[workers] = seconds
        frames = sum(r.frames or 0 for r in results)
        means = ", ".join(f"{r.mean_mm:.3f}" for r in results if r.mean_mm is not None)
        print(
            f"{workers} worker(s): {seconds:.1f} s, {args.sessions / seconds * 60:.2f} sessions "
            f"per minute, {frames / seconds:.2f} frames/s (mean joint error mm: {means or '-'})"
        )
    worst = 0.0
    for seed in range(args.sessions):
        runs = args.out / f"session-{seed}" / "runs"
        with np.load(runs / "w1" / "poses.npz") as a, np.load(runs / "w2" / "poses.npz") as b:
            for key in a.files:
                diff = np.nan_to_num(np.abs(a[key] - b[key]), nan=0.0)
                if not np.array_equal(np.isnan(a[key]), np.isnan(b[key])):
                    diff = np.inf
                worst = max(worst, float(np.max(diff)))
    print(f"largest difference of the poses between the two runs: {worst:.3g} mm")
    print(f"throughput ratio (2 workers / 1 worker): {times[1] / times[2]:.2f}")


if __name__ == "__main__":
    main()
