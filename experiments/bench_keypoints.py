"""Keypoint triangulation: jaxpose's keypoint fit against aniposelib's ``triangulate_optim``.

Both get the same synthetic 2D keypoints and the true cameras: the truth joints of a synthetic
walk projected through the true rig, with the errors of `jaxpose synth --keypoints` (its
[keypoints] defaults: 0.5 px jitter, 10% missing, 3% confident outliers 20–60 px away, 1% of
the left/right leg pairs swapped; see jaxpose.synth.keypoints). ``--scale 0.05`` runs the
fly-sized rig (the same pixels, 20x the px per mm). aniposelib runs with the anipose CLI
defaults (n_deriv_smooth=3, scale_smooth=2, scale_length=2, reproj_error_threshold=5) and the
leg links as length constraints; jaxpose fits frame after frame with the keypoint term
(robust), link lengths and temporal smoothness. Prints errors against the truth (mm, and in
units of the femur length), wall times, and the speed ratio as the last line.

    python experiments/bench_keypoints.py [--frames 100] [--seed 0] [--scale 1.0] [--swap 0.01]
"""

from __future__ import annotations

import argparse
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import jaxpose  # noqa: F401  (float64)
from jaxpose.fit import FitConfig, FrameFitter, make_frame_data, model_from_joints
from jaxpose.fit.paper import triangulate_ls
from jaxpose.fit.solve import enable_compilation_cache
from jaxpose.geometry import project_rig


def synthetic(n_frames: int, seed: int, scale: float, swap: float | None = None):
    """The truth and the 2D keypoints of a synthetic keypoints session (jaxpose.synth's noise
    model with the generator's [keypoints] defaults), the detections below likelihood 0.5
    dropped as the session reader drops them."""
    from jaxpose.synth.keypoints import keypoint_scene

    overrides: dict = {"scale": scale}
    if swap is not None:
        overrides["keypoints"] = {"swap": swap}
    scene = keypoint_scene(n_frames, seed, overrides=overrides)
    return scene.rig, scene.joints, scene.detections.kept()


_triangulate = jax.jit(triangulate_ls)
_project = jax.jit(project_rig)


def robust_triangulate(rig, uv, threshold=5.0):
    """Linear triangulation, then again without the views that reproject worse than threshold."""
    tri = _triangulate
    pts = tri(rig, jnp.asarray(uv))
    err = np.linalg.norm(np.asarray(_project(rig, pts)) - uv, axis=-1)
    weights = np.where(np.isfinite(err) & (err < threshold), 1.0, 0.0)
    again = np.asarray(tri(rig, jnp.asarray(uv), jnp.asarray(weights)))
    return np.where(np.isfinite(again), again, np.asarray(pts))


def run_jaxpose(rig, uv, legs, config: FitConfig):
    """Sequential per-frame fit; returns joints (frames, legs, J, 3), fit seconds, compile s."""
    n_cams, n_frames, n_legs, n_joints, _ = uv.shape
    robust_triangulate(rig, uv.reshape(n_cams, -1, 2))  # compile
    t0 = time.perf_counter()
    init = robust_triangulate(rig, uv.reshape(n_cams, -1, 2)).reshape(n_frames, n_legs, n_joints, 3)
    lengths = np.nanmedian(np.linalg.norm(np.diff(init, axis=2), axis=-1), axis=0)
    rest = np.nanmedian(init, axis=0)
    model = model_from_joints(rest, legs)
    model = type(model)(jnp.asarray(lengths), model.rest_joints, model.rest_reference, legs)
    enable_compilation_cache(config.compilation_cache_dir)  # as `jaxpose track` does
    fitter = FrameFitter(model, rig, config)
    blank = np.zeros((n_cams, 2, 2), np.float32)
    conf = np.where(np.all(np.isfinite(uv), axis=-1), 1.0, 0.0)
    t_setup = time.perf_counter() - t0

    def data_for(f, prev):
        prev = np.where(np.isfinite(prev), prev, rest)
        return make_frame_data(
            prev,
            skeleton_dt=blank,
            roots=prev[:, 0],
            keypoints_2d=uv[:, f],
            keypoint_conf=conf[:, f],
        )

    t0 = time.perf_counter()
    jax.block_until_ready(fitter.fit(data_for(0, init[0])).joints)  # compile
    t_compile = time.perf_counter() - t0

    def sequence():
        # the first frame twice: its prior is only the triangulation
        order = [0, *range(n_frames)]
        start = np.where(np.isfinite(init[0]), init[0], rest)  # as data_for does
        one = make_frame_data(start, skeleton_dt=blank)
        batch = jax.tree.map(lambda x: jnp.broadcast_to(x, (len(order), *x.shape)), one)
        batch = eqx.tree_at(
            lambda d: (d.keypoints_2d, d.keypoint_conf),
            batch,
            (
                jnp.asarray(np.moveaxis(uv[:, order], 1, 0)),
                jnp.asarray(np.moveaxis(conf[:, order], 1, 0)),
            ),
        )
        # each frame's roots follow the last pose, as in data_for
        return np.asarray(fitter.track(batch, follow_roots=True).joints)[1:]

    t0 = time.perf_counter()
    sequence()  # compile
    t_compile += time.perf_counter() - t0

    # frame by frame from Python (how `jaxpose track` runs), then in one compiled loop
    t0 = time.perf_counter()
    out = np.zeros((n_frames, n_legs, n_joints, 3))
    prev = init[0]
    prev = np.asarray(fitter.fit(data_for(0, prev)).joints)
    for f in range(n_frames):
        result = fitter.fit(data_for(f, prev))
        prev = np.asarray(result.joints)
        out[f] = prev
    t_loop = time.perf_counter() - t0
    t0 = time.perf_counter()
    scanned = sequence()
    t_fit = time.perf_counter() - t0
    if not np.array_equal(np.isfinite(scanned), np.isfinite(out)):
        raise AssertionError("the compiled loop and the frame-by-frame loop differ in NaNs")
    gap = np.nanmax(np.abs(scanned - out))
    print(
        f"  jaxpose: initial triangulation {t_setup:.2f} s, fits {t_fit:.2f} s in one compiled "
        f"loop ({t_loop:.2f} s frame by frame; the two differ by at most {gap:.1e} mm)"
    )
    return scanned, t_fit + t_setup, t_compile


def run_anipose(rig, uv):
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
    n_cams, n_frames, n_legs, n_joints, _ = uv.shape
    pts = uv.reshape(n_cams, n_frames, n_legs * n_joints, 2)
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


def _noise_text(swap: float | None) -> str:
    from jaxpose.synth.config import load_config

    k = load_config(overrides=None if swap is None else {"keypoints": {"swap": swap}}).keypoints
    lo, hi = k.outlier_px
    return (
        f"{k.jitter_px:g} px noise, {k.missing:.0%} missing, {k.outliers:.0%} outliers "
        f"{lo:g}-{hi:g} px, {k.swap:.0%} left/right swaps"
    )


def errors(est, truth):
    e = np.linalg.norm(est - truth, axis=-1).ravel()
    e = e[np.isfinite(e)]
    return e.mean(), np.median(e), np.percentile(e, 95)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--solver", default="gauss_newton")
    parser.add_argument("--scale", type=float, default=1.0, help="0.05: a fly-sized rig")
    parser.add_argument("--swap", type=float, default=None, help="left/right swap fraction")
    args = parser.parse_args()
    rig, truth, uv = synthetic(args.frames, args.seed, args.scale, args.swap)
    femur = float(np.median(np.linalg.norm(truth[:, :, 2] - truth[:, :, 1], axis=-1)))
    legs = ("L1", "L2", "L3", "L4", "R1", "R2", "R3", "R4")
    config = FitConfig(
        methods=("joint",),
        solver=args.solver,
        max_steps=8,
        robust="cauchy",
        robust_scale=2.0,
        compilation_cache_dir="",
        terms={
            "skeleton": 0.0,
            "silhouette": 0.0,
            "tip": 0.0,
            "root": 0.0,
            "keypoints": 1.0,
            "length": 10.0,
            "smooth": 0.5,
            # the leg-shape priors are off: a comparison of the keypoint fits alone
            "plane": 0.0,
            "coxa": 0.0,
        },
    )
    # each tool runs twice on the same data; the second run is timed (steady state: JAX's and
    # numba's one-off compilation out of both), the first is printed too
    ours, t_first, t_compile = run_jaxpose(rig, uv, legs, config)
    ours, t_ours, _ = run_jaxpose(rig, uv, legs, config)
    print(
        f"frames {args.frames}, cameras {rig.n_cams}, joints {len(legs) * truth.shape[2]}, "
        f"scale {args.scale:g} (femur {femur:.3g} mm), 2D: {_noise_text(args.swap)}"
    )
    m, med, p95 = errors(ours, truth)
    ours_mean = m
    print(
        f"jaxpose ({args.solver}): mean {m:.4f} mm, median {med:.4f} mm, p95 {p95:.4f} mm, "
        f"{t_ours:.2f} s ({t_ours / args.frames * 1e3:.2f} ms/frame; first run {t_first:.2f} s, "
        f"compile {t_compile:.1f} s)"
    )
    dlt = robust_triangulate(rig, uv.reshape(uv.shape[0], -1, 2)).reshape(truth.shape)
    m, med, p95 = errors(dlt, truth)
    print(f"robust DLT (init): mean {m:.4f} mm, median {med:.4f} mm, p95 {p95:.4f} mm")
    _, t_theirs_first = run_anipose(rig, uv)
    theirs, t_theirs = run_anipose(rig, uv)
    m, med, p95 = errors(theirs, truth)
    print(
        f"aniposelib triangulate_optim: mean {m:.4f} mm, median {med:.4f} mm, p95 {p95:.4f} mm, "
        f"{t_theirs:.2f} s (first run {t_theirs_first:.2f} s)"
    )
    print(
        f"mean error in femur lengths: jaxpose {ours_mean / femur:.4f}, aniposelib {m / femur:.4f}"
    )
    print(f"speed ratio (aniposelib / jaxpose): {t_theirs / t_ours:.1f}x")


if __name__ == "__main__":
    main()
