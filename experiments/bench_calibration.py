"""Benchmark: rig bundle adjustment by jaxpose (structured LM; optimistix) against aniposelib's
CameraGroup bundle adjustment and scipy.optimize.least_squares (trf, sparse Jacobian).

One synthetic 6-camera ring, board corners projected through the true cameras with 0.3 px noise;
every solver starts from the same initial rig (per-camera cv2.calibrateCamera intrinsics and
pairwise-chained extrinsics, as `jaxpose calibrate` builds it). Reported per solver: wall time
(JAX compile reported apart), final RMS (px) and mean camera-centre error against the truth (mm,
after a similarity alignment). The last line is the speed ratio of jaxpose (structured) to
aniposelib.

    python experiments/bench_calibration.py [--boards 40] [--skip-optimistix]
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix
from scipy.spatial.transform import Rotation

import jaxpose  # noqa: F401  (float64)
from jaxpose.calib import bundle as B
from jaxpose.calib.config import CalibrationConfig
from jaxpose.calib.extrinsics import init_extrinsics
from jaxpose.calib.intrinsics import calibrate_intrinsics
from jaxpose.calib.observations import pack_views
from jaxpose.geometry.align import align_rig
from jaxpose.geometry.camera import make_camera
from jaxpose.synth.board_corners import ring_rig, synthetic_boards


def initial_params(sb, rig, config):
    n_cams, n_inst = sb.corners.shape[:2]
    intr = [
        calibrate_intrinsics(sb.corners[c], sb.board_points, rig.sizes[c], config)
        for c in range(n_cams)
    ]
    rv = np.zeros((n_cams, n_inst, 3))
    tv = np.zeros((n_cams, n_inst, 3))
    valid = np.zeros((n_cams, n_inst), bool)
    err = np.full((n_cams, n_inst), np.inf)
    for c, it in enumerate(intr):
        rv[c, it.views], tv[c, it.views], valid[c, it.views] = it.rvecs, it.tvecs, True
        err[c, it.views] = it.view_errors
    ext = init_extrinsics(rig.names, rv, tv, valid, err, 0)
    cams = np.concatenate(
        [
            ext.rvecs,
            ext.tvecs,
            [[it.matrix[0, 0], it.matrix[1, 1]] for it in intr],
            [[it.matrix[0, 2], it.matrix[1, 2]] for it in intr],
            [it.dist for it in intr],
        ],
        axis=1,
    )
    return cams, ext.board_poses, intr


def to_rig(cams, like):
    cams = np.asarray(cams)
    return make_camera(
        cams[:, :3], cams[:, 3:6], cams[:, 6:8], cams[:, 8:10], cams[:, 10:], like.names, like.sizes
    )


def centre_error(cams, truth):
    return float(align_rig(to_rig(cams, truth), truth).centre_errors_mm.mean())


def rms_of(params, data):
    r = np.asarray(jax.jit(B.residuals)(params, data))
    return float(np.sqrt(np.sum(r**2) / np.sum(np.asarray(data.mask))))


def timed(fn, repeats):
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn())
        runs.append(time.perf_counter() - t0)
    warm = float(np.median(runs)) if runs else first
    return out, warm, max(first - warm, 0.0)


# ---- scipy: the same residual and unknowns, numpy, sparse Jacobian ---------------------------


def scipy_solve(cams0, boards0, data, free):
    view_cam = np.asarray(data.view_cam)
    view_board = np.asarray(data.view_board)
    obs = np.asarray(data.corners)
    mask = np.asarray(data.mask) > 0
    pts = np.asarray(data.board_points)
    fidx = np.nonzero(free.ravel())[0]
    n_c = len(fidx)
    base = cams0.ravel().copy()

    def unpack(x):
        c = base.copy()
        c[fidx] = x[:n_c]
        return c.reshape(cams0.shape), x[n_c:].reshape(boards0.shape)

    def fun(x):
        cams, boards = unpack(x)
        rb = Rotation.from_rotvec(boards[view_board, :3]).as_matrix()
        world = np.einsum("vij,nj->vni", rb, pts) + boards[view_board, None, 3:]
        c = cams[view_cam]
        rc = Rotation.from_rotvec(c[:, :3]).as_matrix()
        p = np.einsum("vij,vnj->vni", rc, world) + c[:, None, 3:6]
        xy = p[..., :2] / p[..., 2:3]
        k1, k2, p1, p2, k3 = (c[:, i, None] for i in range(10, 15))
        x_, y_ = xy[..., 0], xy[..., 1]
        r2 = x_ * x_ + y_ * y_
        rad = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x_ * rad + 2 * p1 * x_ * y_ + p2 * (r2 + 2 * x_ * x_)
        yd = y_ * rad + p1 * (r2 + 2 * y_ * y_) + 2 * p2 * x_ * y_
        u = np.stack([xd, yd], -1) * c[:, None, 6:8] + c[:, None, 8:10]
        return ((u - obs) * mask[..., None]).ravel()

    n_views, n_pts = mask.shape
    sparsity = lil_matrix((n_views * n_pts * 2, n_c + boards0.size), dtype=int)
    col_of = {k: i for i, k in enumerate(fidx)}
    for v in range(n_views):
        rows = np.arange(v * n_pts * 2, (v + 1) * n_pts * 2)
        cols = [col_of[k] for k in range(view_cam[v] * 15, view_cam[v] * 15 + 15) if k in col_of]
        cols += list(n_c + view_board[v] * 6 + np.arange(6))
        for c in cols:
            sparsity[rows, c] = 1
    x0 = np.concatenate([base[fidx], boards0.ravel()])
    t0 = time.perf_counter()
    sol = least_squares(
        fun,
        x0,
        jac_sparsity=sparsity,
        method="trf",
        x_scale="jac",
        ftol=1e-12,
        xtol=1e-12,
        gtol=1e-10,
        max_nfev=200,
    )
    wall = time.perf_counter() - t0
    cams, _ = unpack(sol.x)
    rms = float(np.sqrt(np.sum(sol.fun**2) / mask.sum()))
    return cams, wall, rms, sol.nfev


# ---- aniposelib ------------------------------------------------------------------------------


def anipose_solve(sb, rig, cams0, intr):
    from aniposelib.cameras import Camera, CameraGroup

    n_cams, n_inst, n_pts = sb.corners.shape[:3]
    cameras = []
    for c in range(n_cams):
        k = np.array([[cams0[c, 6], 0, cams0[c, 8]], [0, cams0[c, 7], cams0[c, 9]], [0, 0, 1]])
        cameras.append(
            Camera(
                matrix=k,
                dist=cams0[c, 10:],
                size=rig.sizes[c],
                rvec=cams0[c, :3],
                tvec=cams0[c, 3:6],
                name=rig.names[c],
                extra_dist=True,
            )
        )
    group = CameraGroup(cameras)
    imgp = sb.corners.reshape(n_cams, n_inst * n_pts, 2).copy()
    rvecs = np.full((n_cams, n_inst, n_pts, 3), np.nan)
    tvecs = np.full((n_cams, n_inst, n_pts, 3), np.nan)
    for c, it in enumerate(intr):
        rvecs[c, it.views] = it.rvecs[:, None]
        tvecs[c, it.views] = it.tvecs[:, None]
    good = np.sum(np.isfinite(imgp[..., 0]), axis=0) >= 2
    extra = {
        "objp": np.tile(sb.board_points, (n_inst, 1))[good],
        "ids": np.repeat(np.arange(n_inst), n_pts)[good],
        "rvecs": rvecs.reshape(n_cams, -1, 3)[:, good],
        "tvecs": tvecs.reshape(n_cams, -1, 3)[:, good],
    }
    np.random.seed(0)  # noqa: NPY002  (aniposelib samples with the legacy global generator)
    t0 = time.perf_counter()
    group.bundle_adjust_iter(imgp[:, good], extra, verbose=False)
    wall = time.perf_counter() - t0
    cams = np.zeros_like(cams0)
    for c, cam in enumerate(group.cameras):
        k = cam.get_camera_matrix()
        cams[c] = np.r_[
            cam.get_rotation(),
            cam.get_translation(),
            k[0, 0],
            k[1, 1],
            k[0, 2],
            k[1, 2],
            cam.get_distortions()[:5],
        ]
    return cams, wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--boards", type=int, default=40)
    parser.add_argument("--noise", type=float, default=0.3)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--skip-optimistix", action="store_true")
    args = parser.parse_args()

    truth = ring_rig(6, seed=0)
    sb = synthetic_boards(truth, args.boards, noise_px=args.noise, seed=1, all_visible=True)
    config = CalibrationConfig(distortion=("k1", "k2", "p1", "p2"), progress=False)
    cams0, boards0, intr = initial_params(sb, truth, config)
    data, _, _ = pack_views(sb.corners, sb.board_points)
    free = np.ones((6, 15))
    free[0, :6] = 0
    free[:, 14] = 0
    start = B.BundleParams(jnp.asarray(cams0), jnp.asarray(boards0))
    n_res = int(2 * np.asarray(data.mask).sum())
    n_par = int(free.sum() + boards0.size)
    print(
        f"problem: 6 cameras, {args.boards} boards, {data.corners.shape[0]} views, "
        f"{n_res} residuals, {n_par} unknowns, noise {args.noise} px"
    )
    truth_params = B.BundleParams(B.params_from_rig(truth), jnp.asarray(sb.board_poses))
    print(f"true cameras: RMS {rms_of(truth_params, data):.4f} px")
    print(
        f"start: RMS {rms_of(start, data):.3f} px, centre error {centre_error(cams0, truth):.3f} mm"
    )
    rows = []
    header = (
        f"{'solver':34s} {'wall s':>9s} {'compile s':>10s} {'RMS px':>8s} {'centre mm':>10s}"
        f" {'iters':>6s}"
    )
    print(header, flush=True)

    def show(row):
        name, wall, comp, rms, cerr, it = row
        print(f"{name:34s} {wall:9.4f} {comp:10.2f} {rms:8.4f} {cerr:10.4f} {it:6d}", flush=True)
        rows.append(row)

    (p, info), warm, compile_s = timed(lambda: B.solve_structured(start, data, free), args.repeats)
    show(
        (
            "jaxpose structured LM",
            warm,
            compile_s,
            rms_of(p, data),
            centre_error(p.cams, truth),
            int(info.steps),
        )
    )
    t_struct = warm
    cost_struct = float(info.cost)

    if not args.skip_optimistix:
        (p, info), warm, compile_s = timed(lambda: B.solve_optimistix(start, data, free), 1)
        show(
            (
                "jaxpose optimistix LM (dense)",
                warm,
                compile_s,
                rms_of(p, data),
                centre_error(p.cams, truth),
                int(info.steps),
            )
        )
        print(
            f"structured vs optimistix final cost: {cost_struct:.9g} vs {float(info.cost):.9g}"
            f" (relative {abs(cost_struct - float(info.cost)) / float(info.cost):.1e})"
        )

    cams, wall, rms, nfev = scipy_solve(cams0, np.asarray(boards0), data, free)
    show(("scipy least_squares trf sparse", wall, 0.0, rms, centre_error(cams, truth), nfev))

    cams, wall = anipose_solve(sb, truth, cams0, intr)
    anipose_rms = float("nan")
    try:
        from jaxpose.calib.pipeline import rig_rms_on

        anipose_rms = rig_rms_on(to_rig(cams, truth), sb.corners, sb.board_points)
    except Exception:  # noqa: BLE001 (a figure, not a failure)
        pass
    show(("aniposelib bundle_adjust_iter", wall, 0.0, anipose_rms, centre_error(cams, truth), -1))
    t_anipose = wall

    print()
    print(header)
    for name, wall, comp, rms, cerr, it in rows:
        print(f"{name:34s} {wall:9.4f} {comp:10.2f} {rms:8.4f} {cerr:10.4f} {it:6d}")
    print(
        "(aniposelib RMS: its rig with board poses refitted; it fits fx = fy and keeps the "
        "principal point)"
    )
    t_scipy = rows[-2][1]
    print(f"speed ratio jaxpose structured / scipy least_squares: {t_scipy / t_struct:.0f}x faster")
    print(f"speed ratio jaxpose structured / aniposelib: {t_anipose / t_struct:.0f}x faster")


if __name__ == "__main__":
    main()
