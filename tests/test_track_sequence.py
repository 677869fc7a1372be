"""The ``sequence`` method of a run: the anatomy from frames spread over the run, the run tracked
again with it, its own row; resumable like the tracking (no finished frame replayed)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from jaxpose.errors import JaxposeError

CHUNK, END = 2, 4  # two chunks: the resume is cut after the first (the fewest that test it)
EXPERIMENT = f"""
[track]
chunk_size = {CHUNK}
end_frame = {END}
progress = false

[fit]
methods = ["fabrik", "joint", "sequence"]
sequence_frames = 3
sequence_max_steps = 4
"""


@pytest.fixture()
def session(tmp_path, synth_session) -> Path:
    out = tmp_path / "session"
    shutil.copytree(synth_session, out, ignore=shutil.ignore_patterns("runs", "calibration"))
    if not (out / "calibration.toml").is_file():
        shutil.copy(out / "truth" / "calibration.toml", out / "calibration.toml")
    (tmp_path / "exp.toml").write_text(EXPERIMENT)
    return out


@pytest.fixture()
def frontend_calls(monkeypatch) -> list[int]:
    from jaxpose.vision.frontend import FrontEnd

    calls: list[int] = []
    process = FrontEnd.process

    def counted(self, frame_index, images):
        calls.append(int(frame_index))
        return process(self, frame_index, images)

    monkeypatch.setattr(FrontEnd, "process", counted)
    return calls


@pytest.mark.slow
def test_sequence_method_row_and_resume(session, tmp_path, frontend_calls):
    import json

    from jaxpose.experiment.config import resolve_config
    from jaxpose.track.pipeline import track_session
    from jaxpose.track.sequence import anatomy_path

    config = resolve_config(tmp_path / "exp.toml", session)
    whole = track_session(session, config, run_name="whole")
    # the tracking, the anatomy frames' replay (up to the last of them), the second pass
    assert frontend_calls == [*range(END), *range(END), *range(END)]
    with np.load(whole / "poses.npz") as z:
        poses = {k: z[k] for k in z.files}
    seq = poses["joints_sequence"][:END]
    assert np.all(np.isfinite(seq))
    np.testing.assert_array_equal(poses["joints"][:END], seq)  # the run's answer
    assert not np.allclose(seq, poses["joints_joint"][:END])  # another anatomy, other poses
    assert np.all(np.isfinite(poses["joints_cov"][:END]))
    report = json.loads((whole / "report.json").read_text())
    entry = report["sequence"]
    assert entry["frames"] == [0, 2, 3]  # spread over the run, its last frame included
    assert set(entry["per_leg"]) == set(report_legs(session))
    with np.load(anatomy_path(whole)) as z:
        off, lengths, clicked = z["root_offsets"], z["lengths"], z["clicked_lengths"]
        cov = z["anatomy_cov"]
    # the default estimates the roots and the coxa's length only
    np.testing.assert_array_equal(lengths[:, 1:], clicked[:, 1:])
    assert np.abs(off).max() > 0
    # the anatomy's covariance (root, lengths) per leg, which the second pass inherits
    assert cov.shape == (len(off), 3 + lengths.shape[1], 3 + lengths.shape[1])
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    sd = [entry["per_leg"][leg]["root_sd_mm"] for leg in report_legs(session)]
    np.testing.assert_allclose(sd, np.sqrt(np.diagonal(cov[:, :3, :3], axis1=1, axis2=2)))
    # what the frames said of each root, against the clicks' prior saved beside it
    with np.load(anatomy_path(whole)) as z:
        prior, axes = z["prior_cov"], z["body_axes"]
    for i, leg in enumerate(report_legs(session)):
        v = entry["per_leg"][leg]
        before = np.diag(axes.T @ prior[i, :3, :3] @ axes)
        after = np.diag(axes.T @ cov[i, :3, :3] @ axes)
        np.testing.assert_allclose(v["root_sd_clicks_body_mm"], np.sqrt(before))
        share = [*v["frames_share"]["root_horizontal"], v["frames_share"]["root_height"]]
        np.testing.assert_allclose(share, np.maximum(1 - after / before, 0), atol=1e-12)
        assert all(0 <= x <= 1 for x in share)
        np.testing.assert_allclose(v["frames_share"]["lengths"][1:], 0.0, atol=1e-9)  # held
    from jaxpose.experiment.report import markdown_report

    md = markdown_report(report, "t")
    assert "## Anatomy from the sequence" in md
    assert all(f"| {leg} |" in md for leg in report_legs(session))
    assert "sequence" in report["convergence"]

    frontend_calls.clear()
    n_chunks = -(-END // CHUNK)
    cut = track_session(session, config, run_name="cut", max_chunks=n_chunks)
    # the call's chunks went to the tracking: the anatomy waits for the next call
    assert frontend_calls == list(range(END))
    assert not anatomy_path(cut).exists() and not (cut / "poses.npz").exists()
    # the next call's one chunk: the anatomy, then the second pass's first chunk
    track_session(session, config, run_name="cut", max_chunks=1)
    assert not (cut / "poses.npz").exists()
    assert anatomy_path(cut).is_file()
    frontend_calls.clear()
    track_session(session, config, run_name="cut")
    # the second pass resumes after its first chunk; the anatomy is not estimated again
    assert frontend_calls == list(range(CHUNK, END))
    with np.load(cut / "poses.npz") as z:
        np.testing.assert_allclose(z["joints"][:END], seq, atol=1e-9)


def report_legs(session: Path) -> list[str]:
    from jaxpose.io.session import load_session

    return list(load_session(session).animal.legs)


def test_sequence_comes_last_and_after_a_per_frame_method():
    from jaxpose.fit.config import parse_fit_config

    cfg = parse_fit_config({"methods": ["fabrik", "joint", "sequence"]})
    assert cfg.per_frame_methods == ("fabrik", "joint") and cfg.sequence
    with pytest.raises(JaxposeError, match="list it last"):
        parse_fit_config({"methods": ["sequence", "joint"]})
    with pytest.raises(JaxposeError, match="no per-frame method"):
        parse_fit_config({"methods": ["sequence"]})
    with pytest.raises(JaxposeError, match="sequence_frames"):
        parse_fit_config({"methods": ["joint", "sequence"], "sequence_frames": 1})
    with pytest.raises(JaxposeError, match="image_first_joint"):
        parse_fit_config({"image_first_joint": -1})


def test_a_variant_listing_the_sequence_method_is_refused(tmp_path):
    from jaxpose.experiment.config import load_experiment

    exp = tmp_path / "exp.toml"
    exp.write_text(
        '[experiment]\nsession = "s"\n[[experiment.variants]]\nname = "v"\n'
        '[experiment.variants.fit]\nmethods = ["joint", "sequence"]\n'
    )
    with pytest.raises(JaxposeError, match="stage of the run") as err:
        load_experiment(exp)
    assert err.value.key == "experiment.variants[0].fit.methods"


def test_the_sequence_loss_leaves_out_the_joints_by_the_body():
    from jaxpose.fit.config import FitConfig
    from jaxpose.fit.sequence import sequence_loss
    from jaxpose.fit.terms import SkeletonTerm

    def first(cfg, **kw):
        terms = sequence_loss(cfg, **kw).terms
        return {t.first_joint for t in terms if isinstance(t, SkeletonTerm)}

    # the root, the coxa, its joint with the femur and the femur (see sequence_loss)
    assert first(FitConfig()) == {2}
    assert first(FitConfig(image_first_joint=3)) == {3}
    assert first(FitConfig(), first_joint=1) == {1}


def test_the_report_says_when_the_frames_placed_no_root_height():
    """A coxa swinging about the up axis leaves the heights to the clicks: the report says so;
    where the frames told half of it, it says nothing."""
    from jaxpose.track.sequence import height_note

    prior = np.broadcast_to(np.diag([0.06, 0.05, 0.09, 0.1, 0.01]), (2, 5, 5)).copy()
    after = prior.copy()
    after[:, 0, 0], after[:, 3, 3] = 0.03, 0.05  # one horizontal axis and the coxa learnt
    after[0, 2, 2] = 0.089
    anatomy = {"prior_cov": prior, "anatomy_cov": after, "body_axes": np.eye(3)}
    note = height_note(anatomy)
    assert note is not None and "0%-1%" in note and "sd 0.30 mm" in note
    after[1, 2, 2] = 0.045
    assert height_note(anatomy) is None
    assert height_note({"anatomy_cov": after}) is None  # an anatomy saved without its prior


def test_anatomy_frames_spread_over_the_run():
    from jaxpose.track.sequence import anatomy_frames

    np.testing.assert_array_equal(anatomy_frames(10, 110, 5), [10, 35, 60, 84, 109])
    np.testing.assert_array_equal(anatomy_frames(0, 3, 20), [0, 1, 2])


def test_shifted_roots_turn_with_the_body():
    from scipy.spatial.transform import Rotation

    from jaxpose.track.sequence import shift_roots

    rng = np.random.default_rng(0)
    rest = rng.normal(0, 10, (6, 3))
    offsets = rng.normal(0, 0.5, (6, 3))
    rot = Rotation.from_rotvec([0.2, -0.4, 0.9]).as_matrix()
    roots = rest @ rot.T + [3.0, -2.0, 1.0]
    np.testing.assert_allclose(shift_roots(rest, roots, offsets), roots + offsets @ rot.T)
    # an unknown root stays unknown, the others still turn
    roots[2] = np.nan
    out = shift_roots(rest, roots, offsets)
    assert np.all(np.isnan(out[2]))
    np.testing.assert_allclose(np.delete(out, 2, 0), np.delete(roots + offsets @ rot.T, 2, 0))
