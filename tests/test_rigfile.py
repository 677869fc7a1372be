"""calibration.toml: exact round trip, and interchange with aniposelib in both directions."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from jaxpose.errors import JaxposeError
from jaxpose.geometry import make_camera, project_rig
from jaxpose.io.rigfile import board_from_metadata, board_metadata, read_rig, write_rig
from jaxpose.io.session import BoardSpec

aniposelib_cameras = pytest.importorskip("aniposelib.cameras")


def random_rig(n=6, seed=0):
    rng = np.random.default_rng(seed)
    return make_camera(
        rng.normal(size=(n, 3)),
        rng.normal(size=(n, 3)) * 10 + [0, 0, 250],
        rng.uniform(700, 900, size=(n, 2)),
        rng.uniform(320, 340, size=(n, 2)),
        np.column_stack(
            [rng.uniform(-0.2, -0.1, n), rng.uniform(0.05, 0.1, n), rng.normal(size=(n, 3)) * 1e-3]
        ),
        names=tuple(f"cam{i}" for i in range(n)),
        sizes=((659, 494),) * n,
    )


@pytest.mark.parametrize("n", [2, 12])
def test_exact_round_trip(tmp_path, n):
    rig = random_rig(n)
    path = write_rig(tmp_path / "calibration.toml", rig, {"rms_px": [0.1, 0.2], "boards": 40})
    back, meta = read_rig(path)
    for key in ("rvec", "tvec", "focal", "center", "dist"):
        assert np.array_equal(np.asarray(getattr(back, key)), np.asarray(getattr(rig, key)))
    assert back.names == rig.names and back.sizes == rig.sizes
    assert meta == {"rms_px": [0.1, 0.2], "boards": 40}
    text = path.read_text()
    # tables must sort in camera order (aniposelib sorts section names as strings)
    sections = [line.strip("[]") for line in text.splitlines() if line.startswith("[cam_")]
    assert sections == sorted(sections)


def test_aniposelib_loads_our_file_and_projects_as_we_do(tmp_path):
    rig = random_rig(4, seed=1)
    path = write_rig(tmp_path / "calibration.toml", rig)
    group = aniposelib_cameras.CameraGroup.load(str(path))
    assert [c.get_name() for c in group.cameras] == list(rig.names)
    pts = np.random.default_rng(2).normal(size=(30, 3)) * 30
    theirs = group.project(pts)
    ours = np.asarray(project_rig(rig, jnp.asarray(pts)))
    np.testing.assert_allclose(ours, theirs, atol=1e-9)


def test_we_load_aniposelib_files(tmp_path):
    rng = np.random.default_rng(3)
    cams = []
    for i in range(3):
        k = np.array([[800.0 + i, 0, 330], [0, 805.0, 240], [0, 0, 1]])
        cam = aniposelib_cameras.Camera(
            matrix=k,
            dist=np.array([-0.1, 0.05, 0.001, 0.0, 0.0]),
            size=(659, 494),
            rvec=rng.normal(size=3),
            tvec=rng.normal(size=3) * 5 + [0, 0, 250],
            name=f"c{i}",
        )
        cams.append(cam)
    group = aniposelib_cameras.CameraGroup(cams, metadata={"note": "from aniposelib"})
    path = tmp_path / "anipose.toml"
    group.dump(str(path))
    rig, meta = read_rig(path)
    assert rig.names == ("c0", "c1", "c2") and meta["note"] == "from aniposelib"
    pts = rng.normal(size=(20, 3)) * 30
    np.testing.assert_allclose(
        np.asarray(project_rig(rig, jnp.asarray(pts))), group.project(pts), atol=1e-9
    )


def test_nan_and_bad_shapes_are_named(tmp_path):
    rig = random_rig(2)
    path = write_rig(tmp_path / "calibration.toml", rig)
    text = path.read_text()
    bad = tmp_path / "nan.toml"
    bad.write_text(
        text.replace("[cam_1]", "[cam_1]\n", 1).replace(
            "translation = [", "translation = [\n    nan,", 1
        )
    )
    with pytest.raises(JaxposeError) as e:
        read_rig(bad)
    assert "nan.toml" in str(e.value) and "cam_0.translation" in str(e.value)
    missing = tmp_path / "missing.toml"
    with pytest.raises(JaxposeError, match="not found"):
        read_rig(missing)


@pytest.mark.parametrize(
    "board",
    [
        BoardSpec(inner_corners=(9, 6), square_mm=24.0),
        BoardSpec(
            kind="charuco",
            inner_corners=(6, 5),
            square_mm=20.0,
            marker_mm=15.0,
            dictionary="DICT_5X5_100",
            legacy_pattern=True,
        ),
    ],
)
def test_metadata_board_records_the_whole_board(tmp_path, board):
    """[metadata.board] holds marker_mm, dictionary and the legacy pattern: the board comes back."""
    meta = {"board": board_metadata(board)}
    _, back = read_rig(write_rig(tmp_path / "calibration.toml", random_rig(2), meta))
    assert board_from_metadata(back) == board
    if board.kind == "charuco":
        assert back["board"]["marker_mm"] == 15.0 and back["board"]["dictionary"] == "DICT_5X5_100"
