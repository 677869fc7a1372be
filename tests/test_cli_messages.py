"""The CLI's last line of defence names what it can: a write the system names no file for is
told with the folder the command writes into, never as a bug."""

from __future__ import annotations

import errno

import pytest
from typer.testing import CliRunner

from jaxpose.cli import app


@pytest.mark.parametrize(
    ("argv", "folder"),
    [
        (["track", "{s}", "--run", "r"], "{s}/runs/r"),
        (["export", "{s}", "--run", "r", "--to", "c3d"], "{s}/runs/r/export"),
    ],
)
def test_a_full_disk_without_a_file_name_names_the_folder(tmp_path, monkeypatch, argv, folder):
    import jaxpose.export as export
    import jaxpose.track.pipeline as pipeline

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")  # no file named

    import jaxpose.check.before_command as before_command

    monkeypatch.setattr(before_command, "refuse_unusable", lambda *a, **k: None)
    monkeypatch.setattr(pipeline, "track_session", full)
    monkeypatch.setattr(export, "export_files", full)
    session = tmp_path / "session"
    result = CliRunner().invoke(app, [a.format(s=session) for a in argv], env={"COLUMNS": "400"})
    text = " ".join(result.output.split())
    assert result.exit_code == 2, text
    assert f"{folder.format(s=session)}: a file in it cannot be written" in text
    assert "No space left on device" in text and "bug" not in text
