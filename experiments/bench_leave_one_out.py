"""The truth-free evaluation's cost and how it tracks the truth: `jaxpose evaluate` on a
synthetic keypoint session (6 cameras), tracked first as `jaxpose track` does.

Prints: the seconds of each camera's refit (the first one compiles; the count of compilations
after it), the whole evaluation's seconds, the left-out and in-sample reprojection errors per
camera, and the rank correlation of the left-out figure with the true error (per node and per
camera).

    python experiments/bench_leave_one_out.py [--frames 100] [--seed 0] [--out DIR]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="where the session is written")
    args = parser.parse_args()

    import jax

    jax.config.update("jax_enable_x64", True)
    from jaxpose.experiment.evaluate import evaluate_run
    from jaxpose.synth.writer import write_synthetic_session
    from jaxpose.track.pipeline import track_session

    out = args.out or Path(tempfile.mkdtemp(prefix="bench_loo_"))
    root = out / "session"
    overrides = {"output": {"videos": False, "boards": False, "init": False, "keypoints": True}}
    if not (root / "runs" / "k" / "poses.npz").is_file():
        t0 = time.perf_counter()
        write_synthetic_session(root, frames=args.frames, seed=args.seed, overrides=overrides)
        t1 = time.perf_counter()
        track_session(root, None, "k", progress=False)
        print(f"synth {t1 - t0:.1f} s, track {time.perf_counter() - t1:.1f} s")
    t0 = time.perf_counter()
    ev = evaluate_run(root, "k", quiet=True, leave_one_out=True)
    total = time.perf_counter() - t0
    tf = ev["truth_free"]
    entry = tf["leave_one_out"]
    secs = list(entry["seconds"].values())
    print(
        f"{args.frames} frames, {len(secs)} cameras: evaluate {total:.1f} s; refits "
        f"{sum(secs):.1f} s (first camera {secs[0]:.1f} s, the others "
        f"{sum(secs[1:]) / max(len(secs) - 1, 1):.2f} s each), "
        f"{entry['compiles_after_first']} compilations after the first"
    )
    print("camera  left-out median/mean/p95 px  in-sample median px  truth mm (without it)")
    beside = tf.get("beside_truth") or {}
    for cam, e in entry["per_camera"].items():
        mm = (beside.get("per_camera") or {}).get(cam, {}).get("loo_truth_mm_mean")
        print(
            f"{cam:6}  {e['median']:.3f} / {e['mean']:.3f} / {e['p95']:.3f}"
            f"{e['in_sample_median']:20.3f}  {mm if mm is None else f'{mm:.4f}'}"
        )
    o, s = entry["overall"], entry["in_sample"]
    print(f"all     {o['median']:.3f} / {o['mean']:.3f} / {o['p95']:.3f}{s['median']:20.3f}")
    if beside:
        print(
            f"Spearman across nodes {beside['spearman_nodes']}, across cameras "
            f"{beside['spearman_cameras']}; the run's truth error {beside['truth_mm_mean']:.4f} mm"
        )


if __name__ == "__main__":
    main()
