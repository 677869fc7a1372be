"""`jaxpose check`: a valid session checks clean, broken ones name the file and the key."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from bad_inputs.build import build_valid_session

from jaxpose.check import Problem, check_session, errors
from jaxpose.io.images import image_header_size
from jaxpose.synth.config import LEGS


@pytest.fixture()
def valid(tmp_path) -> Path:
    return build_valid_session(tmp_path / "session")


def _text(problems: list[Problem]) -> str:
    return "\n".join(str(p) for p in problems)


def test_valid_session_checks_clean(valid):
    assert check_session(valid) == []


@pytest.fixture()
def synthetic(request) -> Path:
    pytest.importorskip("jaxpose.synth.writer", reason="the synthetic generator is not there yet")
    return request.getfixturevalue("synth_session")


def test_synthetic_session_checks_clean(synthetic):
    problems = errors(check_session(synthetic))
    assert problems == [], _text(problems)


def test_missing_camera_folder_is_named(valid):
    shutil.rmtree(valid / "videos" / "cam1")
    problems = errors(check_session(valid))
    assert len(problems) == 1
    p = problems[0]
    assert p.key == "cam1" and p.file == valid / "videos"
    assert "videos/cam1.mp4" in str(p) and "\n" not in str(p)


def test_misspelled_key_is_named_with_suggestion(valid):
    path = valid / "session.toml"
    path.write_text(path.read_text().replace("root_cameras", "root_camera"))
    (p,) = check_session(valid)
    assert p.file == path and p.key == "recording.root_camera"
    assert "Did you mean 'root_cameras'" in str(p)


def test_all_problems_are_collected(valid):
    """Three independent faults give (at least) three problems, not just the first."""
    (valid / "videos" / "cam0" / "000001.png").write_bytes(b"garbage")
    (valid / "calibration" / "cam2" / "0002.png").unlink()
    init = valid / "init.toml"
    init.write_text(init.read_text().replace("[cam1]", "[cam9]"))
    text = _text(errors(check_session(valid)))
    assert "000001.png" in text
    assert "calibration/cam2" in text and "0002" in text
    assert "cam9" in text


def test_narrowly_clicked_joints_get_advice(synthetic, tmp_path):
    """The roots are clicked in the two floor views only (rays ~18 deg apart): advice on each."""
    session = tmp_path / "session"
    shutil.copytree(synthetic, session, copy_function=os.link)
    shutil.copy(session / "truth" / "calibration.toml", session / "calibration.toml")
    problems = check_session(session)
    assert errors(problems) == []
    advised = [p for p in problems if p.severity == "advice"]
    assert advised and all(p.file.name == "init.toml" for p in advised)
    assert all(" joint 0 " in p.message and "cam0, cam1 only" in p.message for p in advised)
    # every root, one advice each; the joints seen in wider views get none
    assert sorted(p.key.split(".")[1] for p in advised) == sorted(LEGS)


def test_missing_init_and_rig_are_warnings(valid):
    (valid / "init.toml").unlink()
    (valid / "calibration.toml").unlink()
    problems = check_session(valid)
    assert {p.file.name for p in problems} == {"init.toml", "calibration.toml"}
    assert errors(problems) == []


def test_image_header_size_matches_decoder(tmp_path):
    import cv2

    for suffix in (".png", ".jpg"):
        p = tmp_path / f"a{suffix}"
        cv2.imwrite(str(p), np.zeros((37, 53, 3), np.uint8))
        assert image_header_size(p) == (53, 37)
    (tmp_path / "b.png").write_bytes(b"\x89PNG\r\n")
    assert image_header_size(tmp_path / "b.png") is None


def test_keypoints_that_match_check_clean(valid):
    from bad_inputs.build import FRAMES, _keypoints

    _keypoints(("L1_a", "L1_b", "L1_c"), FRAMES)(valid)
    assert check_session(valid) == []


# -- the clicks of init.toml against each other ------------------------------------------------


@pytest.fixture(scope="module")
def clicked(request, tmp_path_factory):
    """The default synthetic session's clicks, its true rig and a session folder using both."""
    pytest.importorskip("jaxpose.synth.writer", reason="the synthetic generator is not there yet")
    from jaxpose.geometry.numpy_twin import RigGeometry
    from jaxpose.io.init_file import read_init
    from jaxpose.io.rigfile import read_rig
    from jaxpose.io.session import load_session

    session = tmp_path_factory.mktemp("clicks") / "session"
    shutil.copytree(request.getfixturevalue("synth_session"), session, copy_function=os.link)
    shutil.copy(session / "truth" / "calibration.toml", session / "calibration.toml")
    spec = load_session(session)
    rig, _ = read_rig(session / "calibration.toml")
    return session, spec, read_init(session / "init.toml", spec), RigGeometry(rig)


def _findings(clicked, joints_2d):
    from jaxpose.check.click_consistency import click_findings

    _, spec, _, geometry = clicked
    return click_findings(geometry, joints_2d, spec.cameras, tuple(spec.animal.legs))


def test_every_pair_of_legs_swapped_in_one_view_is_named(clicked):
    """cam3 (a lateral view), each of the 28 pairs of legs exchanged: that pair, nothing else."""
    from itertools import combinations

    _, spec, clicks, _ = clicked
    legs, cam = tuple(spec.animal.legs), spec.cameras.index("cam3")
    assert _findings(clicked, clicks.joints_2d) == []
    for a, b in combinations(range(len(legs)), 2):
        joints = clicks.joints_2d.copy()
        joints[cam, [a, b]] = joints[cam, [b, a]]
        found = [(f.kind, f.camera, f.leg, f.other) for f in _findings(clicked, joints)]
        assert found == [("swapped", "cam3", legs[a], legs[b])], (legs[a], legs[b], found)


def test_swapped_clicks_fail_the_check_naming_camera_and_legs(clicked, tmp_path):
    import tomli_w

    from jaxpose.config import read_toml

    source, *_ = clicked
    session = tmp_path / "s"
    shutil.copytree(source, session, copy_function=os.link)
    init = read_toml(session / "init.toml")
    init["cam2"]["L1"], init["cam2"]["R1"] = init["cam2"]["R1"], init["cam2"]["L1"]
    (session / "init.toml").unlink()
    (session / "init.toml").write_text(tomli_w.dumps(init))
    (p,) = errors(check_session(session))
    assert p.file == session / "init.toml" and p.key == "cam2.L1"
    assert "cam2: L1 and R1 look swapped" in str(p) and "Exchange" in str(p)


def test_a_wrong_leg_and_a_wrong_joint_are_named(clicked):
    _, spec, clicks, _ = clicked
    legs = tuple(spec.animal.legs)
    joints = clicks.joints_2d.copy()
    cam, leg = spec.cameras.index("cam4"), legs.index("L3")
    joints[cam, leg] += [45.0, -30.0]  # the whole leg clicked off (no other leg is there)
    found = [(f.kind, f.camera, f.leg) for f in _findings(clicked, joints)]
    assert found == [("leg", "cam4", "L3")]
    joints = clicks.joints_2d.copy()
    joints[spec.cameras.index("cam5"), legs.index("R2"), 3] += [0.0, 25.0]
    found = [(f.kind, f.camera, f.leg, f.joint) for f in _findings(clicked, joints)]
    assert found == [("joint", "cam5", "R2", 3)]


def test_two_view_joints_whose_rays_miss_are_named(clicked):
    """The roots are clicked in the floor views only: exchanged there, their rays miss."""
    _, spec, clicks, _ = clicked
    legs = tuple(spec.animal.legs)
    joints = clicks.joints_2d.copy()
    a, b = legs.index("L1"), legs.index("R1")
    joints[0, [a, b], 0] = joints[0, [b, a], 0]
    found = sorted((f.kind, f.camera, f.leg, f.joint) for f in _findings(clicked, joints))
    assert found == [("pair", "cam0+cam1", "L1", 0), ("pair", "cam0+cam1", "R1", 0)]


@pytest.mark.parametrize("sigma", [2.0, 4.0])
def test_honest_click_noise_is_not_flagged(clicked, sigma):
    """More noise on every click (guesses' worth, not one mistake): nothing is reported."""
    _, _, clicks, _ = clicked
    for seed in range(3):
        noise = np.random.default_rng(seed).normal(0, sigma, clicks.joints_2d.shape)
        assert _findings(clicked, clicks.joints_2d + noise) == [], (sigma, seed)
