"""Compare a tracking run with the session's ground truth (``truth/``).

The run's poses live in the world frame of the session's own calibration; the truth in that of
``truth/calibration.toml``. The two frames are related by a similarity transform, estimated from
the camera centres of the two rigs, which maps the run into the true frame before errors are
measured. Where the run kept each joint's covariance (``joints_cov``), the evaluation also
reports its coverage: how often the true joint lies inside the joint's 90% ellipsoid.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from jaxpose.errors import JaxposeError
from jaxpose.geometry.align import Similarity, align_rig
from jaxpose.io.rigfile import read_rig
from jaxpose.io.session import load_session
from jaxpose.record.poses import Names, Poses, poses_path, read_poses
from jaxpose.record.report import read_report, write_report
from jaxpose.report.errors import error_stats, error_summary, joint_errors


def apply_similarity(points: np.ndarray, sim: Similarity) -> np.ndarray:
    """``s R X + t`` over the last axis (NaN stays NaN)."""
    return sim.apply(np.asarray(points, float))


def coverage(
    pred: np.ndarray,
    cov: np.ndarray,
    truth: np.ndarray,
    sim: Similarity,
    level: float = 0.9,
) -> dict[str, Any]:
    """How often the true joints lie inside their ``level`` covariance ellipsoids.

    A joint is inside when its squared Mahalanobis distance ``eᵀ C⁻¹ e`` is within the
    chi-square (3 dof) quantile of ``level``; ``pred`` (frames, legs, J, 3) and ``cov``
    (frames, legs, J, 3, 3) are in the run's frame and are mapped into the truth's by ``sim``
    (``C -> s² R C Rᵀ``). Joints without a finite pose or covariance are left out.

    Returns:
        ``level``, ``all`` (the fraction inside over every joint), ``n``, ``per_joint`` (joint
        index → fraction), and ``median_mahalanobis2`` (3 dof: 2.37 when calibrated).
    """
    n = min(len(pred), len(truth), len(cov))
    x = apply_similarity(pred[:n], sim)
    c = sim.scale**2 * np.einsum("ij,...jk,lk->...il", sim.rotation, cov[:n], sim.rotation)
    e = np.asarray(truth[:n], float) - x
    ok = np.all(np.isfinite(e), -1) & np.all(np.isfinite(c), (-1, -2))
    ok &= np.linalg.det(np.where(ok[..., None, None], c, np.eye(3))) > 0
    c = np.where(ok[..., None, None], c, np.eye(3))
    d2 = np.einsum(
        "...i,...i->...", e, np.linalg.solve(c, np.where(ok[..., None], e, 0)[..., None])[..., 0]
    )
    inside = d2 <= stats.chi2.ppf(level, 3)

    def frac(ins, mask):
        return float(ins[mask].mean()) if mask.any() else float("nan")

    return {
        "level": level,
        "all": frac(inside, ok),
        "n": int(ok.sum()),
        "per_joint": {str(j): frac(inside[..., j], ok[..., j]) for j in range(ok.shape[-1])},
        "median_mahalanobis2": float(np.median(d2[ok])) if ok.any() else float("nan"),
    }


def methods_in(poses: Poses) -> list[str]:
    """The methods of a run, in poses.npz's order."""
    return list(poses.methods)


def alignment_to_truth(session_rig, true_rig) -> dict[str, Any]:
    """Similarity from the session's rig frame to the true one (fitted on the camera centres),
    with the cameras' residual errors."""
    if session_rig.names and true_rig.names and session_rig.names != true_rig.names:
        raise JaxposeError(
            f"calibration.toml cameras {list(session_rig.names)} differ from truth/ cameras "
            f"{list(true_rig.names)}.",
            fix="Re-run `jaxpose calibrate` on this session.",
        )
    al = align_rig(session_rig, true_rig, with_scale=True, use_orientations=False)
    names = session_rig.names or tuple(f"cam{i}" for i in range(session_rig.n_cams))
    return {
        "similarity": al.similarity,
        "scale": float(al.similarity.scale),
        "summary": al.summary(),
        "center_error_mm": dict(zip(names, map(float, al.centre_errors_mm), strict=True)),
        "rotation_error_deg": dict(zip(names, map(float, al.rotation_errors_deg), strict=True)),
    }


def evaluate_poses(
    poses: Poses, truth_joints: np.ndarray, legs: tuple[str, ...], alignment: dict
) -> dict[str, Any]:
    """Error summaries of every method of a run against the true joints."""
    out: dict[str, Any] = {}
    for method, joints in poses.methods.items():
        pred = apply_similarity(joints, alignment["similarity"])
        out[method] = error_summary(joint_errors(pred, truth_joints), legs)
    return out


def clicks_floor(session, rig, truth_joints: np.ndarray, sim: Similarity) -> dict | None:
    """The error of init.toml's clicks, triangulated with the run's rig, against the truth at
    their frame: what the clicks allow a root (which every frame inherits unless the
    sequence method re-estimates it). None without init.toml or outside the truth's frames.

    Returns:
        ``frame``, the ``mean`` over every clicked joint, and ``per_joint`` (joint index ->
        mean, median, p95, max over the legs).
    """
    from jaxpose.fit.model import load_model
    from jaxpose.io.init_file import read_init

    if not session.init_toml.is_file():
        return None
    frame = int(read_init(session.init_toml, session).frame)
    if not 0 <= frame < len(truth_joints):
        return None
    model = load_model(session, rig)
    pred = apply_similarity(np.asarray(model.rest_joints)[None], sim)
    errors = joint_errors(pred, truth_joints[frame][None])
    return {
        "frame": frame,
        "mean": float(np.nanmean(errors)),
        "per_joint": {str(j): error_stats(errors[:, :, j]) for j in range(errors.shape[2])},
    }


def _truth_evaluation(session, run_dir, poses, rig, report) -> tuple[dict, dict, np.ndarray]:
    """The run against ``truth/``: the evaluation, the alignment, the true joints."""
    truth_file = session.truth_dir / "joints.npz"
    with np.load(truth_file, allow_pickle=False) as z:
        truth_joints = np.asarray(z["joints"], float)
    legs = tuple(session.animal.legs)
    if poses.skeleton is not None:  # per node: the truth (frames, N, 3) or (frames, N, 1, 3)
        legs = poses.names.legs
        if truth_joints.ndim == 3:
            truth_joints = truth_joints[:, :, None]
    if truth_joints.shape[1:] != poses.joints.shape[1:]:
        raise JaxposeError(
            f"truth joints have shape {truth_joints.shape[1:]}, the run {poses.joints.shape[1:]}.",
            file=truth_file,
        )
    alignment = alignment_to_truth(rig, read_rig(session.truth_dir / "calibration.toml")[0])
    methods = evaluate_poses(poses, truth_joints, legs, alignment)
    clicks = clicks_floor(session, rig, truth_joints, alignment["similarity"])
    cov = poses.cov
    cover = None
    if cov is not None and np.isfinite(cov).any():
        cover = coverage(poses.joints, cov, truth_joints, alignment["similarity"])
    status = poses.status
    evaluation = {
        "methods": methods,
        "frames": int(len(truth_joints)),
        "unsolved_legs": None if status is None else int(np.sum(status != 0)),
        "alignment": {
            "scale": alignment["scale"],
            "summary": alignment["summary"],
            "center_error_mm": alignment["center_error_mm"],
            "rotation_error_deg": alignment["rotation_error_deg"],
        },
        "reprojection_rms_px": report.reprojection_rms_px,
        "ms_per_frame": report.ms_per_frame,
        "coverage": cover,
        "clicks": clicks,
    }
    return evaluation, alignment, truth_joints


def _truth_free(session, kind, run_dir, poses, rig, report, truth) -> dict:
    """The truth-free figures (:mod:`jaxpose.experiment.truth_free`), with the truth's errors
    beside them where ``truth`` (``(alignment, true joints)``) is given."""
    from jaxpose.experiment import truth_free as tf

    if kind == tf.IMAGES:
        return tf.image_evaluation(report, poses)
    if kind == tf.KEYPOINTS:
        out, result = tf.keypoint_evaluation(session, run_dir, report, poses, rig)
        nodes = poses.names.nodes
        run_points = poses.joints.reshape(poses.n_frames, -1, 3)
    else:
        out, result, nodes, run_points = tf.skeleton_evaluation(session, run_dir, rig)
    if truth is not None:
        alignment, truth_joints = truth
        true_points = truth_joints.reshape(len(truth_joints), -1, 3)
        if true_points.shape[1] == len(nodes):
            out["beside_truth"] = tf.beside_truth(
                out["leave_one_out"],
                result,
                run_points,
                true_points,
                alignment["similarity"],
                session.cameras,
                nodes,
            )
    return out


def _has_truth(session) -> bool:
    return all((session.truth_dir / f).is_file() for f in ("joints.npz", "calibration.toml"))


def evaluate_run(
    session_dir: str | Path,
    run_name: str,
    *,
    quiet: bool = False,
    leave_one_out: bool | None = None,
) -> dict:
    """Evaluate ``runs/RUN``: against ``truth/`` where the session has it, and from the
    session's own data (each camera left out of the fit, the edges' length spreads:
    :mod:`jaxpose.experiment.truth_free`); writes the evaluation into the run's report.json
    and report.md.

    Args:
        leave_one_out: compute the truth-free figures; None: only where there is no truth
            (``jaxpose evaluate`` computes them always unless ``--no-leave-one-out``).

    Returns:
        The evaluation: with truth, per method mean/median/p95/max joint error (mm) overall,
        per leg and per joint, frames lost; the alignment's camera-centre residuals;
        reprojection RMS; the covariances' coverage; the triangulated clicks' error
        (:func:`clicks_floor`). ``truth_free``: the truth-free figures (with
        ``beside_truth`` where there is truth).
    """
    from jaxpose.experiment import truth_free as tf

    session = load_session(session_dir)
    run_dir = session.run_dir(run_name)
    has_truth = _has_truth(session)
    do_loo = (not has_truth) if leave_one_out is None else bool(leave_one_out)
    if not has_truth and not do_loo:
        raise JaxposeError(
            "ground truth is missing and the truth-free evaluation is turned off.",
            file=session.truth_dir,
            fix="Drop --no-leave-one-out: without truth/ the evaluation leaves each camera "
            "out of the fit instead.",
        )
    kind = tf.session_kind(session)
    # a skeleton session is refitted from its inputs: its run's poses are optional
    skeleton = kind == tf.SKELETON
    poses = None
    if poses_path(run_dir).is_file() or not skeleton:
        poses = read_poses(run_dir, Names.of(session.animal.legs, 0, session.cameras))
    if not session.calibration_toml.is_file():
        raise JaxposeError(
            "calibration.toml is missing.",
            file=session.calibration_toml,
            fix="Run `jaxpose calibrate` first.",
        )
    rig = read_rig(session.calibration_toml)[0]
    report = read_report(run_dir)
    evaluation: dict[str, Any] = {}
    truth = None
    if has_truth and poses is not None:  # a skeleton run's poses too: per node
        evaluation, alignment, truth_joints = _truth_evaluation(
            session, run_dir, poses, rig, report
        )
        truth = (alignment, truth_joints)
    elif has_truth:  # the nodes' truth without a run: beside the truth-free figures only
        alignment = alignment_to_truth(rig, read_rig(session.truth_dir / "calibration.toml")[0])
        with np.load(session.truth_dir / "joints.npz", allow_pickle=False) as z:
            truth = (alignment, np.asarray(z["joints"], float))
        evaluation["alignment"] = {
            k: alignment[k] for k in ("scale", "summary", "center_error_mm", "rotation_error_deg")
        }
    if do_loo:
        evaluation["truth_free"] = _truth_free(session, kind, run_dir, poses, rig, report, truth)
    run_dir.mkdir(parents=True, exist_ok=True)
    report = report.replace(evaluation=evaluation)
    write_report(run_dir, report)
    _write_markdown(run_dir, report, f"{session.root.name} / {run_name}: evaluation")
    if not quiet:
        title = f"{session.root.name} / {run_name}"
        if has_truth and "methods" in evaluation:
            print_table(evaluation, title=f"{title}: joint error vs truth (mm)")
        if do_loo:
            from jaxpose.experiment.truth_free_report import print_truth_free

            print_truth_free(evaluation["truth_free"], f"{title}: truth-free evaluation")
    return evaluation


def _write_markdown(run_dir: Path, report, title: str) -> None:
    from jaxpose.experiment.report import markdown_report
    from jaxpose.io.atomic import write_text

    write_text(Path(run_dir) / "report.md", markdown_report(report.to_dict(), title=title))


def print_table(evaluation: dict, title: str = "joint error vs truth (mm)") -> None:
    """Print the per-method error table with rich."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    for col in ("method", "mean", "median", "p95", "max", "frames lost", "ms/frame"):
        table.add_column(col, justify="left" if col == "method" else "right")
    ms = evaluation.get("ms_per_frame") or {}
    for method, e in evaluation["methods"].items():
        t = ms.get(method)
        table.add_row(
            method,
            *(f"{e[k]:.3f}" if e[k] is not None else "-" for k in ("mean", "median", "p95", "max")),
            str(e["frames_lost"]),
            "-" if t is None else f"{t:.2f}",
        )
    Console().print(table)
    cover = evaluation.get("coverage")
    if cover:
        per = ", ".join(f"{v:.2f}" for v in cover["per_joint"].values())
        Console().print(
            f"{cover['level']:.0%} ellipsoids of the final joints hold the truth in "
            f"{cover['all']:.3f} of {cover['n']} joints (per joint, root to tip: {per})"
        )
