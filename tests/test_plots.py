"""`jaxpose plot`: figures, gait.json and overlays of a run, against independent references."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from bad_inputs.build import CAMERAS, _k, _rig_arrays, build_valid_session, truth_points
from typer.testing import CliRunner

from jaxpose.cli import app
from jaxpose.errors import JaxposeError
from jaxpose.io.atomic import save_npz
from jaxpose.io.rigfile import read_rig
from jaxpose.report.overlays import (
    CHI2_3DOF_90,
    draw_skeleton,
    ellipse_axes,
    project_covariances,
    project_joints,
)
from jaxpose.report.plots import plot_run

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def run_session(tmp_path_factory) -> Path:
    """The corpus session with a fake run: the truth plus 0.2 mm noise."""
    session = build_valid_session(tmp_path_factory.mktemp("plots") / "session")
    joints, _ = truth_points()
    noisy = joints + np.random.default_rng(0).normal(0, 0.2, joints.shape)
    save_npz(
        session / "runs" / "r1" / "poses.npz",
        joints=noisy,
        joints_fabrik=noisy + 0.5,
        # the covariance of joints (std 0.2 mm): no method, drawn only in the uncertainty figure
        joints_cov=np.broadcast_to(0.04 * np.eye(3), joints.shape + (3,)).copy(),
        status=np.zeros(joints.shape[:2], int),
    )
    return session


@pytest.fixture(scope="module")
def plotted(run_session) -> list[Path]:
    return plot_run(run_session, "r1")


def test_plot_run_writes_figures_and_overlays(run_session, plotted):
    run = run_session / "runs" / "r1"
    names = {p.relative_to(run).as_posix() for p in plotted}
    for fig in (
        "errors",
        "errors_over_time",
        "trajectories",
        "tip_heights",
        "gait",
        "joint_angles",
        "uncertainty",
    ):
        assert f"plots/{fig}.png" in names
        assert (run / "plots" / f"{fig}.png").read_bytes().startswith(PNG)
    for cam in CAMERAS:
        assert f"overlays/{cam}.mp4" in names
        capture = cv2.VideoCapture(str(run / "overlays" / f"{cam}.mp4"))
        assert int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == 4
        capture.release()
        assert any(n.startswith(f"overlays/{cam}_") and n.endswith(".png") for n in names)
    gait = json.loads((run / "plots" / "gait.json").read_text())
    assert set(gait["legs"]) == {"L1", "R1"}
    assert not any(p.name.startswith(".") for p in run.iterdir() if p.name != ".")


def test_projection_matches_opencv(run_session):
    rig, _ = read_rig(run_session / "calibration.toml")
    joints, _ = truth_points()
    pixels = project_joints(rig, joints)
    rvecs, tvecs = _rig_arrays()
    for c in range(len(CAMERAS)):
        ref, _ = cv2.projectPoints(joints.reshape(-1, 3), rvecs[c], tvecs[c], _k(), np.zeros(5))
        np.testing.assert_allclose(pixels[c].reshape(-1, 2), ref.reshape(-1, 2), atol=1e-6)
    unknown = joints.copy()
    unknown[1, 0, 2] = np.nan
    assert np.all(np.isnan(project_joints(rig, unknown)[:, 1, 0, 2]))


def test_overlay_draws_at_the_projected_tip():
    image = np.zeros((60, 80, 3), np.uint8)
    legs = np.array([[[10.0, 10.0], [30.0, 20.0], [50.2, 40.7]]])
    drawn = draw_skeleton(image, legs)
    # the tip's circle (radius 3) passes 3 px right of the tip's centre
    assert drawn[41, 53].any() or drawn[41, 54].any()
    assert not drawn[5, 75].any()


def test_missing_run_names_the_file_and_writes_nothing(run_session):
    with pytest.raises(JaxposeError, match="poses.npz") as info:
        plot_run(run_session, "nope")
    assert "jaxpose track" in info.value.message
    assert not (run_session / "runs" / "nope").exists()


def test_plot_command_prints_the_gait_table(run_session, plotted):
    result = CliRunner().invoke(app, ["plot", str(run_session), "--run", "r1", "--no-overlays"])
    assert result.exit_code == 0, result.output
    assert "step freq" in result.output and "L1" in result.output
    # the overlays of the earlier call are still there (only plots/ was redrawn)
    assert (run_session / "runs" / "r1" / "overlays" / "cam0.mp4").is_file()


def test_untracked_frames_are_left_out(run_session):
    joints, _ = truth_points()
    gappy = joints.copy()
    gappy[0] = np.nan  # before the tracked range
    gappy[2, 1] = np.nan  # one leg lost in one frame
    save_npz(
        run_session / "runs" / "gappy" / "poses.npz",
        joints=gappy,
        joints_paper=gappy,
        status=np.zeros(joints.shape[:2], int),
    )
    paths = plot_run(run_session, "gappy", overlays=False)
    assert {p.name for p in paths} >= {"gait.png", "gait.json", "errors.png"}
    # no joints_cov: no uncertainty figure, and no error
    assert "uncertainty.png" not in {p.name for p in paths}
    assert not (run_session / "runs" / "gappy" / "overlays").exists()


def test_every_figure_uses_one_palette_and_one_name_per_method(run_session):
    from matplotlib.colors import to_hex

    from jaxpose.report.plots import draw_figures
    from jaxpose.report.style import method_colour, method_name

    drawn = draw_figures(run_session, "r1")
    seen: dict[str, set[str]] = {}
    for name in ("errors", "errors_over_time"):
        fig = drawn.figures[name]
        # legends sit outside the axes, never over the data
        assert all(ax.get_legend() is None for ax in fig.axes)
        (legend,) = fig.legends
        for handle, text in zip(legend.legend_handles, legend.get_texts(), strict=True):
            colour = handle.get_facecolor() if name == "errors" else handle.get_color()
            seen.setdefault(text.get_text(), set()).add(to_hex(colour))
    # the run holds joints_fabrik (in both figures) and joints (its result, over time only)
    assert seen["FABRIK step of the joint fit"] == {to_hex(method_colour("fabrik"))}
    assert seen[method_name("joints")] == {to_hex(method_colour("joints"))}
    assert all(len(colours) == 1 for colours in seen.values())
    assert method_colour("fabrik") != method_colour("joint")


def test_figures_name_joints_by_segment_and_the_truth_is_drawn(run_session):
    from jaxpose.report.plots import draw_figures

    drawn = draw_figures(run_session, "r1")
    angles = drawn.figures["joint_angles"]
    assert [t.get_text() for t in angles.legends[0].get_texts()] == ["coxa-femur"]
    errors_ax = drawn.figures["errors"].axes[1]
    assert [t.get_text() for t in errors_ax.get_xticklabels()] == ["root", "coxa-femur", "tip"]
    assert errors_ax.get_ylabel().endswith("(mm)")
    # truth: a wide line under each tracked coordinate, its data the true tip's
    traj = drawn.figures["trajectories"].axes[0]
    widths = sorted({line.get_linewidth() for line in traj.get_lines()})
    assert len(widths) == 2 and widths[1] >= 3 * widths[0]
    assert "world frame" in drawn.figures["trajectories"].get_suptitle()


def test_overlay_mp4_is_h264_with_even_size_and_decodes(tmp_path):
    av = pytest.importorskip("av")
    from jaxpose.report.overlays import H264Writer

    # a smooth image of odd size (659 x 101), as a 659 px wide camera gives
    y, x = np.mgrid[0:101, 0:659]
    frames = [
        np.stack([(x + 7 * k) % 256, (y * 2) % 256, np.full_like(x, 40 * k)], -1).astype(np.uint8)
        for k in range(5)
    ]
    writer = H264Writer(tmp_path / "v.mp4", 70.0, 659, 101)
    for f in frames:
        writer.write(f)
    writer.close()
    with av.open(str(tmp_path / "v.mp4")) as container:
        stream = container.streams.video[0]
        assert stream.codec_context.name == "h264"
        assert (stream.width, stream.height) == (660, 102)
        assert stream.average_rate == 70
        decoded = [f.to_ndarray(format="bgr24") for f in container.decode(stream)]
    assert len(decoded) == 5
    for got, want in zip(decoded, frames, strict=True):
        # the picture itself, within lossy coding; the added column and row are dark (their
        # colour is shared with the picture's edge pixels by 4:2:0 chroma)
        assert np.mean(np.abs(got[:101, :659].astype(float) - want)) < 4.0
        assert got[:, 659].mean() < 40 and got[101].mean() < 40


def test_plot_overlays_are_h264(run_session, plotted):
    av = pytest.importorskip("av")
    path = run_session / "runs" / "r1" / "overlays" / f"{CAMERAS[0]}.mp4"
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        assert stream.codec_context.name == "h264"
        assert stream.width % 2 == 0 and stream.height % 2 == 0
        assert sum(1 for _ in container.decode(stream)) == 4


def test_overlay_key_shows_every_leg_colour():
    from jaxpose.report.overlays import LEG_COLOURS

    drawn = draw_skeleton(
        np.zeros((120, 160, 3), np.uint8), np.full((2, 3, 2), np.nan), None, ("L1", "R1")
    )
    for k in range(2):
        colour = np.array(LEG_COLOURS[k])
        assert np.any(np.all(np.abs(drawn.astype(int) - colour) < 30, axis=-1)), k


@pytest.mark.parametrize("command", ["run", "plot", "track", "annotate", "synth"])
def test_boolean_options_read_x_no_x(command):
    result = CliRunner().invoke(app, [command, "--help"], env={"COLUMNS": "160"})
    assert result.exit_code == 0, result.output
    lines = [ln for ln in result.output.splitlines() if "--" in ln and "--help" not in ln]
    assert not [ln for ln in lines if "<bool>" in ln], result.output
    if command == "run":
        assert "--plots" in result.output and "--no-plots" in result.output
        assert "--no-progress" in result.output


def test_run_config_switches_the_plots():
    from jaxpose.experiment.config import experiment_from_dict

    on = experiment_from_dict({"experiment": {"session": "s"}})
    off = experiment_from_dict({"experiment": {"session": "s", "plots": False, "overlays": True}})
    assert on.experiment.plots and not on.experiment.overlays
    assert not off.experiment.plots and off.experiment.overlays


@pytest.mark.parametrize("plots", [True, False])
def test_run_says_each_step_and_draws_the_plots(run_session, tmp_path, monkeypatch, capsys, plots):
    """`run` on a tracked session (tracking, evaluation and drawing stubbed: their own tests
    cover them)."""
    import jaxpose.experiment.evaluate as evaluate
    import jaxpose.report.plots as report_plots
    import jaxpose.track.pipeline as pipeline
    from jaxpose.experiment.run import run_experiment

    run_dir = run_session / "runs" / "r1"
    drawn = []
    monkeypatch.setattr(pipeline, "track_session", lambda session, cfg, **kw: run_dir)
    monkeypatch.setattr(evaluate, "evaluate_run", lambda session, run: {})
    monkeypatch.setattr(report_plots, "plot_run", lambda *a, **kw: drawn.append((a, kw)))
    config = tmp_path / "e.toml"
    config.write_text(
        f'[experiment]\nsession = "{run_session.as_posix()}"\nsynth = false\n'
        f'calibrate = "existing"\nrun = "r1"\nplots = {str(plots).lower()}\n'
    )
    run_experiment(config, progress=True)
    err = capsys.readouterr().err
    total = 4 if plots else 3  # no synth: calibration, tracking, evaluation (, figures)
    assert f"[1/{total}] calibration (existing): done in" in err
    assert f"[2/{total}] tracking run 'r1': done in" in err
    assert drawn == ([((run_session, "r1"), {"overlays": False})] if plots else [])
    assert ("figures" in err) == plots


def test_projected_covariance_matches_opencv_jacobian_and_monte_carlo(run_session):
    import equinox as eqx

    rig, _ = read_rig(run_session / "calibration.toml")
    dist = np.array([-0.2, 0.05, 0.001, -0.002, 0.0])
    rig = eqx.tree_at(lambda r: r.dist, rig, np.tile(dist, (rig.n_cams, 1)))
    joints, _ = truth_points()
    joints = joints[:1]  # (1, legs, J, 3)
    a = np.random.default_rng(1).normal(size=(3, 3))
    cov3 = a @ a.T + 0.2 * np.eye(3)  # mm², anisotropic
    covs = np.broadcast_to(cov3, joints.shape + (3,)).copy()
    covs[0, 1, 2] = np.nan
    got = project_covariances(rig, joints, covs)
    assert got.shape == (len(CAMERAS),) + joints.shape[:-1] + (2, 2)
    assert np.all(np.isnan(got[:, 0, 1, 2])) and np.all(np.isfinite(got[:, 0, 0]))
    rvecs, tvecs = _rig_arrays()
    point = joints[0, 0, 1]
    samples = np.random.default_rng(2).multivariate_normal(point, cov3, 40000)
    for c in range(len(CAMERAS)):
        # OpenCV's Jacobian w.r.t. t is d px / d x_cam; d x_cam / d X = R
        _, jac = cv2.projectPoints(point[None], rvecs[c], tvecs[c], _k(), dist)
        j_point = jac[:, 3:6] @ cv2.Rodrigues(rvecs[c])[0]
        np.testing.assert_allclose(got[c, 0, 0, 1], j_point @ cov3 @ j_point.T, rtol=1e-6)
        # the samples' pixels through OpenCV: their covariance within 3% (first order holds)
        px, _ = cv2.projectPoints(samples, rvecs[c], tvecs[c], _k(), dist)
        sample_cov = np.cov(px.reshape(-1, 2).T)
        assert np.linalg.norm(got[c, 0, 0, 1] - sample_cov) < 0.03 * np.linalg.norm(sample_cov)


def test_ellipse_axes_of_a_known_covariance():
    from scipy import stats

    assert CHI2_3DOF_90 == pytest.approx(stats.chi2.ppf(0.9, 3))
    theta = np.radians(30.0)
    rot = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    cov = rot @ np.diag([16.0, 4.0]) @ rot.T
    major, minor, angle = ellipse_axes(np.stack([cov, np.full((2, 2), np.nan)]))
    k = np.sqrt(CHI2_3DOF_90)  # 2.50 sigma: the outline of the 3D 90% ellipsoid
    np.testing.assert_allclose([major[0], minor[0], angle[0]], [4 * k, 2 * k, 30.0])
    assert np.isnan(major[1]) and np.isnan(minor[1]) and np.isnan(angle[1])
    # 1 sigma; the major axis along -30 deg (up-right on screen: y points down)
    major, minor, angle = ellipse_axes(rot.T @ np.diag([9.0, 1.0]) @ rot, quantile=1.0)
    np.testing.assert_allclose([major, minor, angle], [3.0, 1.0, -30.0])


def test_overlay_ellipse_rings_a_joint_with_covariance_only():
    from jaxpose.report.overlays import LEG_COLOURS

    image = np.zeros((80, 100, 3), np.uint8)
    legs = np.array([[[30.0, 30.0], [70.0, 60.0]]])
    # joint 0: semi-axes 12 px along x, 5 px along y; joint 1: no covariance
    covariances = np.array([[np.diag([12.0**2, 5.0**2]) / CHI2_3DOF_90, np.full((2, 2), np.nan)]])
    plain = draw_skeleton(image, legs)
    ringed = draw_skeleton(image, legs, covariances=covariances)
    changed = np.any(ringed != plain, axis=-1)
    assert changed[29:32, 41:44].any() and changed[29:32, 16:19].any()  # x ends of the ellipse
    assert changed[34:36, 29:32].any()  # its bottom, 5 px below the joint
    assert not changed[40:44, 28:32].any()  # not 12 px below: the major axis lies along x
    assert not changed[50:71, 60:81].any()  # nothing around the joint without covariance
    colour = ringed[30, 42] if changed[30, 42] else ringed[30, 41]
    assert np.all(np.abs(colour.astype(int) - LEG_COLOURS[0]) < 90)


def test_write_overlays_draws_ellipses_only_when_given(run_session, tmp_path):
    from jaxpose.io.session import load_session
    from jaxpose.report.overlays import write_overlays

    session = load_session(run_session)
    rig, _ = read_rig(run_session / "calibration.toml")
    joints, _ = truth_points()
    cov = np.broadcast_to(100.0 * np.eye(3), joints.shape + (3,))  # std 10 mm: ~9 px ellipses
    plain = write_overlays(session, rig, joints, tmp_path / "a", 1, video=False)
    ringed = write_overlays(session, rig, joints, tmp_path / "b", 1, video=False, cov=cov)
    assert [p.name for p in plain] == [p.name for p in ringed] and plain
    diff = [
        np.sum(cv2.imread(str(a)) != cv2.imread(str(b))) for a, b in zip(plain, ringed, strict=True)
    ]
    assert all(d > 0 for d in diff)


def test_uncertainty_figure_shows_the_ellipsoid_radius_and_the_error(run_session):
    import matplotlib.pyplot as plt

    from jaxpose.report.plots import draw_figures

    plt.close("all")  # the figures earlier tests left open
    drawn = draw_figures(run_session, "r1")
    ax = drawn.figures["uncertainty"].axes[0]
    lines = ax.get_lines()
    # the fixture's covariance is 0.04 I mm²: every joint's 90% radius is 2.50 x 0.2 mm
    radii = [line for line in lines if line.get_linestyle() == "-"]
    assert len(radii) == 3
    for line in radii:
        np.testing.assert_allclose(line.get_ydata(), 0.2 * np.sqrt(CHI2_3DOF_90))
    (dots,) = [line for line in lines if line.get_linestyle() == "None"]
    joints, _ = truth_points()
    poses = np.load(run_session / "runs" / "r1" / "poses.npz")
    error = np.linalg.norm(poses["joints"][:, 0, -1] - joints[:, 0, -1], axis=-1)
    np.testing.assert_allclose(dots.get_ydata(), error, rtol=1e-6)
    assert ax.get_yscale() == "log"
    plt.close("all")


def test_uncertainty_figure_is_skipped_without_finite_covariances(run_session):
    import matplotlib.pyplot as plt

    from jaxpose.report.plots import draw_figures

    plt.close("all")  # the figures earlier tests left open
    joints, _ = truth_points()
    save_npz(
        run_session / "runs" / "nancov" / "poses.npz",
        joints=joints,  # and no joints_<method>: the error figure's legend is empty
        joints_cov=np.full(joints.shape + (3,), np.nan),
        status=np.zeros(joints.shape[:2], int),
    )
    drawn = draw_figures(run_session, "nancov")
    assert "uncertainty" not in drawn.figures and "trajectories" in drawn.figures
    plt.close("all")
    # asked for ellipses where there are none: said before anything is drawn
    with pytest.raises(JaxposeError, match="joints_cov") as info:
        plot_run(run_session, "nancov", ellipses=True)
    assert info.value.file.name == "poses.npz"
    assert not (run_session / "runs" / "nancov" / "plots").exists()
