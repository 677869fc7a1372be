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

Both run twice; the second run is timed (JAX's and numba's compiles out of both). Errors are
against the truth, in mm of the full-size spider (scale 0.05 divided by 0.05); the link-length
CV is the std/mean of each link's length over the frames, averaged over links. Also printed:
the whole ``jaxpose track`` command's wall time (files, chunks, report). The speed ratio of
the two solves is printed last.

    python experiments/bench_keypoint_sessions.py [--frames 100] [--seed 0]
"""

from __future__ import annotations

import argparse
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


def jaxpose_solve(session, rig, keypoints, chunk: int = 25):
    """The track command's solve: model from the detections, then the chunked fits."""
    cfg = FitConfig(compilation_cache_dir="").for_keypoints_only()
    t0 = time.perf_counter()
    model, _, tri = adapters.load_model(session, rig, keypoints, cfg)
    fitter = adapters.make_fitter(model, rig, cfg)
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


def anipose_solve(rig, keypoints):
    from aniposelib.cameras import Camera, CameraGroup

    cams = []
    for i in range(rig.n_cams):
        c = rig[i]
        k = np.array([[c.focal[0], 0, c.center[0]], [0, c.focal[1], c.center[1]], [0, 0, 1]])
        cams.append(
            Camera(
                matrix=np.asarray(k),
                dist=np.asarray(c.dist),
                size=rig.sizes[i],
                rvec=np.asarray(c.rvec),
                tvec=np.asarray(c.tvec),
                name=rig.names[i],
            )
        )
    group = CameraGroup(cams)
    n_frames, n_cams, n_legs, n_joints, _ = keypoints.points.shape
    pts = np.moveaxis(keypoints.points, 1, 0).reshape(n_cams, n_frames, n_legs * n_joints, 2)
    constraints = [
        [leg * n_joints + j, leg * n_joints + j + 1]
        for leg in range(n_legs)
        for j in range(n_joints - 1)
    ]
    t0 = time.perf_counter()
    out = group.triangulate_optim(
        pts,
        constraints=constraints,
        n_deriv_smooth=3,
        scale_smooth=2,
        scale_length=2,
        reproj_error_threshold=5,
        verbose=False,
    )
    return out.reshape(n_frames, n_legs, n_joints, 3), time.perf_counter() - t0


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
    args = parser.parse_args()
    ratios = []
    with tempfile.TemporaryDirectory() as tmp:
        for scale in (1.0, 0.05):
            root = Path(tmp) / f"scale{scale}"
            overrides = {**KEYPOINTS_ONLY, "scale": scale}
            write_synthetic_session(root, frames=args.frames, seed=args.seed, overrides=overrides)
            session = load_session(root)
            rig, _ = read_rig(root / "calibration.toml")
            kp = read_keypoints(session)
            truth = np.load(root / "truth" / "joints.npz")["joints"]
            jaxpose_solve(session, rig, kp)  # compile
            ours, t_ours, budget = jaxpose_solve(session, rig, kp)
            anipose_solve(rig, kp)
            theirs, t_theirs = anipose_solve(rig, kp)
            from jaxpose.track.pipeline import track_session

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
                f"scale {scale} ({args.frames} frames, {rig.n_cams} cameras, "
                f"~{px_per_mm:.0f} px per mm of the scene):"
            )
            for name, est, t in (("jaxpose", ours, t_ours), ("aniposelib", theirs, t_theirs)):
                m, p95, cv, lost = scores(est, truth, scale)
                print(
                    f"  {name:10s} mean {m:.3f} mm  p95 {p95:.3f} mm  link CV {cv:.4f}  "
                    f"lost {lost}  {t:.3f} s"
                )
            print(f"  jaxpose leg-frames at the step budget: {budget}")
            print(f"  jaxpose track (the whole command, second run): {t_cli:.2f} s")
            ratios.append(t_theirs / t_ours)
    print(
        "speed ratio (aniposelib / jaxpose), scale 1 and 0.05: "
        + ", ".join(f"{r:.1f}x" for r in ratios)
    )


if __name__ == "__main__":
    main()
