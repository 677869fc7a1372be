"""`jaxpose export` as one transaction: every format or none, earlier exports intact, refusals
of methods that did not run, and a full disk, an unwritable folder or ``--out`` onto a file
as errors naming the file."""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_export import run_session  # noqa: F401 - the run folder fixture, shared
from typer.testing import CliRunner

from jaxpose.cli import app
from jaxpose.errors import JaxposeError
from jaxpose.export import FORMATS, export_run
from jaxpose.io.atomic import save_npz

ALL = ["nwb", "c3d", "netcdf", "angles"]


@pytest.fixture(scope="module")
def session(run_session):  # noqa: F811 - the fixture imported above
    """The run r1 of test_export, plus a run whose joints_paper never ran and one that
    tracked nothing."""
    session, joints, _ = run_session
    with np.load(session / "runs" / "r1" / "poses.npz") as z:
        poses = {k: z[k] for k in z.files}
    save_npz(
        session / "runs" / "partial" / "poses.npz",
        **poses,
        joints_paper=np.full_like(joints, np.nan),
    )
    nothing = {
        k: np.full_like(v, np.nan) if k.startswith("joints") else v for k, v in poses.items()
    }
    save_npz(session / "runs" / "nothing" / "poses.npz", **nothing)
    return session


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def _raise_full(data, path):
    Path(path).write_bytes(b"half a file")  # a writer stopped by the full disk
    raise OSError(errno.ENOSPC, "No space left on device")


@pytest.mark.parametrize("failing", ["netcdf", "angles"])
def test_a_failed_format_leaves_the_earlier_export_intact(session, tmp_path, monkeypatch, failing):
    out = tmp_path / "export"
    export_run(session, "r1", ALL, out_dir=out, method="joints_fabrik")
    earlier = _snapshot(out)
    monkeypatch.setattr(f"jaxpose.export.{failing}.write", _raise_full)
    with pytest.raises(JaxposeError, match="disk is full") as info:
        # nwb and c3d are written before the failing format
        export_run(session, "r1", ALL, out_dir=out)
    assert info.value.file == out / FORMATS[failing][1]
    assert _snapshot(out) == earlier  # no file replaced, no temporary left


def test_a_failed_export_into_a_new_folder_leaves_nothing(session, tmp_path, monkeypatch):
    out = tmp_path / "new" / "export"
    monkeypatch.setattr("jaxpose.export.angles.write", _raise_full)
    with pytest.raises(JaxposeError):
        export_run(session, "r1", ALL, out_dir=out)
    assert list(tmp_path.iterdir()) == []


def test_a_failed_move_into_place_restores_every_earlier_file(tmp_path, monkeypatch):
    from jaxpose.io import atomic

    targets = [tmp_path / name for name in ("a.nwb", "b.c3d", "c.nc")]
    for target in targets[:2]:
        target.write_text(f"earlier {target.name}")
    real = os.replace
    moved = []

    def replace(src, dst):
        if Path(dst) == targets[2] and not str(src).endswith(".old"):
            raise OSError(errno.EIO, "Input/output error", str(src), None, str(dst))
        real(src, dst)
        moved.append(Path(dst))

    monkeypatch.setattr(atomic.os, "replace", replace)
    with pytest.raises(OSError) as info:
        with atomic.atomic_paths(targets) as tmps:
            for tmp in tmps:
                tmp.write_text("new")
    assert info.value.filename == str(targets[2])  # the target, not a temporary
    assert targets[0] in moved and targets[1] in moved  # they were replaced, then restored
    assert {p.name: p.read_text() for p in tmp_path.iterdir()} == {
        "a.nwb": "earlier a.nwb",
        "b.c3d": "earlier b.c3d",
    }


@pytest.mark.parametrize("fmt", ALL)
def test_a_full_disk_names_the_file(session, tmp_path, monkeypatch, fmt):
    monkeypatch.setattr(FORMATS[fmt][0] + ".write", _raise_full)
    with pytest.raises(JaxposeError, match="disk is full") as info:
        export_run(session, "r1", [fmt], out_dir=tmp_path / "out")
    assert info.value.file == tmp_path / "out" / FORMATS[fmt][1]
    assert "No space left on device" in info.value.message
    assert not (tmp_path / "out").exists()


def test_too_little_free_space_is_refused_before_writing(session, tmp_path, monkeypatch):
    import shutil
    from collections import namedtuple

    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda path: usage(10**9, 10**9 - 100, 100))
    with pytest.raises(JaxposeError, match="MB free") as info:
        export_run(session, "r1", ["nwb", "angles"], out_dir=tmp_path / "out")
    assert info.value.file == tmp_path / "out"
    assert not (tmp_path / "out").exists()


def test_a_c3d_cut_short_is_caught(session, tmp_path):
    from jaxpose.export.c3d import _check_complete

    (path,) = export_run(session, "r1", ["c3d"], out_dir=tmp_path)
    frames, legs, n_joints, _ = np.load(session / "runs" / "r1" / "poses.npz")["joints"].shape
    _check_complete(path, frames, legs * n_joints)  # the whole file passes
    whole = path.read_bytes()
    for size in (len(whole) - 1, 1500, 600, 10):
        path.write_bytes(whole[:size])
        with pytest.raises(OSError) as info:
            _check_complete(path, frames, legs * n_joints)
        assert info.value.errno == errno.ENOSPC


_LIMITED = """
import json, resource, signal, sys
from pathlib import Path
import pynwb, ndx_pose, ezc3d, xarray, h5netcdf  # loaded before any limit
from jaxpose.errors import JaxposeError
from jaxpose.export import export_run
session, limits = Path(sys.argv[1]), json.loads(sys.argv[2])
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG
out = {}
for fmt, limit in limits.items():
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.RLIM_INFINITY))
    try:
        export_run(session, "r1", [fmt], out_dir=session / "limited")
        out[fmt] = "written"
    except JaxposeError as e:
        out[fmt] = [str(e.file), e.message]
    resource.setrlimit(resource.RLIMIT_FSIZE, (resource.RLIM_INFINITY, resource.RLIM_INFINITY))
print(json.dumps(out))
"""


@pytest.mark.slow
def test_every_writer_on_a_disk_that_fills_up(session, tmp_path):
    """A real short write (a file-size limit, as a full disk): an error naming the file from
    each writer, no crash (h5netcdf segfaulted), no file cut short (ezc3d said it succeeded)."""
    import resource  # noqa: F401 - POSIX only

    import jaxpose

    written = export_run(session, "r1", ALL, out_dir=tmp_path)
    limits = {fmt: path.stat().st_size // 2 for fmt, path in zip(ALL, written, strict=True)}
    env = dict(os.environ, PYTHONPATH=str(Path(jaxpose.__file__).parents[1]))
    run = subprocess.run(
        [sys.executable, "-c", _LIMITED, str(session), json.dumps(limits)],
        capture_output=True,
        text=True,
        timeout=240,
        env=env,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    result = json.loads(run.stdout.strip().splitlines()[-1])
    for fmt in ALL:
        file, message = result[fmt]
        assert file == str(session / "limited" / FORMATS[fmt][1]), (fmt, message)
        assert "disk is full" in message, message
    assert not (session / "limited").exists()


def test_a_method_that_did_not_run_is_refused(session, tmp_path):
    out = tmp_path / "out"
    with pytest.raises(JaxposeError, match="did not run") as info:
        export_run(session, "partial", ["c3d"], out_dir=out, method="joints_paper")
    assert "the methods that ran: joints, joints_fabrik" in info.value.message
    assert info.value.file == session / "runs" / "partial" / "poses.npz"
    for array in ("status", "joints_cov", "joints_joint"):
        with pytest.raises(JaxposeError, match="the methods that ran: joints, joints_fabrik"):
            export_run(session, "partial", ["c3d"], out_dir=out, method=array)
    with pytest.raises(
        JaxposeError, match="no method of this run has a single known joint"
    ) as info:
        export_run(session, "nothing", ["c3d"], out_dir=out)
    assert "jaxpose track" in info.value.message
    assert not out.exists()


def _export(session: Path, *args: str):
    return CliRunner().invoke(app, ["export", str(session), "--run", "r1", *args])


def test_an_export_over_an_earlier_one_says_so(session, tmp_path):
    out = tmp_path / "out"
    first = _export(session, "--to", "c3d,angles", "--out", str(out))
    assert first.exit_code == 0, first.output
    assert "replaced" not in first.output
    again = _export(session, "--to", "c3d", "--method", "joints_fabrik", "--out", str(out))
    assert again.exit_code == 0, again.output
    text = "".join(again.output.split())  # rich wraps lines anywhere
    assert "replacedtheearlierexport'sposes.c3d" in text
    assert "joint_angles.csvofanearlierexport,notrewrittennow" in text


def test_out_onto_a_file_is_a_clear_error(session, tmp_path):
    file = tmp_path / "notes.txt"
    file.write_text("mine")
    for out in (file, file / "export"):
        result = _export(session, "--to", "c3d", "--out", str(out))
        text = "".join(result.output.split())  # rich wraps lines anywhere
        assert result.exit_code == 2, result.output
        assert "afile,notafolder" in text and "bug" not in text
        assert str(out) in text
    assert file.read_text() == "mine"


def test_cannot_be_written_names_the_file(session, tmp_path, monkeypatch):
    def denied(data, path):
        raise PermissionError(errno.EACCES, "Permission denied")

    monkeypatch.setattr("jaxpose.export.angles.write", denied)
    result = _export(session, "--to", "angles", "--out", str(tmp_path / "out"))
    text = "".join(result.output.split())
    assert result.exit_code == 2, result.output
    assert "joint_angles.csv" in text and "cannotbewritten" in text
