"""Atomic writes: whole files only, with the mode the user's umask gives a new file."""

from __future__ import annotations

import os
import stat

import numpy as np
import pytest

from jaxpose.io.atomic import atomic_path, save_npz, write_text


@pytest.fixture
def umask():
    def set_mask(mask: int) -> None:
        os.umask(mask)

    old = os.umask(0o022)
    os.umask(old)
    yield set_mask
    os.umask(old)


@pytest.mark.parametrize("mask", [0o022, 0o002, 0o077])
def test_written_files_follow_the_umask(tmp_path, umask, mask):
    umask(mask)
    reference = tmp_path / "plain.txt"
    reference.write_text("x")  # what open() gives a new file under this umask
    text = write_text(tmp_path / "a" / "report.md", "hello")
    npz = save_npz(tmp_path / "poses.npz", joints=np.zeros(3))
    expected = stat.S_IMODE(reference.stat().st_mode)
    assert expected == 0o666 & ~mask
    for p in (text, npz):
        assert stat.S_IMODE(p.stat().st_mode) == expected, oct(p.stat().st_mode)
    assert text.read_text() == "hello"


def test_failed_write_leaves_neither_file_nor_temporary(tmp_path):
    target = tmp_path / "out.txt"
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("killed")
    assert list(tmp_path.iterdir()) == []


def test_a_folder_that_cannot_be_written_names_the_target(tmp_path, monkeypatch):
    import errno
    import tempfile

    def denied(*args, **kwargs):
        raise PermissionError(errno.EACCES, "Permission denied", "/x/.report.md.abc.tmp")

    monkeypatch.setattr(tempfile, "mkstemp", denied)
    with pytest.raises(PermissionError) as e:
        write_text(tmp_path / "report.md", "x")
    assert e.value.filename == str(tmp_path / "report.md") and e.value.errno == errno.EACCES


def test_a_full_disk_while_writing_names_the_target(tmp_path):
    """A write error carries no file name (ENOSPC from write()): raised again naming the
    file the user asked for, and nothing is left."""
    import errno

    target = tmp_path / "poses.npz"
    with pytest.raises(OSError) as e:
        with atomic_path(target) as tmp:
            tmp.write_bytes(b"half")
            raise OSError(errno.ENOSPC, "No space left on device")
    assert e.value.errno == errno.ENOSPC and e.value.filename == str(target)
    assert list(tmp_path.iterdir()) == []


def test_several_files_appear_together_or_not_at_all(tmp_path):
    from jaxpose.io.atomic import atomic_paths

    targets = [tmp_path / "a.nwb", tmp_path / "b.csv"]
    targets[0].write_text("earlier")
    with pytest.raises(RuntimeError):
        with atomic_paths(targets) as tmps:
            tmps[0].write_text("new")
            raise RuntimeError("the second writer failed")
    assert [p.name for p in tmp_path.iterdir()] == ["a.nwb"]
    assert targets[0].read_text() == "earlier"
    with atomic_paths(targets) as tmps:
        for tmp, text in zip(tmps, ("new a", "new b"), strict=True):
            tmp.write_text(text)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.nwb", "b.csv"]
    assert [p.read_text() for p in targets] == ["new a", "new b"]
