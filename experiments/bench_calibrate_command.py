"""Benchmark: the whole `jaxpose calibrate` against aniposelib's ``detect_images`` +
``calibrate_rows`` on the same board images, each in a fresh process (imports included).

jaxpose runs twice: "cold" (an empty JAX compilation cache: every kernel compiled) and "warm"
(the persistent compilation cache of the cold run, as on any second session of a machine);
both detect every image afresh (the detection cache is removed first). aniposelib runs once
(its numba kernels are cached by numba itself after the first run, so the run shown is given
one untimed run first). Printed: seconds per run, RMS (px), the board score (mm) of both rigs
on jaxpose's corners; the last line is the ratio aniposelib / jaxpose (warm).

    python experiments/bench_calibrate_command.py [SESSION] [--workers N]

SESSION defaults to ../shared/data/opencv-stereo (copied to a temporary folder).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

ANIPOSE = r"""
import json, sys, time
from pathlib import Path
import numpy as np
t0 = time.perf_counter()
import cv2
_find = cv2.findChessboardCorners
def _find_as_opencv4(*args, **kwargs):  # OpenCV 5 returns an empty array, not None, when
    found, corners = _find(*args, **kwargs)  # no board is found; aniposelib (written for
    return found, (corners if found else None)  # OpenCV 4) then fails in cornerSubPix
cv2.findChessboardCorners = _find_as_opencv4
from aniposelib.boards import Checkerboard
from aniposelib.cameras import CameraGroup
import tomllib
root = Path(sys.argv[1])
spec = tomllib.loads((root / "session.toml").read_text())
cams = spec["recording"]["cameras"]
board = spec.get("board", {})
cols, rows = board.get("inner_corners", [9, 6])
checker = Checkerboard(cols, rows, square_length=board.get("square_mm", 25.0))
suffixes = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
images = [
    sorted(str(p) for p in (root / "calibration" / c).iterdir() if p.suffix.lower() in suffixes)
    for c in cams
]
t1 = time.perf_counter()
rows_ = [checker.detect_images(imgs, progress=False) for imgs in images]
t2 = time.perf_counter()
group = CameraGroup.from_names(cams)
for cam, imgs in zip(group.cameras, images):
    h, w = cv2.imread(imgs[0], cv2.IMREAD_GRAYSCALE).shape
    cam.set_size((w, h))
np.random.seed(0)
error = group.calibrate_rows(rows_, checker, verbose=False)
t3 = time.perf_counter()
group.dump(str(Path(sys.argv[2])))
print(json.dumps({"import": t1 - t0, "detect": t2 - t1, "calibrate": t3 - t2, "error": error}))
"""


def _run(argv: list[str], env: dict) -> tuple[float, str]:
    t = time.perf_counter()
    out = subprocess.run(argv, env=env, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t
    if out.returncode != 0:
        sys.exit(f"{' '.join(argv[:3])} failed:\n{out.stdout}\n{out.stderr}")
    return wall, out.stdout


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "session", nargs="?", default=str(REPO.parent / "shared/data/opencv-stereo")
    )
    parser.add_argument(
        "--workers", type=int, default=0, help="detection threads (0: as many as CPUs)"
    )
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_calibrate_"))
    session = tmp / "session"
    shutil.copytree(args.session, session, ignore=shutil.ignore_patterns(".cache"))
    for name in ("calibration.toml", "calibration_report.png", "calibration_report.json"):
        (session / name).unlink(missing_ok=True)
    workers = args.workers or os.cpu_count() or 1
    config = tmp / "bench.toml"
    config.write_text(
        f"[calibration]\nworkers = {workers}\nprogress = false\n"
        f'compilation_cache_dir = "{tmp / "jax-cache"}"\n'
    )
    env = dict(os.environ)
    jaxpose_cmd = [
        sys.executable,
        "-m",
        "jaxpose.cli",
        "calibrate",
        str(session),
        "--config",
        str(config),
    ]
    times = {}
    for label in ("cold", "warm"):
        shutil.rmtree(session / "calibration" / ".cache", ignore_errors=True)
        times[label], _ = _run(jaxpose_cmd, env)
        print(f"jaxpose calibrate ({label} compilation cache): {times[label]:.2f} s")
    meta = __import__("tomllib").loads((session / "calibration.toml").read_text())["metadata"]
    print(
        f"  RMS {meta['rms_px']:.4f} px, board {meta['board_rms_mm']:.4f} mm RMS, "
        f"lens models {meta.get('lens_model')}"
    )
    script = tmp / "anipose_calibrate.py"
    script.write_text(ANIPOSE)
    anipose_toml = tmp / "anipose.toml"
    _run([sys.executable, str(script), str(session), str(anipose_toml)], env)  # numba's cache
    wall, out = _run([sys.executable, str(script), str(session), str(anipose_toml)], env)
    parts = json.loads(out.strip().splitlines()[-1])
    print(
        f"aniposelib detect_images + calibrate_rows: {wall:.2f} s (import "
        f"{parts['import']:.1f}, detect {parts['detect']:.1f}, calibrate "
        f"{parts['calibrate']:.1f}; error {parts['error']:.4f})"
    )
    score = _board_score_of(anipose_toml, session)
    if score is not None:
        print(f"  aniposelib's rig on jaxpose's corners: board {score:.4f} mm RMS")
    shutil.rmtree(tmp, ignore_errors=True)
    print(f"ratio aniposelib / jaxpose (warm): {wall / times['warm']:.2f}x")


def _board_score_of(rig_toml: Path, session: Path) -> float | None:
    """aniposelib's rig scored by the board like jaxpose's (same corners, same referee)."""
    from jaxpose.calib.config import CalibrationConfig
    from jaxpose.calib.pipeline import calibrate
    from jaxpose.calib.referee import board_score
    from jaxpose.io.rigfile import read_rig
    from jaxpose.io.session import load_session

    try:
        rig, _ = read_rig(rig_toml)
    except Exception:  # noqa: BLE001 - a benchmark: say it and go on
        return None
    s = load_session(session)
    result = calibrate(s, CalibrationConfig(progress=False, report_png=False))
    assert tuple(rig.names) == tuple(s.cameras)
    return board_score(rig, result.corners, result.board_points, s.board.square_mm).rms_mm


if __name__ == "__main__":
    main()
