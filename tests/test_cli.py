"""The command line: help with examples, exit codes, one-paragraph errors, summary tables."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
import tomli_w
from bad_inputs.build import CAMERAS, build_valid_session, rig_dict
from typer.testing import CliRunner

from jaxpose.cli import app

COMMANDS = ("synth", "check", "calibrate", "annotate", "track", "evaluate", "run", "plot", "import")


@pytest.fixture()
def valid(tmp_path) -> Path:
    return build_valid_session(tmp_path / "session")


def _flat(text: str) -> str:
    """Words only: table borders (box-drawing characters) and line breaks dropped."""
    return " ".join(re.sub("[\u2500-\u257f]", " ", text).split())


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_has_help_with_an_example(command):
    result = CliRunner().invoke(app, [command, "--help"])
    assert result.exit_code == 0
    assert f"Example: jaxpose {command}" in _flat(result.output)


def test_top_level_help_lists_all_commands():
    result = CliRunner().invoke(app, ["--help"])
    assert result.exit_code == 0
    for command in COMMANDS:
        assert command in result.output


def test_unexpected_error_is_one_paragraph_exit_1(valid, monkeypatch):
    def boom(path):
        raise RuntimeError("something\ninternal broke")

    monkeypatch.setattr("jaxpose.check.check_session", boom)
    monkeypatch.delenv("JAXPOSE_DEBUG", raising=False)
    result = CliRunner().invoke(app, ["check", str(valid)])
    assert result.exit_code == 1
    assert "Traceback" not in result.output
    text = _flat(result.output)
    assert "RuntimeError: something internal broke" in text and "--debug" in text
    assert result.output.strip().count("\n") == 0, result.output


@pytest.mark.parametrize("how", ["flag", "env"])
def test_debug_shows_the_traceback(valid, monkeypatch, how):
    def boom(path):
        raise RuntimeError("internal")

    monkeypatch.setattr("jaxpose.check.check_session", boom)
    args = ["check", str(valid)]
    if how == "flag":
        args = ["--debug", *args]
    else:
        monkeypatch.setenv("JAXPOSE_DEBUG", "1")
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 1
    assert "Traceback" in result.output and "boom" in result.output


def test_bad_input_exit_2_names_the_file(valid):
    (valid / "session.toml").write_text("[recording]\ncamras = ['a']\n")
    result = CliRunner().invoke(app, ["check", str(valid)])
    assert result.exit_code == 2
    text = _flat(result.output)
    assert "session.toml" in text and "camras" in text and "cameras" in text


def test_exit_code_reaches_the_shell(valid):
    """The module runs as a program, and a bad session's exit code reaches the shell (a
    damaged frame alone does not make a session unusable: check lists it and exits 0)."""
    (valid / "calibration.toml").write_text("[cam_0]\nname = 'cam0'\nsize = [1, 2, 3]\n")
    bad = subprocess.run(
        [sys.executable, "-m", "jaxpose.cli", "check", str(valid)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode == 2
    assert "calibration.toml" in bad.stdout + bad.stderr


def test_calibrate_prints_per_camera_table(valid, monkeypatch):
    rms = {cam: 0.1 + 0.01 * i for i, cam in enumerate(CAMERAS)}

    def fake_calibrate(session, config=None):
        data = rig_dict()
        data["metadata"] = {"rms_px": rms, "views": {c: 30 + i for i, c in enumerate(CAMERAS)}}
        (Path(session) / "calibration.toml").write_text(tomli_w.dumps(data))
        return None

    monkeypatch.setattr("jaxpose.calib.pipeline.calibrate_session", fake_calibrate, raising=False)
    result = CliRunner().invoke(app, ["calibrate", str(valid)])
    assert result.exit_code == 0, result.output
    for cam, value in rms.items():
        assert cam in result.output and f"{value:.3f}" in result.output
    assert "rms_px" in result.output and "views" in result.output


def test_track_prints_frames_speed_and_convergence(valid, monkeypatch):
    pytest.importorskip("jaxpose.track.pipeline")

    def fake_track(session, config=None, run_name="default", force=False, **options):
        run_dir = Path(session) / "runs" / run_name
        run_dir.mkdir(parents=True)
        report = {
            "n_frames": 4,
            "frames_lost": 0,
            "ms_per_frame": {"joint": 12.5},
            "convergence": {"main": {"solved": 7, "total": 8, "mean_steps": 4.25}},
            "flagged_frames": [],
        }
        (run_dir / "report.json").write_text(json.dumps(report))
        return run_dir

    monkeypatch.setattr("jaxpose.track.pipeline.track_session", fake_track)
    result = CliRunner().invoke(app, ["track", str(valid), "--run", "r"])
    assert result.exit_code == 0, result.output
    text = _flat(result.output)
    assert "ms/frame (joint) 12.500" in text
    assert "solved legs (main) 7/8" in text
    assert "frames 4" in text


def test_track_goes_on_with_damaged_frames_but_not_with_errors(valid, monkeypatch):
    pytest.importorskip("jaxpose.track.pipeline")
    calls = []

    def fake_track(session, config=None, run_name="default", force=False, **options):
        calls.append(session)
        return Path(session) / "runs" / run_name

    monkeypatch.setattr("jaxpose.track.pipeline.track_session", fake_track)
    # an unreadable frame: degraded, not fatal (a dropped one would leave cam1 short by 25%)
    (valid / "videos" / "cam1" / "000002.png").write_bytes(b"")
    result = CliRunner().invoke(app, ["track", str(valid)])
    assert result.exit_code == 0, result.output
    assert "damaged frames" in _flat(result.output) and len(calls) == 1
    (valid / "init.toml").write_text("frame = 0\n[cam0]\nL1 = [[1.0, 2.0]]\n")
    result = CliRunner().invoke(app, ["track", str(valid)])
    assert result.exit_code == 2 and len(calls) == 1
    assert "init.toml" in _flat(result.output)
