"""A DeepLabCut CSV read straight into arrays: the header rows by the csv module, the numbers
by pandas' C parser as one float block, reshaped as ``movement`` reshapes the table.

The same arrays as :func:`jaxpose.io.pose_formats.load_pose_arrays`' path through pandas'
MultiIndex frame and ``movement``'s dataset, without their copies: a 10,000-frame file's read
peaks at a few times its numbers, not tens of times. A file this reader does not take (a
cell that is not a number, a header it does not know) returns None: the general path reads
it and names the problem.
"""

from __future__ import annotations

import csv
import itertools
import warnings
from pathlib import Path

import numpy as np

_LEVELS = (("scorer", "bodyparts", "coords"), ("scorer", "individuals", "bodyparts", "coords"))
_UNNAMED = "individual_0"  # movement's name for the one animal of a file without individuals


def read_dlc_csv(path: Path, header_lines: int, individual: str | None):
    """One animal of a DeepLabCut CSV as :class:`~jaxpose.io.pose_formats.PoseArrays`, or
    None where the general path must read it (its messages name the problem).

    Raises:
        JaxposeError: as the general path does for a table it reads (a header that breaks
            the layout, a row index that is no frame number, an individual not chosen).
    """
    from jaxpose.io.pose_formats import (
        PoseArrays,
        check_header,
        choose_individual,
        dlc_frame_numbers,
    )

    try:
        with open(path, newline="", encoding="utf-8") as f:
            header = list(itertools.islice(csv.reader(f), header_lines))
    except (OSError, UnicodeDecodeError):
        return None
    levels = tuple(r[0].strip().lower() if r else "" for r in header)
    if levels not in _LEVELS or len({len(r) for r in header}) != 1:
        return None
    if any(not cell.strip() for r in header for cell in r[1:]):
        return None  # pandas names a blank header cell "Unnamed: ...": the general path
    columns = list(zip(*(r[1:] for r in header), strict=True))
    check_header(list(levels), columns, path)
    numbers = _numbers(path, header_lines, len(columns))
    if numbers is None:
        return None
    index, values = numbers
    frames = dlc_frame_numbers(index, path, header_lines)
    at = {name: levels.index(name) for name in levels}
    unique = {name: list(dict.fromkeys(c[at[name]] for c in columns)) for name in levels}
    named = "individuals" in at
    names = unique["individuals"] if named else [_UNNAMED]
    which = choose_individual(names, named, individual, path, "DeepLabCut")
    coords = unique["coords"]
    if "likelihood" not in coords:
        return None
    tracks = values.reshape(len(index), len(names), len(unique["bodyparts"]), len(coords))
    animal = tracks[:, which]  # (rows, parts, coords)
    space = [k for k, c in enumerate(coords) if c != "likelihood"]
    position = np.ascontiguousarray(np.moveaxis(animal[..., space], 2, 1))
    confidence = np.ascontiguousarray(animal[..., coords.index("likelihood")])
    parts = tuple(str(p) for p in unique["bodyparts"])
    return PoseArrays(parts, position, confidence, frames, names[which] if named else None)


def _numbers(path: Path, header_lines: int, n_columns: int):
    """The row labels (text) and the ``(rows, columns)`` float table, or None where a cell is
    not a number or a row is short or long."""
    import pandas as pd

    dtypes = {0: str, **{k: np.float64 for k in range(1, n_columns + 1)}}
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            df = pd.read_csv(
                path,
                header=None,
                skiprows=header_lines,
                dtype=dtypes,
                names=range(n_columns + 1),
                keep_default_na=True,
            )
    except (ValueError, TypeError, OSError, pd.errors.ParserError):
        return None
    if df.shape[1] != n_columns + 1:
        return None
    index = df[0].tolist()
    values = df.drop(columns=0).to_numpy(dtype=np.float64)
    return index, values


__all__ = ["read_dlc_csv"]
