"""The bad-input corpus (tests/bad_inputs/build.py) through the command line.

Every case must: exit non-zero, print a message naming the file (and the key or camera) with
what to do, and leave the session folder exactly as it was (nothing partial written).
"""

from __future__ import annotations

import importlib.util
import shutil
from pathlib import Path

import pytest
from bad_inputs.build import CASES, Case, build_case, build_valid_session
from typer.testing import CliRunner

from jaxpose.check import check_session, errors
from jaxpose.cli import app


def _snapshot(root: Path) -> dict[str, tuple[int, int]]:
    if not root.exists():
        return {}
    # calibrate keeps a cache of board detections (calibration/.cache/): not an output
    return {
        str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns)
        for p in sorted(root.rglob("*"))
        if p.is_file() and ".cache" not in p.parts
    }


@pytest.fixture(scope="module")
def template(tmp_path_factory) -> Path:
    return build_valid_session(tmp_path_factory.mktemp("corpus") / "valid")


def _session_for(case: Case, template: Path, tmp_path: Path) -> Path:
    session = tmp_path / case.name
    shutil.copytree(template, session)
    case.mutate(session)
    return session


def test_corpus_is_large_enough():
    assert len(CASES) >= 30
    assert len({c.name for c in CASES}) == len(CASES)


def test_valid_session_passes(template):
    result = CliRunner().invoke(app, ["check", str(template)])
    assert result.exit_code == 0, result.output
    assert "OK" in result.output


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_bad_input_is_refused_clearly(case: Case, template: Path, tmp_path: Path):
    if case.needs and importlib.util.find_spec(case.needs) is None:
        pytest.skip(f"{case.needs} is not there yet")
    session = _session_for(case, template, tmp_path)
    before = _snapshot(tmp_path)
    result = CliRunner().invoke(app, case.argv(session))
    text = " ".join(result.output.split())
    if case.usable:  # the verdict `track` follows: it goes on, leaving those views out
        assert result.exit_code == 0 and "damaged-frame" in text, result.output
    else:
        assert result.exit_code not in (0, 1), f"exit {result.exit_code}: {result.output}"
    assert "unexpected error" not in text and "Traceback" not in text, result.output
    for word in case.expect:
        assert word in text, f"{word!r} not in: {result.output}"
    assert _snapshot(tmp_path) == before, "the command wrote or changed files"


@pytest.mark.parametrize("case", [c for c in CASES if c.args[0] == "check"], ids=lambda c: c.name)
def test_every_check_problem_has_a_fix(case: Case, tmp_path: Path):
    session = build_case(case, tmp_path / case.name)
    problems = errors(check_session(session))
    if case.name == "check_no_folder":
        return
    assert problems, "the check found nothing"
    for p in problems:
        assert p.fix, f"no fix in: {p}"
        assert "\n" not in str(p)


def test_config_and_run_name_are_checked_before_the_session(template, tmp_path, monkeypatch):
    """A typo in the config or the run name is told at once, not after the session check."""
    import jaxpose.check as check

    pytest.importorskip("jaxpose.track.pipeline")
    session = tmp_path / "s"
    shutil.copytree(template, session)
    (tmp_path / "exp.toml").write_text("[track]\nchunk_sise = 5\n")
    calls = []
    monkeypatch.setattr(check, "check_session", lambda *a, **k: calls.append(a) or [])
    runs = (
        ["track", str(session), "--config", str(tmp_path / "exp.toml")],
        ["track", str(session), "--run", "/elsewhere"],
    )
    for argv in runs:
        result = CliRunner().invoke(app, argv)
        assert result.exit_code == 2, result.output
    assert calls == []


def test_a_folder_that_cannot_be_written_is_no_bug(template, monkeypatch):
    import errno

    import jaxpose.check as check

    def denied(*args, **kwargs):
        raise PermissionError(errno.EACCES, "Permission denied", "shared/runs/r")

    monkeypatch.setattr(check, "check_session", denied)
    result = CliRunner().invoke(app, ["check", str(template)])
    text = " ".join(result.output.split())
    assert result.exit_code == 2, result.output
    assert "shared/runs/r" in text and "cannot be written" in text
    assert "bug" not in text
