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
from jaxpose.report.overlays import draw_skeleton, project_joints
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
        # the covariance of joints: no method, drawn in no figure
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
