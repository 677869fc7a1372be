"""session.toml, init.toml and experiment-config parsing: errors name the file and the key."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from jaxpose.config import parse_section
from jaxpose.errors import JaxposeError
from jaxpose.io.init_file import InitClicks, read_init, write_init
from jaxpose.io.session import load_session

SESSION_TOML = """
[recording]
fps = 70.0
cameras = ["cam0", "cam1", "cam2"]
root_cameras = ["cam0"]

[board]
kind = "chessboard"
inner_corners = [9, 6]
square_mm = 12.0

[animal]
legs = ["L1", "R1"]
joints_per_leg = 3
reference_points = 2
"""


def write_session(tmp_path: Path, text: str = SESSION_TOML) -> Path:
    (tmp_path / "session.toml").write_text(text)
    return tmp_path


def test_session_parses(tmp_path):
    s = load_session(write_session(tmp_path))
    assert s.cameras == ("cam0", "cam1", "cam2")
    assert s.board.inner_corners == (9, 6) and s.board.n_corners == 54
    assert s.animal.legs == ("L1", "R1")


@pytest.mark.parametrize(
    "old,new,needle",
    [
        ("square_mm", "square_mmm", "square_mmm"),
        ("[animal]", "[animl]", "animl"),
        ('root_cameras = ["cam0"]', 'root_cameras = ["cam9"]', "cam9"),
        ("fps = 70.0", 'fps = "fast"', "recording.fps"),
        ("inner_corners = [9, 6]", "inner_corners = [9]", "board.inner_corners"),
    ],
)
def test_session_errors_name_file_and_key(tmp_path, old, new, needle):
    write_session(tmp_path, SESSION_TOML.replace(old, new))
    with pytest.raises(JaxposeError) as e:
        load_session(tmp_path)
    assert "session.toml" in str(e.value) and needle in str(e.value)


def test_typo_gets_a_suggestion(tmp_path):
    write_session(tmp_path, SESSION_TOML.replace("square_mm", "sqare_mm"))
    with pytest.raises(JaxposeError, match="Did you mean 'square_mm'"):
        load_session(tmp_path)


def test_init_round_trip_and_single_view_joint(tmp_path):
    s = load_session(write_session(tmp_path))
    rng = np.random.default_rng(0)
    joints = rng.uniform(0, 600, size=(3, 2, 3, 2))
    joints[2, 0, 1] = np.nan
    ref = rng.uniform(0, 600, size=(3, 2, 2))
    path = write_init(tmp_path / "init.toml", InitClicks(0, joints, ref), s)
    back = read_init(path, s)
    np.testing.assert_array_equal(back.joints_2d, joints)
    np.testing.assert_array_equal(back.reference_2d, ref)
    joints[1:, 1, 2] = np.nan  # leg R1 joint 2 now only in cam0
    write_init(path, InitClicks(0, joints, ref), s)
    with pytest.raises(JaxposeError) as e:
        read_init(path, s)
    msg = str(e.value)
    assert "init.toml" in msg and "R1" in msg and "joint 2" in msg and "cam0" in msg


@dataclasses.dataclass(frozen=True)
class Inner:
    weight: float = 1.0


@dataclasses.dataclass(frozen=True)
class Outer:
    name: str
    inner: Inner = Inner()
    sizes: tuple[int, ...] = ()


def test_parse_section_nested_and_errors():
    out = parse_section(Outer, {"name": "x", "inner": {"weight": 2}, "sizes": [1, 2]})
    assert out == Outer("x", Inner(2.0), (1, 2))
    with pytest.raises(JaxposeError, match="required"):
        parse_section(Outer, {}, file="c.toml", section="s")
    with pytest.raises(JaxposeError, match="s.inner.wieght"):
        parse_section(Outer, {"name": "x", "inner": {"wieght": 2}}, file="c.toml", section="s")
    with pytest.raises(JaxposeError, match="nan"):
        parse_section(Inner, {"weight": float("nan")})
