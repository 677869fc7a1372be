"""Rough edges of calibration on real rigs: the detection cache key, calibration-only sessions
in `check`, ``[board]`` validation, the wrong dictionary or pattern named, help texts that keep
their ``[tables]``, and the board recorded in ``[metadata.board]``."""

from __future__ import annotations

import dataclasses
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from jaxpose.calib import detect as detect_mod
from jaxpose.calib.boards import board_points, charuco_board, validate_board
from jaxpose.calib.config import CalibrationConfig
from jaxpose.calib.detect import detect_image, detect_session
from jaxpose.calib.pipeline import calibrate_session
from jaxpose.check import check_session, errors
from jaxpose.cli import app
from jaxpose.errors import JaxposeError
from jaxpose.io.session import BoardSpec, load_session

QUIET = CalibrationConfig(progress=False, report_png=False)


@pytest.fixture()
def tiny_stereo(shared_data, tmp_path) -> Path:
    """Three pairs of the real stereo set: a calibration-only session (no videos/)."""
    root = tmp_path / "session"
    shutil.copytree(shared_data / "opencv-stereo", root)
    for cam in ("left", "right"):
        for p in sorted((root / "calibration" / cam).glob("*.jpg"))[3:]:
            p.unlink()
    return root


def _set_board(root: Path, table: str) -> None:
    toml = root / "session.toml"
    text = toml.read_text()
    head = text[: text.index("[board]")] if "[board]" in text else text + "\n"
    rest = text[text.index("[board]") :].split("\n[", 1) if "[board]" in text else ["", ""]
    tail = "\n[" + rest[1] if len(rest) > 1 else ""
    toml.write_text(head + "[board]\n" + table + "\n" + tail)


# ---- the detection cache ----------------------------------------------------------------------


def test_cache_is_not_reused_after_a_board_setting_changes(tiny_stereo, monkeypatch):
    calls = []
    real = detect_mod.detect_image

    def counting(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(detect_mod, "detect_image", counting)
    detect_session(load_session(tiny_stereo), QUIET)
    assert len(calls) == 6
    detect_session(load_session(tiny_stereo), QUIET)
    assert len(calls) == 6  # the cache answers
    toml = tiny_stereo / "session.toml"
    toml.write_text(toml.read_text().replace("square_mm = 25.0", "square_mm = 24.0"))
    assert "square_mm = 24.0" in toml.read_text()
    det = detect_session(load_session(tiny_stereo), QUIET)
    assert len(calls) == 12  # a corrected square size detects again
    np.testing.assert_allclose(det.board_points[1, 0], 24.0)
    detect_session(load_session(tiny_stereo), dataclasses.replace(QUIET, min_corners=8))
    assert len(calls) == 18  # so does any detector setting


# ---- check: calibration-only sessions and [board] ----------------------------------------------


def test_check_accepts_a_calibration_only_session(tiny_stereo):
    assert not (tiny_stereo / "videos").exists()
    problems = check_session(tiny_stereo)
    assert errors(problems) == [], [str(p) for p in problems]
    assert any(p.file.name == "videos" and p.severity == "warning" for p in problems)
    # ... which track still refuses (it needs the videos), naming them
    result = CliRunner().invoke(app, ["track", str(tiny_stereo)])
    assert result.exit_code == 2
    assert "videos" in result.output


BAD_BOARDS = {
    "unknown dictionary": (
        'kind = "charuco"\ninner_corners = [6, 4]\nsquare_mm = 20.0\nmarker_mm = 15.0\n'
        'dictionary = "DICT_4X4_51"',
        "board.dictionary",
    ),
    "marker not smaller than the square": (
        'kind = "charuco"\ninner_corners = [6, 4]\nsquare_mm = 20.0\nmarker_mm = 25.0',
        "board.marker_mm",
    ),
    "more markers than the dictionary": (
        'kind = "charuco"\ninner_corners = [11, 11]\nsquare_mm = 20.0\nmarker_mm = 15.0\n'
        'dictionary = "DICT_4X4_50"',
        "board",
    ),
}


@pytest.mark.parametrize("case", list(BAD_BOARDS))
def test_bad_board_is_named_by_check_and_calibrate(tiny_stereo, case):
    table, key = BAD_BOARDS[case]
    _set_board(tiny_stereo, table)
    bad = errors(check_session(tiny_stereo))
    assert [p.key for p in bad] == [key], [str(p) for p in bad]
    assert bad[0].file.name == "session.toml"
    with pytest.raises(JaxposeError) as info:
        calibrate_session(tiny_stereo, QUIET)
    assert info.value.key == key and info.value.file.name == "session.toml"
    # the command says so in one paragraph (exit 2), not "most likely a bug in jaxpose"
    result = CliRunner().invoke(app, ["calibrate", str(tiny_stereo)])
    assert result.exit_code == 2, result.output
    assert "bug" not in result.output


def test_validate_board_against_opencv():
    """What validate_board lets through, OpenCV can build and draw."""
    ok = BoardSpec(kind="charuco", inner_corners=(9, 9), square_mm=20.0, marker_mm=15.0)
    board = charuco_board(validate_board(ok))  # 50 markers: all of DICT_4X4_50
    assert len(board.getIds()) == 50
    assert board.generateImage((400, 400)).shape == (400, 400)
    with pytest.raises(JaxposeError):
        validate_board(dataclasses.replace(ok, inner_corners=(10, 9)))  # 55 markers
    with pytest.raises(cv2.error):  # ... which OpenCV cannot draw
        cv2.aruco.CharucoBoard(
            (11, 10), 20.0, 15.0, cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
        ).generateImage((400, 400))


# ---- the wrong dictionary, the legacy pattern -----------------------------------------------


def _render(spec: BoardSpec, seed: int, ppmm: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """A ChArUco board in perspective on a grey background, and its true corners (px)."""
    board = charuco_board(spec)
    cols, rows = spec.inner_corners
    w, h = (cols + 1) * spec.square_mm * ppmm, (rows + 1) * spec.square_mm * ppmm
    img = board.generateImage((int(w), int(h)), marginSize=0)
    rng = np.random.default_rng(seed)
    src = np.float32([[0, 0], [w, 0], [w, h], [0, h]])
    dst = np.float32([[60, 50], [580, 40], [600, 430], [40, 420]]) + rng.uniform(-25, 25, (4, 2))
    hom = cv2.getPerspectiveTransform(src, dst.astype(np.float32))
    out = cv2.warpPerspective(img, hom, (640, 480), flags=cv2.INTER_AREA, borderValue=160)
    mm = board_points(spec)[:, :2] * ppmm - 0.5  # the board image's pixel centres
    truth = cv2.perspectiveTransform(mm.reshape(-1, 1, 2), hom).reshape(-1, 2)
    return out, truth


def _charuco_session(root: Path, printed: BoardSpec, declared: str) -> Path:
    for cam in ("a", "b"):
        (root / "calibration" / cam).mkdir(parents=True)
        for i in range(3):
            img, _ = _render(printed, seed=10 * i + len(cam))
            cv2.imwrite(str(root / "calibration" / cam / f"{i:02d}.png"), img)
    (root / "session.toml").write_text(f'[recording]\ncameras = ["a", "b"]\n[board]\n{declared}\n')
    return root


def test_wrong_dictionary_names_the_one_present(tmp_path):
    printed = BoardSpec(kind="charuco", inner_corners=(6, 4), square_mm=20.0, marker_mm=15.0)
    printed = dataclasses.replace(printed, dictionary="DICT_5X5_100")
    declared = (
        'kind = "charuco"\ninner_corners = [6, 4]\nsquare_mm = 20.0\nmarker_mm = 15.0\n'
        'dictionary = "DICT_4X4_50"'
    )
    root = _charuco_session(tmp_path / "s", printed, declared)
    with pytest.raises(JaxposeError) as info:
        calibrate_session(root, QUIET)
    # the board's 12 markers are the first ones of DICT_5X5_100, i.e. DICT_5X5_50
    assert "DICT_5X5_50" in info.value.message and info.value.key == "board.dictionary"
    assert "inner_corners" not in info.value.message


def test_legacy_pattern_is_expressed_detected_and_named(tmp_path):
    # an even number of square rows: the legacy board starts with a white square
    legacy = BoardSpec(
        kind="charuco", inner_corners=(6, 5), square_mm=20.0, marker_mm=15.0, legacy_pattern=True
    )
    img, truth = _render(legacy, seed=3)
    corners = detect_image(img, legacy)
    seen = np.all(np.isfinite(corners), axis=1)
    assert seen.sum() >= 25
    # right ids (a wrong one is a square, ~75 px, away), sub-pixel corners
    err = np.linalg.norm(corners[seen] - truth[seen], axis=1)
    assert err.max() < 1.0 and np.median(err) < 0.5
    modern = dataclasses.replace(legacy, legacy_pattern=False)
    assert not np.isfinite(detect_image(img, modern)).any()
    declared = (
        'kind = "charuco"\ninner_corners = [6, 5]\nsquare_mm = 20.0\nmarker_mm = 15.0\n'
        'dictionary = "DICT_4X4_50"'
    )
    root = _charuco_session(tmp_path / "s", legacy, declared)
    with pytest.raises(JaxposeError) as info:
        calibrate_session(root, QUIET)
    assert info.value.key == "board.legacy_pattern" and "legacy_pattern = true" in info.value.fix


# ---- help texts ------------------------------------------------------------------------------


def _flat(text: str) -> str:
    return " ".join(re.sub("[\u2500-\u257f]", " ", text).split())


def test_help_texts_keep_their_brackets():
    """Every ``[table]`` a help text or docstring names is printed (not eaten as markup)."""
    import typer.main

    group = typer.main.get_command(app)
    checked = 0
    for name, command in group.commands.items():
        texts = [command.help or ""] + [getattr(p, "help", None) or "" for p in command.params]
        wanted = {m for t in texts for m in re.findall(r"\[[a-z_.]+\]", t.replace("\\[", "["))}
        if not wanted:
            continue
        shown = _flat(CliRunner().invoke(app, [name, "--help"], terminal_width=200).output)
        for token in wanted:
            assert token in shown, (name, token)
            checked += 1
    assert checked >= 1
