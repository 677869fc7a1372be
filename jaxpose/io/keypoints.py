"""2D keypoints from DeepLabCut, SLEAP or Lightning Pose: ``keypoints/<camera>.<suffix>``.

Files are read by ``movement`` (the neuroinformatics toolbox's loaders: DeepLabCut CSV and
``.h5``, SLEAP ``.slp`` and analysis ``.h5``, Lightning Pose CSV, all into one poses dataset),
then checked here and mapped into the fitter's layout: points ``(frames, cams, legs, J, 2)``
px (NaN = none) and confidences ``(frames, cams, legs, J)`` (0 = none), using the session's
``[keypoints]`` table (which body part is which joint, root→tip per leg; below
``min_likelihood`` = missing).
"""

from __future__ import annotations

import csv
import difflib
import itertools
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from jaxpose.errors import JaxposeError
from jaxpose.io.pose_formats import likelihood_in_range, load_pose_arrays, place_rows
from jaxpose.io.pose_formats import where_row as _where
from jaxpose.io.session import KeypointsSpec, Session

SUFFIXES = (".csv", ".h5", ".analysis.h5", ".slp")
"""Keypoint file suffixes, in the order they are looked for."""

_COORDS = ("x", "y", "likelihood")


@dataclass(frozen=True)
class Keypoints:
    """2D detections of a session.

    Attributes:
        points: ``(frames, cams, legs, J, 2)`` px, NaN where not detected (or too unsure).
        confidence: ``(frames, cams, legs, J)`` in [0, 1], 0 where not detected.
        warnings: what the reader noticed but accepted (a body part never above the
            likelihood threshold, a camera without a file), one sentence each, file named.
        body_names: the body points of ``[keypoints] body`` (parts on no leg).
        body_points: ``(frames, cams, B, 2)`` px of those, NaN where not detected.
        body_confidence: ``(frames, cams, B)``, 0 where not detected.
    """

    points: np.ndarray
    confidence: np.ndarray
    warnings: tuple[str, ...] = ()
    body_names: tuple[str, ...] = ()
    body_points: np.ndarray | None = None
    body_confidence: np.ndarray | None = None

    def __post_init__(self):
        if self.body_points is None:  # no body points: empty arrays of the right layout
            n, cams = self.points.shape[:2]
            object.__setattr__(self, "body_points", np.zeros((n, cams, 0, 2)))
            object.__setattr__(self, "body_confidence", np.zeros((n, cams, 0)))

    @property
    def n_frames(self) -> int:
        return self.points.shape[0]


@dataclass(frozen=True)
class PartTable:
    """One camera's detections per body part: ``(frames, parts, 3)`` of x, y, likelihood.

    Row ``k`` is frame ``k`` (placed by the file's frame numbers). ``rows``: each frame's data
    row in the file (-1 = the file has none: NaN), None where rows are frames.
    """

    parts: tuple[str, ...]
    values: np.ndarray
    header_lines: int = 0
    notes: tuple[str, ...] = field(default=())
    rows: np.ndarray | None = None

    def where(self, frame: int) -> str:
        """Where frame ``frame`` is: its file line for CSVs, else the frame."""
        row = frame if self.rows is None else int(self.rows[frame])
        if self.header_lines and row >= 0:
            return f"line {row + self.header_lines + 1} (frame {frame})"
        return f"frame {frame}"


def _software(path: Path) -> str:
    name = path.name.lower()
    if name.endswith(".analysis.h5") or name.endswith(".slp"):
        return "SLEAP"
    if name.endswith(".h5") or name.endswith(".csv"):
        return "DeepLabCut"  # Lightning Pose writes the same CSV layout
    raise JaxposeError(
        f"is not a keypoint file ({', '.join(SUFFIXES)}).",
        file=path,
        fix="Export the detections as a DeepLabCut CSV/.h5 or a SLEAP .slp/analysis .h5.",
    )


def _csv_header(path: Path) -> tuple[int, list[str] | None]:
    """The number of header lines of a DeepLabCut CSV and its coords row (None: no such row)."""
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(itertools.islice(csv.reader(f), 4))
    except (OSError, UnicodeDecodeError) as e:
        raise JaxposeError(f"cannot be read ({e}).", file=path) from e
    names = [r[0].strip().lower() if r else "" for r in rows]
    if "bodyparts" not in names or "coords" not in names:
        raise JaxposeError(
            "is not a DeepLabCut CSV: expected header rows scorer, bodyparts, coords.",
            file=path,
            fix="Export the detections from DeepLabCut (or Lightning Pose) as CSV.",
        )
    coords_at = names.index("coords")
    return coords_at + 1, [c.strip() for c in rows[coords_at][1:]]


def read_part_table(path: str | Path, individual: str | None = None) -> PartTable:
    """Any supported keypoint file, by its suffix, through ``movement``'s loaders; frames
    placed by their numbers (see :mod:`jaxpose.io.pose_formats`).

    Args:
        individual: the animal to read from a file that names several
            (``[keypoints] individual``).

    Raises:
        JaxposeError: unreadable, not a pose file, a cell that is not a number (its file line
            and body part named), a coordinate that is infinite, a CSV without a likelihood
            column, a likelihood outside [0, 1], a row index that is no frame number or a
            frame on two rows, several individuals and none (or an absent one) chosen.
    """
    path = Path(path)
    software = _software(path)
    header_lines = 0
    if path.suffix.lower() == ".csv":
        header_lines, coords = _csv_header(path)
        if coords is not None and "likelihood" not in coords:
            raise JaxposeError(
                "has no likelihood column (its coords row lists "
                f"{', '.join(sorted(set(coords)))}); jaxpose needs x, y, likelihood per "
                "body part to weigh and gate the detections.",
                file=path,
                key="coords",
                fix="Export the network's predictions (they carry likelihoods), or add a "
                "likelihood column of 1.0 per body part if every detection is to be trusted.",
            )
    arrays = load_pose_arrays(path, software, header_lines, individual)
    parts = arrays.parts
    where = (header_lines, arrays.frames)
    position = _as_numbers(arrays.position, path, parts, where, ("x", "y"), axis_coord=1)
    confidence = _as_numbers(arrays.confidence[:, None], path, parts, where, ("likelihood",), 1)
    values = np.concatenate([np.moveaxis(position, 1, 2), np.moveaxis(confidence, 1, 2)], -1)
    bad = np.isinf(values)
    if bad.any():
        t, p, k = np.argwhere(bad)[0]
        raise JaxposeError(
            f"{_where(t, *where)}, body part '{parts[p]}' {_COORDS[k]}: "
            f"{values[t, p, k]} is not a finite number ({int(bad.sum())} such cells).",
            file=path,
            key=f"{parts[p]}.{_COORDS[k]}",
            fix="Remove or blank those cells (an empty cell = not detected).",
        )
    values, notes = likelihood_in_range(values, parts, path, software, where)
    if individual is not None and arrays.individual is None:
        notes.append(
            f"{path.name} names no individuals: its one animal is taken for "
            f"'{individual}' ([keypoints] individual)."
        )
    if arrays.frames is None:
        return PartTable(parts, values, header_lines, tuple(notes))
    placed, rows, frame_notes = place_rows(values, arrays.frames, path)
    return PartTable(parts, placed, header_lines, tuple(notes + frame_notes), rows)


def _as_numbers(arr, path, parts, where, coords, axis_coord) -> np.ndarray:
    try:
        return np.asarray(arr, dtype=float)
    except (TypeError, ValueError):
        pass
    flat = np.asarray(arr, dtype=object)
    for index in np.ndindex(flat.shape):
        try:
            float(flat[index])
        except (TypeError, ValueError):
            t, k, p = index[0], index[axis_coord], index[2]
            raise JaxposeError(
                f"{_where(t, *where)}, body part '{parts[p]}' {coords[k]}: "
                f"{flat[index]!r} is not a number.",
                file=path,
                key=f"{parts[p]}.{coords[k]}",
                fix="Fix or blank that cell (an empty cell = not detected), or re-export it.",
            ) from None
    return np.asarray(arr, dtype=float)  # pragma: no cover (every cell converted above)


def keypoint_file(session: Session, camera: str) -> Path | None:
    """``keypoints/<camera>`` with the first suffix of :data:`SUFFIXES` that exists."""
    for suffix in SUFFIXES:
        p = session.root / "keypoints" / f"{camera}{suffix}"
        if p.is_file():
            return p
    return None


def to_joints(
    table: PartTable,
    spec: KeypointsSpec,
    legs: tuple[str, ...],
    n_joints: int,
    file=None,
    image_size: tuple[int, int] | None = None,
) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Map body parts to joints.

    Returns:
        ``(frames, legs, J, 2)`` points, ``(frames, legs, J)`` confidences and warnings.

    Raises:
        JaxposeError: a listed body part missing from the file (with the closest names), or a
            confident detection far outside the image (``image_size`` (w, h) given).
    """
    frames = table.values.shape[0]
    points = np.full((frames, len(legs), n_joints, 2), np.nan)
    conf = np.zeros((frames, len(legs), n_joints))
    notes: list[str] = []
    for leg, parts in spec.parts.items():
        if leg not in legs:
            continue
        li = legs.index(leg)
        labels = [f"leg {leg} joint {j}" for j in range(len(parts))]
        owner, key = f"leg {leg}", f"keypoints.{leg}"
        pts, cf, leg_notes = _map_parts(
            table, parts[:n_joints], labels, owner, key, spec, file, image_size
        )
        points[:, li, : pts.shape[1]], conf[:, li, : pts.shape[1]] = pts, cf
        notes += leg_notes
    return points, conf, notes


def to_body(
    table: PartTable, spec: KeypointsSpec, file=None, image_size: tuple[int, int] | None = None
) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """The body points of ``spec.body``: ``(frames, B, 2)`` px, ``(frames, B)`` confidences
    and warnings (raises as :func:`to_joints` does)."""
    labels = ["a body point"] * len(spec.body)
    return _map_parts(
        table, spec.body, labels, "the body", "keypoints.body", spec, file, image_size
    )


def _map_parts(table, parts, labels, owner, key, spec, file, image_size):
    frames = table.values.shape[0]
    points = np.full((frames, len(parts), 2), np.nan)
    conf = np.zeros((frames, len(parts)))
    notes: list[str] = []
    missing = [p for p in parts if p not in table.parts]
    if missing:
        hints = []
        for p in missing:
            close = _closest(p, table.parts)
            hints.append(f"'{p}'" + (f" (did you mean '{close}'?)" if close else ""))
        raise JaxposeError(
            f"has no body part {', '.join(hints)} (listed for {owner}); it has "
            f"{', '.join(table.parts[:8])}{' ...' if len(table.parts) > 8 else ''}.",
            file=file,
            key=key,
            fix="Fix the names in session.toml [keypoints].",
        )
    for k, (part, label) in enumerate(zip(parts, labels, strict=True)):
        v = table.values[:, table.parts.index(part)]
        like = np.nan_to_num(v[:, 2], nan=0.0)
        ok = np.all(np.isfinite(v[:, :2]), axis=-1) & (like >= spec.min_likelihood)
        if frames and not ok.any():
            notes.append(
                f"{Path(file).name if file else 'keypoints'}: body part '{part}' ({label}) "
                f"is never detected above min_likelihood {spec.min_likelihood} (best "
                f"{like.max():.2f}); that view never sees it."
            )
        if image_size is not None:
            _check_inside(v, ok, image_size, file, part, table)
        points[ok, k] = v[ok, :2]
        conf[ok, k] = np.clip(like[ok], 0.0, 1.0)
    return points, conf, notes


def _closest(name: str, options: tuple[str, ...]) -> str | None:
    """The option that differs from ``name`` only in case and punctuation, else difflib's."""

    def key(s: str) -> str:
        return "".join(ch for ch in s.lower() if ch.isalnum())

    same = [o for o in options if key(o) == key(name)]
    if same:
        return same[0]
    close = difflib.get_close_matches(name, options, n=1)
    return close[0] if close else None


def _check_inside(v, ok, image_size, file, part, table: PartTable) -> None:
    """A used detection must lie near the image: a margin of one image size either side."""
    w, h = image_size
    x, y = v[:, 0], v[:, 1]
    far = ok & ((x < -w) | (x > 2 * w) | (y < -h) | (y > 2 * h))
    if far.any():
        t = int(np.argmax(far))
        raise JaxposeError(
            f"{table.where(t)}, body part '{part}': ({x[t]:.6g}, {y[t]:.6g}) px lies "
            f"far outside the {w}x{h} image ({int(far.sum())} such detections).",
            file=file,
            key=part,
            fix="Check that this file belongs to this camera and is in pixels; blank bad cells.",
        )


def read_keypoints(
    session: Session,
    frames: int | None = None,
    image_sizes: tuple[tuple[int, int], ...] | None = None,
) -> Keypoints | None:
    """The session's keypoints for every camera (a camera without a file has none).

    Args:
        session: with a ``[keypoints]`` table (else None is returned).
        frames: the recording's frame count; every file must have exactly this many rows.
            None: every file must have as many as the first.
        image_sizes: each camera's (width, height) (the rig's), to refuse detections far
            outside the image.

    Returns:
        Keypoints, or None when session.toml has no ``[keypoints]`` or no file exists.

    Raises:
        JaxposeError: any file's problem (see :func:`read_part_table`, :func:`to_joints`), or
            files whose frame counts differ.
    """
    spec = session.keypoints
    if spec is None:
        return None
    legs, n_joints = tuple(session.animal.legs), session.animal.joints_per_leg
    per_cam: list[tuple[np.ndarray, ...] | None] = []
    notes: list[str] = []
    counts: dict[Path, int] = {}
    for c, cam in enumerate(session.cameras):
        path = keypoint_file(session, cam)
        if path is None:
            per_cam.append(None)
            continue
        table = read_part_table(path, spec.individual)
        notes += list(table.notes)
        size = None if image_sizes is None else tuple(image_sizes[c])
        points, conf, cam_notes = to_joints(table, spec, legs, n_joints, path, size)
        body, body_conf, body_notes = to_body(table, spec, path, size)
        per_cam.append((points, conf, body, body_conf))
        notes += cam_notes + body_notes
        counts[path] = points.shape[0]
    if not counts:
        return None
    n = frames if frames is not None else _agreed_count(list(counts.values()))
    wrong = {p: k for p, k in counts.items() if k != n}
    if wrong:
        raise _count_error(counts, wrong, n, frames is not None)
    for cam, p in zip(session.cameras, per_cam, strict=True):
        if p is None:
            notes.append(f"camera '{cam}' has no keypoints file: that view adds no keypoints.")
    points = np.full((n, session.n_cams, len(legs), n_joints, 2), np.nan)
    conf = np.zeros((n, session.n_cams, len(legs), n_joints))
    body = np.full((n, session.n_cams, len(spec.body), 2), np.nan)
    body_conf = np.zeros((n, session.n_cams, len(spec.body)))
    for c, p in enumerate(per_cam):
        if p is not None:
            points[:, c], conf[:, c], body[:, c], body_conf[:, c] = p
    return Keypoints(points, conf, tuple(notes), tuple(spec.body), body, body_conf)


def _agreed_count(counts: list[int]) -> int:
    """The frame count most files have (ties: the longest), so an odd file blames itself."""
    return max(set(counts), key=lambda k: (counts.count(k), k))


def _count_error(counts: dict[Path, int], wrong: dict[Path, int], n: int, videos: bool):
    """Files whose frame counts differ, the first odd one named as the culprit."""
    path, k = next(iter(wrong.items()))
    listing = ", ".join(f"{p.name}: {c}" for p, c in counts.items())
    what = "the videos' frame count" if videos else "the other files"
    why = ""
    if _software(path) == "SLEAP" and k < n:
        why = (
            " A SLEAP file ends at its last frame with an instance, so the last "
            f"{n - k} frames of this camera have none, or the file is cut short."
        )
    elif k > n:
        why = f" It has {k - n} frames more than expected (a frame index past the end?)."
    else:
        why = f" It lacks {n - k} frames (a row per frame, from frame 0, is expected)."
    return JaxposeError(
        f"has {k} frames where {what} {'is' if videos else 'have'} {n} ({listing}).{why}",
        file=path,
        fix="Export the detections of this camera for every frame of the recording "
        "(the same video range in every camera).",
    )
