"""A run's poses: the one writer and the one reader of poses.npz, poses.csv, body_points.csv.

poses.npz (per DATASET.md): ``joints_<method>`` for each method of the run (the main fit's,
then each variant's), ``joints`` (the run's answer), ``joints_cov``, ``status``, ``steps``,
``cost``, ``evidence`` (what held each leg-frame), then ``body_points`` and
``body_point_names`` where the session declares body points. Every later stage (evaluate,
plots, export, sequence) reads it through :func:`read_poses`; nothing else opens the file.

A run of a skeleton (:mod:`jaxpose.skeleton`: any animal's named nodes) stores its points by
node instead: ``points`` ``(frames, N, 3)`` mm in the skeleton's node order, ``points_<method>``,
``points_cov`` ``(frames, N, 3, 3)`` where kept, ``status``/``steps``/``cost`` ``(frames, N)``,
``node_names`` ``(N,)`` and ``skeleton`` (the skeleton as JSON: nodes, edges, rigid groups,
symmetry, limbs). In memory its :attr:`Poses.joints` are ``(frames, N, 1, 3)`` (each node a
chain of one point), so every stage reads both kinds alike; :attr:`Poses.points` and
:attr:`Poses.point_names` give ``(frames, N, 3)`` and the names of either kind.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from jaxpose.errors import JaxposeError
from jaxpose.io.atomic import atomic_path, save_npz, write_text
from jaxpose.skeleton import Skeleton, skeleton_from_dict

POSES_FILE = "poses.npz"
POSES_CSV = "poses.csv"
BODY_CSV = "body_points.csv"
NOT_TRACKED = -1  # status of a frame outside the tracked range
_METHOD = "joints_"  # poses.npz's key of a method's joints: joints_<method>
_FIXED = (
    "joints",
    "joints_cov",
    "status",
    "steps",
    "cost",
    "evidence",
    "body_points",
    "body_point_names",
)
_POINT = "points_"  # a skeleton run's key of a method's points: points_<method>
_SKELETON_KEYS = ("points", "points_cov", "node_names", "skeleton")


@dataclass(frozen=True)
class Names:
    """What the axes of a run's arrays are called: cameras, chains (the legs) and the joints of
    a chain. :attr:`nodes` is the one place a point's name is made (``<leg>_<joint>``): a
    skeleton's node names replace it."""

    cameras: tuple[str, ...] = ()
    legs: tuple[str, ...] = ()
    joints: tuple[str, ...] = ()
    node_names: tuple[str, ...] = ()

    @classmethod
    def of_skeleton(cls, skeleton: Skeleton, cameras=()) -> Names:
        """A skeleton run's names: each node a chain (``legs``) of one point."""
        return cls(tuple(cameras), skeleton.nodes, ("0",), skeleton.nodes)

    @classmethod
    def of(cls, legs, n_joints: int, cameras=()) -> Names:
        return cls(tuple(cameras), tuple(legs), tuple(str(j) for j in range(n_joints)))

    @property
    def nodes(self) -> tuple[str, ...]:
        """Every point's name, in the order of the flattened ``(legs, joints)`` axes."""
        if self.node_names:
            return self.node_names
        return tuple(f"{leg}_{j}" for leg in self.legs for j in self.joints)


@dataclass(frozen=True)
class Poses:
    """A run's poses over the whole recording.

    Attributes:
        joints: ``(frames, legs, J, 3)`` mm, the run's answer; NaN = not estimated.
        methods: method name -> its joints ``(frames, legs, J, 3)`` (the main fit's methods,
            then each variant's), in the file's order.
        cov: ``(frames, legs, J, 3, 3)`` mm², the covariance of ``joints`` (None: a run from
            before covariances were kept).
        status: ``(frames, legs)`` the solver's status (0 = solved, -1 = not tracked).
        steps: ``(frames, legs)`` solver steps.
        cost: ``(frames, legs)`` the solve's final cost.
        evidence: ``(frames, legs)`` int8, what held each leg-frame
            (:mod:`jaxpose.record.evidence`: 0 observations, a reason code > 0 where the
            priors alone placed it, -1 not tracked, -2 not assessed); None: an older run.
        body_points: ``(frames, B, 3)`` mm, the body points carried by the fitted roots, or
            None where the session declares none.
        body_point_names: their names.
        names: cameras, legs and joints (the session's; not stored in poses.npz).
        skeleton: the skeleton of a skeleton run (its ``joints`` are ``(frames, N, 1, 3)``),
            None in a run of legs.
    """

    joints: np.ndarray
    methods: Mapping[str, np.ndarray] = field(default_factory=dict)
    cov: np.ndarray | None = None
    status: np.ndarray | None = None
    steps: np.ndarray | None = None
    cost: np.ndarray | None = None
    evidence: np.ndarray | None = None
    body_points: np.ndarray | None = None
    body_point_names: tuple[str, ...] = ()
    names: Names = Names()
    skeleton: Skeleton | None = None

    @property
    def points(self) -> np.ndarray:
        """Every point ``(frames, points, 3)`` mm, in :attr:`point_names`' order."""
        return self.joints.reshape(self.joints.shape[0], -1, 3)

    @property
    def point_names(self) -> tuple[str, ...]:
        """Every point's name: the skeleton's nodes, or ``<leg>_<joint>``."""
        return self.skeleton.nodes if self.skeleton is not None else self.names.nodes

    @classmethod
    def empty(cls, n_frames: int, names: Names, methods) -> Poses:
        """A whole recording before anything is tracked (NaN, status not tracked)."""
        shape = (n_frames, len(names.legs), len(names.joints), 3)
        return cls(
            joints=np.full(shape, np.nan),
            methods={m: np.full(shape, np.nan) for m in methods},
            cov=np.full((*shape, 3), np.nan),
            status=np.full(shape[:2], NOT_TRACKED, dtype=np.int64),
            steps=np.zeros(shape[:2], dtype=np.int64),
            cost=np.full(shape[:2], np.nan),
            evidence=np.full(shape[:2], NOT_TRACKED, dtype=np.int8),
            names=names,
        )

    @property
    def n_frames(self) -> int:
        return int(self.joints.shape[0])

    def keys(self) -> tuple[str, ...]:
        """The names of the joint arrays as poses.npz (and ``--method``) calls them:
        ``joints_<method>`` for each method, then ``joints``."""
        return (*(_METHOD + m for m in self.methods), "joints")

    def joints_of(self, key: str) -> np.ndarray:
        """The joints a poses.npz key names (``joints`` or ``joints_<method>``).

        Raises:
            KeyError: no such array in this run.
        """
        if key == "joints":
            return self.joints
        if key.startswith(_METHOD) and key[len(_METHOD) :] in self.methods:
            return self.methods[key[len(_METHOD) :]]
        raise KeyError(key)

    def map_points(
        self, points: Callable[[np.ndarray], np.ndarray], cov: Callable[[np.ndarray], np.ndarray]
    ) -> Poses:
        """The same poses with ``points`` applied to every joints array and ``cov`` to the
        covariances (a change of frame; the body points are left as they are)."""
        return dataclasses.replace(
            self,
            joints=points(self.joints),
            methods={m: points(v) for m, v in self.methods.items()},
            cov=None if self.cov is None else cov(self.cov),
        )

    def to_arrays(self) -> dict[str, np.ndarray]:
        """poses.npz's arrays, in the file's order."""
        if self.skeleton is not None:
            return self._skeleton_arrays()
        out = {_METHOD + m: v for m, v in self.methods.items()}
        out["joints"] = self.joints
        for key, value in (
            ("joints_cov", self.cov),
            ("status", self.status),
            ("steps", self.steps),
            ("cost", self.cost),
            ("evidence", self.evidence),
        ):
            if value is not None:
                out[key] = value
        if self.body_points is not None:
            out["body_points"] = self.body_points
            out["body_point_names"] = np.array(self.body_point_names)
        return out

    def _skeleton_arrays(self) -> dict[str, np.ndarray]:
        out = {_POINT + m: v[:, :, 0] for m, v in self.methods.items()}
        out["points"] = self.joints[:, :, 0]
        if self.cov is not None:
            out["points_cov"] = self.cov[:, :, 0]
        for key, value in (("status", self.status), ("steps", self.steps), ("cost", self.cost)):
            if value is not None:
                out[key] = value
        out["node_names"] = np.array(self.skeleton.nodes)
        out["skeleton"] = np.array(json.dumps(self.skeleton.to_dict()))
        return out

    @classmethod
    def _from_skeleton_arrays(cls, arrays: Mapping[str, np.ndarray], names: Names | None):
        skeleton = skeleton_from_dict(json.loads(str(arrays["skeleton"])))
        cameras = () if names is None else names.cameras
        cov = arrays.get("points_cov")
        return cls(
            joints=arrays["points"][:, :, None],
            methods={
                k[len(_POINT) :]: v[:, :, None]
                for k, v in arrays.items()
                if k.startswith(_POINT) and k != "points_cov"
            },
            cov=None if cov is None else cov[:, :, None],
            status=arrays.get("status"),
            steps=arrays.get("steps"),
            cost=arrays.get("cost"),
            names=Names.of_skeleton(skeleton, cameras),
            skeleton=skeleton,
        )

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], names: Names | None = None) -> Poses:
        """Poses from poses.npz's arrays (the inverse of :meth:`to_arrays`).

        Raises:
            KeyError: an array is missing (``joints``) or not one of poses.npz's.
        """
        if "skeleton" in arrays:
            fixed = (*_SKELETON_KEYS, "status", "steps", "cost")
            unknown = [k for k in arrays if k not in fixed and not k.startswith(_POINT)]
            if unknown:
                raise KeyError(", ".join(unknown))
            return cls._from_skeleton_arrays(arrays, names)
        unknown = [k for k in arrays if k not in _FIXED and not k.startswith(_METHOD)]
        if unknown:
            raise KeyError(", ".join(unknown))
        joints = arrays["joints"]
        if names is None:
            names = Names.of(tuple(f"leg{i}" for i in range(joints.shape[1])), joints.shape[2])
        body = arrays.get("body_points")
        return cls(
            joints=joints,
            methods={
                k[len(_METHOD) :]: v
                for k, v in arrays.items()
                if k.startswith(_METHOD) and k != "joints_cov"
            },
            cov=arrays.get("joints_cov"),
            status=arrays.get("status"),
            steps=arrays.get("steps"),
            cost=arrays.get("cost"),
            evidence=arrays.get("evidence"),
            body_points=body,
            body_point_names=()
            if body is None
            else tuple(str(n) for n in arrays.get("body_point_names", ())),
            names=names,
        )


def poses_path(run_dir: Path) -> Path:
    return Path(run_dir) / POSES_FILE


def write_poses(run_dir: Path, poses: Poses) -> Path:
    """poses.npz, atomically."""
    return save_npz(poses_path(run_dir), **poses.to_arrays())


def read_poses(run_dir: Path, names: Names | None = None) -> Poses:
    """A run's poses.npz (``names``: the session's cameras, legs and joints).

    Raises:
        JaxposeError: the run has no poses.npz (naming the session's runs and the command that
            makes it), or the file cannot be read.
    """
    run_dir = Path(run_dir)
    path = poses_path(run_dir)
    if not path.is_file():
        runs = sorted(p.name for p in run_dir.parent.glob("*") if p.is_dir())
        have = f" Runs here: {', '.join(runs)}." if runs else ""
        raise JaxposeError(
            f"run '{run_dir.name}' has no poses.npz.{have}",
            file=path,
            fix=f"Run `jaxpose track {run_dir.parent.parent} --run {run_dir.name}` first "
            "(or pick a run).",
        )
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        if "skeleton" in arrays:
            return Poses.from_arrays(arrays, names)
        joints = arrays["joints"]
        if names is not None and len(names.joints) != joints.shape[2]:
            names = Names.of(names.legs, joints.shape[2], names.cameras)
        return Poses.from_arrays(arrays, names)
    except Exception as e:  # noqa: BLE001 - a damaged file is the user's to fix
        raise JaxposeError(
            f"cannot be read ({type(e).__name__}: {e}).",
            file=path,
            fix="Re-run `jaxpose track` with --force.",
        ) from e


def _cell(v: float) -> str:
    """A CSV cell: mm to 1e-6, empty for NaN."""
    return "" if not np.isfinite(v) else f"{v:.6f}"


def poses_csv_text(poses: Poses) -> str:
    """One row per frame and joint: frame, leg, joint, x, y, z, status, steps, cost, std_x,
    std_y, std_z (mm, the square roots of ``joints_cov``'s diagonal), then x_<method>,
    y_<method>, z_<method> for each method (empty cell = NaN). A skeleton run's rows are per
    frame and node: frame, node (its name), then the same columns."""
    buf = io.StringIO()
    _write_poses_csv_rows(buf, poses)
    return buf.getvalue()


def _write_poses_csv_rows(out, poses: Poses, frames_per_block: int = 256) -> None:
    """:func:`poses_csv_text`'s rows written to ``out`` a block of frames at a time, so that
    a long run's CSV is never held whole (its text is ~50 times its poses)."""
    methods = list(poses.methods)
    nodes = poses.skeleton is not None
    where = ["frame", "node"] if nodes else ["frame", "leg", "joint"]
    header = [*where, "x", "y", "z", "status", "steps", "cost"]
    header += ["std_x", "std_y", "std_z"]
    for m in methods:
        header += [f"x_{m}", f"y_{m}", f"z_{m}"]
    csv.writer(out, lineterminator="\n").writerow(header)
    n_frames, n_legs, n_joints, _ = poses.joints.shape
    # x y z status steps cost std (3) and 3 per method: %.6f is _cell's format, %d int()'s
    row_format = ",".join(["%.6f"] * 3 + ["%d", "%d", "%.6f"] + ["%.6f"] * (3 + 3 * len(methods)))
    labels = [
        f"{leg}," if nodes else f"{leg},{j}," for leg in poses.names.legs for j in range(n_joints)
    ]
    for t0 in range(0, n_frames, frames_per_block):
        t1 = min(t0 + frames_per_block, n_frames)
        numbers = _csv_numbers(poses, methods, t0, t1).tolist()
        # the number cells alone go through the replacement: a leg's name may hold "nan"
        text = "\n".join(row_format % tuple(row) for row in numbers)
        cells = text.replace("nan", "").replace("-inf", "").replace("inf", "").split("\n")
        prefixes = (f"{t}," + label for t in range(t0, t1) for label in labels)
        out.write("".join(p + c + "\n" for p, c in zip(prefixes, cells, strict=True)))


def _csv_numbers(poses: Poses, methods: list[str], t0: int, t1: int) -> np.ndarray:
    """Frames ``t0..t1``'s number cells of poses.csv, one row per frame and joint."""
    n_legs, n_joints = poses.joints.shape[1:3]
    rows = (t1 - t0) * n_legs * n_joints
    joints = poses.joints[t0:t1].reshape(rows, 3)
    if poses.cov is None:
        std = np.full_like(joints, np.nan)
    else:
        var = np.diagonal(poses.cov[t0:t1], axis1=-2, axis2=-1).reshape(rows, 3)
        std = np.sqrt(np.clip(var, 0.0, None))

    def per_joint(a):
        return np.repeat(np.asarray(a[t0:t1]).reshape(-1), n_joints)[:, None]

    columns = [joints, per_joint(poses.status), per_joint(poses.steps), per_joint(poses.cost)]
    columns += [std, *(poses.methods[m][t0:t1].reshape(rows, 3) for m in methods)]
    return np.concatenate([np.asarray(c, float) for c in columns], axis=1)


def write_poses_csv(run_dir: Path, poses: Poses) -> Path:
    """poses.csv (:func:`poses_csv_text`), atomically, written a block of frames at a time."""
    path = Path(run_dir) / POSES_CSV
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="") as f:
            _write_poses_csv_rows(f, poses)
            f.flush()
            os.fsync(f.fileno())
    return path


def write_body_points_csv(run_dir: Path, poses: Poses) -> Path:
    """body_points.csv: one row per frame and body point: frame, point, x, y, z (mm; empty
    cells where the frame has no body pose)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["frame", "point", "x", "y", "z"])
    for t, frame in enumerate(poses.body_points):
        for name, p in zip(poses.body_point_names, frame, strict=True):
            w.writerow([t, name, *(_cell(v) for v in p)])
    return write_text(Path(run_dir) / BODY_CSV, buf.getvalue())
