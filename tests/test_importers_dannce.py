"""`jaxpose import dannce`: the real DANNCE mouse as a session that `check` passes, its rig
(skew kept) reprojecting the file's own 3D labels onto its 2D, its labels and truth kept."""

from __future__ import annotations

import os

import numpy as np
import pytest

from jaxpose.errors import JaxposeError
from jaxpose.importers import import_session

SIZE = (1152, 1024)


@pytest.fixture(scope="module")
def mouse(shared_data):
    return shared_data / "dannce-mouse"


@pytest.fixture(scope="module")
def imported(mouse, tmp_path_factory):
    dest = tmp_path_factory.mktemp("dannce") / "mouse"
    notes = import_session("dannce", mouse, dest, size=SIZE)
    return dest, notes


def _raw(mouse):
    """data_2d, data_3d straight from the .mat (no jaxpose reader)."""
    import scipy.io

    m = scipy.io.loadmat(str(mouse / "label3d_dannce.mat"))
    labels = m["labelData"].ravel()
    uv = np.stack(
        [lab["data_2d"][0, 0].reshape(len(lab["data_2d"][0, 0]), -1, 2) for lab in labels], 1
    )
    xyz = labels[0]["data_3d"][0, 0]
    return uv, xyz.reshape(len(xyz), -1, 3)


def test_the_imported_mouse_passes_check(imported):
    from jaxpose.check import blocking, check_session
    from jaxpose.io.session import load_session
    from jaxpose.io.skeleton_files import session_skeleton
    from jaxpose.skeleton import preset

    dest, _ = imported
    assert blocking(check_session(dest)) == []
    session = load_session(dest)
    assert session.skeleton == {"preset": "rodent"}
    assert session.keypoints is None and session.cameras == tuple(f"Camera{i}" for i in range(1, 7))
    assert session_skeleton(session).nodes == preset("rodent").nodes


def test_the_rig_keeps_skew_and_reprojects_the_labels(imported, mouse):
    import tomllib

    from jaxpose.geometry.numpy_twin import project_points

    dest, _ = imported
    rig = tomllib.loads((dest / "calibration.toml").read_text())
    cams = [rig[k] for k in sorted(rig) if k != "metadata"]
    assert [tuple(c["size"]) for c in cams] == [SIZE] * 6
    uv, xyz = _raw(mouse)
    seen = np.isfinite(xyz[..., 0])
    for c, cam in enumerate(cams):
        K = np.array(cam["matrix"])
        assert K[0, 1] != 0.0  # the skew is kept
        got = project_points(xyz[seen], cam["rotation"], cam["translation"], K, cam["distortions"])
        assert np.abs(got - uv[:, c][seen]).max() < 0.01  # without the skew: up to 1.6 px off


def test_labels_and_truth_are_kept_with_their_nans(imported, mouse):
    from jaxpose.io.keypoints import read_part_table
    from jaxpose.skeleton import preset

    dest, _ = imported
    uv, xyz = _raw(mouse)
    for c in range(6):
        table = read_part_table(dest / "keypoints" / f"Camera{c + 1}.analysis.h5")
        assert table.values.shape[:2] == uv.shape[::2][:1] + (22,)
        np.testing.assert_array_equal(np.isnan(table.values[..., 0]), np.isnan(uv[:, c, :, 0]))
        np.testing.assert_allclose(table.values[..., :2], uv[:, c], atol=1e-4, equal_nan=True)
    with np.load(dest / "truth" / "joints.npz") as z:
        np.testing.assert_array_equal(z["joints"], xyz)
        assert tuple(z["nodes"]) == preset("rodent").nodes and z["video_frames"][0] == 27
    assert np.isnan(xyz).any()  # the file's unlabelled points stay NaN in the truth


def test_noise_seed_gives_the_benchmarks_errors(mouse, tmp_path):
    from jaxpose.importers.label_noise import noisy_labels
    from jaxpose.io.keypoints import read_part_table

    dest = tmp_path / "noisy"
    import_session("dannce", mouse, dest, size=SIZE, noise_seed=3)
    uv, _ = _raw(mouse)
    want, bad = noisy_labels(uv, 3)
    got = read_part_table(dest / "keypoints" / "Camera2.analysis.h5").values[..., :2]
    np.testing.assert_allclose(got, want[:, 1], atol=1e-4, equal_nan=True)
    labelled = np.isfinite(uv[..., 0])
    missing = np.isnan(want[..., 0])[labelled].mean()
    assert 0.03 < missing < 0.07 and 0.01 < bad[labelled].mean() < 0.03


def test_missing_or_wrong_size_is_refused(mouse, tmp_path):
    with pytest.raises(JaxposeError, match="no image size") as e:
        import_session("dannce", mouse, tmp_path / "a")
    assert e.value.key == "--size"
    with pytest.raises(JaxposeError, match="Camera1: .* outside a 640x480 image"):
        import_session("dannce", mouse, tmp_path / "b", size=(640, 480))
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_a_full_destination_is_refused_unless_forced(mouse, tmp_path):
    before = {p.name: p.stat().st_mtime_ns for p in mouse.iterdir()}
    dest = tmp_path / "full"
    dest.mkdir()
    (dest / "mine.txt").write_text("keep")
    with pytest.raises(JaxposeError, match="not empty"):
        import_session("dannce", mouse, dest, size=SIZE)
    assert (dest / "mine.txt").read_text() == "keep"
    import_session("dannce", mouse, dest, size=SIZE, force=True)
    assert not (dest / "mine.txt").exists() and (dest / "session.toml").is_file()
    assert {p.name: p.stat().st_mtime_ns for p in mouse.iterdir()} == before
    assert [p for p in os.listdir(tmp_path) if p.startswith(".")] == []  # no scratch left


def test_a_label_file_of_other_points_needs_its_skeleton(mouse, tmp_path):
    import shutil

    import scipy.io

    m = scipy.io.loadmat(str(mouse / "label3d_dannce.mat"))
    for lab in m["labelData"].ravel():
        lab["data_2d"][0, 0] = lab["data_2d"][0, 0][:, :40]
        lab["data_3d"][0, 0] = lab["data_3d"][0, 0][:, :60]
    src = tmp_path / "src"
    src.mkdir()
    scipy.io.savemat(
        str(src / "label3d_dannce.mat"), {k: v for k, v in m.items() if not k.startswith("__")}
    )
    with pytest.raises(JaxposeError, match="20 points and no skeleton file"):
        import_session("dannce", src, tmp_path / "a", size=SIZE)
    shutil.copy(mouse / "mouse22_skeleton.mat", src)
    with pytest.raises(JaxposeError, match="names 22 points but the labels have 20"):
        import_session("dannce", src, tmp_path / "b", size=SIZE)


def test_the_import_command(mouse, tmp_path):
    from typer.testing import CliRunner

    from jaxpose.cli import app

    dest = tmp_path / "cli"
    result = CliRunner().invoke(
        app, ["import", "dannce", str(mouse), str(dest), "--size", "1152", "1024"]
    )
    assert result.exit_code == 0, result.output
    assert "imported dannce" in result.output and (dest / "session.toml").is_file()
    result = CliRunner().invoke(app, ["import", "dannce", str(mouse), str(tmp_path / "x")])
    assert result.exit_code == 2 and "no image size" in result.output
    result = CliRunner().invoke(
        app, ["import", "anipose", str(mouse), str(tmp_path / "y"), "--size", "1", "2"]
    )
    assert result.exit_code == 2 and "--size does not apply to `import anipose`" in result.output
