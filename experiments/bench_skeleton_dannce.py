"""A real mouse's 22 nodes: jaxpose's skeleton fit against aniposelib's ``triangulate_optim``.

``../shared/data/dannce-mouse`` (DANNCE's demo: 6 calibrated cameras, 81 labelled samples, the
22-node skeleton of ``mouse22_skeleton.mat``). Its 2D labels are exact projections of its 3D
labels, so the 2D given to both tools get 1 px Gaussian noise, 5% missing points and 2%
confident outliers (a point placed on another node's detection in that view, as a swapped part),
with a fixed seed. The cameras' skew is taken out of the 2D (:func:`jaxpose.io.dannce.deskew`)
so that both tools see the same skew-free cameras.

- jaxpose: :func:`jaxpose.fit.skeleton_init.skeleton_start` (robust triangulation, the data's
  own noise levels and lengths) and one :func:`jaxpose.fit.skeleton_fit.fit_skeleton_run` over
  every sample, the file's skeleton as read by ``jaxpose.io.skeleton_files``; and again as
  `jaxpose track` fits a skeleton session with defaults (chunks of 25 samples with the 8 before
  each, the node-samples it would leave NaN counted).
- aniposelib 0.8.0 ``triangulate_optim``, the skeleton's 24 edges as constraints, anipose's
  defaults (n_deriv_smooth=3, scale_smooth=2, scale_length=2, reproj_error_threshold=5), and
  again without the smoothness term (the labelled samples are not consecutive frames).

Both run twice (the second run is timed: JAX's and numba's compiles out). Errors: every labelled
node against ``data_3d`` (mm). The last line prints the error and speed ratios.

    python experiments/bench_skeleton_dannce.py [--seed 0] [--data ../shared/data/dannce-mouse]
"""

from __future__ import annotations

import argparse
import time
import warnings
from pathlib import Path

import numpy as np

import jaxpose  # noqa: F401  (float64)
from jaxpose.fit.skeleton_fit import fit_skeleton_run
from jaxpose.fit.skeleton_init import skeleton_problem, skeleton_start
from jaxpose.importers.label_noise import noisy_labels
from jaxpose.io.dannce import deskew, read_dannce_labels
from jaxpose.io.skeleton_files import read_dannce_mat
from jaxpose.skeleton import Skeleton

REPO = Path(__file__).resolve().parents[1]
SIZE = (1152, 1024)


def jaxpose_fit(rig, uv, skeleton: Skeleton):
    conf = np.where(np.all(np.isfinite(uv), axis=-1), 1.0, 0.0)
    t0 = time.perf_counter()
    start = skeleton_start(rig, uv, conf, skeleton)
    problem = skeleton_problem(rig, uv, conf, start)
    res = fit_skeleton_run(problem, np.asarray(start.points))
    xs = np.asarray(res.params)
    seconds = time.perf_counter() - t0
    return xs, seconds, start, int(res.steps), int(res.status)


def jaxpose_track_road(rig, uv, skeleton: Skeleton):
    """The same fit as `jaxpose track` runs it with defaults: chunks of ``[track] chunk_size``
    samples, each with the overlap before it (:func:`jaxpose.track.skeleton_tracking.fit_chunk`),
    and the node-frames it leaves NaN (:func:`jaxpose.track.node_support.node_support`)."""
    from jaxpose.track.config import TrackConfig
    from jaxpose.track.node_support import node_support
    from jaxpose.track.skeleton_tracking import OVERLAP, SOLVER, fit_chunk

    conf = np.where(np.all(np.isfinite(uv), axis=-1), 1.0, 0.0)
    chunk, n = TrackConfig().chunk_size, uv.shape[0]
    t0 = time.perf_counter()
    start = skeleton_start(rig, uv, conf, skeleton)
    parts = [
        fit_chunk(rig, uv, conf, start, a, min(a + chunk, n), 0, chunk + OVERLAP, SOLVER)
        for a in range(0, n, chunk)
    ]
    xs = np.concatenate([p.joints[:, :, 0] for p in parts])
    seconds = time.perf_counter() - t0
    placed = node_support(np.sum(conf > 0, axis=1), skeleton).placed
    return np.where(placed[..., None], xs, np.nan), seconds, int((~placed).sum())


def anipose_fit(labels, uv, skeleton: Skeleton, smooth: bool):
    from aniposelib.cameras import Camera, CameraGroup

    cams = []
    for i, name in enumerate(labels.cameras):
        k = labels.matrix[i].copy()
        k[0, 1] = 0.0
        cams.append(
            Camera(
                matrix=k, dist=labels.dist[i], size=SIZE, rvec=labels.rvec[i],
                tvec=labels.tvec[i], name=name,
            )
        )  # fmt: skip
    group = CameraGroup(cams)
    idx = {n: i for i, n in enumerate(skeleton.nodes)}
    constraints = [[idx[a], idx[b]] for a, b in skeleton.edges]
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = group.triangulate_optim(
            np.moveaxis(uv, 1, 0),
            constraints=constraints,
            n_deriv_smooth=3,
            scale_smooth=2 if smooth else 0,
            scale_length=2,
            reproj_error_threshold=5,
            verbose=False,
        )
    return out, time.perf_counter() - t0


def errors(est, truth):
    e = np.linalg.norm(est - truth, axis=-1)
    ok = np.isfinite(truth).all(-1)
    lost = int(np.sum(ok & ~np.isfinite(e)))
    e = e[ok & np.isfinite(e)]
    return e.mean(), np.median(e), np.percentile(e, 95), lost


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--data", type=Path, default=REPO.parent / "shared/data/dannce-mouse")
    args = parser.parse_args()
    labels = read_dannce_labels(args.data / "label3d_dannce.mat")
    skeleton = read_dannce_mat(args.data / "mouse22_skeleton.mat")
    rig = labels.rig(SIZE, skew=False)  # the 2D are de-skewed below
    clean = deskew(labels, labels.points_2d)
    uv, bad = noisy_labels(clean, args.seed)
    truth = labels.points_3d
    print(
        f"dannce-mouse: {len(labels.cameras)} cameras, {uv.shape[0]} samples, "
        f"{uv.shape[2]} nodes, {len(skeleton.edges)} edges; 1 px noise, "
        f"{np.mean(np.isnan(uv[..., 0])):.1%} missing, {bad.mean():.1%} outliers (seed {args.seed})"
    )
    jaxpose_fit(rig, uv, skeleton)  # compile
    xs, t_jp, start, steps, status = jaxpose_fit(rig, uv, skeleton)
    e_tri = errors(np.where(start.triangulated[..., None], start.points, np.nan), truth)
    e_jp = errors(xs, truth)
    print(
        f"  robust triangulation (jaxpose's start): mean {e_tri[0]:.3f} median {e_tri[1]:.3f} "
        f"p95 {e_tri[2]:.3f} mm, {e_tri[3]} labelled node-samples without a point"
    )
    print(
        f"  jaxpose skeleton fit: mean {e_jp[0]:.3f} median {e_jp[1]:.3f} p95 {e_jp[2]:.3f} mm, "
        f"{e_jp[3]} missing; {t_jp:.3f} s ({steps} LM steps, status {status}); sigma_px "
        f"{start.sigma_px:.2f}"
    )
    jaxpose_track_road(rig, uv, skeleton)  # compile
    xs_road, t_road, unplaced = jaxpose_track_road(rig, uv, skeleton)
    e_road = errors(xs_road, truth)
    print(
        f"  jaxpose track's road (chunks of 25 + overlap): mean {e_road[0]:.3f} median "
        f"{e_road[1]:.3f} p95 {e_road[2]:.3f} mm, {e_road[3]} missing, {unplaced} node-samples "
        f"left NaN; {t_road:.3f} s"
    )
    results = {}
    for smooth in (True, False):
        anipose_fit(labels, uv[:5], skeleton, smooth)  # numba's compile
        out, t_ap = anipose_fit(labels, uv, skeleton, smooth)
        e = errors(out, truth)
        results[smooth] = (e, t_ap)
        print(
            f"  aniposelib triangulate_optim ({'scale_smooth=2' if smooth else 'no smoothness'}):"
            f" mean {e[0]:.3f} median {e[1]:.3f} p95 {e[2]:.3f} mm, {e[3]} missing; {t_ap:.2f} s"
        )
    best = min(results.values(), key=lambda r: r[0][0])
    print(
        f"ratios: mean error jaxpose/aniposelib(best) {e_jp[0] / best[0][0]:.3f}; "
        f"speed aniposelib/jaxpose {best[1] / t_jp:.1f}x"
    )


if __name__ == "__main__":
    main()
