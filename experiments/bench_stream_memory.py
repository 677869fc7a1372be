"""Long keypoint sessions: the whole `jaxpose track`'s peak memory and time per frame at
1,000 and 10,000 frames, each in a fresh process.

Writes synthetic keypoint sessions (``jaxpose synth --keypoints --no-videos --no-boards``:
six cameras, eight legs of five joints, DeepLabCut CSVs) of each frame count under ``--out``
(kept: a second call reuses them), then runs ``jaxpose track SESSION --force`` ``--runs``
times each; the last run is the one printed (the earlier ones fill the compilation cache, so
it is a second run with caches warm). The peak is the child's own maximum resident set
(``os.wait4``'s rusage), the seconds its wall time. ``--baseline REV`` runs a clean copy of
git revision REV the same way, in the same call, after this code.

The last line: the ratios of this code's 10k run to its 1k run (seconds per frame, peak MB).

    python experiments/bench_stream_memory.py [--frames 1000 10000] [--runs 2] [--out DIR]
        [--no-init] [--baseline main]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CLI = "from jaxpose.cli import app; app()"


def baseline_copy(ref: str, dest: Path) -> Path:
    """The ``jaxpose`` package of git revision ``ref``, unpacked into ``dest``."""
    dest.mkdir(parents=True, exist_ok=True)
    archive = subprocess.run(
        ["git", "-C", str(REPO), "archive", ref, "jaxpose"], capture_output=True, check=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    return dest


def measured(code: Path, *args: str) -> tuple[float, float]:
    """Wall seconds and peak resident MB of one command in a fresh process (it must
    succeed)."""
    env = {**os.environ, "PYTHONPATH": str(code)}
    start = time.perf_counter()
    child = subprocess.Popen(
        [sys.executable, "-c", CLI, *args],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    _, status, usage = os.wait4(child.pid, 0)
    seconds = time.perf_counter() - start
    err = child.stderr.read().decode(errors="replace") if child.stderr else ""
    child.returncode = os.waitstatus_to_exitcode(status)
    if child.returncode != 0:
        raise SystemExit(f"`jaxpose {' '.join(args)}` failed ({child.returncode}):\n{err[-2000:]}")
    return seconds, usage.ru_maxrss / 1024.0  # KiB on Linux


def session(out: Path, frames: int, init: bool) -> Path:
    root = out / f"keypoints_{frames}{'' if init else '_noinit'}"
    if not (root / "session.toml").is_file():
        flags = ["--keypoints", "--no-videos", "--no-boards"] + ([] if init else ["--no-init"])
        measured(REPO, "synth", str(root), "--frames", str(frames), *flags)
    return root


def bench(code: Path, label: str, sessions: dict[int, Path], runs: int) -> dict[int, tuple]:
    got = {}
    for frames, root in sessions.items():
        for _ in range(runs):
            seconds, peak = measured(code, "track", str(root), "--force", "--run", "bench")
        got[frames] = (seconds, peak)
        print(
            f"{label:10s} frames {frames:6d}  peak {peak:7.0f} MB  {seconds:7.1f} s  "
            f"{1000 * seconds / frames:6.2f} ms/frame  (load {os.getloadavg()[0]:.1f})",
            flush=True,
        )
    return got


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, nargs=2, default=(1000, 10000))
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--out", type=Path, default=REPO / "out" / "bench_stream")
    ap.add_argument("--no-init", action="store_true", help="sessions without init.toml")
    ap.add_argument("--baseline", default=None, help="a git revision to run the same way")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    sessions = {n: session(args.out, n, not args.no_init) for n in args.frames}
    print(f"machine load before: {os.getloadavg()[0]:.1f}", flush=True)
    got = bench(REPO, "this code", sessions, args.runs)
    if args.baseline:
        with tempfile.TemporaryDirectory() as tmp:
            code = baseline_copy(args.baseline, Path(tmp))
            bench(code, args.baseline, sessions, args.runs)
    (s1, m1), (s2, m2) = (got[n] for n in args.frames)
    n1, n2 = args.frames
    print(
        f"ratios {n2}/{n1} frames: time per frame {(s2 / n2) / (s1 / n1):.2f}, "
        f"peak MB {m2 / m1:.2f} (peak at {n2}: {m2:.0f} MB)"
    )


if __name__ == "__main__":
    main()
