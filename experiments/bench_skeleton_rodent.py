"""The synthetic rodent at two scales: jaxpose's skeleton fit against aniposelib's
``triangulate_optim``.

The session ``jaxpose synth OUT --animal rodent`` writes (:func:`jaxpose.synth.rodent_session.
rodent_scene`, in memory): DANNCE's 22-node mouse walking for ``--frames`` frames (100 fps) in
a 6-camera rig of about 0.5 m, its 2D detections with the errors of today's keypoint sessions
(0.5 px jitter, 10% missing, 3% confident outliers 20-60 px off, 1% left/right swaps of a
limb or the ears); mouse-sized (scale 1) and 10x (``--scale 10``: every length times 10, the
same 2D). Both tools get the same 2D (a detection below likelihood 0.5 is missing; every kept
one counts fully) and the true cameras.

- jaxpose: :func:`jaxpose.fit.skeleton_init.skeleton_start` and one
  :func:`jaxpose.fit.skeleton_fit.fit_skeleton_run` over every frame (the default
  :class:`~jaxpose.fit.skeleton_fit.SkeletonLM`); the skeleton as session.toml states it.
- aniposelib 0.8.0 ``triangulate_optim``, the skeleton's 24 edges as constraints, anipose's
  defaults (n_deriv_smooth=3, scale_smooth=2, scale_length=2, reproj_error_threshold=5).

Both run twice (the second run is timed: JAX's and numba's compiles out). Errors: every node
of every frame against the truth (mm). The step budget: the fit is one solve over the whole
run, so its node-frames at the budget are all of them or none. The last line prints the
ratios (error and speed) of both scales.

    python experiments/bench_skeleton_rodent.py [--frames 300] [--seed 0] [--scales 1 10]
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

import jaxpose  # noqa: F401  (float64)
from jaxpose.fit.skeleton_fit import SkeletonLM, fit_skeleton_run
from jaxpose.fit.skeleton_init import skeleton_problem, skeleton_start
from jaxpose.solvers.status import MAX_STEPS
from jaxpose.synth.rodent_session import rodent_scene


def kept_2d(scene, min_likelihood: float = 0.5) -> np.ndarray:
    """``(T, cams, N, 2)`` the detections a reader keeps (NaN below ``min_likelihood``)."""
    return np.moveaxis(scene.detections.kept(min_likelihood), 0, 1)


def jaxpose_fit(rig, uv, skeleton, solver: SkeletonLM):
    conf = np.where(np.all(np.isfinite(uv), axis=-1), 1.0, 0.0)
    t0 = time.perf_counter()
    start = skeleton_start(rig, uv, conf, skeleton)
    problem = skeleton_problem(rig, uv, conf, start)
    res = fit_skeleton_run(problem, np.asarray(start.points), solver)
    xs = np.asarray(res.params)
    seconds = time.perf_counter() - t0
    return xs, seconds, start, int(res.steps), int(res.status)


def anipose_group(rig):
    from aniposelib.cameras import Camera, CameraGroup

    cams = []
    for i, name in enumerate(rig.names):
        fx, fy = np.asarray(rig.focal[i])
        cx, cy = np.asarray(rig.center[i])
        k = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        cams.append(
            Camera(
                matrix=k, dist=np.asarray(rig.dist[i]), size=tuple(rig.sizes[i]),
                rvec=np.asarray(rig.rvec[i]), tvec=np.asarray(rig.tvec[i]), name=name,
            )
        )  # fmt: skip
    return CameraGroup(cams)


def anipose_fit(group, uv, skeleton):
    idx = {n: i for i, n in enumerate(skeleton.nodes)}
    constraints = [[idx[a], idx[b]] for a, b in skeleton.edges]
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = group.triangulate_optim(
            np.moveaxis(uv, 1, 0),
            constraints=constraints,
            n_deriv_smooth=3,
            scale_smooth=2,
            scale_length=2,
            reproj_error_threshold=5,
            verbose=False,
        )
    return out, time.perf_counter() - t0


def errors(est, truth):
    e = np.linalg.norm(est - truth, axis=-1)
    lost = int(np.sum(~np.isfinite(e)))
    e = e[np.isfinite(e)]
    return e.mean(), np.median(e), np.percentile(e, 95), lost


def bench_scale(scale: float, frames: int, seed: int, solver: SkeletonLM) -> tuple[float, float]:
    scene = rodent_scene(frames, seed, overrides={"scale": scale})
    uv = kept_2d(scene)
    truth = scene.points
    det = scene.detections
    print(
        f"rodent x{scale:g}: {uv.shape[1]} cameras, {frames} frames, {uv.shape[2]} nodes, "
        f"{len(scene.skeleton.edges)} edges; {np.mean(np.isnan(uv[..., 0])):.1%} missing, "
        f"{np.mean(det.kind == 2):.1%} outliers, {np.mean(det.swapped):.1%} swapped (seed {seed})"
    )
    jaxpose_fit(scene.rig, uv, scene.skeleton, solver)  # compile
    xs, t_jp, start, steps, status = jaxpose_fit(scene.rig, uv, scene.skeleton, solver)
    e_tri = errors(np.where(start.triangulated[..., None], start.points, np.nan), truth)
    e_jp = errors(xs, truth)
    at_budget = frames * uv.shape[2] if status == MAX_STEPS else 0
    print(
        f"  robust triangulation (jaxpose's start): mean {e_tri[0]:.3f} median {e_tri[1]:.3f} "
        f"p95 {e_tri[2]:.3f} mm, {e_tri[3]} node-frames without a point"
    )
    print(
        f"  jaxpose skeleton fit: mean {e_jp[0]:.3f} median {e_jp[1]:.3f} p95 {e_jp[2]:.3f} mm, "
        f"{e_jp[3]} missing; {t_jp:.3f} s ({steps} of {solver.max_steps} LM steps, status "
        f"{status}; {at_budget} node-frames at the step budget); sigma_px {start.sigma_px:.2f}"
    )
    group = anipose_group(scene.rig)
    anipose_fit(group, uv[:5], scene.skeleton)  # numba's compile
    out, t_ap = anipose_fit(group, uv, scene.skeleton)
    e_ap = errors(out, truth)
    print(
        f"  aniposelib triangulate_optim (anipose's defaults): mean {e_ap[0]:.3f} median "
        f"{e_ap[1]:.3f} p95 {e_ap[2]:.3f} mm, {e_ap[3]} missing; {t_ap:.2f} s"
    )
    return e_jp[0] / e_ap[0], t_ap / t_jp


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scales", type=float, nargs="+", default=[1.0, 10.0])
    args = parser.parse_args()
    solver = SkeletonLM()
    ratios = {s: bench_scale(s, args.frames, args.seed, solver) for s in args.scales}
    print(
        "ratios: "
        + "; ".join(
            f"x{s:g} mean error jaxpose/aniposelib {r[0]:.3f}, speed aniposelib/jaxpose {r[1]:.1f}x"
            for s, r in ratios.items()
        )
    )


if __name__ == "__main__":
    main()
