"""Experiment configs (extends, unknown keys), evaluation against truth, reports."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jaxpose.errors import JaxposeError
from jaxpose.experiment.config import deep_merge, load_experiment, load_raw
from jaxpose.experiment.evaluate import evaluate_run
from jaxpose.experiment.report import markdown_report
from jaxpose.geometry.camera import make_camera
from jaxpose.io.atomic import save_npz, write_text
from jaxpose.io.rigfile import read_rig, write_rig

REPO = Path(__file__).resolve().parents[1]
LEGS = ("L1", "L2", "L3", "L4", "R1", "R2", "R3", "R4")


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


# ----------------------------------------------------------------------------- configs


def test_extends_deep_merges_and_resolves_paths_against_their_own_file(tmp_path):
    base = _write(
        tmp_path / "configs" / "base.toml",
        """
[experiment]
name = "base"
session = "../out/session"
frames = 30
[track]
chunk_size = 7
""",
    )
    child = _write(
        tmp_path / "configs" / "sub" / "child.toml",
        """
extends = "../base.toml"
[experiment]
name = "child"
output = "out-child"
[track]
progress = false
""",
    )
    cfg = load_experiment(child)
    assert cfg.experiment.name == "child"
    assert cfg.experiment.frames == 30  # inherited
    # the parent's relative path resolves against the parent, the child's against the child
    assert cfg.experiment.session == (tmp_path / "out" / "session").resolve()
    assert cfg.experiment.output == (tmp_path / "configs" / "sub" / "out-child").resolve()
    assert cfg.track.chunk_size == 7 and cfg.track.progress is False
    assert load_experiment(base).track.progress is True


def test_unknown_section_and_key_name_the_file_and_key(tmp_path):
    f = _write(tmp_path / "a.toml", '[experiment]\nsession = "s"\n[trak]\nchunk_size = 3\n')
    with pytest.raises(JaxposeError) as e:
        load_experiment(f)
    assert "trak" in e.value.message and "a.toml" in e.value.message
    f = _write(tmp_path / "b.toml", '[experiment]\nsession = "s"\n[track]\nchunk_sise = 3\n')
    with pytest.raises(JaxposeError) as e:
        load_experiment(f)
    assert e.value.key == "track.chunk_sise" and "chunk_size" in e.value.message
    child = _write(tmp_path / "c.toml", 'extends = "b.toml"\n')
    with pytest.raises(JaxposeError) as e:  # an error in the parent names the key too
        load_experiment(child)
    assert "chunk_sise" in e.value.message


def test_extends_loop_and_missing_parent_are_errors(tmp_path):
    _write(tmp_path / "a.toml", 'extends = "b.toml"\n[experiment]\nsession = "s"\n')
    _write(tmp_path / "b.toml", 'extends = "a.toml"\n')
    with pytest.raises(JaxposeError, match="loop"):
        load_raw(tmp_path / "a.toml")
    _write(tmp_path / "c.toml", 'extends = "nope.toml"\n')
    with pytest.raises(JaxposeError, match="does not exist"):
        load_raw(tmp_path / "c.toml")


def test_variants_and_methods_are_checked(tmp_path):
    f = _write(
        tmp_path / "v.toml",
        """
[experiment]
session = "s"
methods = ["fabrik", "joint"]
[[experiment.variants]]
name = "v1"
[[experiment.variants]]
name = "v1"
""",
    )
    with pytest.raises(JaxposeError, match="unique"):
        load_experiment(f)
    f = _write(tmp_path / "m.toml", '[experiment]\nsession = "s"\nmethods = ["fabrik", "magic"]\n')
    with pytest.raises(JaxposeError, match="magic"):
        load_experiment(f)


def test_deep_merge_keeps_base_untouched():
    base = {"a": {"b": 1, "c": {"d": 2}}, "l": [1, 2]}
    merged = deep_merge(base, {"a": {"c": {"e": 3}}, "l": [3]})
    assert merged == {"a": {"b": 1, "c": {"d": 2, "e": 3}}, "l": [3]}
    assert base == {"a": {"b": 1, "c": {"d": 2}}, "l": [1, 2]}


@pytest.mark.parametrize(
    "path",
    sorted((REPO / "configs").glob("*.toml")) + sorted((REPO / "configs").glob("ablations/*.toml")),
)
def test_shipped_configs_parse(path):
    if path.name == "synthetic_tarantula.toml":
        pytest.skip("a generator config, not an experiment config")
    cfg = load_experiment(path)
    assert cfg.experiment.session.is_absolute()
    cfg.fit_configs()  # every variant's overrides are valid fit settings


# ----------------------------------------------------------------------------- evaluation


def _session_with_truth(
    root: Path, scale: float, rot: np.ndarray, trans: np.ndarray, offset_mm: float
):
    """A session whose calibration lives in a frame related to the true one by a similarity
    (X_true = s R X_cal + t) and whose run = truth mapped into that frame (+ an offset)."""
    rng = np.random.default_rng(0)
    cams = [f"cam{i}" for i in range(4)]
    _write(root / "session.toml", f"[recording]\ncameras = {json.dumps(cams)}\n")
    rv_true = rng.normal(size=(4, 3)) * 0.5
    tv_true = rng.normal(size=(4, 3)) * 50 + [0, 0, 300]
    common = dict(
        focal=[[800.0, 800.0]] * 4,
        center=[[330.0, 247.0]] * 4,
        names=tuple(cams),
        sizes=((659, 494),) * 4,
    )
    write_rig(root / "truth" / "calibration.toml", make_camera(rv_true, tv_true, **common))
    r_true = Rotation.from_rotvec(rv_true).as_matrix()
    r_cal = r_true @ rot
    t_cal = (np.einsum("cij,j->ci", r_true, trans) + tv_true) / scale
    write_rig(
        root / "calibration.toml",
        make_camera(Rotation.from_matrix(r_cal).as_rotvec(), t_cal, **common),
    )
    truth = rng.normal(size=(10, 8, 5, 3)) * 20
    save_npz(root / "truth" / "joints.npz", joints=truth, reference=np.zeros((10, 2, 3)))
    shifted = truth + [offset_mm, 0.0, 0.0]
    in_cal = (shifted - trans) @ rot / scale  # R^T (X - t) / s
    lost = in_cal.copy()
    lost[3] = np.nan
    save_npz(
        root / "runs" / "r" / "poses.npz",
        joints=in_cal,
        joints_joint=in_cal,
        joints_fabrik=lost,
        status=np.zeros((10, 8), int),
        steps=np.zeros((10, 8), int),
        cost=np.zeros((10, 8)),
    )
    write_text(root / "runs" / "r" / "report.json", json.dumps({"ms_per_frame": {"joint": 1.0}}))


@pytest.mark.parametrize("offset", [0.0, 0.75])
def test_evaluate_aligns_by_similarity_and_measures_errors(tmp_path, offset):
    rot = Rotation.from_rotvec([0.2, 0.9, -0.4]).as_matrix()
    _session_with_truth(tmp_path, 1.3, rot, np.array([12.0, -40.0, 7.0]), offset)
    ev = evaluate_run(tmp_path, "r", quiet=True)
    assert ev["alignment"]["scale"] == pytest.approx(1.3, rel=1e-9)
    assert max(ev["alignment"]["center_error_mm"].values()) < 1e-8
    assert max(ev["alignment"]["rotation_error_deg"].values()) < 1e-5
    j = ev["methods"]["joint"]
    assert j["mean"] == pytest.approx(offset, abs=1e-8)
    assert j["p95"] == pytest.approx(offset, abs=1e-8)
    assert j["per_leg"]["R3"]["median"] == pytest.approx(offset, abs=1e-8)
    assert j["frames_lost"] == 0
    assert ev["methods"]["fabrik"]["frames_lost"] == 1
    report = json.loads((tmp_path / "runs" / "r" / "report.json").read_text())
    assert report["ms_per_frame"] == {"joint": 1.0}  # kept
    assert report["evaluation"]["methods"]["joint"]["mean"] == pytest.approx(offset, abs=1e-8)
    md = markdown_report(report, "t")
    assert "| joint |" in md and "R3" in md


def test_evaluate_reports_the_clicks_floor_in_the_truths_frame(tmp_path):
    """init.toml's clicks triangulated with the session's rig and mapped by the alignment:
    clicks of frame 2 made 0.5 mm (rig frame) beside the truth show 0.5 * scale mm."""
    import jax.numpy as jnp

    from jaxpose.geometry.camera import project_rig
    from jaxpose.io.init_file import InitClicks, write_init
    from jaxpose.io.session import load_session

    scale, rot, trans = 1.3, Rotation.from_rotvec([0.2, 0.9, -0.4]).as_matrix(), np.zeros(3)
    _session_with_truth(tmp_path, scale, rot, trans, 0.0)
    truth = np.load(tmp_path / "truth" / "joints.npz")["joints"]
    # the truth of frame 2 in the rig's frame, put in front of the cameras' common centre
    in_cal = (truth[2] - trans) @ rot / scale
    session = load_session(tmp_path)
    rig = read_rig(tmp_path / "calibration.toml")[0]
    clicked = in_cal + [0.5, 0.0, 0.0]
    uv = np.asarray(project_rig(rig, jnp.asarray(clicked)))
    marks = np.asarray(project_rig(rig, jnp.asarray(clicked[:2, 0])))  # two body marks
    write_init(tmp_path / "init.toml", InitClicks(2, uv, marks), session)
    ev = evaluate_run(tmp_path, "r", quiet=True)
    clicks = ev["clicks"]
    assert clicks["frame"] == 2
    assert clicks["mean"] == pytest.approx(0.5 * scale, abs=1e-6)
    assert clicks["per_joint"]["0"]["max"] == pytest.approx(0.5 * scale, abs=1e-6)
    report = json.loads((tmp_path / "runs" / "r" / "report.json").read_text())
    assert "clicks (frame 2, triangulated)" in markdown_report(report, "t")


def test_evaluate_without_run_or_truth_says_what_to_do(tmp_path):
    _write(tmp_path / "session.toml", '[recording]\ncameras = ["a", "b"]\n')
    with pytest.raises(JaxposeError, match="jaxpose track"):
        evaluate_run(tmp_path, "nope", quiet=True)


def test_calibration_source_truth_copies_and_existing_requires_a_file(tmp_path):
    from jaxpose.experiment.config import experiment_from_dict
    from jaxpose.experiment.run import ensure_calibration

    session = tmp_path / "s"
    _write(session / "session.toml", '[recording]\ncameras = ["a", "b"]\n')
    cfg = experiment_from_dict({"experiment": {"session": str(session), "calibrate": False}})
    with pytest.raises(JaxposeError, match="calibration.toml is missing"):
        ensure_calibration(cfg)
    cfg = experiment_from_dict({"experiment": {"session": str(session), "calibrate": "truth"}})
    with pytest.raises(JaxposeError, match="no true calibration"):
        ensure_calibration(cfg)
    _write(session / "truth" / "calibration.toml", "# the true rig\n")
    assert ensure_calibration(cfg) == "truth"
    assert (session / "calibration.toml").read_text() == "# the true rig\n"


def test_a_generator_setting_added_since_keeps_the_session_at_its_default(tmp_path, monkeypatch):
    """A synthetic session written before a generator setting existed is reused where that
    setting is at its default (its stamp is brought up to date), and written again where the
    experiment sets it otherwise."""
    from jaxpose.experiment import run as run_mod
    from jaxpose.experiment.config import experiment_from_dict

    written = []
    monkeypatch.setattr(
        "jaxpose.synth.writer.write_synthetic_session",
        lambda session, **kw: written.append(kw) or _write(session / "session.toml", "\n"),
    )
    session = tmp_path / "s"
    spec = {"session": str(session), "synth": True, "frames": 3}
    cfg = experiment_from_dict({"experiment": spec})
    assert run_mod.ensure_synthetic(cfg) and len(written) == 1
    assert not run_mod.ensure_synthetic(cfg) and len(written) == 1
    # the stamp as a generator without [rig] k3 wrote it
    stamp = run_mod._stamp_path(session, "synth")
    old = json.loads(stamp.read_text())
    del old["resolved"]["rig"]["k3"]
    stamp.write_text(json.dumps(old))
    assert not run_mod.ensure_synthetic(cfg) and len(written) == 1
    assert "k3" in json.loads(stamp.read_text())["resolved"]["rig"]
    # a stamp from before the resolved settings were kept: written again
    stamp.write_text(json.dumps({k: v for k, v in old.items() if k != "resolved"}))
    assert run_mod.ensure_synthetic(cfg) and len(written) == 2
    stamp.write_text(json.dumps(old))
    spec = {**spec, "synth_overrides": {"rig": {"k3": [0.5, 0.6]}}}
    assert run_mod.ensure_synthetic(experiment_from_dict({"experiment": spec}))
    assert len(written) == 3
