"""`jaxpose plot`: the figures of a run (plots/) and its reprojected skeletons (overlays/).

Figures (PNG, matplotlib's Agg backend): joint errors per leg and joint (with truth), joint
trajectories, tip heights above the fitted ground, the gait diagram (stance/swing per leg),
joint angles per leg; ``gait.json`` holds step frequency, stride length and duty factor per leg.
Everything is drawn into a temporary folder first and moved into place at the end, so a failed
plot leaves the previous figures untouched.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np

from jaxpose.errors import JaxposeError
from jaxpose.io.atomic import write_bytes, write_text
from jaxpose.io.session import Session, load_session
from jaxpose.report.gait import (
    GaitThresholds,
    gait_json,
    gait_summary,
    joint_angles,
    leg_gait,
)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    _pyplot().close(fig)
    return write_bytes(path, buffer.getvalue())


def load_run(session: Session, run_name: str) -> dict[str, np.ndarray]:
    """The arrays of ``runs/RUN/poses.npz`` (a JaxposeError naming the fix if missing)."""
    run_dir = session.run_dir(run_name)
    poses_file = run_dir / "poses.npz"
    if not poses_file.is_file():
        runs = sorted(p.name for p in (session.root / "runs").glob("*") if p.is_dir())
        have = f" Runs here: {', '.join(runs)}." if runs else ""
        raise JaxposeError(
            f"run '{run_name}' has no poses.npz.{have}",
            file=poses_file,
            fix=f"Run `jaxpose track {session.root} --run {run_name}` first (or pick a run).",
        )
    try:
        with np.load(poses_file, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except Exception as e:  # noqa: BLE001 - a damaged file is the user's to fix
        raise JaxposeError(
            f"cannot be read ({type(e).__name__}).",
            file=poses_file,
            fix="Re-run `jaxpose track` with --force.",
        ) from e


def _truth(session: Session) -> dict[str, np.ndarray] | None:
    path = session.truth_dir / "joints.npz"
    if not path.is_file():
        return None
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _to_truth_frame(session: Session, poses: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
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
    return {
        k: (sim.apply(np.asarray(v, float)) if k.startswith("joints") else v)
        for k, v in poses.items()
    }


def _errors(report: dict, poses_true: dict, truth: dict, legs) -> dict[str, dict]:
    """Per-method error summaries: the run's evaluation if present, else computed here."""
    evaluation = report.get("evaluation", {}).get("methods")
    if evaluation:
        return evaluation
    from jaxpose.experiment.evaluate import error_summary, joint_errors, methods_in

    out = {}
    for m in methods_in(poses_true):
        out[m] = error_summary(joint_errors(poses_true[f"joints_{m}"], truth["joints"]), legs)
    return out


def plot_run(
    session_dir: str | Path,
    run_name: str = "default",
    *,
    overlays: bool = True,
    overlay_stills: int = 4,
    thresholds: GaitThresholds = GaitThresholds(),
    progress: Callable[[int, int], None] | None = None,
) -> list[Path]:
    """Draw a run's figures into ``runs/RUN/plots/`` and overlays into ``runs/RUN/overlays/``.

    ``progress(done, total)`` follows the overlay frames (the long part).

    Returns:
        The files written (final paths).
    """
    session = load_session(session_dir)
    run_dir = session.run_dir(run_name)
    poses = load_run(session, run_name)
    report_file = run_dir / "report.json"
    report = json.loads(report_file.read_text()) if report_file.is_file() else {}
    legs = session.animal.legs
    fps = session.recording.fps
    truth = _truth(session)
    poses_true = _to_truth_frame(session, poses) if truth is not None else poses
    joints = poses_true["joints"]
    tracked = np.flatnonzero(np.any(np.isfinite(joints), axis=(1, 2, 3)))
    if tracked.size == 0:
        raise JaxposeError(
            "the run holds no estimated joint in any frame.",
            file=run_dir / "poses.npz",
            fix="Look at its report.json (flagged frames) and re-run `jaxpose track`.",
        )

    written: list[Path] = []
    with tempfile.TemporaryDirectory(prefix=".plots-", dir=run_dir) as tmp:
        plots = Path(tmp) / "plots"
        plots.mkdir()
        t = np.arange(len(joints)) / fps
        if truth is not None and "joints" in truth:
            errors = _errors(report, poses_true, truth, legs)
            _plot_errors(errors, legs, plots / "errors.png")
            _plot_error_time(poses_true, truth["joints"], t, plots / "errors_over_time.png")
        _plot_trajectories(joints, truth, t, legs, plots / "trajectories.png")
        segment = slice(tracked[0], tracked[-1] + 1)  # first to last tracked frame
        gait = _gait(joints, tracked, fps, legs, thresholds)
        gait_out = gait_json(gait) if gait else {"legs": {}}
        contacts_true = None if truth is None else truth.get("contacts")
        if gait:
            _plot_tip_heights(gait, t[segment], legs, plots / "tip_heights.png")
            _plot_gait(gait["contacts"], contacts_true, t, tracked, legs, plots / "gait.png")
        if gait and contacts_true is not None and contacts_true.shape == (len(joints), len(legs)):
            gait_out["truth"] = _truth_gait(contacts_true, truth["joints"], tracked, fps, legs)
            agree = np.mean(gait["contacts"] == contacts_true[segment].astype(bool))
            gait_out["contact_agreement"] = round(float(agree), 4)
        write_text(plots / "gait.json", json.dumps(gait_out, indent=1))
        _plot_angles(joints, t, legs, plots / "joint_angles.png")
        out_overlays = Path(tmp) / "overlays"
        if overlays:
            from jaxpose.io.rigfile import read_rig
            from jaxpose.report.overlays import write_overlays

            if session.calibration_toml.is_file():
                rig = read_rig(session.calibration_toml)[0]
                # overlays use the run's own frame (that of calibration.toml)
                write_overlays(
                    session,
                    rig,
                    poses["joints"],
                    out_overlays,
                    overlay_stills,
                    progress=progress,
                )
        written += _move_into_place(plots, run_dir / "plots")
        if out_overlays.is_dir():
            written += _move_into_place(out_overlays, run_dir / "overlays")
    _print_gait(gait_out)
    return written


def _move_into_place(src: Path, dst: Path) -> list[Path]:
    """Replace folder ``dst`` with ``src`` (old one removed only once the new one is complete)."""
    old = None
    if dst.exists():
        old = dst.with_name(f".{dst.name}.old")
        if old.exists():
            shutil.rmtree(old)
        os.replace(dst, old)
    os.replace(src, dst)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    return sorted(dst.iterdir())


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


def _plot_errors(errors: dict, legs, path: Path) -> Path:
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    methods = list(errors)
    width = 0.8 / max(1, len(methods))
    for k, m in enumerate(methods):
        e = errors[m]
        per_leg = [e["per_leg"][leg]["mean"] if leg in e["per_leg"] else None for leg in legs]
        joints = sorted(e["per_joint"], key=int)
        per_joint = [e["per_joint"][j]["mean"] for j in joints]
        x = np.arange(len(legs)) + k * width
        axes[0].bar(x, _nan(per_leg), width, label=m)
        axes[1].bar(np.arange(len(joints)) + k * width, _nan(per_joint), width, label=m)
    axes[0].set_xticks(np.arange(len(legs)) + 0.4 - width / 2, legs)
    axes[0].set_title("mean joint error per leg")
    axes[1].set_xticks(
        np.arange(len(errors[methods[0]]["per_joint"])) + 0.4 - width / 2,
        [f"joint {j}" for j in sorted(errors[methods[0]]["per_joint"], key=int)],
    )
    axes[1].set_title("mean joint error per joint (0 = root)")
    for ax in axes:
        ax.set_ylabel("mm")
        ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def _nan(values) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in values], float)


def _plot_error_time(poses_true, truth_joints, t, path: Path) -> Path:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(10, 3.5))
    n = min(len(truth_joints), len(t))
    for key in sorted(k for k in poses_true if k.startswith("joints")):
        err = np.linalg.norm(poses_true[key][:n] - truth_joints[:n], axis=-1)
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            ax.plot(t[:n], np.nanmean(err, axis=(1, 2)), label=key.replace("joints_", "") or key)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("mean joint error (mm)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def _grid(n: int):
    plt = _pyplot()
    cols = 4 if n > 4 else n
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(
        rows, cols, figsize=(3.2 * cols, 2.6 * rows), squeeze=False, sharex=True
    )
    return fig, axes.ravel()


def _plot_trajectories(joints, truth, t, legs, path: Path) -> Path:
    fig, axes = _grid(len(legs))
    true_joints = None if truth is None else truth.get("joints")
    for i, leg in enumerate(legs):
        ax = axes[i]
        for d, name in enumerate("xyz"):
            line = ax.plot(t, joints[:, i, -1, d], lw=1, label=f"tip {name}")[0]
            if true_joints is not None and true_joints.shape[1:] == joints.shape[1:]:
                n = min(len(t), len(true_joints))
                ax.plot(t[:n], true_joints[:n, i, -1, d], lw=0.8, ls="--", color=line.get_color())
        ax.set_title(f"{leg} tip (dashed: truth)" if true_joints is not None else f"{leg} tip")
        ax.set_xlabel("s")
        ax.set_ylabel("mm")
    axes[0].legend(fontsize=7)
    for ax in axes[len(legs) :]:
        ax.axis("off")
    fig.tight_layout()
    return _save(fig, path)


def _plot_tip_heights(gait, t, legs, path: Path) -> Path:
    fig, axes = _grid(len(legs))
    height, contacts = gait["tip_height"], gait["contacts"]
    for i, leg in enumerate(legs):
        ax = axes[i]
        ax.plot(t, height[:, i], lw=1, color="k")
        ax.fill_between(
            t,
            0,
            np.nanmax(height[:, i]) if np.any(np.isfinite(height[:, i])) else 1,
            where=contacts[:, i],
            color="tab:green",
            alpha=0.2,
            step="mid",
        )
        ax.set_title(f"{leg} tip height (green: stance)")
        ax.set_ylabel("mm above ground")
        ax.set_xlabel("s")
    for ax in axes[len(legs) :]:
        ax.axis("off")
    fig.tight_layout()
    return _save(fig, path)


def _plot_gait(contacts, contacts_true, t, tracked, legs, path: Path) -> Path:
    plt = _pyplot()
    fig, ax = plt.subplots(
        figsize=(10, 0.45 * len(legs) * (2 if contacts_true is not None else 1) + 1)
    )
    tt = t[tracked[0] : tracked[-1] + 1]
    dt = tt[1] - tt[0] if len(tt) > 1 else 1.0
    rows = []
    for i, leg in enumerate(legs):
        rows.append((leg, contacts[:, i], "black"))
        if contacts_true is not None and contacts_true.shape[1] == len(legs):
            truth = contacts_true[tracked[0] : tracked[-1] + 1, i].astype(bool)
            rows.append((f"{leg} truth", truth, "tab:gray"))
    for k, (_label, stance, colour) in enumerate(rows):
        y = len(rows) - 1 - k
        starts = np.flatnonzero(np.diff(np.concatenate([[0], stance.astype(np.int8)])) == 1)
        stops = np.flatnonzero(np.diff(np.concatenate([stance.astype(np.int8), [0]])) == -1) + 1
        spans = [(tt[a], (b - a) * dt) for a, b in zip(starts, stops, strict=True)]
        ax.broken_barh(spans, (y - 0.35, 0.7), color=colour)
    ax.set_yticks(range(len(rows)), [r[0] for r in rows][::-1])
    ax.set_xlabel("time (s)")
    ax.set_title("gait diagram: bars = stance (tip on the ground), gaps = swing")
    fig.tight_layout()
    return _save(fig, path)


def _plot_angles(joints, t, legs, path: Path) -> Path:
    angles = joint_angles(joints)
    fig, axes = _grid(len(legs))
    for i, leg in enumerate(legs):
        for j in range(angles.shape[2]):
            axes[i].plot(t, angles[:, i, j], lw=1, label=f"joint {j + 1}")
        axes[i].set_title(f"{leg} joint angles")
        axes[i].set_ylabel("deg (180 = straight)")
        axes[i].set_xlabel("s")
    axes[0].legend(fontsize=7)
    for ax in axes[len(legs) :]:
        ax.axis("off")
    fig.tight_layout()
    return _save(fig, path)
