"""`jaxpose calibrate`: board images → ``SESSION/calibration.toml`` (+ a report figure).

Steps: detect boards (:mod:`.detect`), calibrate each camera (:mod:`.intrinsics`), chain the
cameras to the reference camera (:mod:`.extrinsics`), bundle-adjust everything
(:mod:`.bundle`) with rounds of outlier rejection, report (:mod:`.report`).

The world frame of the result is the reference camera's frame (``[calibration]
reference_camera``, default the first camera): x right, y down, z along its optical axis, mm.
"""

from __future__ import annotations

import dataclasses
import datetime
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxpose.calib import bundle
from jaxpose.calib.board_advice import diagnose_charuco
from jaxpose.calib.config import CalibrationConfig, load_calibration_config
from jaxpose.calib.detect import Detections, detect_deferred, detect_session
from jaxpose.calib.extrinsics import connection_table, init_extrinsics
from jaxpose.calib.intrinsics import (
    Intrinsics,
    calibrate_intrinsics,
    free_distortion_mask,
    with_views,
)
from jaxpose.calib.lens import LensChoice, LensModel, choose_lens_model
from jaxpose.calib.observations import pack_views, with_mask
from jaxpose.calib.precision import CameraPrecision, camera_precision
from jaxpose.calib.referee import BoardScore, board_score
from jaxpose.calib.symmetry import board_symmetries
from jaxpose.errors import JaxposeError
from jaxpose.geometry.camera import Camera, make_camera
from jaxpose.io.rigfile import board_metadata, write_rig
from jaxpose.io.session import Session, load_session


@dataclass(frozen=True)
class RejectedView:
    """A view left out of the final bundle adjustment, and why."""

    camera: str
    instant: str
    source: str
    reason: str
    rms_px: float


@dataclass(frozen=True)
class CalibrationResult:
    """What `jaxpose calibrate` found.

    Attributes:
        rig: the calibrated cameras (world = reference camera frame, mm).
        path: the calibration.toml written (None when not written).
        rms_px: RMS corner error of all corners used (px).
        camera_rms_px: per camera.
        view_rms_px: ``(cams, instants)`` RMS per view under the final rig (NaN = no view).
        views_per_camera: views used per camera.
        boards_used: board instants in the bundle adjustment.
        rejected: the views left out.
        corners: ``(cams, instants, n_corners, 2)`` the corners used (orientation-corrected; NaN
            where not used) — to evaluate another rig on the same detections.
        board_points: ``(n_corners, 3)`` mm.
        board_poses: ``(instants, 6)`` board→world poses (NaN where unused).
        solve: solver figures (iterations, cost, status, seconds).
        metadata: the [metadata] table written.
        report_png: the report figure (None when not drawn).
        detections: the raw detections.
        board_score: the board as referee: every instant triangulated with the rig and the
            board fitted rigidly (:mod:`.referee`).
        report_json: ``calibration_report.json`` (None when not written).
        precision: the cameras' standard errors from the bundle adjustment
            (:mod:`.precision`; also in the metadata: ``centre_sd_mm``, ``focal_sd_px`` of fx,
            ``corner_sigma_px``).
    """

    rig: Camera
    path: Path | None
    rms_px: float
    camera_rms_px: dict[str, float]
    view_rms_px: np.ndarray
    views_per_camera: dict[str, int]
    boards_used: int
    rejected: list[RejectedView]
    corners: np.ndarray
    board_points: np.ndarray
    board_poses: np.ndarray
    solve: dict = field(default_factory=dict)
    metadata: dict = field(default_factory=dict)
    report_png: Path | None = None
    detections: Detections | None = None
    board_score: BoardScore | None = None
    precision: CameraPrecision | None = None
    report_json: Path | None = None


def reference_index(session: Session, config: CalibrationConfig) -> int:
    """Index of the reference camera (the world frame)."""
    if config.reference_camera is None:
        return 0
    if config.reference_camera not in session.cameras:
        raise JaxposeError(
            f"reference_camera '{config.reference_camera}' is not one of the session's cameras "
            f"{list(session.cameras)}.",
            key="calibration.reference_camera",
            fix="Name a camera from session.toml [recording] cameras.",
        )
    return session.cameras.index(config.reference_camera)


def check_detections(det: Detections, session: Session, config: CalibrationConfig) -> None:
    """Every camera must see the board in enough images; say which and why not."""
    found = det.found
    spec = session.board
    folder = session.root / "calibration"
    board_txt = f"{spec.kind} of {spec.inner_corners[0]}x{spec.inner_corners[1]} inner corners"
    if not found.any():
        n = int(det.present.sum())
        if spec.kind == "charuco":
            diagnose_charuco(det, session, board_txt)
        raise JaxposeError(
            f"no {board_txt} was found in any of the {n} calibration images of cameras "
            f"{', '.join(det.cameras)}.",
            file=folder,
            key="board",
            fix="Check [board] inner_corners (columns, rows of *inner* corners, i.e. squares "
            "minus one) and kind in session.toml against the printed board.",
        )
    for c, cam in enumerate(det.cameras):
        n_found, n_img = int(found[c].sum()), int(det.present[c].sum())
        if n_found < config.min_views:
            files = [det.sources[c][i] for i in np.nonzero(det.present[c])[0][:3]]
            raise JaxposeError(
                f"camera '{cam}': the {board_txt} was found in {n_found} of its {n_img} "
                f"images (e.g. {', '.join(Path(f).name for f in files)}); at least "
                f"{config.min_views} are needed.",
                file=folder / cam,
                key=cam,
                fix="Retake board images for this camera (whole board visible, sharp, lit), or "
                "check [board] inner_corners.",
            )


def free_mask(
    n_cams: int,
    reference: int,
    config: CalibrationConfig,
    per_camera: list[CalibrationConfig] | None = None,
) -> np.ndarray:
    """``(cams, 15)`` 1 where a bundle-adjustment unknown is free (``per_camera``: each
    camera's lens model, else ``config``'s for all)."""
    free = np.ones((n_cams, bundle.N_CAM))
    free[reference, :6] = 0.0
    if not config.refine_intrinsics:
        free[:, 6:] = 0.0
        return free
    for c in range(n_cams):
        lens = per_camera[c] if per_camera is not None else config
        free[c, 10:] = free_distortion_mask(lens)
        if lens.fix_principal_point:
            free[c, 8:10] = 0.0
    return free


def _board_poses_per_view(intr: list[Intrinsics], n_inst: int):
    n_cams = len(intr)
    rv = np.zeros((n_cams, n_inst, 3))
    tv = np.zeros((n_cams, n_inst, 3))
    valid = np.zeros((n_cams, n_inst), bool)
    err = np.full((n_cams, n_inst), np.inf)
    for c, it in enumerate(intr):
        rv[c, it.views] = it.rvecs
        tv[c, it.views] = it.tvecs
        valid[c, it.views] = True
        err[c, it.views] = it.view_errors
    return rv, tv, valid, err


def _board_inside(det: Detections, intr: list[Intrinsics], ext) -> np.ndarray:
    """``(cams, instants)`` True where the board of an instant, posed by the chained views,
    projects wholly inside a camera's image (or where the instant has no pose yet)."""
    import cv2

    n_cams, n_inst = det.found.shape
    out = np.ones((n_cams, n_inst), bool)
    placed = np.all(np.isfinite(ext.board_poses), axis=1)
    for c in range(n_cams):
        w, h = (int(v) for v in det.image_sizes[c])
        k, dist = intr[c].matrix, intr[c].dist
        # the field of view's radius in normalized coordinates (the image border undistorted):
        # a point beyond it is outside, however the distortion polynomial folds it back
        border = np.array(
            [[x, y] for x in np.linspace(0, w - 1, 9) for y in (0, h - 1)]
            + [[x, y] for y in np.linspace(0, h - 1, 9) for x in (0, w - 1)],
            dtype=np.float64,
        )
        norm = cv2.undistortPoints(border.reshape(-1, 1, 2), k, dist).reshape(-1, 2)
        r_max = float(np.max(np.linalg.norm(norm, axis=1)))
        r_cw = cv2.Rodrigues(ext.rvecs[c])[0]
        for b in np.nonzero(det.deferred[c] & placed)[0]:
            r_bw = cv2.Rodrigues(ext.board_poses[b, :3])[0]
            cam = (det.board_points @ r_bw.T + ext.board_poses[b, 3:]) @ r_cw.T + ext.tvecs[c]
            if np.any(cam[:, 2] <= 0):
                out[c, b] = False
                continue
            xy = cam[:, :2] / cam[:, 2:]
            uv, _ = cv2.projectPoints(cam, np.zeros(3), np.zeros(3), k, dist)
            uv = uv.reshape(-1, 2)
            inside = (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
            out[c, b] = bool(np.all(inside) and np.max(np.linalg.norm(xy, axis=1)) < r_max)
    return out


def bundle_adjust_views(
    params: bundle.BundleParams,
    data: bundle.BundleData,
    free: np.ndarray,
    config: CalibrationConfig,
) -> tuple[bundle.BundleParams, np.ndarray, dict]:
    """Solve, then reject views (RMS > factor x median) and corners (> px) and solve again.

    Returns the solution, the final corner mask ``(views, n)`` and solver figures.
    """
    base = np.asarray(data.mask) > 0
    mask = base.copy()
    t0 = time.perf_counter()
    total_iter = 0
    info = None
    for round_ in range(config.rejection_rounds + 1):
        params, info = bundle.solve(
            params,
            with_mask(data, mask),
            free,
            config.solver,
            config.loss,
            config.loss_scale_px,
            config.max_iterations,
        )
        jax.block_until_ready(params)
        total_iter += int(info.steps)
        if round_ == config.rejection_rounds:
            break
        errs = np.asarray(bundle.corner_errors(params, with_mask(data, base)))
        n = base.sum(1)
        rms = np.sqrt(np.nansum(errs**2, 1) / np.maximum(n, 1))
        used = mask.any(1)
        new = base.copy()
        if config.reject_view_factor > 0 and used.any():
            med = np.median(rms[used])
            limit = max(config.reject_view_factor * med, config.reject_view_min_px)
            new &= (rms <= limit)[:, None]
        if config.reject_corner_px > 0:
            new &= ~(np.nan_to_num(errs, nan=0.0) > config.reject_corner_px)
        if np.array_equal(new, mask):
            break
        mask = new
    figures = {
        "solver": config.solver,
        "loss": config.loss,
        "iterations": total_iter,
        "cost": float(info.cost),
        "status": int(info.status),
        "seconds": time.perf_counter() - t0,
    }
    return params, mask, figures


def rig_rms_on(rig: Camera, corners: np.ndarray, board_points: np.ndarray, min_corners: int = 4):
    """RMS (px) a fixed rig gives on detections, with only the board poses fitted.

    The yardstick for a calibration's RMS: the true cameras' RMS on the same corners.
    """
    import cv2

    data, vcam, vinst = pack_views(corners, board_points, min_corners, fisheye=rig.fisheye)
    n_inst = corners.shape[1]
    boards = np.zeros((n_inst, 6))
    from scipy.spatial.transform import Rotation

    rvecs = np.array(rig.rvec, dtype=float)
    tvecs = np.array(rig.tvec, dtype=float)
    seen = np.zeros(n_inst, bool)
    for c, b in zip(vcam, vinst, strict=False):
        if seen[b]:
            continue
        cam = rig[int(c)]
        k = np.array(
            [[cam.focal[0], 0, cam.center[0]], [0, cam.focal[1], cam.center[1]], [0, 0, 1.0]]
        )
        ok = np.all(np.isfinite(corners[c, b]), 1)
        _, rv, tv = cv2.solvePnP(board_points[ok], corners[c, b][ok], k, np.array(cam.dist))
        r_cb = Rotation.from_rotvec(rv.ravel()).as_matrix()
        r_wc = Rotation.from_rotvec(rvecs[c]).as_matrix().T
        boards[b] = np.r_[
            Rotation.from_matrix(r_wc @ r_cb).as_rotvec(), r_wc @ (tv.ravel() - tvecs[c])
        ]
        seen[b] = True
    params = bundle.BundleParams(bundle.params_from_rig(rig), jnp.asarray(boards))
    free = np.zeros((rig.n_cams, bundle.N_CAM))
    params, _ = bundle.solve_structured(params, data, free)
    r = np.asarray(bundle.residuals(params, data))
    return float(np.sqrt(np.sum(r**2) / np.sum(np.asarray(data.mask))))


class _Clock:
    """Seconds per step of the command (into [metadata] seconds)."""

    def __init__(self) -> None:
        self.laps: dict[str, float] = {}
        self._t = time.perf_counter()

    def lap(self, name: str) -> float:
        t = time.perf_counter()
        self.laps[name] = round(t - self._t, 3)
        self._t = t
        return self.laps[name]


def calibrate_session(session_dir, config=None) -> CalibrationResult:
    """Calibrate the rig of a session from its board images; writes calibration.toml.

    Args:
        session_dir: the session folder (``calibration/<camera>/`` images and session.toml).
        config: an experiment TOML with a ``[calibration]`` table, a
            :class:`~jaxpose.calib.config.CalibrationConfig`, or None for the defaults.

    Returns:
        A :class:`CalibrationResult`. Nothing is written when a JaxposeError is raised.
    """
    session = load_session(session_dir)
    cfg = load_calibration_config(config)
    result = calibrate(session, cfg)
    from jaxpose.calib.report import draw_report, write_report_json

    png = None
    clock = _Clock()
    if cfg.report_png:
        png = draw_report(session.root / "calibration_report.png", result)
    result.metadata["seconds"]["report"] = clock.lap("report")
    report = write_report_json(session.root / "calibration_report.json", result)
    path = write_rig(session.calibration_toml, result.rig, result.metadata)
    if cfg.progress:
        from rich.console import Console

        views = ", ".join(f"{k} {v}" for k, v in result.views_per_camera.items())
        Console(stderr=True).print(
            f"wrote {path}: RMS {result.rms_px:.3f} px over {result.boards_used} boards "
            f"(views: {views}; {len(result.rejected)} rejected); board as referee: "
            f"{result.board_score.rms_mm:.3f} mm RMS, {result.board_score.median_mm:.3f} median"
        )
    return CalibrationResult(
        **{**result.__dict__, "path": path, "report_png": png, "report_json": report}
    )


def calibrate(session: Session, cfg: CalibrationConfig) -> CalibrationResult:
    """The calibration itself, writing nothing (see :func:`calibrate_session`)."""
    ref = reference_index(session, cfg)
    clock = _Clock()
    det = detect_session(session, cfg, defer_fallback=True)
    clock.lap("detection")
    if det.deferred is not None:
        # a camera the classic detector sees too seldom gets the sector detector at once
        short = det.found.sum(axis=1) < cfg.min_views
        if short.any():
            det = detect_deferred(session, det, cfg, det.deferred & short[:, None])
            det = dataclasses.replace(det, deferred=det.deferred & ~short[:, None])
    check_detections(det, session, cfg)
    names = det.cameras
    n_cams, n_inst = det.found.shape
    folder = session.root / "calibration"

    lens_choices: dict[str, LensChoice] = {}
    workers = cfg.workers or os.cpu_count() or 1

    def camera_intrinsics(c: int) -> tuple[CalibrationConfig, Intrinsics]:
        cam = names[c]
        try:
            size = tuple(int(v) for v in det.image_sizes[c])
            lens_cfg = cfg
            if cfg.lens_model == "auto":
                choice = choose_lens_model(
                    det.corners[c], det.board_points, size, cfg, pool=model_pool
                )
                lens_choices[cam] = choice
                lens_cfg = choice.model.apply(cfg)
            return lens_cfg, calibrate_intrinsics(det.corners[c], det.board_points, size, lens_cfg)
        except Exception as e:  # OpenCV raises cv2.error on degenerate view sets
            raise JaxposeError(
                f"camera '{cam}': calibrateCamera failed ({e}).",
                file=folder / cam,
                key=cam,
                fix="Take board views at varied tilts and positions across the image.",
            ) from e

    # cameras side by side, and each camera's candidate models side by side (cv2 releases
    # the GIL): two pools, so that a camera's thread never waits on its own pool
    with (
        ThreadPoolExecutor(max_workers=min(workers, n_cams)) as camera_pool,
        ThreadPoolExecutor(max_workers=workers) as model_pool,
    ):
        fitted = list(camera_pool.map(camera_intrinsics, range(n_cams)))
    lens_cfgs = [f[0] for f in fitted]
    intr = [f[1] for f in fitted]
    clock.lap("lens models and intrinsics")
    rv, tv, valid, err = _board_poses_per_view(intr, n_inst)
    syms = board_symmetries(session.board, det.board_points)
    try:
        ext = init_extrinsics(names, rv, tv, valid, err, ref, syms, file=folder)
        inside = None
    except JaxposeError:
        if det.deferred is None or not det.deferred.any():
            raise
        ext, inside = None, np.ones_like(det.deferred)  # no chain yet: try every one
    fallback = {"deferred": 0, "tried": 0, "found": 0}
    if det.deferred is not None and det.deferred.any():
        # the sector detector where the rig, chained from the other views, shows the whole
        # board inside the image (or cannot place the instant)
        todo = det.deferred & (_board_inside(det, intr, ext) if inside is None else inside)
        det2 = detect_deferred(session, det, cfg, todo)
        new = det2.found & ~det.found
        fallback = {
            "deferred": int(det.deferred.sum()),
            "tried": int(todo.sum()),
            "found": int(new.sum()),
        }
        if new.any() or ext is None:
            det = det2

            # the new views' board poses under each camera's intrinsics (the bundle
            # adjustment refines the lens on every view)
            for c in np.nonzero(new.any(axis=1))[0]:
                intr[c] = with_views(
                    intr[c], det.corners[c], det.board_points, np.nonzero(new[c])[0]
                )
            rv, tv, valid, err = _board_poses_per_view(intr, n_inst)
            ext = init_extrinsics(names, rv, tv, valid, err, ref, syms, file=folder)
        clock.lap("sector detector on deferred views")

    corners = np.full_like(det.corners, np.nan)
    for c in range(n_cams):
        for b in range(n_inst):
            s = ext.correction[c, b]
            if s >= 0:
                corners[c, b] = det.corners[c, b][syms[s].perm]
    rejected: list[RejectedView] = []
    for c, b in zip(*np.nonzero(det.found & (ext.correction < 0)), strict=False):
        reason = "intrinsics outlier" if not valid[c, b] else "pose disagrees with other views"
        rejected.append(
            RejectedView(names[c], det.instants[b], det.sources[c][b], reason, float("nan"))
        )

    used_inst = np.nonzero(np.any(ext.correction >= 0, axis=0))[0]
    data, vcam, vb = pack_views(corners[:, used_inst], det.board_points, cfg.min_corners)
    vinst = used_inst[vb]
    cams0 = np.concatenate(
        [
            ext.rvecs,
            ext.tvecs,
            np.array([[it.matrix[0, 0], it.matrix[1, 1]] for it in intr]),
            np.array([[it.matrix[0, 2], it.matrix[1, 2]] for it in intr]),
            np.array([it.dist for it in intr]),
        ],
        axis=1,
    )
    params0 = bundle.BundleParams(jnp.asarray(cams0), jnp.asarray(ext.board_poses[used_inst]))
    free = free_mask(n_cams, ref, cfg, lens_cfgs)
    clock.lap("chaining")
    params, mask, figures = bundle_adjust_views(params0, data, free, cfg)
    clock.lap("bundle adjustment")
    precision = camera_precision(params, with_mask(data, mask), free, cfg.loss, cfg.loss_scale_px)
    clock.lap("precision")

    # figures under the final rig
    errs = np.asarray(bundle.corner_errors(params, data))
    base = np.asarray(data.mask) > 0
    view_rms = np.full((n_cams, n_inst), np.nan)
    view_rms[vcam, vinst] = np.sqrt(np.nansum(errs**2, 1) / np.maximum(base.sum(1), 1))
    used_view = mask.any(1)
    for k in np.nonzero(~used_view)[0]:
        c, b = int(vcam[k]), int(vinst[k])
        rejected.append(
            RejectedView(
                names[c],
                det.instants[b],
                det.sources[c][b],
                "reprojection outlier",
                float(view_rms[c, b]),
            )
        )
    sq = np.where(mask, np.nan_to_num(errs) ** 2, 0.0)
    cam_rms, views_per_cam = {}, {}
    for c, cam in enumerate(names):
        sel = vcam == c
        n = mask[sel].sum()
        cam_rms[cam] = float(np.sqrt(sq[sel].sum() / n)) if n else float("nan")
        views_per_cam[cam] = int(used_view[sel].sum())
        if views_per_cam[cam] < cfg.min_views:
            raise JaxposeError(
                f"camera '{cam}': only {views_per_cam[cam]} usable board views remain after "
                f"outlier rejection (need {cfg.min_views}). Shared views: "
                f"{connection_table(names, ext.shared)}.",
                file=folder / cam,
                key=cam,
                fix="Take more board images this camera sees well.",
            )
    rms = float(np.sqrt(sq.sum() / mask.sum()))
    c_arr = np.asarray(params.cams)
    rig = make_camera(
        c_arr[:, 0:3],
        c_arr[:, 3:6],
        c_arr[:, 6:8],
        c_arr[:, 8:10],
        c_arr[:, 10:15],
        names=names,
        sizes=tuple((int(w), int(h)) for w, h in det.image_sizes),
    )
    used_corners = np.full_like(corners, np.nan)
    obs = np.asarray(data.corners)
    used_corners[vcam, vinst] = np.where(mask[..., None], obs, np.nan)
    boards_used = np.unique(vb[used_view])
    score = board_score(rig, used_corners, det.board_points, session.board.square_mm, det.instants)
    clock.lap("board score")
    board_poses = np.full((n_inst, 6), np.nan)
    board_poses[used_inst[boards_used]] = np.asarray(params.boards)[boards_used]
    metadata = {
        "generator": "jaxpose calibrate",
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "world_frame": f"camera '{names[ref]}' frame (x right, y down, z forward), mm",
        "reference_camera": names[ref],
        "board": board_metadata(session.board),
        "rms_px": rms,
        "rms_per_camera_px": cam_rms,
        "corner_sigma_px": float(precision.sigma_px),
        "centre_sd_mm": dict(zip(names, np.asarray(precision.centre_sd_mm).tolist(), strict=True)),
        "focal_sd_px": dict(
            zip(names, np.asarray(precision.focal_sd_px)[:, 0].tolist(), strict=True)
        ),
        **score.summary(),
        "views_per_camera": views_per_cam,
        "intrinsics_rms_px": {cam: it.rms for cam, it in zip(names, intr, strict=False)},
        "board_instants": n_inst,
        "boards_detected": int(det.found.any(0).sum()),
        "boards_used": int(len(boards_used)),
        "views_rejected": len(rejected),
        "sector_detector": fallback,
        "rejected": [f"{r.camera}/{r.instant}: {r.reason}" for r in rejected],
        "solver": figures,
        "lens_model": {
            cam: LensModel(lc.distortion, lc.fix_principal_point).name
            for cam, lc in zip(names, lens_cfgs, strict=True)
        },
        "lens_model_chosen_by": "cross-validation over instants"
        if cfg.lens_model == "auto"
        else "[calibration] config",
        "lens_heldout_rms_px": {cam: ch.heldout_rms_px for cam, ch in lens_choices.items()},
        "seconds": clock.laps,
    }
    return CalibrationResult(
        rig=rig,
        path=None,
        rms_px=rms,
        camera_rms_px=cam_rms,
        view_rms_px=view_rms,
        views_per_camera=views_per_cam,
        boards_used=int(len(boards_used)),
        rejected=rejected,
        corners=used_corners,
        board_points=det.board_points,
        board_poses=board_poses,
        solve=figures,
        metadata=metadata,
        detections=det,
        board_score=score,
        precision=precision,
    )
