"""Mutated session files (hypothesis): never a traceback, never OK on what the run cannot use.

A valid tiny session (tests/bad_inputs/build.py, with DeepLabCut keypoints) has one of its
input files mutated: a value replaced by another type, NaN, inf or a huge number, a key
deleted or renamed, two entries swapped, a list cut short or lengthened, the file truncated.
For every mutation:

- ``jaxpose check`` answers with exit 0 or 2, never a traceback or "unexpected error";
- where it says OK, the readers the run uses accept the files and hand it finite numbers
  (no exit 0 on a corrupted input that the run then uses);
- where it refuses, ``jaxpose track`` refuses as well (one verdict), and neither wrote a file.
"""

from __future__ import annotations

import math
import re
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
import tomli_w
import tomllib
from bad_inputs.build import FRAMES, _keypoints, build_valid_session
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from jaxpose.cli import app

TOML_FILES = ("session.toml", "init.toml", "calibration.toml")
CSV_FILE = "keypoints/cam1.csv"
REPLACEMENTS = (
    math.nan,
    math.inf,
    -math.inf,
    -5e9,
    5e9,
    0,
    -1,
    1.5,
    True,
    "x",
    "",
    [],
    [1.0],
    [[1.0, 2.0, 3.0]],
    {"a": 1},
)
CSV_CELLS = ("inf", "-inf", "nan", "-5e9", "5e9", "abc", "", "1e400", "-1")


@pytest.fixture(scope="module")
def template(tmp_path_factory) -> Path:
    root = build_valid_session(tmp_path_factory.mktemp("property") / "valid")
    _keypoints(("L1_a", "L1_b", "L1_c"), FRAMES)(root)
    result = CliRunner().invoke(app, ["check", str(root)])
    assert result.exit_code == 0, result.output
    return root


def _paths(data, prefix=()):
    """Every (key path) of a TOML document, tables and list items included."""
    out = []
    items = data.items() if isinstance(data, dict) else enumerate(data)
    for k, v in items:
        out.append((*prefix, k))
        if isinstance(v, (dict, list)) and v:
            out.extend(_paths(v, (*prefix, k)))
    return out


def _parent(data, path):
    for k in path[:-1]:
        data = data[k]
    return data


@st.composite
def toml_mutations(draw):
    name = draw(st.sampled_from(TOML_FILES))
    kind = draw(st.sampled_from(("replace", "delete", "rename", "swap", "resize", "truncate")))
    return name, kind, draw(st.integers(0, 10_000)), draw(st.sampled_from(REPLACEMENTS))


@st.composite
def csv_mutations(draw):
    kind = draw(st.sampled_from(("cell", "drop_line", "duplicate_line", "truncate")))
    return CSV_FILE, kind, draw(st.integers(0, 10_000)), draw(st.sampled_from(CSV_CELLS))


def _mutate_toml(root: Path, name: str, kind: str, pick: int, value) -> str:
    path = root / name
    text = path.read_text()
    if kind == "truncate":
        path.write_text(text[: pick % max(len(text), 1)])
        return f"{name}: truncated at {pick % max(len(text), 1)}"
    data = tomllib.loads(text)
    paths = _paths(data)
    where = paths[pick % len(paths)]
    parent = _parent(data, where)
    key = where[-1]
    if kind == "replace":
        parent[key] = value
    elif kind == "delete":
        del parent[key]
    elif kind == "rename" and isinstance(parent, dict):
        parent[f"{key}x"] = parent.pop(key)
    elif kind == "swap":
        siblings = list(parent) if isinstance(parent, dict) else list(range(len(parent)))
        other = siblings[(siblings.index(key) + 1 + pick) % len(siblings)]
        parent[key], parent[other] = parent[other], parent[key]
    elif kind == "resize" and isinstance(parent[key], list):
        parent[key] = parent[key][:-1] if pick % 2 else [*parent[key], parent[key][-1]]
    else:
        parent[key] = value
    path.write_text(tomli_w.dumps(data))
    return f"{name}: {kind} {'.'.join(map(str, where))} ({value!r})"


def _mutate_csv(root: Path, name: str, kind: str, pick: int, cell: str) -> str:
    path = root / name
    lines = path.read_text().splitlines(keepends=True)
    if kind == "truncate":
        text = "".join(lines)
        path.write_text(text[: pick % len(text)])
        return f"{name}: truncated at {pick % len(text)}"
    row = pick % len(lines)
    if kind == "drop_line":
        del lines[row]
    elif kind == "duplicate_line":
        lines.insert(row, lines[row])
    else:
        cells = lines[row].rstrip("\n").split(",")
        cells[pick % len(cells)] = cell
        lines[row] = ",".join(cells) + "\n"
    path.write_text("".join(lines))
    return f"{name}: {kind} line {row + 1} ({cell!r})"


def _snapshot(root: Path) -> dict[str, tuple[int, int]]:
    return {
        str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns)
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def _what_the_run_reads(session_dir: Path) -> None:
    """The readers `track` uses, on the files as they are: they accept them, all finite."""
    from jaxpose.io.init_file import read_init
    from jaxpose.io.session import load_session
    from jaxpose.track import adapters
    from jaxpose.track.pipeline import load_rig_for

    session = load_session(session_dir)
    assert math.isfinite(session.recording.fps) and session.recording.fps > 0
    rig, _ = load_rig_for(session)
    for array in (rig.rvec, rig.tvec, rig.focal, rig.center, rig.dist):
        assert np.all(np.isfinite(np.asarray(array)))
    clicks = read_init(session.init_toml, session)
    finite = np.isfinite(clicks.joints_2d)
    assert np.all(np.abs(clicks.joints_2d[finite]) < 1e5)
    keypoints = adapters.load_keypoints(session, FRAMES)
    if keypoints is not None:
        points = np.asarray(keypoints.points)
        shown = np.isfinite(points)
        assert np.all(np.abs(points[shown]) < 1e5), "a keypoint far outside any image"


def _said(output: str) -> str:
    """The output in one line, without loguru's report of writing to a stream CliRunner closed
    (a keypoint reader's library keeps the stderr of the first call that imported it)."""
    text = " ".join(output.split())
    return re.sub(r"--- Logging error in Loguru Handler.*?--- End of logging error ---", "", text)


def _check_one(template: Path, mutate, mutation) -> None:
    runner = CliRunner()
    with tempfile.TemporaryDirectory() as tmp:
        session = Path(tmp) / "s"
        shutil.copytree(template, session)
        what = mutate(session, *mutation)
        before = _snapshot(session)
        result = runner.invoke(app, ["check", str(session)])
        text = _said(result.output)
        assert result.exit_code in (0, 2), f"{what}: exit {result.exit_code}: {result.output}"
        assert "unexpected error" not in text and "Traceback" not in text, f"{what}: {text}"
        if result.exit_code == 0:
            _what_the_run_reads(session)
        else:
            track = runner.invoke(app, ["track", str(session)])
            assert track.exit_code == 2, f"{what}: track exit {track.exit_code}: {track.output}"
            assert "unexpected error" not in _said(track.output), track.output
        assert _snapshot(session) == before, f"{what}: a file was written"


COMMON = dict(
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)


@settings(max_examples=150, **COMMON)
@given(mutation=toml_mutations())
def test_mutated_toml_files(template, mutation):
    _check_one(template, _mutate_toml, mutation)


@settings(max_examples=60, **COMMON)
@given(mutation=csv_mutations())
def test_mutated_keypoint_csv(template, mutation):
    _check_one(template, _mutate_csv, mutation)
