"""2D keypoints from DeepLabCut or SLEAP: ``keypoints/<camera>.csv | .h5 | .analysis.h5``.

Read into the fitter's layout: points ``(frames, cams, legs, J, 2)`` px (NaN = none) and
confidences ``(frames, cams, legs, J)`` (0 = none), using the session's ``[keypoints]`` table
(which body part is which joint, root→tip per leg; below ``min_likelihood`` = missing).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jaxpose.errors import JaxposeError
from jaxpose.io.session import KeypointsSpec, Session


@dataclass(frozen=True)
class Keypoints:
    """2D detections of a session.

    Attributes:
        points: ``(frames, cams, legs, J, 2)`` px, NaN where not detected (or too unsure).
        confidence: ``(frames, cams, legs, J)`` in [0, 1], 0 where not detected.
    """

    points: np.ndarray
    confidence: np.ndarray

    @property
    def n_frames(self) -> int:
        return self.points.shape[0]


@dataclass(frozen=True)
class PartTable:
    """One camera's detections per body part: ``(frames, parts, 3)`` of x, y, likelihood."""

    parts: tuple[str, ...]
    values: np.ndarray


def _dlc_error(path: Path, problem: str) -> JaxposeError:
    return JaxposeError(problem, file=path, fix="Re-export it from DeepLabCut (CSV or .h5).")


def read_dlc_csv(path: str | Path) -> PartTable:
    """A DeepLabCut CSV: header rows scorer, (individuals,) bodyparts, coords; then one row a frame.

    Multi-animal files (an ``individuals`` row) keep the first individual.
    """
    path = Path(path)
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = [r for r in csv.reader(f) if r]
    except (OSError, UnicodeDecodeError) as e:
        raise _dlc_error(path, f"cannot be read ({e}).") from e
    heads = {}
    for i, r in enumerate(rows[:4]):
        name = r[0].strip().lower()
        if name not in ("scorer", "individuals", "bodyparts", "coords"):
            break
        heads[name] = i
    if "bodyparts" not in heads or "coords" not in heads:
        raise _dlc_error(
            path, "is not a DeepLabCut CSV: expected header rows scorer, bodyparts, coords."
        )
    parts_row = [c.strip() for c in rows[heads["bodyparts"]][1:]]
    coords_row = [c.strip() for c in rows[heads["coords"]][1:]]
    individuals = None
    if "individuals" in heads:
        individuals = [c.strip() for c in rows[heads["individuals"]][1:]]
    if len(parts_row) != len(coords_row) or not set(coords_row) <= {"x", "y", "likelihood"}:
        raise _dlc_error(path, "the coords header row must list x, y, likelihood per body part.")
    keep = [
        i for i in range(len(parts_row)) if individuals is None or individuals[i] == individuals[0]
    ]
    parts: list[str] = []
    for i in keep:
        if parts_row[i] not in parts:
            parts.append(parts_row[i])
    column = {(parts_row[i], coords_row[i]): i for i in keep}
    body = rows[max(heads.values()) + 1 :]
    data = np.full((len(body), len(parts), 3), np.nan)
    for r, row in enumerate(body):
        cells = row[1:]
        for p, part in enumerate(parts):
            for k, coord in enumerate(("x", "y", "likelihood")):
                i = column.get((part, coord))
                if i is None or i >= len(cells) or not cells[i].strip():
                    continue
                try:
                    data[r, p, k] = float(cells[i])
                except ValueError:
                    raise _dlc_error(
                        path, f"row {r + 1} column {i + 2} is not a number: {cells[i]!r}."
                    ) from None
    if not np.any(np.isfinite(data[..., 2])) and data.size:
        data[..., 2] = np.where(np.isfinite(data[..., 0]), 1.0, np.nan)
    return PartTable(tuple(parts), data)


def read_dlc_h5(path: str | Path) -> PartTable:
    """A DeepLabCut ``.h5`` (a pandas table with the CSV's column levels); needs pandas+PyTables."""
    path = Path(path)
    try:
        import pandas as pd
    except ImportError:
        raise JaxposeError(
            "reading DeepLabCut .h5 files needs pandas and PyTables.",
            file=path,
            fix="pip install pandas tables, or export the detections as CSV.",
        ) from None
    try:
        frame = pd.read_hdf(path)
    except ImportError:
        raise JaxposeError(
            "reading DeepLabCut .h5 files needs PyTables.",
            file=path,
            fix="pip install tables, or export the detections as CSV.",
        ) from None
    except (OSError, ValueError, KeyError) as e:
        raise _dlc_error(path, f"cannot be read as a DeepLabCut table ({e}).") from e
    names = list(frame.columns.names)
    if "bodyparts" not in names or "coords" not in names:
        raise _dlc_error(path, "has no bodyparts/coords column levels.")
    cols = frame.columns
    if "individuals" in names:
        first = cols.get_level_values("individuals")[0]
        frame = frame.loc[:, cols.get_level_values("individuals") == first]
        cols = frame.columns
    parts_level = list(cols.get_level_values("bodyparts"))
    coords_level = list(cols.get_level_values("coords"))
    parts = list(dict.fromkeys(parts_level))
    values = frame.to_numpy(dtype=float)
    data = np.full((values.shape[0], len(parts), 3), np.nan)
    for i, (part, coord) in enumerate(zip(parts_level, coords_level, strict=True)):
        if coord in ("x", "y", "likelihood"):
            data[:, parts.index(part), ("x", "y", "likelihood").index(coord)] = values[:, i]
    return PartTable(tuple(parts), data)


def read_sleap_analysis(path: str | Path) -> PartTable:
    """A SLEAP analysis file (``tracks``, ``node_names``, ``point_scores``; first track)."""
    path = Path(path)
    try:
        import h5py
    except ImportError:
        raise JaxposeError(
            "reading SLEAP analysis files needs h5py.",
            file=path,
            fix="pip install h5py, or export the detections as a DeepLabCut CSV.",
        ) from None
    try:
        with h5py.File(path, "r") as f:
            tracks = np.asarray(f["tracks"], dtype=float)  # (tracks, 2, nodes, frames)
            names = [n.decode() if isinstance(n, bytes) else str(n) for n in f["node_names"]]
            scores = np.asarray(f["point_scores"], dtype=float) if "point_scores" in f else None
    except (OSError, KeyError) as e:
        raise JaxposeError(
            f"is not a SLEAP analysis file ({e}).",
            file=path,
            fix="Export it with `sleap-convert --format analysis`.",
        ) from e
    if tracks.ndim != 4 or tracks.shape[1] != 2 or tracks.shape[2] != len(names):
        raise JaxposeError(
            f"tracks has shape {list(tracks.shape)}, expected [tracks, 2, nodes, frames].",
            file=path,
        )
    xy = np.transpose(tracks[0], (2, 1, 0))  # frames, nodes, 2
    if scores is None:
        conf = np.where(np.isfinite(xy[..., 0]), 1.0, np.nan)
    else:
        conf = np.transpose(scores[0], (1, 0))
    return PartTable(tuple(names), np.concatenate([xy, conf[..., None]], axis=-1))


def keypoint_file(session: Session, camera: str) -> Path | None:
    """``keypoints/<camera>.csv``, ``.h5`` or ``.analysis.h5``, whichever exists first."""
    for name in (f"{camera}.csv", f"{camera}.h5", f"{camera}.analysis.h5"):
        p = session.root / "keypoints" / name
        if p.is_file():
            return p
    return None


def read_part_table(path: str | Path) -> PartTable:
    """Any supported keypoint file, by its suffix."""
    path = Path(path)
    if path.name.endswith(".analysis.h5"):
        return read_sleap_analysis(path)
    if path.suffix == ".h5":
        return read_dlc_h5(path)
    if path.suffix == ".csv":
        return read_dlc_csv(path)
    raise JaxposeError("is not a keypoint file (.csv, .h5, .analysis.h5).", file=path)


def to_joints(
    table: PartTable, spec: KeypointsSpec, legs: tuple[str, ...], n_joints: int, file=None
) -> tuple[np.ndarray, np.ndarray]:
    """Map body parts to joints: ``(frames, legs, J, 2)`` points and ``(frames, legs, J)`` conf."""
    frames = table.values.shape[0]
    points = np.full((frames, len(legs), n_joints, 2), np.nan)
    conf = np.zeros((frames, len(legs), n_joints))
    for leg, parts in spec.parts.items():
        if leg not in legs:
            continue
        li = legs.index(leg)
        missing = [p for p in parts if p not in table.parts]
        if missing:
            raise JaxposeError(
                f"has no body part(s) {', '.join(missing)} (listed for leg {leg}); "
                f"it has {', '.join(table.parts[:8])}{' ...' if len(table.parts) > 8 else ''}.",
                file=file,
                key=f"keypoints.{leg}",
                fix="Fix the names in session.toml [keypoints].",
            )
        for j, part in enumerate(parts[:n_joints]):
            v = table.values[:, table.parts.index(part)]
            like = np.nan_to_num(v[:, 2], nan=0.0)
            ok = np.all(np.isfinite(v[:, :2]), axis=-1) & (like >= spec.min_likelihood)
            points[ok, li, j] = v[ok, :2]
            conf[ok, li, j] = np.clip(like[ok], 0.0, 1.0)
    return points, conf


def read_keypoints(session: Session, frames: int | None = None) -> Keypoints | None:
    """The session's keypoints for every camera (a camera without a file has none).

    Args:
        session: with a ``[keypoints]`` table (else None is returned).
        frames: pad or cut to this many frames (default: the longest file).

    Returns:
        Keypoints, or None when session.toml has no ``[keypoints]`` or no file exists.
    """
    spec = session.keypoints
    if spec is None:
        return None
    legs, n_joints = tuple(session.animal.legs), session.animal.joints_per_leg
    per_cam: list[tuple[np.ndarray, np.ndarray] | None] = []
    for cam in session.cameras:
        path = keypoint_file(session, cam)
        if path is None:
            per_cam.append(None)
            continue
        per_cam.append(to_joints(read_part_table(path), spec, legs, n_joints, file=path))
    if all(p is None for p in per_cam):
        return None
    n = frames if frames is not None else max(p[0].shape[0] for p in per_cam if p is not None)
    points = np.full((n, session.n_cams, len(legs), n_joints, 2), np.nan)
    conf = np.zeros((n, session.n_cams, len(legs), n_joints))
    for c, p in enumerate(per_cam):
        if p is None:
            continue
        k = min(n, p[0].shape[0])
        points[:k, c], conf[:k, c] = p[0][:k], p[1][:k]
    return Keypoints(points, conf)
