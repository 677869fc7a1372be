"""Render benchmark of the synthetic-session generator, with its accuracy figures.

Writes a session of N frames (default 100) with the default config, and reports:
- wall time of the whole session and per image kind, measured in one process and with
  the configured worker pool (the ratio is the parallel speed-up);
- silhouette IoU per view between the rendered frames (chroma key) and an independent
  projection of the model (outlines of swept spheres and ellipsoids via jaxpose.geometry);
- median / p95 distance of OpenCV's chessboard corners to the projected true corners, and
  board views detected per camera;
- contact sheets of one frame and one board instant in docs/img/.

Usage: python experiments/bench_render.py [--frames 100] [--out /tmp/bench_session]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import cv2
import jax.numpy as jnp
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))

from jaxpose.geometry.camera import project  # noqa: E402
from jaxpose.io.rigfile import read_rig  # noqa: E402
from jaxpose.synth.config import load_config  # noqa: E402
from jaxpose.synth.contact_sheet import write_session_sheets  # noqa: E402
from jaxpose.synth.writer import write_synthetic_session  # noqa: E402


def _iou_per_view(session: Path, frames: list[int]) -> np.ndarray:
    from test_synth import _chroma_mask, _reference_silhouette

    cfg = load_config()
    rig, _ = read_rig(session / "truth" / "calibration.toml")
    truth = np.load(session / "truth" / "joints.npz")
    out = np.zeros((len(frames), rig.n_cams))
    for i, f in enumerate(frames):
        for c in range(rig.n_cams):
            img = cv2.imread(str(session / "videos" / f"cam{c}" / f"{f:06d}.png"))
            a = _chroma_mask(img)
            b = _reference_silhouette(rig[c], truth, f, cfg)
            out[i, c] = (a & b).sum() / (a | b).sum()
    return out


def _corner_errors(session: Path, per_cam: int) -> tuple[np.ndarray, list[int], list[int]]:
    rig, _ = read_rig(session / "truth" / "calibration.toml")
    boards = np.load(session / "truth" / "boards.npz")
    world = boards["corners_world"]
    errors, tried, found = [], [], []
    for c in range(rig.n_cams):
        proj = np.asarray(project(rig[c], jnp.asarray(world)))
        full = boards["corners_in_view"][c].all(axis=1) & (np.abs(boards["facing_cosine"][c]) > 0.5)
        ks = np.nonzero(full)[0][:per_cam]
        n_found = 0
        for k in ks:
            img = cv2.imread(str(session / "calibration" / f"cam{c}" / f"{k:04d}.png"), 0)
            ok, corners = cv2.findChessboardCornersSB(img, (9, 6), flags=cv2.CALIB_CB_ACCURACY)
            if ok:
                n_found += 1
                d = np.linalg.norm(corners.reshape(-1, 1, 2) - proj[k][None], axis=-1).min(1)
                errors.append(d)
        tried.append(len(ks))
        found.append(n_found)
    return np.concatenate(errors), tried, found


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--corner-views", type=int, default=8, help="board views checked per camera")
    ap.add_argument("--no-serial", action="store_true", help="skip the one-process baseline")
    args = ap.parse_args()
    root = Path(tempfile.mkdtemp(prefix="bench_render_")) if args.out is None else args.out
    cfg = load_config()

    timings, cpu = {}, {}

    def cpu_now() -> float:
        t = os.times()
        return t.user + t.system + t.children_user + t.children_system

    t0, c0 = time.perf_counter(), cpu_now()
    # force: a reused --out folder holds this script's sessions of an earlier run
    session = write_synthetic_session(root / "pool", frames=args.frames, seed=0, force=True)
    timings["pool"], cpu["pool"] = time.perf_counter() - t0, cpu_now() - c0
    if not args.no_serial:
        t0, c0 = time.perf_counter(), cpu_now()
        write_synthetic_session(
            root / "serial",
            frames=args.frames,
            seed=0,
            overrides={"render": {"workers": 1}},
            force=True,
        )
        timings["serial"], cpu["serial"] = time.perf_counter() - t0, cpu_now() - c0
    n_video = args.frames * 6
    n_board = cfg.board.instants * 6
    print(
        f"session: {args.frames} frames x 6 views = {n_video} video images, "
        f"{cfg.board.instants} board instants x 6 = {n_board} board images"
    )
    print(
        f"wall time, {cfg.render.workers} workers: {timings['pool']:.1f} s "
        f"(CPU {cpu['pool']:.1f} s; the machine's load average: {os.getloadavg()[0]:.1f})"
    )
    if "serial" in timings:
        print(
            f"wall time, 1 process:  {timings['serial']:.1f} s (CPU {cpu['serial']:.1f} s); "
            f"speed-up {timings['serial'] / timings['pool']:.2f}x"
        )

    # split the time between the two image kinds, in this process
    from jaxpose.synth import jobs
    from jaxpose.synth.writer import _scene_for

    scene = _scene_for(cfg, 0, min(args.frames, 10), root / "scratch")
    jobs.init_worker(scene)
    for c in range(6):
        jobs._rays(c, cfg.render.supersample)
        jobs._rays(c, 1)
    t0 = time.perf_counter()
    for c in range(6):
        for f in range(min(args.frames, 10)):
            jobs.render_frame(scene, c, f)
    t_frame = (time.perf_counter() - t0) / (6 * min(args.frames, 10))
    t0 = time.perf_counter()
    for c in range(6):
        for k in range(10):
            jobs.render_board_image(scene, c, k)
    t_board = (time.perf_counter() - t0) / 60
    print(
        f"per image, 1 process (no PNG encoding): video frame {1000 * t_frame:.1f} ms, "
        f"board {1000 * t_board:.1f} ms"
    )

    iou = _iou_per_view(session, [0, args.frames // 2, args.frames - 1])
    print(
        "silhouette IoU per view (min over 3 frames):",
        " ".join(f"cam{c} {iou[:, c].min():.3f}" for c in range(6)),
    )
    err, tried, found = _corner_errors(session, args.corner_views)
    print(
        f"board corners (findChessboardCornersSB): median {np.median(err):.3f} px, "
        f"p95 {np.percentile(err, 95):.3f} px, max {err.max():.3f} px; "
        f"found {sum(found)}/{sum(tried)} checked views"
    )
    boards = np.load(session / "truth" / "boards.npz")
    full = boards["corners_in_view"].all(axis=2) & (np.abs(boards["facing_cosine"]) > 0.34)
    print(
        "board views per camera (all corners in view, < 70 deg from facing):",
        " ".join(f"cam{c} {n}" for c, n in enumerate(full.sum(axis=1))),
    )
    img_dir = REPO / "docs" / "img"
    f_png, b_png = write_session_sheets(
        session, img_dir / "contact_sheet.jpg", img_dir / "contact_sheet_boards.jpg"
    )
    print(f"wrote {f_png.relative_to(REPO)} and {b_png.relative_to(REPO)}")


if __name__ == "__main__":
    main()
