"""What every export needs from a run, read once: joints, names, skeleton, rig, frame rate."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jaxpose.errors import JaxposeError
from jaxpose.io.session import load_session
from jaxpose.record.poses import poses_path
from jaxpose.skeleton import Skeleton

# format -> (module, file name, the packages it needs)
FORMATS: dict[str, tuple[str, str, tuple[str, ...]]] = {
    "nwb": ("jaxpose.export.nwb", "poses.nwb", ("pynwb", "ndx_pose")),
    "c3d": ("jaxpose.export.c3d", "poses.c3d", ("ezc3d",)),
    "netcdf": ("jaxpose.export.netcdf", "poses.nc", ("xarray", "h5netcdf")),
    "angles": ("jaxpose.export.angles", "joint_angles.csv", ()),
}


@dataclass(frozen=True)
class ExportData:
    """A run's poses as the exports see them.

    Attributes:
        joints: ``(frames, legs, J, 3)`` mm in the world frame of the session's
            calibration.toml; NaN = not estimated.
        legs: leg names; ``keypoints`` are ``<leg>_<j>`` (0 = root).
        fps: the capture rate (Hz).
        edges: index pairs into the flat keypoint list (root to tip along each leg).
        rig: ``{camera: {"K", "R", "t", "dist", "size"}}`` (world to camera) or None.
        session_name, run_name, method: where the poses came from (``method`` = the
            poses.npz key).
        cov: ``(frames, legs, J, 3, 3)`` mm², each joint's covariance (the run's
            ``joints_cov``, the uncertainty of ``joints``), or None where the run has none.
        body: ``(frames, B, 3)`` mm, the run's body points (``[keypoints] body``), exported
            after the legs' joints as keypoints of their own names, on no edge, without a
            covariance; None without them.
        body_names: their names.
        skeleton: a skeleton run's skeleton: then ``joints`` are ``(frames, N, 1, 3)``,
            :attr:`keypoints` the node names and :attr:`edges` the animal's edges.
    """

    joints: np.ndarray
    legs: tuple[str, ...]
    fps: float
    rig: dict[str, dict[str, np.ndarray]] | None
    session_name: str
    run_name: str
    method: str
    source: Path
    cov: np.ndarray | None = None
    body: np.ndarray | None = None
    body_names: tuple[str, ...] = ()
    skeleton: Skeleton | None = None

    @property
    def n_joints(self) -> int:
        return self.joints.shape[2]

    @property
    def keypoints(self) -> list[str]:
        if self.skeleton is not None:
            return list(self.skeleton.nodes)
        legs = [f"{leg}_{j}" for leg in self.legs for j in range(self.n_joints)]
        return legs + list(self.body_names)

    @property
    def edges(self) -> np.ndarray:
        n = self.n_joints
        if self.skeleton is not None:
            idx = {k: i for i, k in enumerate(self.skeleton.nodes)}
            pairs = [(idx[a], idx[b]) for a, b in self.skeleton.edges]
            return np.array(pairs, dtype=np.uint8 if len(idx) < 256 else np.uint16)
        pairs = [(i * n + j, i * n + j + 1) for i in range(len(self.legs)) for j in range(n - 1)]
        return np.array(pairs, dtype=np.uint8 if len(self.keypoints) < 256 else np.uint16)

    def flat(self) -> np.ndarray:
        """Joints (then body points) as ``(frames, keypoints, 3)``, in :attr:`keypoints` order."""
        flat = self.joints.reshape(len(self.joints), -1, 3)
        return flat if self.body is None else np.concatenate([flat, self.body], axis=1)

    def flat_cov(self) -> np.ndarray | None:
        """Covariances as ``(frames, keypoints, 3, 3)`` mm² (None without them; NaN for the
        body points)."""
        if self.cov is None:
            return None
        flat = self.cov.reshape(len(self.cov), -1, 3, 3)
        if self.body is None:
            return flat
        none = np.full((len(flat), self.body.shape[1], 3, 3), np.nan)
        return np.concatenate([flat, none], axis=1)

    def rms_std(self) -> np.ndarray | None:
        """Each joint's RMS standard deviation ``sqrt(trace(C) / 3)`` (frames, keypoints) mm."""
        cov = self.flat_cov()
        if cov is None:
            return None
        with np.errstate(invalid="ignore"):
            return np.sqrt(np.trace(cov, axis1=-2, axis2=-1) / 3.0)


def load_export_data(session_dir: str | Path, run_name: str, method: str = "joints") -> ExportData:
    """Read a run's poses and the session's metadata for the exports."""
    from jaxpose.report.plots import load_run

    session = load_session(session_dir)
    poses = load_run(session, run_name)
    source = poses_path(session.run_dir(run_name))
    legs = poses.names.legs if poses.skeleton is not None else session.animal.legs
    # poses.npz's order: the run's answer first, then each method's
    order = ("joints", *(k for k in poses.keys() if k != "joints"))
    arrays = {key: poses.joints_of(key) for key in order}
    joints = pose_array(arrays, method, len(legs), source)
    cov = poses.cov if method == "joints" else None
    if cov is not None and (cov.shape != joints.shape + (3,) or not np.isfinite(cov).any()):
        cov = None
    # the body points ride with the run's final pose (their body pose comes from its roots)
    body = poses.body_points if method == "joints" else None
    if body is not None and (body.ndim != 3 or body.shape[0] != len(joints)):
        body = None
    names = () if body is None else poses.body_point_names
    return ExportData(
        body=None if body is None else np.asarray(body, np.float64),
        body_names=names,
        cov=None if cov is None else np.asarray(cov, np.float64),
        joints=joints,
        legs=tuple(legs),
        fps=float(session.recording.fps),
        rig=_rig(session.calibration_toml),
        session_name=session.root.name,
        run_name=run_name,
        method=method,
        source=source,
        skeleton=poses.skeleton,
    )


def is_pose_name(key: str) -> bool:
    """``joints`` and ``joints_<method>`` name poses; ``joints_cov`` is their covariance."""
    return key == "joints" or (key.startswith("joints_") and key != "joints_cov")


def methods_that_ran(poses: dict[str, np.ndarray], n_legs: int) -> list[str]:
    """The poses.npz keys holding poses ``(frames, legs, J, 3)`` with at least one known joint."""
    return [
        key
        for key, value in poses.items()
        if is_pose_name(key)
        and value.ndim == 4
        and value.shape[1] == n_legs
        and value.shape[3] == 3
        and np.isfinite(value).any()
    ]


def pose_array(poses: dict[str, np.ndarray], method: str, n_legs: int, source: Path) -> np.ndarray:
    """``poses[method]`` as float64, refused unless it is a pose array of a method that ran."""
    ran = methods_that_ran(poses, n_legs)
    have = (
        f"the methods that ran: {', '.join(ran)}"
        if ran
        else "no method of this run has a single known joint"
    )
    pick = "Pick one of those with --method." if ran else None
    rerun = "Re-run `jaxpose track` with --force and read its summary."
    if method not in poses:
        raise JaxposeError(
            f"holds no array '{method}' ({have}).", file=source, key="--method", fix=pick or rerun
        )
    value = poses[method]
    if not is_pose_name(method):
        raise JaxposeError(
            f"'{method}' (shape {value.shape}) is not a pose array: only joints and "
            f"joints_<method> are ({have}).",
            file=source,
            key="--method",
            fix=pick or rerun,
        )
    if value.ndim != 4 or value.shape[1] != n_legs or value.shape[3] != 3:
        raise JaxposeError(
            f"'{method}' has shape {value.shape}, expected (frames, {n_legs}, joints, 3).",
            file=source,
            key=method,
            fix="Re-run `jaxpose track` with --force (the run does not match session.toml).",
        )
    if method not in ran:
        raise JaxposeError(
            f"'{method}' did not run: every joint of its {len(value)} frame(s) is NaN "
            f"({have}); its export would hold no pose.",
            file=source,
            key="--method",
            fix=pick or rerun,
        )
    return np.asarray(value, np.float64)


def _rig(path: Path) -> dict[str, dict[str, np.ndarray]] | None:
    if not path.is_file():
        return None
    import cv2

    from jaxpose.io.rigfile import read_rig

    rig, _ = read_rig(path)
    out = {}
    for i, name in enumerate(rig.names):
        cam = rig[i]
        fx, fy = np.asarray(cam.focal, float)
        cx, cy = np.asarray(cam.center, float)
        out[name] = {
            "K": np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]),
            "R": cv2.Rodrigues(np.asarray(cam.rvec, float))[0],
            "t": np.asarray(cam.tvec, float),
            "dist": np.asarray(cam.dist, float),
            "size": np.asarray(rig.sizes[i] if rig.sizes else (0, 0), np.int64),
        }
    return out


def parse_formats(values: Iterable[str]) -> list[str]:
    """``["nwb,c3d", "angles"]`` -> ``["nwb", "c3d", "angles"]`` (a JaxposeError if unknown)."""
    out: list[str] = []
    for value in values:
        for name in value.split(","):
            name = name.strip().lower()
            if not name:
                continue
            if name not in FORMATS:
                raise JaxposeError(
                    f"unknown export format '{name}'.",
                    key="--to",
                    fix=f"Use one or more of: {', '.join(FORMATS)}.",
                )
            if name not in out:
                out.append(name)
    if not out:
        raise JaxposeError(
            "no export format given.",
            key="--to",
            fix=f"Add --to with one of: {', '.join(FORMATS)}.",
        )
    return out
