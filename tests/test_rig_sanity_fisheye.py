"""The calibration sanity check on fisheye cameras: judged by the fisheye lens, not the pinhole."""

from __future__ import annotations

import numpy as np

from jaxpose.calib.sanity import rig_findings
from jaxpose.geometry.camera import make_camera


def _rig(dist, fisheye=True):
    return make_camera(
        [[0.0, 0.0, 0.0], [0.0, 0.3, 0.0]], [[0.0, 0.0, 1000.0], [-300.0, 0.0, 1000.0]],
        [[600.0, 600.0]] * 2, [[960.0, 540.0]] * 2, [dist] * 2, names=("gopro0", "gopro1"),
        sizes=[(1920, 1080)] * 2, fisheye=[fisheye] * 2,
    )  # fmt: skip


def test_a_real_fisheye_lens_raises_no_alarm():
    # a GoPro-like Kannala-Brandt lens: 0.27 diagonals of focal length, 150+ deg across
    assert rig_findings(_rig([0.05, -0.01, 0.003, -0.0005, 0.0])) == []


def test_a_folding_fisheye_lens_is_named():
    # theta (1 - theta^2) turns at theta = 1/sqrt(3), 33 deg from the axis
    found = [f for f in rig_findings(_rig([-1.0, 0.0, 0.0, 0.0, 0.0])) if f.kind == "lens"]
    assert {f.camera for f in found} == {"gopro0", "gopro1"}
    assert all(f.severity == "error" and "fisheye distortion" in f.message for f in found)
    assert "folds back at 33 deg" in found[0].message


def test_the_same_numbers_on_a_pinhole_camera_are_judged_as_a_pinhole_lens():
    # k1 = -1 on a pinhole camera folds too, and is named as a radial polynomial
    found = [f for f in rig_findings(_rig([-1.0, 0.0, 0.0, 0.0, 0.0], fisheye=False))]
    assert found and all("radial distortion" in f.message for f in found if f.kind == "lens")
    assert np.all([f.camera in ("gopro0", "gopro1") for f in found])
