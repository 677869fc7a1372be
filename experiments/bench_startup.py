"""Start-up as a user times it: whole commands in fresh processes, this code against a baseline
(a clean copy of another git revision, default ``main``) measured in the same run.

On a small synthetic keypoint session (DeepLabCut CSVs, no videos; see
experiments/bench_keypoint_sessions.py) each code runs, in a fresh process each:

- ``jaxpose --help``;
- ``jaxpose check SESSION``;
- ``jaxpose track SESSION`` on an empty compilation cache folder ("cold": the first run on a
  new machine) and again on the folder the cold run filled ("warm": every later run).

The cache folder is named both ways the codes understand: ``JAXPOSE_CACHE_DIR`` and a config's
``[fit] compilation_cache_dir`` (passed with ``--config``), so that neither writes the user's
own cache. The codes alternate within each repetition (they share the machine's load); the
minimum of ``--repeat`` repetitions is printed with the machine's load (``os.getloadavg``)
before and after. The last line is the ratio baseline / this code of the warm `track`.

    python experiments/bench_startup.py [--frames 15] [--repeat 3] [--baseline main]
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

KEYPOINTS_ONLY = {
    "output": {"videos": False, "boards": False, "init": False, "keypoints": True},
    "animal": {"reference_mm": []},
}

CLI = "from jaxpose.cli import app; app()"


def baseline_copy(ref: str, dest: Path) -> Path:
    """The ``jaxpose`` package of git revision ``ref``, unpacked into ``dest`` (a folder that
    holds a ``jaxpose`` package already is used as it is)."""
    if (Path(ref) / "jaxpose" / "__init__.py").is_file():
        return Path(ref)
    dest.mkdir(parents=True)
    archive = subprocess.run(
        ["git", "-C", str(REPO), "archive", ref, "jaxpose"], capture_output=True, check=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    return dest


def timed(code: Path, cache: Path, *args: str) -> float:
    """Seconds of one whole command in a fresh process (it must succeed)."""
    env = {**os.environ, "PYTHONPATH": str(code), "JAXPOSE_CACHE_DIR": str(cache)}
    env.pop("JAXPOSE_NO_CACHE", None)
    start = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-c", CLI, *args], env=env, capture_output=True, text=True
    )
    seconds = time.perf_counter() - start
    if done.returncode:
        raise SystemExit(f"`jaxpose {' '.join(args)}` ({code}) failed:\n{done.stderr[-3000:]}")
    return seconds


def load() -> str:
    return "load average " + ", ".join(f"{x:.2f}" for x in os.getloadavg())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=15)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument(
        "--baseline",
        default="main",
        help="git revision (or a folder with its code) to compare with",
    )
    args = parser.parse_args()
    sys.path.insert(0, str(REPO))
    from jaxpose.synth.writer import write_synthetic_session

    print(f"baseline {args.baseline}; {os.cpu_count()} CPUs, {load()}", flush=True)
    best: dict[tuple[str, str], float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        codes = {"baseline": baseline_copy(args.baseline, root / "baseline"), "this": REPO}
        session = write_synthetic_session(
            root / "session", frames=args.frames, seed=0, overrides=KEYPOINTS_ONLY
        )
        for r in range(args.repeat):
            for name, code in codes.items():
                cache = root / f"cache-{name}-{r}"
                config = root / f"track-{name}-{r}.toml"
                config.write_text(f'[fit]\ncompilation_cache_dir = "{cache}"\n')
                runs = {
                    "--help": ("--help",),
                    "check": ("check", str(session)),
                    "track cold": ("track", str(session), "--config", str(config), "--run", "c"),
                    "track warm": ("track", str(session), "--config", str(config), "--run", "w"),
                }
                for what, argv in runs.items():
                    if what.startswith("track"):
                        argv = (*argv[:-1], f"{argv[-1]}-{name}-{r}")
                    seconds = timed(code, cache, *argv)
                    print(f"[{r}] {name:>8} {what:<11} {seconds:7.2f} s  ({load()})", flush=True)
                    key = (name, what)
                    best[key] = min(best.get(key, float("inf")), seconds)
    base = "baseline"
    print(f"\nmin of {args.repeat} (s), {args.frames}-frame keypoint session, {load()}:")
    print(f"{'command':<12} {base:>9} {'this':>9} {'ratio':>7}")
    for what in ("--help", "check", "track cold", "track warm"):
        a, b = best[(base, what)], best[("this", what)]
        print(f"{what:<12} {a:9.2f} {b:9.2f} {a / b:7.2f}")
    print(
        f"this code: first run (cold) / second (warm): "
        f"{best[('this', 'track cold')] / best[('this', 'track warm')]:.2f}"
    )
    ratio = best[(base, "track warm")] / best[("this", "track warm")]
    print(f"ratio {base} / this, whole `jaxpose track`, warm cache: {ratio:.2f}")


if __name__ == "__main__":
    main()
