"""Long run: a 1000-frame synthetic walk with legs hidden for stretches.

Checks that tracking neither diverges nor leaks memory over a long recording:
- recovery: after each hidden stretch, how many frames until the leg is back within 1 mm of
  the truth (every joint; and every joint but the root, whose error is that of the first-frame
  clicks, the same before and after); the goal is <= 5 frames;
- drift: mean joint error over the first and the last tenth of the run;
- memory: the tracker's resident set size sampled every second (``/proc/PID/status``), its
  peak, and its growth between the first and the last fifth of the tracked chunks.

Every step is resumable: the session is kept once written (a stamp records its settings), the
tracking run resumes from its last finished chunk (kill this script at any time and start it
again), and the memory samples are appended to ``memory.csv``.

    python experiments/long_run.py --out out/long_run [--frames 1000] [--seed 0] [--sequence]
        [--frontend-workers 2]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

# leg, where its hidden stretch starts (share of the run), how long it lasts (frames per 1000)
HIDE = (
    ("L1", 0.15, 40),
    ("R2", 0.33, 70),
    ("L3", 0.52, 25),
    ("R4", 0.70, 60),
    ("L2", 0.88, 20),
)
RECOVERY_MM = 1.0
RECOVERY_FRAMES = 5


def _hide_spec(frames: int) -> list[dict]:
    """The hidden stretches scaled to the run's length (at least 8 frames each)."""
    out = []
    for leg, share, length in HIDE:
        start = int(round(share * frames))
        stop = start + max(8, int(round(length * frames / 1000)))
        if stop < frames - RECOVERY_FRAMES:
            out.append({"leg": leg, "start": start, "stop": stop})
    return out


def ensure_session(out: Path, frames: int, seed: int) -> Path:
    """The synthetic session (written once; board images kept few: the true rig is used)."""
    from jaxpose.synth.writer import write_synthetic_session

    session = out / "session"
    want = {"frames": frames, "seed": seed, "hide": _hide_spec(frames)}
    stamp = out / "session.stamp.json"
    if session.is_dir() and stamp.is_file() and json.loads(stamp.read_text()) == want:
        return session
    t0 = time.perf_counter()
    overrides = {"gait": {"hide": want["hide"]}, "board": {"instants": 2}}
    # force: replace the session an earlier run of this script wrote (its own scratch)
    write_synthetic_session(session, frames=frames, seed=seed, overrides=overrides, force=True)
    shutil.copy(session / "truth" / "calibration.toml", session / "calibration.toml")
    stamp.write_text(json.dumps(want))
    print(f"wrote the {frames}-frame session in {time.perf_counter() - t0:.0f} s")
    return session


def _rss_kib(pid: int) -> tuple[int, int] | None:
    """(VmRSS, VmHWM) in KiB of a process, None once it is gone."""
    try:
        fields = dict(
            line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines()
        )
    except (OSError, ValueError):
        return None
    try:
        return int(fields["VmRSS"].split()[0]), int(fields["VmHWM"].split()[0])
    except (KeyError, ValueError):
        return None


def track_with_memory_log(
    session: Path, out: Path, run: str, chunk: int, sequence: bool = False, workers: int = 1
) -> None:
    """Run `jaxpose track` in a child process, sampling its memory once a second
    (``sequence``: with the sequence method; ``workers``: ``[track] frontend_workers``)."""
    config = out / "track.toml"
    text = f"[track]\nchunk_size = {chunk}\nprogress = false\nfrontend_workers = {workers}\n"
    if sequence:
        text += '[fit]\nmethods = ["fabrik", "paper", "joint", "sequence"]\n'
    config.write_text(text)
    log = out / "memory.csv"
    new = not log.is_file()
    cmd = [
        sys.executable,
        "-m",
        "jaxpose.cli",
        "track",
        str(session),
        "--run",
        run,
        "--config",
        str(config),
    ]
    chunks = session / "runs" / run / "chunks"
    with open(log, "a") as f, open(out / "track.log", "a") as track_log:
        if new:
            f.write("time_s,rss_mib,hwm_mib,chunks_done\n")
        proc = subprocess.Popen(cmd, stdout=track_log, stderr=subprocess.STDOUT)
        t0 = time.time()
        while proc.poll() is None:
            sample = _rss_kib(proc.pid)
            if sample is not None:
                done = len(list(chunks.glob("chunk_*.npz"))) if chunks.is_dir() else 0
                f.write(
                    f"{time.time() - t0:.1f},{sample[0] / 1024:.1f},{sample[1] / 1024:.1f},{done}\n"
                )
                f.flush()
            time.sleep(1.0)
    if proc.returncode != 0:
        raise SystemExit(f"jaxpose track failed (exit {proc.returncode}); see {out / 'track.log'}")


def memory_figures(out: Path) -> dict:
    data = np.genfromtxt(out / "memory.csv", delimiter=",", names=True)
    data = np.atleast_1d(data)
    if data.size == 0:
        return {}
    rss, chunks = data["rss_mib"], data["chunks_done"]
    top = chunks.max()
    early = rss[(chunks >= 0.1 * top) & (chunks < 0.3 * top)]
    late = rss[chunks >= 0.8 * top]
    return {
        "peak_rss_mib": float(np.max(data["hwm_mib"])),
        "median_rss_early_mib": float(np.median(early)) if early.size else None,
        "median_rss_late_mib": float(np.median(late)) if late.size else None,
        "samples": int(data.size),
    }


def recovery_figures(session: Path, run: str, frames: int) -> dict:
    from jaxpose.experiment.evaluate import alignment_to_truth, apply_similarity
    from jaxpose.io.rigfile import read_rig
    from jaxpose.io.session import load_session

    s = load_session(session)
    with np.load(session / "runs" / run / "poses.npz") as z:
        joints = z["joints"]
    with np.load(session / "truth" / "joints.npz") as z:
        truth = z["joints"]
    alignment = alignment_to_truth(
        read_rig(session / "calibration.toml")[0],
        read_rig(session / "truth" / "calibration.toml")[0],
    )
    pred = apply_similarity(joints, alignment["similarity"])
    error = np.linalg.norm(pred - truth, axis=-1)  # (frames, legs, joints)
    worst = np.max(error, axis=2)  # every joint of the leg
    out = {"spans": []}
    for spec in _hide_spec(frames):
        leg = s.animal.legs.index(spec["leg"])
        after = worst[spec["stop"] :, leg]
        back = np.flatnonzero(after <= RECOVERY_MM)
        frames_to_recover = int(back[0]) if back.size else None
        # the root is placed by the first-frame clicks only (hidden under the body, seen by
        # two cameras): its error is the same before and after; the joints the tracking
        # moves are the others
        moved = np.max(error[spec["stop"] :, leg, 1:], axis=-1)
        back_moved = np.flatnonzero(moved <= RECOVERY_MM)
        frames_moved = int(back_moved[0]) if back_moved.size else None
        out["spans"].append(
            {
                **spec,
                "frames_to_recover": frames_to_recover,
                "frames_to_recover_joints_1_to_tip": frames_moved,
                "ok_joints_1_to_tip": frames_moved is not None and frames_moved <= RECOVERY_FRAMES,
                "ok": frames_to_recover is not None and frames_to_recover <= RECOVERY_FRAMES,
                "worst_error_hidden_mm": float(np.nanmax(worst[spec["start"] : spec["stop"], leg])),
                "error_5_frames_after_mm": float(after[min(RECOVERY_FRAMES, len(after) - 1)]),
                # the same leg's worst-joint error over the 20 frames before it was hidden:
                # the level the first-frame clicks allow (its root carries their error)
                "error_before_mm": float(
                    np.nanmedian(worst[max(0, spec["start"] - 20) : spec["start"], leg])
                ),
                "joint_errors_5_frames_after_mm": [
                    round(float(v), 3)
                    for v in error[min(spec["stop"] + RECOVERY_FRAMES, len(error) - 1), leg]
                ],
            }
        )
    tenth = max(1, frames // 10)
    out["mean_error_first_tenth_mm"] = float(np.nanmean(error[:tenth]))
    out["mean_error_last_tenth_mm"] = float(np.nanmean(error[-tenth:]))
    out["mean_error_mm"] = float(np.nanmean(error))
    out["frames_with_unknown_joints"] = int(np.sum(~np.all(np.isfinite(error), axis=(1, 2))))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/long_run"))
    parser.add_argument("--frames", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--chunk", type=int, default=50)
    parser.add_argument("--run", default="long")
    parser.add_argument("--sequence", action="store_true", help="with the sequence method")
    parser.add_argument("--frontend-workers", type=int, default=1)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    session = ensure_session(args.out, args.frames, args.seed)
    t0 = time.perf_counter()
    if not (session / "runs" / args.run / "poses.npz").is_file():
        track_with_memory_log(
            session, args.out, args.run, args.chunk, args.sequence, args.frontend_workers
        )
    wall = time.perf_counter() - t0
    report = {
        "frames": args.frames,
        "tracking_wall_s_this_call": round(wall, 1),
        "memory": memory_figures(args.out),
        "recovery": recovery_figures(session, args.run, args.frames),
    }
    (args.out / "long_run.json").write_text(json.dumps(report, indent=1))
    mem, rec = report["memory"], report["recovery"]
    print(
        f"peak RSS {mem.get('peak_rss_mib')} MiB; median RSS early "
        f"{mem.get('median_rss_early_mib')} MiB, late {mem.get('median_rss_late_mib')} MiB"
    )
    for span in rec["spans"]:
        print(
            f"{span['leg']} hidden {span['start']}-{span['stop']}: back within {RECOVERY_MM} mm "
            f"after {span['frames_to_recover']} frame(s) "
            f"({'ok' if span['ok'] else 'NOT within ' + str(RECOVERY_FRAMES)}; every joint but "
            f"the root after {span['frames_to_recover_joints_1_to_tip']}); "
            f"error 5 frames after {span['error_5_frames_after_mm']:.2f} mm (before hiding "
            f"{span['error_before_mm']:.2f} mm; per joint root->tip "
            f"{span['joint_errors_5_frames_after_mm']})"
        )
    print(
        f"mean joint error {rec['mean_error_mm']:.3f} mm (first tenth "
        f"{rec['mean_error_first_tenth_mm']:.3f}, last tenth {rec['mean_error_last_tenth_mm']:.3f})"
    )
    ok = all(s["ok"] for s in rec["spans"])
    return 0 if ok else 1


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
