"""What a pose file's format means: its frame numbers, its individuals, its score range.

DeepLabCut writes one row per frame with the frame's number (or, for labelled data, the
image's path) as the row index; SLEAP files place each labelled frame at its frame number
(``movement`` fills the frames before the first and between labelled frames with NaN). Both
are placed here the same way: row ``k`` of the table is frame ``k`` of the recording, frames
without a row are NaN, a table ends at its last frame with a row. Several animals in one
file (DeepLabCut multi-animal ``individuals``, SLEAP tracks) are read only by name
(``[keypoints] individual``).
"""

from __future__ import annotations

import itertools
import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jaxpose.errors import JaxposeError

SLEAP_SCORE_MAX = 1.2
"""SLEAP's point scores are confidence-map peaks, which exceed 1 a little (1.05 is seen);
scores in (1, SLEAP_SCORE_MAX] are read as 1, higher ones refused."""

MAX_FRAME = 1_000_000
"""The highest frame number a file with few rows may hold (2.8 h at 100 fps)."""

_INDEX_FIX = (
    "Write each row's frame number (0 = the video's first frame) in the first column, or "
    "re-export the predictions from DeepLabCut."
)
_DLC_LEVELS = (("scorer", "bodyparts", "coords"), ("scorer", "individuals", "bodyparts", "coords"))
_SLEAP_UNNAMED = ["id_0"]  # movement's name for the one animal of a file without tracks


@dataclass(frozen=True)
class PoseArrays:
    """One file's detections as read, before frames are placed.

    Attributes:
        parts: the body parts, in file order.
        position: ``(rows, 2, parts)``; ``confidence``: ``(rows, parts)`` (object arrays
            where a cell is not a number, for the caller's message).
        frames: each row's frame number (DeepLabCut), or None where rows are frames already
            (SLEAP).
        individual: the animal read, None where the file names none.
    """

    parts: tuple[str, ...]
    position: np.ndarray
    confidence: np.ndarray
    frames: np.ndarray | None
    individual: str | None


def load_pose_arrays(
    path: Path, software: str, header_lines: int, individual: str | None
) -> PoseArrays:
    """Read one DeepLabCut/SLEAP file through ``movement``, one animal of it.

    Raises:
        JaxposeError: unreadable; a DeepLabCut row index that is no frame number;
            several individuals and none chosen, or the chosen one absent (names listed).
    """
    frames = None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            if software == "DeepLabCut" and path.suffix.lower() == ".csv":
                from jaxpose.io.dlc_csv import read_dlc_csv

                lean = read_dlc_csv(path, header_lines, individual)
                if lean is not None:
                    return lean
            if software == "DeepLabCut":
                df = _dlc_frame(path, header_lines)
                frames = dlc_frame_numbers(list(df.index), path, header_lines)
                from movement.io.load_poses import from_dlc_style_df

                ds = from_dlc_style_df(df, source_software="DeepLabCut")
                named = "individuals" in df.columns.names
            else:
                from movement.io import load_dataset

                ds = load_dataset(path, source_software=software)
                named = None
        except JaxposeError:
            raise
        except Exception as e:  # the loaders raise ValueError, KeyError, OSError, ...
            raise JaxposeError(
                f"cannot be read as a {software} pose file ({type(e).__name__}: {e}).",
                file=path,
                fix=f"Re-export it from {software}.",
            ) from e
    names = [str(n) for n in ds["individuals"].values]
    if named is None:
        named = names != _SLEAP_UNNAMED
        if not named and path.suffix.lower() == ".slp":
            _refuse_untracked_animals(path)
    which = choose_individual(names, named, individual, path, software)
    parts = tuple(str(p) for p in ds["keypoints"].values)
    position = ds["position"].values[..., which]  # (time, space, keypoints)
    confidence = ds["confidence"].values[..., which]  # (time, keypoints)
    return PoseArrays(parts, position, confidence, frames, names[which] if named else None)


def _dlc_frame(path: Path, header_lines: int):
    """A DeepLabCut CSV/.h5 as its DataFrame: columns (scorer, [individuals,] bodyparts,
    coords), the row index as written."""
    import pandas as pd

    if path.suffix.lower() != ".csv":
        df = pd.DataFrame(pd.read_hdf(path, key="df_with_missing"))
        _check_columns(df, path)
        return df
    with open(path, newline="", encoding="utf-8") as f:
        levels = tuple(f.readline().split(",")[0].strip().lower() for _ in range(header_lines))
    if levels not in _DLC_LEVELS:
        raise JaxposeError(
            f"is not a DeepLabCut CSV: its header rows are {', '.join(levels)}; expected "
            "scorer, (individuals,) bodyparts, coords.",
            file=path,
            fix="Export the detections from DeepLabCut (or Lightning Pose) as CSV.",
        )
    # the index is read as text: pandas would guess a number for one row, a path for another
    df = pd.read_csv(path, header=list(range(header_lines)), dtype={0: str})
    df = df.set_index(df.columns[0])
    df.index.name = None
    df.columns = pd.MultiIndex.from_tuples(df.columns, names=list(levels))
    _check_columns(df, path)
    return df


def _check_columns(df, path: Path) -> None:
    """Every (individual,) body part has the same coords, once each, in one block: the
    layout ``movement`` reshapes the table by (else its frames would be garbled)."""
    check_header(list(df.columns.names), list(df.columns), path)


def check_header(names: list[str], columns: list[tuple], path: Path) -> None:
    """:func:`_check_columns` of a table's column level ``names`` and its ``columns`` (one
    tuple of levels each)."""
    if "bodyparts" not in names or "coords" not in names:
        raise JaxposeError(
            "is not a DeepLabCut table: it has no bodyparts and coords column levels.",
            file=path,
            fix="Export the detections from DeepLabCut (or Lightning Pose).",
        )
    levels = [lv for lv in ("individuals", "bodyparts") if lv in names]
    got = [tuple(str(c[names.index(lv)]) for lv in (*levels, "coords")) for c in columns]
    uniques = [list(dict.fromkeys(g[i] for g in got)) for i in range(len(levels) + 1)]
    expected = list(itertools.product(*uniques))
    if got != expected:
        k = _odd_column(got, uniques[-1])
        what = got[k] if k < len(got) else got[-1]
        raise JaxposeError(
            f"column {k + 2} ({', '.join(what)}) breaks the header's layout: each "
            f"{' and '.join(levels)} needs the coords {', '.join(uniques[-1])} once, side by "
            f"side ({len(got)} columns where {len(expected)} are expected).",
            file=path,
            key="bodyparts",
            fix="Fix the header rows (a body part name changed or missing?), or re-export the "
            "file from DeepLabCut.",
        )


def _refuse_untracked_animals(path: Path) -> None:
    """A .slp without tracks may still hold several instances in a frame (several animals,
    never tracked); ``movement`` would keep the last one of each frame, whichever it is."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            frames, instances = f["frames"][:], f["instances"][:]
    except (OSError, KeyError):
        return  # movement read it: a layout this check does not know is left to it
    first_video = frames["frame_id"][frames["video"] == 0]
    for kind in (0, 1):  # user-labelled, predicted: movement takes one of each kind's
        pick = (instances["instance_type"] == kind) & np.isin(instances["frame_id"], first_video)
        ids, counts = np.unique(instances["frame_id"][pick], return_counts=True)
        if counts.size and counts.max() > 1:
            at = int(np.argmax(counts > 1))
            frame = int(frames["frame_idx"][frames["frame_id"] == ids[at]][0])
            raise JaxposeError(
                f"frame {frame} holds {int(counts[at])} "
                f"{'user-labelled' if kind == 0 else 'predicted'} instances and the file has "
                f"no tracks ({int((counts > 1).sum())} such frames): several animals, and "
                "which one is which from frame to frame is unknown.",
                file=path,
                key="keypoints.individual",
                fix="Track and proofread them in SLEAP (then choose one with [keypoints] "
                'individual = "track name"), or predict with max_instances = 1 for one animal.',
            )


def _odd_column(got: list[tuple[str, ...]], coords: list[str]) -> int:
    """The column that breaks the blocks of ``coords``: in the first broken block, the one
    whose body part differs from the block's others (or whose coord is out of place)."""
    n = len(coords)
    for start in range(0, len(got), n):
        block = got[start : start + n]
        keys = [g[:-1] for g in block]
        if len(set(keys)) == 1 and [g[-1] for g in block] == coords:
            continue
        common = max(set(keys), key=keys.count)
        for j, g in enumerate(block):
            if g[:-1] != common or g[-1] != coords[j]:
                return start + j
    return len(got) - 1  # the blocks are sound, their number is not (individuals differ)


def dlc_frame_numbers(labels: list, path: Path, header_lines: int) -> np.ndarray:
    """Each row's frame number from its index: an integer, or the number in an image's
    file name (``labeled-data/vid/img012.png`` → 12).

    Raises:
        JaxposeError: an index with no frame number, a negative one, or a frame on two rows
            (file lines named).
    """
    # frames are placed from 0 on: a number far past the rows would fill memory with NaN
    last = max(MAX_FRAME, 10 * len(labels))
    frames = _plain_numbers(labels)
    if frames is None:
        frames = np.empty(len(labels), dtype=np.int64)
        for row, label in enumerate(labels):
            number = _frame_number(label)
            if number is None or number < 0:
                raise JaxposeError(
                    f"{_line(row, header_lines)}: row index {label!r} is not a frame number "
                    "(DeepLabCut writes the frame's number, or the image's path, e.g. "
                    "labeled-data/vid/img012.png).",
                    file=path,
                    fix=_INDEX_FIX,
                )
            frames[row] = number
    far = frames > last
    if far.any():
        row = int(np.argmax(far))
        raise JaxposeError(
            f"{_line(row, header_lines)}: frame {frames[row]} (row index {labels[row]!r}) lies "
            f"far past the file's {len(labels)} rows (frames are placed by number from 0).",
            file=path,
            fix=_INDEX_FIX,
        )
    order = np.argsort(frames, kind="stable")
    same = np.flatnonzero(np.diff(frames[order]) == 0)
    if same.size:
        first, second = sorted((int(order[same[0]]), int(order[same[0] + 1])))
        raise JaxposeError(
            f"frame {frames[first]} is on two rows, {_line(first, header_lines)} "
            f"({labels[first]!r}) and {_line(second, header_lines)} ({labels[second]!r}) "
            f"({same.size} repeated frames in all): which one holds the frame is unknown.",
            file=path,
            fix="Keep one row per frame (a file holds one video of one camera).",
        )
    return frames


def _plain_numbers(labels: list) -> np.ndarray | None:
    """The frame numbers where every label is a plain count (``"12"`` or 12), as DeepLabCut
    writes for videos, at numpy speed; None where any is not (those go row by row)."""
    if not labels:
        return np.empty(0, dtype=np.int64)
    if not all(
        isinstance(x, str | int | np.integer) and x is not True and x is not False for x in labels
    ):
        return None  # int() would truncate 12.5, and take True for 1
    try:
        numbers = np.fromiter(map(int, labels), np.int64, len(labels))
    except (TypeError, ValueError, OverflowError):
        return None
    return None if numbers.min() < 0 else numbers


def _frame_number(label) -> int | None:
    if isinstance(label, bool | np.bool_):
        return None
    if isinstance(label, int | np.integer):
        return int(label)
    if isinstance(label, float | np.floating):
        return int(label) if np.isfinite(label) and float(label).is_integer() else None
    if isinstance(label, tuple):  # a multi-level index (dataset, video, image): the image's
        label = label[-1] if label else ""
    if not isinstance(label, str):
        return None
    text = label.strip()
    try:
        return _frame_number(float(text))  # "12", "12.0"; "12.5" is none
    except ValueError:
        pass
    stem = re.split(r"[/\\]", text)[-1].rsplit(".", 1)[0]
    digits = re.findall(r"\d+", stem)
    if not digits or "/" not in text and "\\" not in text and "." not in text:
        return None  # a name with a digit is no path: refused rather than guessed
    return int(digits[-1])


def choose_individual(
    names: list[str], named: bool, individual: str | None, path: Path, software: str
) -> int:
    """The index of the animal to read.

    ``named``: the file names its animals (a DeepLabCut ``individuals`` row, SLEAP tracks);
    a file that names none holds one animal, which is read whatever ``individual`` says.
    """
    if not named:
        return 0
    listing = ", ".join(repr(n) for n in names)
    if individual is None:
        if len(names) == 1:
            return 0
        raise JaxposeError(
            f"holds {len(names)} individuals ({listing}; {software} "
            f"{'tracks' if software == 'SLEAP' else 'multi-animal'}), and which one to track "
            "is not set.",
            file=path,
            key="keypoints.individual",
            fix=f'Choose one in session.toml: [keypoints] individual = "{names[0]}".',
        )
    if individual not in names:
        raise JaxposeError(
            f"has no individual {individual!r} ([keypoints] individual); it holds {listing}.",
            file=path,
            key="keypoints.individual",
            fix="Set [keypoints] individual to one of those names (the same animal in every "
            "camera's file).",
        )
    return names.index(individual)


def likelihood_in_range(
    values: np.ndarray,
    parts: tuple[str, ...],
    path: Path,
    software: str,
    where: tuple[int, np.ndarray | None],
) -> tuple[np.ndarray, list[str]]:
    """``values`` ``(rows, parts, 3)`` with likelihoods checked, and notes.

    A likelihood is a probability: DeepLabCut's lie in [0, 1]; SLEAP's point scores up to
    :data:`SLEAP_SCORE_MAX` (read as 1). Where x, y are given without a likelihood, SLEAP
    means a user-labelled point (read as 1); for DeepLabCut it stays unknown (read as 0:
    not used) and is noted.

    Raises:
        JaxposeError: a likelihood outside the range, with the file line, the body part and
            the range its column holds.
    """
    conf = values[..., 2]
    top = SLEAP_SCORE_MAX if software == "SLEAP" else 1.0
    outside = np.isfinite(conf) & ((conf < 0.0) | (conf > top))
    if outside.any():
        row, p = (int(i) for i in np.argwhere(outside)[0])
        column = conf[:, p][np.isfinite(conf[:, p])]
        bad_parts = int(outside.any(axis=0).sum())
        raise JaxposeError(
            f"{where_row(row, *where)}, body part '{parts[p]}' likelihood: {conf[row, p]:.6g} "
            f"is outside [0, {top:g}] (the column holds {column.min():.6g} to "
            f"{column.max():.6g}; {int(outside.sum())} values outside, in {bad_parts} body "
            f"part{'s' if bad_parts > 1 else ''}): it is no probability, so min_likelihood "
            "cannot gate it.",
            file=path,
            key=f"{parts[p]}.likelihood",
            fix="Export the network's own likelihoods (0 to 1), or rescale that column to "
            "[0, 1] (1 = certain).",
        )
    notes: list[str] = []
    unscored = np.isnan(conf) & np.all(np.isfinite(values[..., :2]), axis=-1)
    if software == "SLEAP":
        values = values.copy()
        values[..., 2] = np.where(unscored, 1.0, np.minimum(conf, 1.0))
        if unscored.any():
            notes.append(
                f"{path.name}: {int(unscored.sum())} points have no score (user-labelled in "
                "SLEAP): read as confidence 1."
            )
    elif unscored.any():
        row, p = (int(i) for i in np.argwhere(unscored)[0])
        notes.append(
            f"{path.name}: {int(unscored.sum())} detections have x, y but an empty likelihood "
            f"(first: {where_row(row, *where)}, body part '{parts[p]}'): read as likelihood "
            "0, not used. Write a likelihood (1.0 to trust them) to use them."
        )
    return values, notes


def place_rows(
    values: np.ndarray, frames: np.ndarray, path: Path
) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Rows placed at their frame numbers, as SLEAP files are: ``(frames, parts, 3)`` from
    frame 0 to the last row's frame, NaN where no row is; each frame's row (-1: none); notes
    on an offset start, gaps and reordered rows."""
    n = int(frames.max()) + 1 if frames.size else 0
    placed = np.full((n,) + values.shape[1:], np.nan)
    placed[frames] = values
    rows = np.full(n, -1, dtype=np.int64)
    rows[frames] = np.arange(frames.size)
    notes: list[str] = []
    if not frames.size:
        return placed, rows, notes
    first = int(frames.min())
    if first > 0:
        notes.append(
            f"{path.name}: its rows start at frame {first} (its index): frames 0-{first - 1} "
            "have no detections there (frames are placed by number, as in SLEAP files)."
        )
    gaps = n - first - frames.size
    if gaps:
        missing = int(np.flatnonzero(rows[first:] < 0)[0]) + first
        notes.append(
            f"{path.name}: {gaps} frames between {first} and {n - 1} have no row (the first: "
            f"frame {missing}): not detected there."
        )
    if np.any(np.diff(frames) < 0):
        notes.append(f"{path.name}: its rows are not in frame order; placed by frame number.")
    return placed, rows, notes


def where_row(t: int, header_lines: int, frames: np.ndarray | None = None) -> str:
    """Where data row ``t`` is: a file line for CSVs, else the frame (``frames``: each row's
    frame number, where rows are not frames)."""
    frame = t if frames is None else int(frames[t])
    if header_lines:
        return f"line {t + header_lines + 1} (frame {frame})"
    return f"frame {frame}"


def _line(row: int, header_lines: int) -> str:
    return f"line {row + header_lines + 1}" if header_lines else f"row {row}"


__all__ = [
    "SLEAP_SCORE_MAX",
    "PoseArrays",
    "check_header",
    "choose_individual",
    "dlc_frame_numbers",
    "likelihood_in_range",
    "load_pose_arrays",
    "place_rows",
    "where_row",
]
