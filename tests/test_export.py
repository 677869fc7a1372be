"""`jaxpose export`: each format read back by its own library and compared with poses.npz."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from bad_inputs.build import CAMERAS, _k, _rig_arrays, build_valid_session, truth_points
from typer.testing import CliRunner

from jaxpose.cli import app
from jaxpose.errors import JaxposeError
from jaxpose.export import export_run
from jaxpose.export.angles import columns
from jaxpose.io.atomic import save_npz

FPS = 70.0  # the corpus session's rate
LEGS = ("L1", "R1")


@pytest.fixture(scope="module")
def run_session(tmp_path_factory) -> tuple[Path, np.ndarray, np.ndarray]:
    """The corpus session with a run whose joints carry NaN (a leg lost, one joint unknown)."""
    session = build_valid_session(tmp_path_factory.mktemp("export") / "session")
    joints, _ = truth_points()
    joints = joints + np.random.default_rng(0).normal(0, 0.2, joints.shape) + [3.0, -2.0, 300.0]
    joints[1, 0] = np.nan  # leg L1 lost in frame 1
    joints[2, 1, 1] = np.nan  # one joint unknown (the corpus's legs have 3)
    # each joint's covariance (symmetric positive definite, mm²), NaN where the joint is lost
    a = np.random.default_rng(1).normal(0, 0.1, joints.shape + (3,))
    cov = a @ np.swapaxes(a, -1, -2) + 0.01 * np.eye(3)
    cov[~np.all(np.isfinite(joints), axis=-1)] = np.nan
    save_npz(
        session / "runs" / "r1" / "poses.npz",
        joints=joints,
        joints_fabrik=joints + 0.5,
        joints_cov=cov,
        status=np.zeros(joints.shape[:2], int),
    )
    return session, joints, cov


@pytest.fixture(scope="module")
def exported(run_session) -> dict[str, Path]:
    session, *_ = run_session
    paths = export_run(session, "r1", ["nwb,c3d", "netcdf", "angles"])
    return {p.suffix: p for p in paths}


def _names(joints: np.ndarray) -> list[str]:
    return [f"{leg}_{j}" for leg in LEGS for j in range(joints.shape[2])]


def test_writes_every_format_into_the_run(run_session, exported):
    session, *_ = run_session
    assert set(exported) == {".nwb", ".c3d", ".nc", ".csv"}
    for path in exported.values():
        assert path.parent == session / "runs" / "r1" / "export"
    assert not any(p.name.startswith(".") for p in (session / "runs" / "r1" / "export").iterdir())


def test_nwb_reads_back_with_pynwb(run_session, exported):
    import pynwb

    _, joints, cov = run_session
    with pynwb.NWBHDF5IO(str(exported[".nwb"]), mode="r") as io:
        nwb = io.read()
        pe = nwb.processing["behavior"]["PoseEstimation"]
        names = _names(joints)
        assert list(pe.pose_estimation_series) == sorted(names) or set(
            pe.pose_estimation_series
        ) == set(names)
        for k, name in enumerate(names):
            s = pe.pose_estimation_series[name]
            leg, j = divmod(k, joints.shape[2])
            got = np.asarray(s.data[:])
            np.testing.assert_allclose(got, joints[:, leg, j], atol=1e-6, rtol=0)
            assert np.array_equal(np.isnan(got), np.isnan(joints[:, leg, j]))
            assert s.unit == "mm" and s.rate == FPS
        got_cov = np.asarray(nwb.processing["behavior"]["PoseCovariance"].data[:])
        np.testing.assert_array_equal(got_cov, cov.reshape(len(cov), -1, 3, 3))
        skeleton = nwb.processing["behavior"]["Skeletons"]["legs"]
        assert list(skeleton.nodes[:]) == names
        edges = np.asarray(skeleton.edges[:])
        assert [tuple(e) for e in edges][:2] == [(0, 1), (1, 2)]
        assert len(edges) == len(LEGS) * (joints.shape[2] - 1)
        # the rig as CalibratedCamera devices, against the corpus's own camera arrays
        import cv2

        rvecs, tvecs = _rig_arrays()
        for c, cam in enumerate(CAMERAS):
            device = nwb.devices[cam]
            np.testing.assert_allclose(device.intrinsic_matrix[:], _k(), atol=1e-9)
            np.testing.assert_allclose(
                device.rotation_matrix[:], cv2.Rodrigues(np.asarray(rvecs[c], float))[0], atol=1e-9
            )
            np.testing.assert_allclose(device.translation_vector[:], tvecs[c], atol=1e-9)


def test_nwb_loads_in_movement(run_session, exported):
    load_poses = pytest.importorskip("movement.io.load_poses")
    _, joints, cov = run_session
    ds = load_poses.from_nwb_file(exported[".nwb"])
    position = ds.position.sel(keypoints=_names(joints)).values[..., 0]  # (time, space, kp)
    ref = joints.reshape(len(joints), -1, 3).transpose(0, 2, 1)
    np.testing.assert_allclose(position, ref, atol=1e-6, rtol=0)
    assert ds.attrs["fps"] == FPS


def test_c3d_reads_back_with_ezc3d(run_session, exported):
    import ezc3d

    _, joints, cov = run_session
    c3d = ezc3d.c3d(str(exported[".c3d"]))
    point = c3d["parameters"]["POINT"]
    assert point["LABELS"]["value"] == _names(joints)
    assert point["RATE"]["value"][0] == FPS
    assert point["UNITS"]["value"] == ["mm"]
    got = c3d["data"]["points"][:3].transpose(2, 1, 0)  # (frames, markers, 3)
    ref = joints.reshape(len(joints), -1, 3)
    # C3D holds 32-bit floats: the values are the run's, rounded to float32
    known = np.all(np.isfinite(ref), axis=-1)
    np.testing.assert_array_equal(got[known], ref[known].astype(np.float32).astype(np.float64))
    assert np.max(np.abs(got[known] - ref[known])) < 1e-4
    residuals = c3d["data"]["meta_points"]["residuals"][0].T  # (frames, markers)
    assert np.all(residuals[~known] == -1)
    # a known marker's residual: the joint's RMS standard deviation, sqrt(trace(C) / 3)
    rms = np.sqrt(np.trace(cov, axis1=-2, axis2=-1) / 3).reshape(len(cov), -1)
    step = -point["SCALE"]["value"][0]  # one byte of residual per |scale|
    assert 0 < step < 0.01
    # (ezc3d truncates to the step below)
    np.testing.assert_allclose(residuals[known], rms[known], atol=step * 1.001, rtol=0)
    assert np.all(np.isnan(got[~known]))


def test_netcdf_opens_as_a_movement_dataset(run_session, exported):
    import xarray as xr

    _, joints, cov = run_session
    with xr.open_dataset(exported[".nc"]) as ds:
        ds = ds.load()
    assert ds.position.dims == ("time", "space", "keypoints", "individuals")
    assert ds.confidence.dims == ("time", "keypoints", "individuals")
    assert list(ds.keypoints.values) == _names(joints)
    assert list(ds.space.values) == ["x", "y", "z"]
    ref = joints.reshape(len(joints), -1, 3).transpose(0, 2, 1)
    np.testing.assert_allclose(ds.position.values[..., 0], ref, atol=1e-6, rtol=0)
    np.testing.assert_allclose(ds.time.values, np.arange(len(joints)) / FPS)
    std = np.sqrt(np.diagonal(cov, axis1=-2, axis2=-1)).reshape(len(cov), -1, 3)
    np.testing.assert_allclose(ds.position_std.values[..., 0], std.transpose(0, 2, 1), rtol=1e-12)
    # movement's own validator and its constructor agree on the layout
    datasets = pytest.importorskip("movement.validators.datasets")
    load_poses = pytest.importorskip("movement.io.load_poses")
    datasets.ValidPosesInputs.validate(ds)
    reference = load_poses.from_numpy(
        ds.position.values,
        ds.confidence.values,
        individual_names=list(ds.individuals.values),
        keypoint_names=list(ds.keypoints.values),
        fps=FPS,
        source_software="jaxpose",
    )
    xr.testing.assert_equal(ds[["position", "confidence"]], reference[["position", "confidence"]])
    for key in ("fps", "time_unit", "ds_type", "source_software"):
        assert ds.attrs[key] == reference.attrs[key]


def test_angles_csv_reads_back_with_pandas(run_session, exported):
    pd = pytest.importorskip("pandas")
    _, joints, cov = run_session
    table = pd.read_csv(exported[".csv"])
    assert list(table.columns) == ["frame", "time_s", "leg", "coxa_femur_deg"]
    assert columns(5)[3:] == ["coxa_femur_deg", "femur_tibia_deg", "tibia_metatarsus_deg"]
    assert len(table) == len(joints) * len(LEGS)
    for _, row in table.iloc[::3].iterrows():
        leg = LEGS.index(row["leg"])
        pts = joints[int(row["frame"]), leg]
        for j, col in enumerate(table.columns[3:]):
            a, b = pts[j] - pts[j + 1], pts[j + 2] - pts[j + 1]
            ref = np.degrees(np.arccos(a @ b / np.linalg.norm(a) / np.linalg.norm(b)))
            if np.isfinite(ref):
                assert row[col] == pytest.approx(ref, abs=1e-9)
            else:
                assert np.isnan(row[col])
    lost = table[(table.frame == 1) & (table.leg == "L1")]
    assert lost.iloc[:, 3:].isna().all().all()
    assert table.time_s.iloc[2] == pytest.approx(1 / FPS)


def test_cli_export_and_bad_format(run_session, tmp_path):
    session, *_ = run_session
    result = CliRunner().invoke(
        app,
        [
            "export",
            str(session),
            "--run",
            "r1",
            "--to",
            "c3d",
            "--to",
            "angles",
            "--out",
            str(tmp_path / "x"),
        ],
    )
    assert result.exit_code == 0, result.output
    assert {p.name for p in (tmp_path / "x").iterdir()} == {"poses.c3d", "joint_angles.csv"}
    result = CliRunner().invoke(app, ["export", str(session), "--run", "r1", "--to", "fbx"])
    assert result.exit_code == 2
    assert "fbx" in result.output and "nwb" in result.output


def test_a_method_exports_without_the_covariance_of_joints(run_session, tmp_path):
    import xarray as xr

    session, joints, _ = run_session
    (path,) = export_run(session, "r1", ["netcdf"], out_dir=tmp_path, method="joints_fabrik")
    with xr.open_dataset(path) as ds:
        assert "position_std" not in ds
        ref = (joints + 0.5).reshape(len(joints), -1, 3).transpose(0, 2, 1)
        np.testing.assert_allclose(ds.position.values[..., 0], ref, atol=1e-6, rtol=0)
    with pytest.raises(JaxposeError, match="joints_cov"):
        export_run(session, "r1", ["c3d"], method="joints_cov")


def test_unknown_method_names_the_file(run_session):
    session, *_ = run_session
    with pytest.raises(JaxposeError, match="joints_fabrik") as info:
        export_run(session, "r1", ["c3d"], method="joints_joint")
    assert info.value.file.name == "poses.npz"
