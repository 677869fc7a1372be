"""Is the NumPy twin of the triangulation worth keeping? The front end's calls, both ways.

Usage:
    python experiments/bench_triangulate.py [--calls N]

The front end triangulates small sets of points whose size changes every call (tip seeds per
view pair, tips re-triangulated from their views: 1-40 points of 2-6 views). Timed on the same
calls: the NumPy twin (``geometry.numpy_twin.triangulate_views``); the jitted JAX core
(``geometry.triangulate_point`` vmapped) padded to one static shape so it compiles once; and
the compile time the JAX core would pay for each new point count without padding. Both give the
same points (printed: the largest difference). Prints the ratio JAX / NumPy per call last.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxpose.geometry import make_camera, projection_matrix, stack_cameras
from jaxpose.geometry.numpy_twin import RigArrays, triangulate_views
from jaxpose.geometry.triangulate import triangulate_point

PAD = 64  # points per padded JAX call
N_VIEWS = 6


def _rig():
    import cv2

    cams = []
    for i in range(N_VIEWS):
        angle = 2 * np.pi * i / N_VIEWS
        centre = np.array([250 * np.cos(angle), 250 * np.sin(angle), 80.0])
        forward = -centre / np.linalg.norm(centre)
        right = np.cross(forward, [0, 0, 1.0])
        right /= np.linalg.norm(right)
        rot = np.stack([right, np.cross(forward, right), forward])
        cams.append(make_camera(cv2.Rodrigues(rot)[0][:, 0], -rot @ centre, [800, 800], [330, 245]))
    return stack_cameras(cams)


def _calls(rig, n_calls, rng):
    """(P, undistorted pixels) of n_calls front-end-like batches: 1-40 points, 2-6 views."""
    proj = np.asarray(jax.vmap(projection_matrix)(rig))
    arrays = RigArrays.from_rig(rig)
    calls = []
    for _ in range(n_calls):
        k = int(rng.integers(1, 41))
        v = int(rng.integers(2, N_VIEWS + 1))
        views = rng.permutation(N_VIEWS)[:v]
        pts = rng.normal(size=(k, 3)) * 30
        uv = np.stack([arrays.project(c, pts) for c in views]) + rng.normal(size=(v, k, 2))
        calls.append((np.broadcast_to(proj[views], (k, v, 3, 4)), uv.transpose(1, 0, 2)))
    return calls


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=400)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    rig = _rig()
    calls = _calls(rig, args.calls, rng)

    batched = jax.jit(jax.vmap(triangulate_point, in_axes=(0, 0, 0)))

    def padded(P, x):
        k, v = x.shape[:2]
        Pp = np.zeros((PAD, N_VIEWS, 3, 4))
        xp = np.zeros((PAD, N_VIEWS, 2))
        wp = np.zeros((PAD, N_VIEWS))
        Pp[:k, :v], xp[:k, :v], wp[:k, :v] = P, x, 1.0
        Pp[k:, :] = P[0, 0]  # padding rows: a harmless camera, weight 0
        return np.asarray(batched(Pp, xp, wp))[:k]

    t0 = time.perf_counter()
    padded(*calls[0])
    compile_s = time.perf_counter() - t0
    # a second shape: what every new point count would cost unpadded
    t0 = time.perf_counter()
    jax.jit(jax.vmap(triangulate_point, in_axes=(0, 0, 0)))(
        jnp.zeros((7, 3, 3, 4)), jnp.zeros((7, 3, 2)), jnp.ones((7, 3))
    ).block_until_ready()
    compile_other_s = time.perf_counter() - t0

    for _repeat in range(2):  # the second pass is reported (warm caches)
        t0 = time.perf_counter()
        ours = [triangulate_views(P, x) for P, x in calls]
        numpy_ms = (time.perf_counter() - t0) / len(calls) * 1e3
        t0 = time.perf_counter()
        core = [padded(P, x) for P, x in calls]
        jax_ms = (time.perf_counter() - t0) / len(calls) * 1e3
    diff = max(float(np.max(np.abs(a - b))) for a, b in zip(ours, core, strict=True))
    print(f"{len(calls)} calls of 1-40 points, 2-{N_VIEWS} views; largest difference {diff:.1e} mm")
    print(
        f"JAX core compile: {compile_s:.2f} s padded to {PAD}, "
        f"{compile_other_s:.2f} s for each new shape"
    )
    print(f"NumPy twin {numpy_ms:.3f} ms/call, JAX core (padded, warm) {jax_ms:.3f} ms/call")
    print(f"ratio JAX / NumPy per call: {jax_ms / numpy_ms:.2f}")


if __name__ == "__main__":
    main()
