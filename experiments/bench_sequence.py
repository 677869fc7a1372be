"""Sequence solve speed: anatomy and every frame's pose jointly (jaxpose.fit.sequence) against
the per-frame keypoint tracking of the same frames (FrameFitter.track), both after compile.

The truth joints of a synthetic walk projected through the true rig with 0.5 px noise; the
animal measured on frame 0's noisy triangulation (its link lengths off as clicks' would be).
The per-frame track runs first and gives the sequence solve its start. Prints wall times
(second runs), mean joint errors against the truth and link-length errors, and the ratio of
the sequence solve's time to the per-frame track's as the last line.

    python experiments/bench_sequence.py [--frames 100] [--steps 10]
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
from jaxpose.fit.model import click_covariance
from jaxpose.fit.sequence import fit_sequence
from jaxpose.geometry import project_rig, triangulate


def timed(fn, repeats: int = 2):
    out = jax.block_until_ready(fn())  # compile
    t0 = time.perf_counter()
    for _ in range(repeats):
        out = jax.block_until_ready(fn())
    return out, (time.perf_counter() - t0) / repeats


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--noise", type=float, default=0.5)
    args = parser.parse_args()

    from jaxpose.synth.animal import simulate_walk
    from jaxpose.synth.config import load_config
    from jaxpose.synth.rig import make_rig

    cfg = load_config()
    rig = make_rig(cfg, 0)
    truth = np.asarray(simulate_walk(args.frames, 0, cfg).joints)
    uv = np.asarray(project_rig(rig, jnp.asarray(truth)))  # cams, frames, legs, J, 2
    uv = uv + np.random.default_rng(1).normal(0, args.noise, uv.shape)
    first = np.asarray(triangulate(rig, jnp.asarray(uv[:, 0])))
    names = tuple(f"leg{i}" for i in range(truth.shape[1]))
    # the prior: the first frame's triangulation covariance, as init.toml's clicks give it
    model = model_from_joints(first, names, cov=click_covariance(rig, uv[:, 0], first))
    terms = {"skeleton": 0.0, "silhouette": 0.0, "tip": 0.0, "root": 0.0, "keypoints": 1.0}
    config = FitConfig(methods=("joint",), terms=terms)
    fitter = FrameFitter(model, rig, config)
    blank = np.zeros((rig.n_cams, 2, 2))
    frames = [
        make_frame_data(first, skeleton_dt=blank, keypoints_2d=uv[:, f]) for f in range(args.frames)
    ]
    batch = jax.tree.map(lambda *x: jnp.stack(x), *frames)
    per_frame, t_track = timed(lambda: fitter.track(batch, follow_roots=True).joints)
    # the sequence's frames compare with the per-frame track's previous poses and roots
    prev = jnp.concatenate([batch.prev_joints[:1], per_frame[:-1]])
    batch = eqx.tree_at(lambda d: (d.prev_joints, d.roots), batch, (prev, per_frame[:, :, 0]))
    solve = eqx.filter_jit(fit_sequence)
    seq, t_seq = timed(
        lambda: solve(model, rig, fitter.loss, batch, per_frame, max_steps=args.steps)
    )
    err = lambda j: float(np.linalg.norm(np.asarray(j) - truth, axis=-1).mean())  # noqa: E731
    true_len = np.linalg.norm(np.diff(truth[0], axis=1), axis=-1)
    print(f"{args.frames} frames x {truth.shape[1]} legs, {args.noise} px noise")
    print(f"per-frame track:  {t_track:.3f} s, joint error {err(per_frame):.3f} mm")
    print(
        f"sequence solve:   {t_seq:.3f} s, joint error {err(seq.joints):.3f} mm, "
        f"{int(seq.solve.steps)} steps, status {int(seq.solve.status)}"
    )
    print(
        "link lengths: clicks' "
        f"{np.abs(np.asarray(model.lengths) - true_len).mean():.3f} mm off, sequence's "
        f"{np.abs(np.asarray(seq.anatomy.lengths) - true_len).mean():.3f} mm off"
    )
    print(f"time ratio sequence / per-frame track: {t_seq / t_track:.1f}x")


if __name__ == "__main__":
    main()
