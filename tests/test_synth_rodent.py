"""The synthetic rodent (``jaxpose synth --animal rodent``): truth, skeleton, scales, check, fit."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from jaxpose.check import check_session, errors, observation_sources
from jaxpose.errors import JaxposeError
from jaxpose.io.rigfile import read_rig
from jaxpose.io.session import load_session
from jaxpose.io.skeleton_files import session_skeleton
from jaxpose.skeleton import layout, preset
from jaxpose.synth.config import load_config
from jaxpose.synth.keypoints import MISSING, OUTLIER
from jaxpose.synth.rodent import LIMBS, simulate_rodent
from jaxpose.synth.rodent_session import rodent_scene
from jaxpose.synth.writer import write_synthetic_session

RODENT = {"animal": {"kind": "rodent"}}
CLEAN = {"keypoints": {"jitter_px": 0.0, "missing": 0.0, "outliers": 0.0, "swap": 0.0}}


@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    """Two 12-frame rodent sessions, mouse-sized and 10x, written once."""
    root = tmp_path_factory.mktemp("rodent")
    return {
        s: write_synthetic_session(
            root / f"x{s}", frames=12, seed=3, overrides={**RODENT, "scale": float(s)}
        )
        for s in (1, 10)
    }


@pytest.fixture(scope="module")
def walk():
    return simulate_rodent(300, 0, load_config(RODENT)), preset("rodent")


def _cv2_project(rig, points):
    import cv2

    out = []
    for i in range(rig.n_cams):
        k = np.array(
            [[rig.focal[i][0], 0, rig.center[i][0]], [0, rig.focal[i][1], rig.center[i][1]]]
        )
        k = np.vstack([np.asarray(k, float), [0.0, 0.0, 1.0]])
        p, _ = cv2.projectPoints(
            points.reshape(-1, 1, 3),
            np.asarray(rig.rvec[i], float),
            np.asarray(rig.tvec[i], float),
            k,
            np.asarray(rig.dist[i], float),
        )
        out.append(p.reshape(points.shape[:-1] + (2,)))
    return np.stack(out)


def test_noise_free_truth_projects_onto_its_2d(tmp_path):
    out = write_synthetic_session(
        tmp_path / "clean", frames=6, seed=1, overrides={**RODENT, **CLEAN}
    )
    with np.load(out / "truth" / "joints.npz") as z:
        joints, joints_2d, in_image = z["joints"], z["joints_2d"], z["in_image"]
    rig = read_rig(out / "calibration.toml")[0]
    reference = _cv2_project(rig, joints)  # OpenCV on the written rig and truth
    assert in_image.all()
    assert np.abs(joints_2d - reference).max() < 1e-9
    scene = rodent_scene(6, 1, overrides=CLEAN)
    assert np.abs(scene.detections.points - reference).max() < 1e-9
    assert (scene.detections.likelihood >= 0.8).all()
    from jaxpose.io.keypoints import read_part_table

    table = read_part_table(out / "keypoints" / "cam2.csv")
    assert table.parts == preset("rodent").nodes
    assert np.abs(table.values[..., :2] - reference[2]).max() < 5e-4  # the CSV's 3 decimals


def test_the_skeleton_is_the_sessions_and_its_lengths_hold(sessions, walk):
    session = load_session(sessions[1])
    assert session.keypoints is None and session.skeleton is not None
    skeleton = session_skeleton(session)
    rodent = preset("rodent")
    assert skeleton.nodes == rodent.nodes and set(skeleton.edges) == set(rodent.edges)
    assert skeleton.rigid == rodent.rigid and skeleton.limbs == rodent.limbs
    lay = layout(skeleton)
    fitted = list(lay.body) + list(lay.roots) + [n for c in lay.chains for n in c.nodes]
    assert sorted(fitted) == sorted(skeleton.nodes)  # each node once
    assert {len(skeleton.limbs[limb]) - 1 for limb in LIMBS} == {4, 3}  # fore 4, hind 3
    motion, sk = walk
    idx = {n: i for i, n in enumerate(sk.nodes)}
    for a, b in sk.edges:
        d = np.linalg.norm(motion.points[:, idx[a]] - motion.points[:, idx[b]], axis=-1)
        assert np.ptp(d) < 1e-9, (a, b)


def test_the_rodent_walks(walk):
    motion, sk = walk
    idx = {n: i for i, n in enumerate(sk.nodes)}
    paws = [idx[sk.limbs[limb][-1]] for limb in LIMBS]
    z = motion.points[:, paws, 2]
    assert np.abs(z[motion.contacts]).max() < 1e-9  # planted in stance
    assert (z.max(axis=0) > 3.0).all()  # every paw lifted in its swing
    assert 0.5 < motion.contacts.mean() < 0.7
    # a lateral-sequence walk: the four limbs' phases a quarter apart
    lag = np.sort((motion.phase[0] - motion.phase[0, 2]) % 1.0)
    assert np.allclose(lag, [0.0, 0.25, 0.5, 0.75], atol=0.07)
    travelled = np.linalg.norm(motion.body_position[-1, :2] - motion.body_position[0, :2])
    heading = motion.body_rotation[:, :2, 0]
    turned = np.degrees(np.ptp(np.unwrap(np.arctan2(heading[:, 1], heading[:, 0]))))
    assert travelled > 50.0 and turned > 90.0
    # the head turns about the spine: the snout moves beyond the body frame
    body = np.einsum(
        "nji,nj->ni", motion.body_rotation, motion.points[:, idx["Snout"]] - motion.body_position
    )
    assert np.ptp(body[:, 1]) > 10.0


def test_scale_10_scales_lengths_and_keeps_the_px(sessions):
    one, ten = (rodent_scene(12, 3, overrides={"scale": s}) for s in (1.0, 10.0))
    assert np.allclose(ten.points, 10.0 * one.points, rtol=1e-12, atol=1e-9)
    for field in ("points", "likelihood", "kind", "swapped"):
        assert np.array_equal(getattr(one.detections, field), getattr(ten.detections, field))
    rigs = [read_rig(sessions[s] / "calibration.toml")[0] for s in (1, 10)]
    assert np.allclose(np.asarray(rigs[1].tvec), 10.0 * np.asarray(rigs[0].tvec))
    assert np.array_equal(np.asarray(rigs[1].focal), np.asarray(rigs[0].focal))
    files = [(sessions[s] / "keypoints" / "cam0.csv").read_text() for s in (1, 10)]
    assert files[0] == files[1]
    with (
        np.load(sessions[10] / "truth" / "joints.npz") as z10,
        np.load(sessions[1] / "truth" / "joints.npz") as z1,
    ):
        assert np.allclose(z10["joints"], 10.0 * z1["joints"])


def test_the_network_errors_are_todays():
    scene = rodent_scene(200, 0)
    kind = scene.detections.kind
    assert 0.08 < np.mean(kind == MISSING) < 0.12
    assert 0.02 < np.mean(kind == OUTLIER) < 0.04
    kept = scene.detections.kept()
    assert np.isnan(kept[kind == MISSING]).all() and np.isfinite(kept[kind == OUTLIER]).all()


def test_a_swap_trades_a_whole_limb_with_its_other_side():
    swap = {"keypoints": {**CLEAN["keypoints"], "swap": 1.0}}
    scene = rodent_scene(3, 0, overrides=swap)
    idx = {n: i for i, n in enumerate(scene.skeleton.nodes)}
    for a, b in (("ElbowL", "ElbowR"), ("ForepawL", "ForepawR"), ("EarL", "EarR")):
        assert (
            np.abs(scene.detections.points[:, :, idx[a]] - scene.points_2d[:, :, idx[b]]).max()
            < 1e-9
        )
    snout = idx["Snout"]  # no partner: never swapped
    assert np.abs(scene.detections.points[:, :, snout] - scene.points_2d[:, :, snout]).max() < 1e-9


def test_the_session_passes_check(sessions):
    for out in sessions.values():
        problems = check_session(out)
        assert not errors(problems), [str(p) for p in errors(problems)]
        assert observation_sources(load_session(out)) == ["keypoints"]


def test_check_refuses_a_truth_of_the_wrong_shape(tmp_path, sessions):
    import shutil

    out = shutil.copytree(sessions[1], tmp_path / "bad")
    with np.load(out / "truth" / "joints.npz") as z:
        arrays = dict(z)
    np.savez(out / "truth" / "joints.npz", **{**arrays, "joints": arrays["joints"][:, :21]})
    bad = [p for p in errors(check_session(out)) if "joints.npz" in str(p)]
    assert bad and "[frames, 22, 3]" in bad[0].message


def test_the_cli_writes_a_rodent_and_refuses_to_render_one(tmp_path):
    from jaxpose.cli import app

    result = CliRunner().invoke(
        app, ["synth", str(tmp_path / "m"), "--animal", "rodent", "--frames", "3"]
    )
    assert result.exit_code == 0, result.output
    assert (tmp_path / "m" / "keypoints" / "cam5.csv").is_file()
    result = CliRunner().invoke(
        app, ["synth", str(tmp_path / "v"), "--animal", "rodent", "--videos", "--frames", "3"]
    )
    assert result.exit_code != 0 and "not rendered" in result.output
    assert not (tmp_path / "v").exists()
    with pytest.raises(JaxposeError, match="hides spider legs"):
        load_config({**RODENT, "gait": {"hide": [{"leg": "L1", "start": 0, "stop": 2}]}})


@pytest.mark.slow  # the skeleton fit's compile: 20-170 s on a 2-core machine under load
def test_a_small_fit_recovers_the_truth():
    from jaxpose.fit.skeleton_fit import fit_skeleton_run
    from jaxpose.fit.skeleton_init import skeleton_problem, skeleton_start

    for s in (1.0, 10.0):
        scene = rodent_scene(12, 3, overrides={"scale": s})
        uv = np.moveaxis(scene.detections.kept(), 0, 1)
        conf = np.isfinite(uv[..., 0]).astype(float)
        start = skeleton_start(scene.rig, uv, conf, scene.skeleton)
        res = fit_skeleton_run(skeleton_problem(scene.rig, uv, conf, start), start.points)
        err = np.linalg.norm(np.asarray(res.params) - scene.points, axis=-1)
        tri = np.linalg.norm(start.points - scene.points, axis=-1)
        assert int(res.status) == 0
        assert err.mean() < 0.3 * s and err.max() < 2.0 * s  # mm: 0.5 px noise, 300 mm away
        assert err.mean() < tri.mean()
