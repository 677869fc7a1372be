"""`jaxpose plot`: the figures of a run (plots/) and its reprojected skeletons (overlays/).

Figures (PNG, matplotlib's Agg backend): joint errors per leg and joint (with truth), joint
trajectories, tip heights above the fitted ground, the gait diagram (stance/swing per leg),
joint angles per leg, each joint's uncertainty over time (with ``joints_cov``; the actual error
beside it with truth); ``gait.json`` holds step frequency, stride length and duty factor per leg.
Everything is drawn into a temporary folder first and moved into place at the end, so a failed
plot leaves the previous figures untouched.
"""

from __future__ import annotations

import io
import json
import tempfile
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from jaxpose.errors import JaxposeError
from jaxpose.io.atomic import replace_folder, write_bytes, write_text
from jaxpose.io.session import Session, load_session
from jaxpose.record.poses import Names, Poses, poses_path, read_poses
from jaxpose.record.report import RunReport, read_report
from jaxpose.report import no_evidence
from jaxpose.report.gait import (
    GaitThresholds,
    angle_names,
    gait_json,
    gait_summary,
    joint_angles,
    leg_gait,
)
from jaxpose.report.style import (
    AXIS_COLOURS,
    frame_name,
    joint_names,
    method_colour,
    method_name,
    method_order,
)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=130)
    _pyplot().close(fig)
    return write_bytes(path, buffer.getvalue())


def load_run(session: Session, run_name: str) -> Poses:
    """The poses of ``runs/RUN`` (a JaxposeError naming the fix if missing)."""
    names = Names.of(session.animal.legs, 0, session.cameras)
    return read_poses(session.run_dir(run_name), names)


def _truth(session: Session) -> dict[str, np.ndarray] | None:
    path = session.truth_dir / "joints.npz"
    if not path.is_file():
        return None
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _to_truth_frame(session: Session, poses: Poses) -> Poses:
    """Map every joints array of a run into the truth's world frame (identity without truth)."""
    true_rig = session.truth_dir / "calibration.toml"
    if not (true_rig.is_file() and session.calibration_toml.is_file()):
        return poses
    from jaxpose.geometry.align import align_rig
    from jaxpose.io.rigfile import read_rig

    # the same alignment as `jaxpose evaluate`: a similarity fitted on the camera centres
    sim = align_rig(
        read_rig(session.calibration_toml)[0],
        read_rig(true_rig)[0],
        with_scale=True,
        use_orientations=False,
    ).similarity
    rot = sim.rotation
    return poses.map_points(
        lambda joints: sim.apply(np.asarray(joints, float)),
        # C -> s² R C Rᵀ
        lambda cov: sim.scale**2 * np.einsum("ij,...jk,lk->...il", rot, cov, rot),
    )


def _errors(report: RunReport, poses_true: Poses, truth: dict, legs) -> dict[str, dict]:
    """Per-method error summaries: the run's evaluation if present, else computed here."""
    evaluation = (report.evaluation or {}).get("methods")
    if evaluation:
        return evaluation
    from jaxpose.report.errors import error_summary, joint_errors

    out = {}
    for method, joints in poses_true.methods.items():
        out[method] = error_summary(joint_errors(joints, truth["joints"]), legs)
    return out


@dataclass
class Figures:
    """A run's figures before they are written: ``figures[name]`` is a matplotlib Figure."""

    figures: dict[str, Any]
    gait: dict


def draw_figures(
    session_dir: str | Path,
    run_name: str = "default",
    *,
    thresholds: GaitThresholds = GaitThresholds(),
) -> Figures:
    """Draw a run's figures in memory (what :func:`plot_run` writes), with ``gait.json``."""
    session = load_session(session_dir)
    run_dir = session.run_dir(run_name)
    poses = load_run(session, run_name)
    report = read_report(run_dir)
    legs = session.animal.legs
    fps = session.recording.fps
    truth = _truth(session)
    poses_true = _to_truth_frame(session, poses) if truth is not None else poses
    aligned = poses_true is not poses
    joints = poses_true.joints
    tracked = np.flatnonzero(np.any(np.isfinite(joints), axis=(1, 2, 3)))
    if tracked.size == 0:
        raise JaxposeError(
            "the run holds no estimated joint in any frame.",
            file=poses_path(run_dir),
            fix="Look at its report.json (flagged frames) and re-run `jaxpose track`.",
        )
    if poses.skeleton is not None:  # any animal's nodes: gait only for its limbs
        from jaxpose.report.skeleton_plots import draw_skeleton_figures

        return draw_skeleton_figures(poses, fps, thresholds)
    figures: dict[str, Any] = {}
    t = np.arange(len(joints)) / fps
    n_joints = joints.shape[2]
    if truth is not None and "joints" in truth:
        errors = _errors(report, poses_true, truth, legs)
        # only the run's methods (an evaluation may hold other entries)
        known = set(poses_true.methods)
        errors = {m: e for m, e in errors.items() if m in known} or errors
        figures["errors"] = _plot_errors(errors, legs, n_joints)
        figures["errors_over_time"] = _plot_error_time(poses_true, truth["joints"], t)
    figures["trajectories"] = _plot_trajectories(joints, truth, t, legs, aligned)
    segment = slice(tracked[0], tracked[-1] + 1)  # first to last tracked frame
    # no gait from a pose the priors alone held (it stands still, like a tip in stance)
    prior = no_evidence.prior_only_mask(poses_true)
    gait_joints = no_evidence.without_prior_only(joints, prior)
    gait = _gait(gait_joints, tracked, fps, legs, thresholds)
    gait_out = gait_json(gait) if gait else {"legs": {}}
    seg_prior = None if prior is None else prior[segment]
    gait_out = no_evidence.gait_json_evidence(gait_out, seg_prior, legs)
    contacts_true = None if truth is None else truth.get("contacts")
    if gait:
        figures["tip_heights"] = _plot_tip_heights(gait, t[segment], legs)
    if gait or (seg_prior is not None and seg_prior.any()):
        contacts = gait["contacts"] if gait else np.zeros(seg_prior.shape, bool)
        figures["gait"] = _plot_gait(contacts, contacts_true, t, tracked, legs, seg_prior)
    if gait and contacts_true is not None and contacts_true.shape == (len(joints), len(legs)):
        gait_out["truth"] = _truth_gait(contacts_true, truth["joints"], tracked, fps, legs)
        agree = np.mean(gait["contacts"] == contacts_true[segment].astype(bool))
        gait_out["contact_agreement"] = round(float(agree), 4)
    figures["joint_angles"] = _plot_angles(joints, t, legs)
    cov = poses_true.cov
    # no figure without covariances (an older run, or a method that has none)
    if cov is not None and cov.shape == joints.shape + (3,) and np.isfinite(cov).any():
        true_joints = None if truth is None else truth.get("joints")
        if true_joints is not None and true_joints.shape[1:] != joints.shape[1:]:
            true_joints = None
        cover = ((report.evaluation or {}).get("coverage") or {}).get("all")
        figures["uncertainty"] = _plot_uncertainty(joints, cov, true_joints, t, legs, cover)
    return Figures(figures, gait_out)


def plot_run(
    session_dir: str | Path,
    run_name: str = "default",
    *,
    overlays: bool = True,
    overlay_stills: int = 4,
    thresholds: GaitThresholds = GaitThresholds(),
    progress: Callable[[int, int], None] | None = None,
    ellipses: bool = False,
) -> list[Path]:
    """Draw a run's figures into ``runs/RUN/plots/`` and overlays into ``runs/RUN/overlays/``.

    ``progress(done, total)`` follows the overlay frames (the long part). With ``ellipses``,
    the overlays ring each joint with its 90% ellipsoid's outline (from ``joints_cov``; off by
    default: at the recordings' scale most are about as small as the joint's own circle).

    Returns:
        The files written (final paths).
    """
    session = load_session(session_dir)
    run_dir = session.run_dir(run_name)
    if ellipses and overlays:
        cov = load_run(session, run_name).cov
        if cov is None or not np.isfinite(cov).any():
            raise JaxposeError(
                "ellipses were asked for, but the run keeps no joint covariances (joints_cov "
                "is missing or NaN throughout: a run from an older jaxpose, or of a method "
                "without them).",
                file=poses_path(run_dir),
                fix="Draw the overlays without --ellipses, or track the session again.",
            )
    drawn = draw_figures(session_dir, run_name, thresholds=thresholds)
    written: list[Path] = []
    with tempfile.TemporaryDirectory(prefix=".plots-", dir=run_dir) as tmp:
        plots = Path(tmp) / "plots"
        plots.mkdir()
        for name, fig in drawn.figures.items():
            _save(fig, plots / f"{name}.png")
        write_text(plots / "gait.json", json.dumps(drawn.gait, indent=1))
        out_overlays = Path(tmp) / "overlays"
        if overlays and session.calibration_toml.is_file():
            from jaxpose.io.rigfile import read_rig
            from jaxpose.report.overlays import write_overlays

            rig = read_rig(session.calibration_toml)[0]
            # overlays use the run's own frame (that of calibration.toml)
            from jaxpose.report.skeleton_plots import overlay_chains

            joints, legs, cov = overlay_chains(load_run(session, run_name), ellipses)
            write_overlays(
                session, rig, joints, out_overlays, overlay_stills, progress=progress, cov=cov,
                legs=legs,
            )  # fmt: skip
        written += replace_folder(plots, run_dir / "plots")
        if out_overlays.is_dir():
            written += replace_folder(out_overlays, run_dir / "overlays")
    _print_gait(drawn.gait)
    return written


def _gait(joints, tracked, fps, legs, thresholds) -> dict | None:
    segment = joints[tracked[0] : tracked[-1] + 1]
    if len(segment) < 3:
        return None
    try:
        return gait_summary(segment, fps, legs, thresholds)
    except ValueError:
        return None


def _truth_gait(contacts, joints, tracked, fps, legs) -> dict:
    seg = slice(tracked[0], tracked[-1] + 1)
    out = {}
    for i, leg in enumerate(legs):
        g = leg_gait(contacts[seg, i].astype(bool), joints[seg, i, -1], fps)
        out[leg] = {
            "step_frequency_hz": None
            if not np.isfinite(g.step_frequency_hz)
            else g.step_frequency_hz,
            "stride_length_mm": None if not np.isfinite(g.stride_length_mm) else g.stride_length_mm,
            "duty_factor": None if not np.isfinite(g.duty_factor) else g.duty_factor,
        }
    return out


def _print_gait(gait: dict) -> None:
    freq, stride = gait.get("mean_step_frequency_hz"), gait.get("mean_stride_length_mm")
    if freq is None and stride is None:
        return
    print(
        f"gait: mean step frequency {freq if freq is not None else '-'} Hz, "
        f"mean stride length {stride if stride is not None else '-'} mm"
    )


# -- figures -----------------------------------------------------------------------------------
# Each returns a Figure (constrained layout); legends sit outside the axes, below them.

# colours of the middle joints' angles (not methods: their own set)
_ANGLE_COLOURS = ("#332288", "#117733", "#AA4499", "#88CCEE", "#999933")


def _figure(*args, **kwargs):
    return _pyplot().subplots(*args, layout="constrained", **kwargs)


def _legend_below(fig, handles, labels, ncol: int | None = None) -> None:
    if not labels:
        return  # e.g. a run with truth but no method's joints besides the final ones
    fig.legend(
        handles,
        labels,
        loc="outside lower center",
        ncol=ncol or min(len(labels), 5),
        fontsize=8,
        frameon=False,
    )


def _plot_errors(errors: dict, legs, n_joints: int):
    fig, axes = _figure(1, 2, figsize=(11, 4.4))
    methods = method_order([m for m in errors if m not in ("final", "joints")] or list(errors))
    width = 0.8 / max(1, len(methods))
    names = joint_names(n_joints)
    for k, m in enumerate(methods):
        e = errors[m]
        per_leg = [e["per_leg"][leg]["mean"] if leg in e["per_leg"] else None for leg in legs]
        per_joint = [e["per_joint"].get(str(j), {}).get("mean") for j in range(n_joints)]
        style = {"color": method_colour(m), "label": method_name(m)}
        axes[0].bar(np.arange(len(legs)) + k * width, _nan(per_leg), width, **style)
        axes[1].bar(np.arange(n_joints) + k * width, _nan(per_joint), width, **style)
    axes[0].set_xticks(np.arange(len(legs)) + 0.4 - width / 2, legs)
    axes[0].set_xlabel("leg")
    axes[0].set_title("mean joint error per leg")
    axes[1].set_xticks(np.arange(n_joints) + 0.4 - width / 2, names, fontsize=8)
    axes[1].set_xlabel("joint (root to tip)")
    axes[1].set_title("mean joint error per joint")
    for ax in axes:
        ax.set_ylabel("mean error against the truth (mm)")
    _legend_below(fig, *axes[0].get_legend_handles_labels(), ncol=len(methods))
    return fig


def _nan(values) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in values], float)


def _plot_error_time(poses_true, truth_joints, t):
    fig, ax = _figure(figsize=(10, 3.8))
    n = min(len(truth_joints), len(t))
    drawn = dict(poses_true.methods)
    # "joints" (the run's result) is one of the methods' arrays: drawn only if it is not
    if not any(np.array_equal(poses_true.joints, v, equal_nan=True) for v in drawn.values()):
        drawn["joints"] = poses_true.joints
    for key in method_order(list(drawn)):
        joints = drawn[key]
        err = np.linalg.norm(joints[:n] - truth_joints[:n], axis=-1)
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.nanmean(err, axis=(1, 2))
        ax.plot(t[:n], mean, lw=1.2, color=method_colour(key), label=method_name(key))
    ax.set_xlabel("time (s)")
    ax.set_ylabel("mean joint error (mm)")
    ax.set_title("mean error over all joints, frame by frame")
    _legend_below(fig, *ax.get_legend_handles_labels())
    return fig


def _grid(n: int, height: float = 2.6):
    cols = 4 if n > 4 else n
    rows = int(np.ceil(n / cols))
    fig, axes = _figure(rows, cols, figsize=(3.3 * cols, height * rows + 0.8), squeeze=False)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    return fig, axes.ravel()


def _plot_trajectories(joints, truth, t, legs, aligned: bool):
    """Tip x, y, z about the tip's mean; the truth as a wide pale line under the estimate."""
    fig, axes = _grid(len(legs))
    true_joints = None if truth is None else truth.get("joints")
    if true_joints is not None and true_joints.shape[1:] != joints.shape[1:]:
        true_joints = None
    n = len(t) if true_joints is None else min(len(t), len(true_joints))
    handles: dict[str, Any] = {}
    for i, leg in enumerate(legs):
        ax = axes[i]
        tip = joints[:n, i, -1]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            centre = np.nanmean(tip, axis=0)
        for d, name in enumerate("xyz"):
            colour = AXIS_COLOURS[d]
            if true_joints is not None:
                (h,) = ax.plot(
                    t[:n], true_joints[:n, i, -1, d] - centre[d], lw=4, alpha=0.3, color=colour
                )
                handles.setdefault("truth (wide pale line, same colour)", h)
            (h,) = ax.plot(t[:n], tip[:, d] - centre[d], lw=1, color=colour)
            handles.setdefault(f"{name} tracked", h)
        ax.set_title(f"{leg} tip")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("about its mean (mm)")
    fig.suptitle(f"leg tip positions, {frame_name(aligned)}", fontsize=10)
    _legend_below(fig, list(handles.values()), list(handles))
    return fig


def _plot_tip_heights(gait, t, legs):
    fig, axes = _grid(len(legs))
    height, contacts = gait["tip_height"], gait["contacts"]
    for i, leg in enumerate(legs):
        ax = axes[i]
        ax.plot(t, height[:, i], lw=1, color="k", label="tip height")
        top = np.nanmax(height[:, i]) if np.any(np.isfinite(height[:, i])) else 1
        ax.fill_between(
            t,
            0,
            top,
            where=contacts[:, i],
            color="#009E73",
            alpha=0.25,
            step="mid",
            label="stance (detected)",
        )
        ax.set_title(f"{leg} tip")
        ax.set_ylabel("above the ground (mm)")
        ax.set_xlabel("time (s)")
    fig.suptitle("tip height above the ground plane fitted to the tips", fontsize=10)
    _legend_below(fig, *axes[0].get_legend_handles_labels())
    return fig


def _plot_gait(contacts, contacts_true, t, tracked, legs, prior=None):
    from matplotlib.patches import Patch

    with_truth = contacts_true is not None and contacts_true.shape[1] == len(legs)
    fig, ax = _figure(figsize=(10, 0.45 * len(legs) * (2 if with_truth else 1) + 1.6))
    tt = t[tracked[0] : tracked[-1] + 1]
    dt = tt[1] - tt[0] if len(tt) > 1 else 1.0
    tracked_colour, truth_colour = "#000000", "#999999"
    rows = []
    hatched = False
    for i, leg in enumerate(legs):
        if prior is not None:
            y = (len(legs) * (2 if with_truth else 1)) - 1 - i * (2 if with_truth else 1)
            hatched |= no_evidence.draw_spans(ax, prior[:, i], tt, dt, y)
        rows.append((leg, contacts[:, i], tracked_colour))
        if with_truth:
            truth = contacts_true[tracked[0] : tracked[-1] + 1, i].astype(bool)
            rows.append((f"{leg} truth", truth, truth_colour))
    for k, (_label, stance, colour) in enumerate(rows):
        y = len(rows) - 1 - k
        starts = np.flatnonzero(np.diff(np.concatenate([[0], stance.astype(np.int8)])) == 1)
        stops = np.flatnonzero(np.diff(np.concatenate([stance.astype(np.int8), [0]])) == -1) + 1
        spans = [(tt[a] - dt / 2, (b - a) * dt) for a, b in zip(starts, stops, strict=True)]
        ax.broken_barh(spans, (y - 0.35, 0.7), color=colour)
    ax.set_yticks(range(len(rows)), [r[0] for r in rows][::-1])
    ax.set_xlabel("time (s)")
    ax.set_title("gait diagram: bars = stance (tip on the ground), gaps = swing")
    handles = [Patch(color=tracked_colour, label="stance, tracked")]
    if with_truth:
        handles.append(Patch(color=truth_colour, label="stance, truth"))
    if hatched:
        kw = {"edgecolor": no_evidence.COLOUR, "hatch": no_evidence.HATCH}
        handles.append(Patch(facecolor="none", label=no_evidence.LABEL, **kw))
    _legend_below(fig, handles, [h.get_label() for h in handles])
    return fig


def _plot_uncertainty(joints, cov, true_joints, t, legs, coverage: float | None = None):
    """Per leg, each joint's 90% ellipsoid radius along its widest axis over time (mm, log
    scale); with the truth, the tip's actual error as dots (above the tip's line = outside its
    ellipsoid)."""
    from matplotlib.lines import Line2D

    from jaxpose.report.overlays import CHI2_3DOF_90

    ok = np.all(np.isfinite(cov), axis=(-1, -2))
    largest = np.linalg.eigvalsh(np.where(ok[..., None, None], cov, 0.0))[..., -1]
    radius = np.where(ok, np.sqrt(CHI2_3DOF_90 * np.maximum(largest, 0.0)), np.nan)
    n = len(t) if true_joints is None else min(len(t), len(true_joints))
    names = joint_names(joints.shape[2])
    tip_colour = "#000000"
    fig, axes = _grid(len(legs))
    for i, leg in enumerate(legs):
        ax = axes[i]
        for j, name in enumerate(names[:-1]):
            colour = _ANGLE_COLOURS[j % len(_ANGLE_COLOURS)]
            ax.plot(t[:n], radius[:n, i, j], lw=0.8, color=colour, label=name)
        ax.plot(t[:n], radius[:n, i, -1], lw=1.6, color=tip_colour, label=names[-1])
        if true_joints is not None:
            error = np.linalg.norm(joints[:n, i, -1] - true_joints[:n, i, -1], axis=-1)
            ax.plot(t[:n], error, ".", ms=3, color="#D55E00")
        _log_y(ax)
        ax.set_title(f"{leg}")
        ax.set_ylabel("mm")
        ax.set_xlabel("time (s)")
    title = (
        "uncertainty over time: each joint's 90% ellipsoid, its radius along the widest axis "
        f"({np.sqrt(CHI2_3DOF_90):.2f} sigma)"
    )
    handles, labels = axes[0].get_legend_handles_labels()
    if true_joints is not None:
        title += "\ndots: the tip's actual error against the truth (above its line = outside it)"
        if coverage is not None:
            title += f"; the ellipsoids hold the truth for {coverage:.2f} of all joints"
        handles.append(Line2D([], [], ls="", marker=".", color="#D55E00"))
        labels.append("tip's actual error")
    fig.suptitle(title, fontsize=10)
    _legend_below(fig, handles, labels, ncol=len(labels))
    return fig


def _log_y(ax) -> None:
    """A log y axis labelled in plain numbers (0.5, not 5e-01), between decades too when the
    range is narrow."""
    from matplotlib.ticker import LogFormatter

    class Plain(LogFormatter):
        def __call__(self, x, pos=None):
            return f"{x:g}" if super().__call__(x, pos) else ""

    ax.set_yscale("log")
    ax.yaxis.set_major_formatter(Plain())
    ax.yaxis.set_minor_formatter(Plain(labelOnlyBase=False))


def _plot_angles(joints, t, legs):
    angles = joint_angles(joints)
    names = angle_names(joints.shape[2])
    fig, axes = _grid(len(legs))
    for i, leg in enumerate(legs):
        for j, name in enumerate(names):
            colour = _ANGLE_COLOURS[j % len(_ANGLE_COLOURS)]
            axes[i].plot(t, angles[:, i, j], lw=1, color=colour, label=name)
        axes[i].set_title(f"{leg}")
        axes[i].set_ylabel("angle (deg)")
        axes[i].set_xlabel("time (s)")
    fig.suptitle("joint angles, named by the segments they join (180 deg = straight)", fontsize=10)
    _legend_below(fig, *axes[0].get_legend_handles_labels())
    return fig
