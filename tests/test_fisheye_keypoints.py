"""A keypoint session on a fisheye rig tracks with the defaults (issue 31): the generator's
field rig (scale 20) and small arena (scale 0.5), keypoints only, tracked from the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from jaxpose.cli import app
from jaxpose.io.rigfile import read_rig
from jaxpose.synth.writer import write_synthetic_session

REPO = Path(__file__).resolve().parents[1]
KEYPOINTS_ONLY = {"output": {"videos": False, "boards": False, "init": False, "keypoints": True}}


@pytest.fixture(scope="module", params=["fisheye_field", "fisheye_arena"])
def tracked(request, tmp_path_factory):
    """An 8-frame keypoints-only session of one fisheye rig, tracked with the CLI's defaults."""
    root = tmp_path_factory.mktemp(request.param) / "session"
    config = REPO / "configs" / "synth" / f"{request.param}.toml"
    write_synthetic_session(root, frames=8, seed=3, config=config, overrides=KEYPOINTS_ONLY)
    result = CliRunner().invoke(app, ["track", str(root), "--run", "k"])
    return root, result


@pytest.mark.slow
def test_a_fisheye_keypoint_session_tracks_to_the_truth(tracked):
    root, result = tracked
    assert result.exit_code == 0, result.output
    rig, _ = read_rig(root / "calibration.toml")
    np.testing.assert_array_equal(np.asarray(rig.fisheye), 1.0)  # the lens reached the file
    scale = float(__import__("tomllib").loads((root / "truth" / "synth.toml").read_text())["scale"])
    poses = np.load(root / "runs" / "k" / "poses.npz")
    truth = np.load(root / "truth" / "joints.npz")["joints"]
    err = np.linalg.norm(poses["joints"] - truth, axis=-1) / scale
    # per mm of the full-size spider; measured over 12 frames (seed 3): 0.22 mean at the
    # field's scale, 0.35 in the arena, against 0.11 for the default pinhole rig (six
    # cameras of 700-900 px focal length: about twice the px per mm of these 270-300 px lenses)
    assert np.all(np.isfinite(err)) and err.mean() < 0.5, err.mean()
    report = json.loads((root / "runs" / "k" / "report.json").read_text())
    conv = report["convergence"]["main"]
    assert report["degraded"] == [] and conv["solved"] == conv["total"]
