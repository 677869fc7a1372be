"""Keypoint sessions at two scales: jaxpose's defaults against aniposelib's ``triangulate_optim``.

For each scale (1 = the synthetic spider, ~3 px/mm; 0.05 = the same scene shrunk 20x, a
fly-sized rig at ~60 px/mm) a keypoints-only session is synthesized (no videos, no init.toml,
no reference marks; DeepLabCut CSVs with a network's errors: jitter, missing points, confident
outliers, left/right swaps) and solved from its files by

- jaxpose, exactly as ``jaxpose track`` does with its defaults: the animal measured on the
  detections (robust triangulation, median link lengths), then the fit of every frame in one
  compiled loop per chunk (``jaxpose.track.adapters``'s calls);
- aniposelib 0.8.0 ``triangulate_optim`` with anipose's defaults (n_deriv_smooth=3,
  scale_smooth=2, scale_length=2, reproj_error_threshold=5) and the legs' links as length
  constraints, on the same detections and the same (true) cameras.

Each scale runs twice: with the generator's default network errors (1% of the left/right leg
pairs swapped in a view) and without swaps. Both tools are warmed first (JAX's and numba's
compiles out of the timing: jaxpose on the same data, aniposelib on its first 5 frames), then
timed once; aniposelib runs in a child process stopped after ``--limit`` seconds (it is then
reported as not finished, its time as at least the limit). Errors are against the truth, in mm
of the full-size spider (scale 0.05 divided by 0.05); the link-length CV is the std/mean of
each link's length over the frames, averaged over links. Also printed: the whole ``jaxpose
track`` command's wall time (files, chunks, report). The speed ratios are printed last.

    python experiments/bench_keypoint_sessions.py [--frames 100] [--seed 0] [--limit 900]
"""

from __future__ import annotations

import argparse
import multiprocessing
import tempfile
import time
from pathlib import Path

import numpy as np

import jaxpose  # noqa: F401  (float64)
from jaxpose.fit.config import FitConfig
from jaxpose.io.keypoints import read_keypoints
from jaxpose.io.rigfile import read_rig
from jaxpose.io.session import load_session
from jaxpose.synth.writer import write_synthetic_session
from jaxpose.track import adapters

KEYPOINTS_ONLY = {
    "output": {"videos": False, "boards": False, "init": False, "keypoints": True},
    "animal": {"reference_mm": []},
}


def jaxpose_solve(session, rig, keypoints, fitters: dict, chunk: int = 25):
    """The track command's solve: model from the detections, then the chunked fits.

    ``fitters``: the compiled fitter kept between calls (as within one ``jaxpose track``),
    so that a second call is timed without its compile.
    """
    cfg = FitConfig(compilation_cache_dir="").for_keypoints_only()
    t0 = time.perf_counter()
    model, _, tri = adapters.load_model(session, rig, keypoints, cfg)
    if "fitter" not in fitters:
        fitters["fitter"] = adapters.make_fitter(model, rig, cfg)
    fitter = fitters["fitter"]
    fitter.model = model  # the same shapes: the compiled loop is reused
    prev = adapters.first_pose(model, tri, 0)
    out, budget = [], 0
    n = keypoints.n_frames
    for a in range(0, n, chunk):
        res = adapters.track_keypoints(fitter, prev, keypoints, a, min(a + chunk, n), chunk)
        out.append(res["joints"])
        budget += int(np.sum(res["status"] == 7))  # nonlinear_max_steps_reached
        ok = np.all(np.isfinite(res["joints"][-1]), axis=(-1, -2))
        prev = np.where(ok[:, None, None], res["joints"][-1], prev)
    return np.concatenate(out), time.perf_counter() - t0, budget


def anipose_solve(rig, points):
    """``triangulate_optim`` on ``points`` (frames, cams, legs, J, 2); returns (joints, s)."""
    from bench_keypoints import run_anipose  # the same call as the in-memory benchmark

    return run_anipose(rig, np.moveaxis(points, 1, 0))


def _anipose_child(calibration: str, points_file: str, out_file: str) -> None:
    import warnings

    warnings.simplefilter("ignore")
    rig, _ = read_rig(calibration)
    points = np.load(points_file)["points"]
    anipose_solve(rig, points[:5])  # numba's compile
    joints, seconds = anipose_solve(rig, points)
    np.savez(out_file, joints=joints, seconds=seconds)


def anipose_limited(root: Path, points: np.ndarray, limit: float):
    """aniposelib in a child process; (joints, seconds) or (None, limit) past ``limit``."""
    points_file, out_file = root / "anipose_in.npz", root / "anipose_out.npz"
    np.savez(points_file, points=points)
    args = (str(root / "calibration.toml"), str(points_file), str(out_file))
    child = multiprocessing.get_context("spawn").Process(target=_anipose_child, args=args)
    child.start()
    child.join(limit)
    if child.is_alive():
        child.terminate()
        child.join()
        return None, limit
    out = np.load(out_file)
    return out["joints"], float(out["seconds"])


def scores(est, truth, scale):
    e = np.linalg.norm(est - truth, axis=-1) / scale
    lost = int(np.sum(~np.isfinite(e)))
    e = e[np.isfinite(e)]
    lengths = np.linalg.norm(np.diff(est, axis=2), axis=-1)  # frames, legs, links
    cv = np.nanstd(lengths, axis=0) / np.nanmean(lengths, axis=0)
    return e.mean(), np.percentile(e, 95), float(np.nanmean(cv)), lost


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--limit", type=float, default=900.0)
    args = parser.parse_args()
    from jaxpose.track.pipeline import track_session

    ratios = []
    with tempfile.TemporaryDirectory() as tmp:
        for scale in (1.0, 0.05):
            for swap in (None, 0.0):
                name = f"scale {scale}, " + ("default errors" if swap is None else "no swaps")
                root = Path(tmp) / f"scale{scale}_swap{swap}"
                overrides = {**KEYPOINTS_ONLY, "scale": scale}
                if swap is not None:
                    overrides["keypoints"] = {"swap": swap}
                write_synthetic_session(
                    root, frames=args.frames, seed=args.seed, overrides=overrides
                )
                session = load_session(root)
                rig, _ = read_rig(root / "calibration.toml")
                kp = read_keypoints(session)
                truth = np.load(root / "truth" / "joints.npz")["joints"]
                fitters: dict = {}
                jaxpose_solve(session, rig, kp, fitters)  # compile
                ours, t_ours, budget = jaxpose_solve(session, rig, kp, fitters)
                theirs, t_theirs = anipose_limited(root, kp.points, args.limit)
                track_session(root, run_name="warm", progress=False)
                t0 = time.perf_counter()
                track_session(root, run_name="timed", progress=False)
                t_cli = time.perf_counter() - t0
                # focal length over the distance from camera to the scene's origin
                px_per_mm = float(
                    np.median(
                        np.asarray(rig.focal)[:, 0] / np.linalg.norm(np.asarray(rig.tvec), axis=1)
                    )
                )
                print(
                    f"{name} ({args.frames} frames, {rig.n_cams} cameras, "
                    f"~{px_per_mm:.0f} px per mm of the scene):",
                    flush=True,
                )
                rows = [("jaxpose", ours, t_ours), ("aniposelib", theirs, t_theirs)]
                for tool, est, t in rows:
                    if est is None:
                        print(f"  {tool:10s} did not finish in {t:.0f} s", flush=True)
                        continue
                    m, p95, cv, lost = scores(est, truth, scale)
                    print(
                        f"  {tool:10s} mean {m:.3f} mm  p95 {p95:.3f} mm  link CV {cv:.4f}  "
                        f"lost {lost}  {t:.3f} s",
                        flush=True,
                    )
                print(f"  jaxpose leg-frames at the step budget: {budget}")
                print(f"  jaxpose track (the whole command, second run): {t_cli:.2f} s")
                ratios.append((name, t_theirs / t_ours, theirs is None))
    print(
        "speed ratio (aniposelib / jaxpose): "
        + "; ".join(f"{n}: {'>' if cut else ''}{r:.0f}x" for n, r, cut in ratios)
    )


if __name__ == "__main__":
    main()
