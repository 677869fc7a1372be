"""`jaxpose import deepfly3d`: a DeepFly3D result pickle (7 cameras, the fly's 38 points) made
here from the fly preset, imported, checked and tracked with defaults through the CLI.

The fixture follows DeepFly3D's layout: ``points2d`` ``(7, frames, 38, 2)`` normalized to
[0, 1] as (row, column), ``(0, 0)`` where a camera does not see a point (cameras 0-2 see the
left side, 4-6 the right, camera 3 none; cameras 2 and 4 not the antenna and stripes, as
DeepFly3D's 2D stage fills them), the cameras keyed by index (R, tvec, intr, distort),
``image_shape`` [width, height] and the truth as ``points3d_wo_procrustes``. Projection is
OpenCV's (independent of jaxpose's camera model).
"""

from __future__ import annotations

import pickle
from pathlib import Path

import cv2
import numpy as np
import pytest

N_FRAMES, NOISE_PX, SIZE = 20, 0.5, (960, 480)
FOCAL, RADIUS = 9000.0, 90.0  # px, mm: the fly (~3 mm) spans ~300 px
AZIMUTHS = (150.0, 105.0, 60.0, 0.0, -60.0, -105.0, -150.0)  # left side, front, right side
_LEG = (0.35, 0.75, 0.6, 0.5)  # coxa, femur, tibia, tarsus (mm)
_COXA = {"F": (0.55, 0.15, -0.1), "M": (0.3, 0.2, -0.15), "H": (0.05, 0.2, -0.15)}
_OUT = {"F": 40.0, "M": 90.0, "H": 140.0}  # each leg's plane: degrees from forward
_HEAD = {"Antenna": (1.1, 0.1, 0.25)}
_STRIPES = ((-0.7, 0.25, 0.1), (-1.0, 0.22, 0.05), (-1.3, 0.17, 0.0))


def fly_motion(n_frames: int) -> np.ndarray:
    """``(frames, 38, 3)`` mm in the fly preset's order: a tethered fly whose legs swing in
    their planes (edge lengths fixed), the thorax, antennae and stripes still."""
    from jaxpose.skeleton import preset

    nodes = preset("fly").nodes
    out = np.zeros((n_frames, len(nodes), 3))
    for t in range(n_frames):
        pos: dict[str, np.ndarray] = {}
        for side, sy in (("L", 1.0), ("R", -1.0)):
            for k, (leg, (x, y, z)) in enumerate(_COXA.items()):
                phase = 0.45 * t + np.pi * k + (np.pi if side == "R" else 0.0)
                heading = np.radians(_OUT[leg] + 15.0 * np.sin(phase))
                plane = np.array([np.cos(heading), sy * np.sin(heading), 0.0])
                p = np.array([x, sy * y, z])
                angles = (-0.3, 0.2 + 0.25 * np.cos(phase), -1.0, -0.6)  # from horizontal
                pos[f"{side}{leg}_BodyCoxa"] = p
                names = ("CoxaFemur", "FemurTibia", "TibiaTarsus", "TarsusTip")
                for name, length, a in zip(names, _LEG, np.cumsum(angles), strict=True):
                    p = p + length * (np.cos(a) * plane + np.array([0.0, 0.0, np.sin(a)]))
                    pos[f"{side}{leg}_{name}"] = p
            hx, hy, hz = _HEAD["Antenna"]
            pos[f"{side}_Antenna"] = np.array([hx, sy * hy, hz])
            for i, (x, y, z) in enumerate(_STRIPES, 1):
                pos[f"{side}_Stripe{i}"] = np.array([x, sy * y, z])
        out[t] = [pos[n] for n in nodes]
    return out


def fly_rig() -> list[dict]:
    """DeepFly3D's ring: seven cameras around the fly, slightly above it, looking at it."""
    from jaxpose.synth.rig import look_at

    cams = []
    for az in AZIMUTHS:
        a = np.radians(az)
        centre = RADIUS * np.array([np.cos(a), np.sin(a), 0.15])
        rot = look_at(centre, np.zeros(3), np.array([0.0, 0.0, -1.0]))
        intr = np.array([[FOCAL, 0.0, SIZE[0] / 2], [0.0, FOCAL, SIZE[1] / 2], [0.0, 0.0, 1.0]])
        cams.append({"R": rot, "tvec": -rot @ centre, "intr": intr, "distort": np.zeros(5)})
    return cams


def _seen(n_nodes: int) -> np.ndarray:
    """``(7, 38)``: which camera DeepFly3D's 2D stage gives which point."""
    seen = np.zeros((7, n_nodes), bool)
    seen[[0, 1, 2], :19] = True
    seen[[4, 5, 6], 19:] = True
    seen[2, 15:19] = seen[4, 34:38] = False
    return seen


def write_result(path: Path, overrides: dict | None = None, seed: int = 0) -> dict:
    """A DeepFly3D result pickle of the synthetic fly; returns the dict written."""
    truth = fly_motion(N_FRAMES)
    cams = fly_rig()
    rng = np.random.default_rng(seed)
    w, h = SIZE
    points2d = np.zeros((7, N_FRAMES, truth.shape[1], 2))
    seen = _seen(truth.shape[1])
    for c, cam in enumerate(cams):
        rvec = cv2.Rodrigues(cam["R"])[0]
        uv, _ = cv2.projectPoints(
            truth.reshape(-1, 3), rvec, cam["tvec"], cam["intr"], cam["distort"]
        )
        uv = uv.reshape(N_FRAMES, -1, 2) + rng.normal(0.0, NOISE_PX, (N_FRAMES, truth.shape[1], 2))
        assert (uv > 0).all() and (uv[..., 0] < w).all() and (uv[..., 1] < h).all()
        norm = np.stack([uv[..., 1] / h, uv[..., 0] / w], -1)  # (row, column) / size
        points2d[c] = np.where(seen[c][None, :, None], norm, 0.0)
    data = {c: cam for c, cam in enumerate(cams)}
    data.update(
        points2d=points2d,
        points3d_wo_procrustes=truth,
        points3d=truth - truth.mean((0, 1)),  # template-aligned in DeepFly3D: not the truth
        image_shape=[w, h],
        camera_ordering=np.arange(7),
        heatmap_confidence=np.ones((7, N_FRAMES, truth.shape[1])),
    )
    data.update(overrides or {})
    with open(path, "wb") as f:
        pickle.dump(data, f)
    return data


def dlt(data: dict) -> np.ndarray:
    """``(frames, 38, 3)``: each point triangulated alone (linear, SVD) from the cameras that
    see it, with the pickle's own cameras and (row, column) normalized 2D: the reference."""
    w, h = data["image_shape"]
    p2 = data["points2d"]
    proj = [c["intr"] @ np.c_[c["R"], c["tvec"]] for c in (data[i] for i in range(len(p2)))]
    out = np.full(p2.shape[1:3] + (3,), np.nan)
    for t, j in np.ndindex(*p2.shape[1:3]):
        rows = []
        for c, pm in enumerate(proj):
            y, x = p2[c, t, j] * (h, w)
            if x and y:
                rows += [x * pm[2] - pm[0], y * pm[2] - pm[1]]
        v = np.linalg.svd(np.array(rows))[2][-1]
        out[t, j] = v[:3] / v[3]
    return out


@pytest.fixture(scope="module")
def tracked(tmp_path_factory):
    """The fixture imported, checked and tracked with defaults through the CLI."""
    pytest.importorskip("h5py")
    from typer.testing import CliRunner

    from jaxpose.cli import app

    root = tmp_path_factory.mktemp("deepfly3d")
    src = root / "images_df3d"
    src.mkdir()
    data = write_result(src / "df3d_result_images.pkl")
    dest = root / "fly"
    runner = CliRunner()
    imported = runner.invoke(app, ["import", "deepfly3d", str(src), str(dest)])
    checked = runner.invoke(app, ["check", str(dest)])
    run = runner.invoke(app, ["track", str(dest)])
    return dest, imported, checked, run, data


def test_the_fly_is_imported_checked_and_tracked_with_all_38_points(tracked):
    from jaxpose.skeleton import preset

    dest, imported, checked, run, data = tracked
    assert imported.exit_code == 0, imported.output
    assert checked.exit_code == 0, checked.output
    assert run.exit_code == 0, run.output
    assert 'preset = "fly"' in (dest / "session.toml").read_text()
    with np.load(dest / "runs" / "default" / "poses.npz") as z:
        names, points = tuple(str(n) for n in z["node_names"]), z["points"]
    assert names == preset("fly").nodes and points.shape == (N_FRAMES, 38, 3)
    assert np.isfinite(points).all()
    truth = np.load(dest / "truth" / "joints.npz")["joints"]
    err = np.linalg.norm(points - truth, axis=-1)
    ref = np.linalg.norm(dlt(data) - truth, axis=-1)
    # 0.5 px at 90 mm with f = 9000 px is 5 um per view; 2-3 views per point
    px_mm = RADIUS / FOCAL
    print(f"fly: mean 3D error {err.mean() * 1e3:.2f} um ({err.mean() / px_mm:.2f} px at the "
          f"fly), each point triangulated alone {ref.mean() * 1e3:.2f} um")  # fmt: skip
    assert err.mean() < 2 * NOISE_PX * px_mm, err.mean()
    assert err.mean() <= ref.mean(), (err.mean(), ref.mean())


def test_the_pixels_are_denormalized_in_x_y_order(tracked):
    import h5py

    dest, data = tracked[0], tracked[-1]
    with h5py.File(dest / "keypoints" / "camera_1.analysis.h5", "r") as f:
        tracks = np.asarray(f["tracks"])  # (tracks, 2, nodes, frames)
    xy = np.moveaxis(tracks[0], [0, 1, 2], [2, 1, 0])  # (frames, nodes, 2)
    row_col = data["points2d"][1]
    np.testing.assert_allclose(xy[..., 0][:, :19], row_col[:, :19, 1] * SIZE[0], atol=1e-6)
    np.testing.assert_allclose(xy[..., 1][:, :19], row_col[:, :19, 0] * SIZE[1], atol=1e-6)
    assert np.isnan(xy[:, 19:]).all()  # (0, 0): not seen by camera 1


@pytest.mark.parametrize(
    ("overrides", "args", "says"),
    [
        ({"image_shape": None}, [], "--size W H"),
        ({"points2d": "px"}, [], "normalized to [0, 1]"),
        ({0: {"R": np.eye(3)}}, [], "camera 0 has no calibration"),
        ({}, ["--size", "640", "480"], "disagrees with the file's image_shape"),
    ],
)
def test_bad_results_are_refused_by_name(tmp_path, overrides, args, says):
    pytest.importorskip("h5py")
    from typer.testing import CliRunner

    from jaxpose.cli import app

    if overrides.get("points2d") == "px":
        good = write_result(tmp_path / "good.pkl")
        overrides = {"points2d": good["points2d"] * np.array([SIZE[1], SIZE[0]])}
    write_result(tmp_path / "df3d_result_x.pkl", overrides)
    result = CliRunner().invoke(
        app, ["import", "deepfly3d", str(tmp_path / "df3d_result_x.pkl"), str(tmp_path / "s")]
    + args)  # fmt: skip
    assert result.exit_code != 0
    assert says in " ".join(result.output.split()), result.output
    assert not (tmp_path / "s").exists()
