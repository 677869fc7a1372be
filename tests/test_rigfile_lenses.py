"""calibration.toml with fisheye lenses and skewed matrices: aniposelib both ways, DANNCE's."""

from __future__ import annotations

import cv2
import jax.numpy as jnp
import numpy as np
import pytest
import tomli_w

from jaxpose.errors import JaxposeError
from jaxpose.geometry import make_camera, project_rig, triangulate
from jaxpose.geometry.numpy_twin import RigArrays
from jaxpose.io.rigfile import read_rig, write_rig

aniposelib_cameras = pytest.importorskip("aniposelib.cameras")


def _fisheye_rig(n: int, seed: int, pinhole_every: int = 0):
    """Cameras on a 1.5 m ring looking at the origin with wide lenses (f ~ 300 px)."""
    rng = np.random.default_rng(seed)
    rvecs, tvecs, dists, lenses = [], [], [], []
    for i in range(n):
        yaw = 2 * np.pi * i / n + rng.normal() * 0.05
        centre = np.array([1500 * np.sin(yaw), -400.0 + rng.normal() * 30, -1500 * np.cos(yaw)])
        z = -centre / np.linalg.norm(centre)
        x = np.cross([0.0, 1.0, 0.0], z)
        x /= np.linalg.norm(x)
        rot = np.stack([x, np.cross(z, x), z])
        rvecs.append(cv2.Rodrigues(rot)[0][:, 0])
        tvecs.append(-rot @ centre)
        fish = not (pinhole_every and i % pinhole_every == pinhole_every - 1)
        lenses.append(fish)
        if fish:
            dists.append([*rng.uniform(-0.05, 0.05, 2), *rng.uniform(-0.01, 0.01, 2), 0.0])
        else:
            dists.append([rng.uniform(-0.2, -0.1), rng.uniform(0.0, 0.1), 1e-3, -1e-3, 0.0])
    return make_camera(
        rvecs,
        tvecs,
        rng.uniform(280, 320, (n, 2)),
        rng.uniform(630, 650, (n, 2)),
        dists,
        names=tuple(f"gopro{i}" for i in range(n)),
        sizes=((1280, 960),) * n,
        fisheye=lenses,
    )


def _points(seed: int, n: int = 40):
    return np.random.default_rng(seed).normal(size=(n, 3)) * [400.0, 200.0, 400.0]


def test_we_read_aniposelib_fisheye_files(tmp_path):
    rng = np.random.default_rng(1)
    cams = []
    for i in range(3):
        k = np.array([[300.0 + 5 * i, 0.0, 640.0], [0.0, 301.0, 480.0], [0.0, 0.0, 1.0]])
        kind = aniposelib_cameras.FisheyeCamera if i < 2 else aniposelib_cameras.Camera
        dist = rng.normal(size=4) * 0.02 if i < 2 else np.array([-0.1, 0.05, 0.0, 0.0, 0.0])
        rvec = np.array([0.0, 0.5 * (i - 1), 0.0]) + rng.normal(size=3) * 0.05
        tvec = np.array([0.0, 0.0, 1500.0]) + rng.normal(size=3) * 20
        cams.append(kind(matrix=k, dist=dist, size=(1280, 960), rvec=rvec, tvec=tvec, name=f"c{i}"))
    group = aniposelib_cameras.CameraGroup(cams)
    path = tmp_path / "anipose.toml"
    group.dump(str(path))
    assert path.read_text().count("fisheye = true") == 2
    rig, _ = read_rig(path)
    assert np.array_equal(np.asarray(rig.fisheye), [1.0, 1.0, 0.0])
    pts = _points(2)
    ours = np.asarray(project_rig(rig, jnp.asarray(pts)))
    assert np.max(np.abs(ours - group.project(pts))) < 0.01


def test_aniposelib_reads_our_fisheye_files_and_we_read_them_back(tmp_path):
    rig = _fisheye_rig(4, seed=3, pinhole_every=4)  # three fisheye cameras, one pinhole
    path = write_rig(tmp_path / "calibration.toml", rig)
    group = aniposelib_cameras.CameraGroup.load(str(path))
    kinds = [type(c).__name__ for c in group.cameras]
    assert kinds == ["FisheyeCamera"] * 3 + ["Camera"]
    pts = _points(4)
    ours = np.asarray(project_rig(rig, jnp.asarray(pts)))
    assert np.max(np.abs(ours - group.project(pts))) < 0.01
    back, _ = read_rig(path)
    for key in ("rvec", "tvec", "focal", "center", "dist", "skew", "fisheye"):
        assert np.array_equal(np.asarray(getattr(back, key)), np.asarray(getattr(rig, key)))


def test_bad_lens_tables_are_named(tmp_path):
    text = write_rig(tmp_path / "calibration.toml", _fisheye_rig(2, seed=5)).read_text()
    five = tmp_path / "five.toml"
    five.write_text(text.replace("distortions = [", "distortions = [\n    0.0,", 1))
    with pytest.raises(JaxposeError, match="fisheye camera needs 1 to 4") as e:
        read_rig(five)
    assert "cam_0.distortions" in str(e.value)
    word = tmp_path / "word.toml"
    word.write_text(text.replace("fisheye = true", 'fisheye = "yes"', 1))
    with pytest.raises(JaxposeError, match="true or false") as e:
        read_rig(word)
    assert "cam_0.fisheye" in str(e.value)


def _dannce_tables(shared_data):
    """The DANNCE mouse's six cameras as calibration.toml tables, and its 2D/3D labels."""
    from jaxpose.io.dannce import read_dannce_labels

    labels = read_dannce_labels(shared_data / "dannce-mouse" / "label3d_dannce.mat")
    tables = {
        f"cam_{i}": {
            "name": name,
            "size": [1152, 1024],
            "matrix": labels.matrix[i].tolist(),
            "distortions": labels.dist[i].tolist(),
            "rotation": labels.rvec[i].tolist(),
            "translation": labels.tvec[i].tolist(),
        }
        for i, name in enumerate(labels.cameras)
    }
    n_cams = len(labels.cameras)
    points_2d = np.moveaxis(labels.points_2d, 1, 0).reshape(n_cams, -1, 2)
    return tables, points_2d, labels.points_3d.reshape(-1, 3)


def test_dannce_skew_is_read_kept_and_written(tmp_path, shared_data):
    """DANNCE's labels are exact projections: with the skew they come back to 0.01 px."""
    tables, uv, xyz = _dannce_tables(shared_data)
    path = tmp_path / "dannce.toml"
    path.write_text(tomli_w.dumps({**tables, "metadata": {}}))
    rig, _ = read_rig(path)
    skews = np.array([t["matrix"][0][1] for t in tables.values()])
    assert np.all(skews != 0.0) and np.array_equal(np.asarray(rig.skew), skews)
    seen = np.all(np.isfinite(xyz), axis=1)
    ours = np.asarray(project_rig(rig, jnp.asarray(xyz[seen])))
    err = np.linalg.norm(ours - uv[:, seen], axis=-1)
    assert np.max(err) < 0.01
    # dropping the skew moves the points by a few tenths of a pixel (the bug this guards)
    flat = make_camera(rig.rvec, rig.tvec, rig.focal, rig.center, rig.dist)
    moved = np.linalg.norm(np.asarray(project_rig(flat, jnp.asarray(xyz[seen]))) - ours, axis=-1)
    assert np.min(np.median(moved, axis=1)) > 0.1
    # the numpy twin projects and triangulates with the skew too
    arrays = RigArrays.from_rig(rig)
    twin = np.stack([arrays.project(c, xyz[seen]) for c in range(rig.n_cams)])
    np.testing.assert_allclose(twin, ours, atol=1e-8)
    np.testing.assert_allclose(arrays.triangulate(uv[:, seen]), xyz[seen], atol=1e-3)
    core = np.asarray(triangulate(rig, jnp.asarray(uv[:, seen])))
    np.testing.assert_allclose(core, xyz[seen], atol=1e-3)
    # written back: the matrix keeps its skew entry, and the file reads back the same rig
    again = write_rig(tmp_path / "again.toml", rig)
    back, _ = read_rig(again)
    assert np.array_equal(np.asarray(back.skew), skews)
    np.testing.assert_allclose(np.asarray(project_rig(back, jnp.asarray(xyz[seen]))), ours, atol=0)
