"""Evidence accounting: a leg-frame the priors alone placed is not counted as solved.

The rule against a plain-Python reading of it, then a 12-frame keypoint session with
init.toml tracked three ways: every detection unsure (the run fails loudly), one leg hidden
for six frames (those leg-frames flagged, the others solved), and ``plot`` on the first (no
gait from the frozen pose).
"""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from jaxpose.errors import JaxposeError
from jaxpose.experiment.config import experiment_from_dict
from jaxpose.record import evidence as ev
from jaxpose.record.poses import read_poses
from jaxpose.record.report import read_report
from jaxpose.synth.writer import write_synthetic_session
from jaxpose.track.pipeline import track_session

KEYPOINTS_AND_INIT = {"output": {"videos": False, "boards": False, "init": True, "keypoints": True}}
N_FRAMES, N_LEGS = 12, 8
HIDDEN_LEG, HIDDEN = "L2", range(3, 9)


def _reference(views: np.ndarray) -> int:
    """The rule of one leg-frame, read aloud: tip and some middle joint in 2 views each."""
    tip, middle = int(views[-1]), [int(v) for v in views[1:-1]]
    if tip >= 2 and any(v >= 2 for v in middle):
        return ev.OBSERVED
    return ev.NO_DETECTION if not any(int(v) for v in views) else ev.FEW_VIEWS


@settings(max_examples=60, deadline=None)
@given(arrays(np.int64, (7, 3, 5), elements=st.integers(0, 4)))
def test_the_keypoint_rule_is_the_stated_one(views):
    codes = ev.keypoint_evidence(views)
    expected = np.array([[_reference(v) for v in frame] for frame in views])
    np.testing.assert_array_equal(codes, expected)
    # more views never take evidence away
    more = ev.keypoint_evidence(views + 1)
    assert not np.any((codes == ev.OBSERVED) & (more != ev.OBSERVED))


@settings(max_examples=60, deadline=None)
@given(
    st.integers(0, N_LEGS - 1),
    st.integers(0, 19),
    st.integers(1, 20),
    st.integers(0, 6),
)
def test_a_leg_hidden_from_every_view_is_one_span_of_its_own(leg, first, length, cams_left):
    """Detections of every joint in 6 views, then one leg's confidences zeroed in all views
    but ``cams_left`` over frames ``first..first+length``: those leg-frames and no others are
    prior-only exactly when fewer than 2 views are left, as one span with its reason."""
    n = 40
    conf = np.full((n, 6, N_LEGS, 5), 0.9)
    stop = min(n, first + length)
    conf[first:stop, cams_left:, leg] = 0.0
    code = ev.keypoint_evidence(ev.detection_views(conf))
    legs = tuple(f"leg{i}" for i in range(N_LEGS))
    runs = ev.spans(code, np.arange(100, 100 + n), legs)
    if cams_left >= 2:
        assert runs == [] and not ev.prior_only(code).any()
        return
    reason = ev.REASONS[ev.NO_DETECTION if cams_left == 0 else ev.FEW_VIEWS]
    assert runs == [{"leg": legs[leg], "frames": [100 + first, 100 + stop], "reason": reason}]
    assert ev.prior_only(code).sum() == stop - first


def test_detection_views_count_the_confident_detections():
    conf = np.zeros((2, 3, 1, 4))  # frames, cams, legs, J
    conf[0, :2, 0, 3] = 0.9  # frame 0: the tip in two views
    conf[0, 0, 0, 1] = np.nan
    conf[1, :, 0, 2] = 0.6
    views = ev.detection_views(conf)
    np.testing.assert_array_equal(views[:, 0], [[0, 0, 0, 2], [0, 0, 3, 0]])


def test_image_rule_a_found_tip_or_skeleton_support_in_two_views():
    support = np.array([[5, 0, 0, 0], [0, 2, 0, 0], [3, 1, 1, 1]])  # the root's support: none
    codes = ev.image_evidence(np.array([True, False, False]), support)
    np.testing.assert_array_equal(codes, [ev.OBSERVED, ev.OBSERVED, ev.NO_IMAGE_SUPPORT])
    keypoints = np.array([ev.FEW_VIEWS, ev.NO_DETECTION, ev.OBSERVED])
    np.testing.assert_array_equal(ev.either(codes, keypoints), [0, 0, 0])
    unknown = np.full(3, ev.NOT_ASSESSED)
    np.testing.assert_array_equal(ev.either(unknown, keypoints), keypoints)


def test_spans_and_flags_name_the_leg_and_the_reason():
    code = np.zeros((6, 2), np.int8)
    code[1:4, 1] = ev.NO_DETECTION
    code[5, 1] = ev.FEW_VIEWS
    frames = np.arange(10, 16)
    assert ev.spans(code, frames, ("A", "B")) == [
        {"leg": "B", "frames": [11, 14], "reason": ev.REASONS[ev.NO_DETECTION]},
        {"leg": "B", "frames": [15, 16], "reason": ev.REASONS[ev.FEW_VIEWS]},
    ]
    flags = ev.frame_flags(code, frames, ("A", "B"))
    assert sorted(flags) == [11, 12, 13, 15]
    assert "B: no confident detection in any view" in flags[11]


# -- a keypoint session with init.toml --------------------------------------------------------


@pytest.fixture(scope="module")
def written(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("evidence") / "session"
    write_synthetic_session(root, frames=N_FRAMES, seed=3, overrides=KEYPOINTS_AND_INIT)
    return root


def _unsure(root: Path, leg_prefix: str, frames) -> None:
    """Every camera's likelihoods of the body parts starting with ``leg_prefix`` set under
    min_likelihood in ``frames`` (the body points, on no leg, left as they are)."""
    for path in sorted((root / "keypoints").glob("*.csv")):
        rows = list(csv.reader(path.open()))
        parts, coords = rows[1], rows[2]
        for row in rows[3:]:
            if int(row[0]) not in frames:
                continue
            for i, c in enumerate(coords):
                if c == "likelihood" and parts[i].startswith(leg_prefix):
                    row[i] = "0.01"
        with path.open("w", newline="") as f:
            csv.writer(f).writerows(rows)


def _copy(written: Path, where: Path) -> Path:
    return Path(shutil.copytree(written, where / "session"))


def _config(root: Path):
    return experiment_from_dict(
        {"experiment": {"session": str(root)}, "track": {"progress": False}}
    )


@pytest.fixture(scope="module")
def blank(written, tmp_path_factory) -> Path:
    """No confident detection of any leg in any frame: the run tracked, refused, then again
    with --allow-degraded (run "kept")."""
    root = _copy(written, tmp_path_factory.mktemp("blank"))
    _unsure(root, ("L", "R"), range(N_FRAMES))
    with pytest.raises(JaxposeError) as err:
        track_session(root, _config(root), run_name="r")
    (root / "error.txt").write_text(str(err.value))
    track_session(root, _config(root), run_name="kept", allow_degraded=True)
    return root


def test_no_confident_detection_fails_loudly(blank):
    message = (blank / "error.txt").read_text()
    assert "priors alone" in message and "no confident detection in any view" in message
    run = blank / "runs" / "r"
    assert not (run / "poses.npz").exists()
    report = read_report(run)
    assert report.evidence["observed"] == 0
    assert report.evidence["prior_only"] == report.evidence["leg_frames"] == N_FRAMES * N_LEGS
    assert len(report.flagged_frames) == N_FRAMES
    poses = read_poses(blank / "runs" / "kept")
    assert np.all(poses.evidence == ev.NO_DETECTION)


def test_plot_draws_no_gait_from_the_frozen_pose(blank):
    from jaxpose.report.plots import draw_figures

    drawn = draw_figures(blank, "kept")
    gait = drawn.gait
    assert gait["frames_without_evidence"] == {
        leg: N_FRAMES for leg in ("L1", "L2", "L3", "L4", "R1", "R2", "R3", "R4")
    }
    # no leg stands on a pose nothing held: no duty factor, no stance onsets
    for entry in gait["legs"].values():
        assert entry["duty_factor"] is None and not entry["stance_onsets"]
    assert "gait" in drawn.figures  # drawn, as hatched "no evidence" spans
    labels = [t.get_text() for t in drawn.figures["gait"].legends[0].get_texts()]
    assert any("no evidence" in label for label in labels)


@pytest.fixture(scope="module")
def hidden(written, tmp_path_factory) -> Path:
    root = _copy(written, tmp_path_factory.mktemp("hidden"))
    _unsure(root, HIDDEN_LEG, HIDDEN)
    return track_session(root, _config(root), run_name="r")


def test_one_leg_hidden_flags_those_leg_frames_only(hidden):
    poses = read_poses(hidden)
    leg = 1  # L2
    expected = np.zeros((N_FRAMES, N_LEGS), np.int8)
    expected[list(HIDDEN), leg] = ev.NO_DETECTION
    np.testing.assert_array_equal(poses.evidence, expected)
    report = read_report(hidden)
    assert report.degraded == []
    assert report.evidence["prior_only"] == len(HIDDEN)
    assert report.evidence["prior_only_by_leg"][HIDDEN_LEG] == len(HIDDEN)
    assert report.evidence["spans"] == [
        {"leg": HIDDEN_LEG, "frames": [HIDDEN[0], HIDDEN[-1] + 1], "reason": ev.REASONS[1]}
    ]
    flagged = {f["frame"]: f["flags"] for f in report.flagged_frames}
    for t in HIDDEN:
        assert any("priors alone" in fl and f"{HIDDEN_LEG}:" in fl for fl in flagged[t])
    others = [fl for t, fls in flagged.items() if t not in HIDDEN for fl in fls]
    assert not any("priors alone" in fl for fl in others)
    data = json.loads((hidden / "report.json").read_text())
    assert data["evidence"]["observed"] == N_FRAMES * N_LEGS - len(HIDDEN)


def test_the_console_summary_counts_them(hidden, capsys):
    from jaxpose.summaries import track_summary

    track_summary(hidden)
    out = " ".join(capsys.readouterr().out.split())
    assert f"leg-frames from priors alone │ {len(HIDDEN)}/{N_FRAMES * N_LEGS}" in out


def test_track_fails_loudly_from_the_cli_and_repeats_checks_warnings(blank):
    from typer.testing import CliRunner

    from jaxpose.check import check_session
    from jaxpose.cli import app

    warnings = [p for p in check_session(blank) if p.severity == "warning"]
    assert warnings  # each camera's legs are never detected above min_likelihood
    result = CliRunner().invoke(app, ["track", str(blank), "--run", "cli"])
    out = " ".join(result.output.split())
    assert result.exit_code == 2, out
    assert f"{len(warnings)} warning(s) from check (run `jaxpose check" in out
    assert "to list them)" in out
    assert "placed by the priors alone" in out and "no confident detection" in out


def test_an_image_frame_without_tip_or_skeleton_support_is_prior_only():
    from types import SimpleNamespace

    from jaxpose.geometry.camera import make_camera
    from jaxpose.track.chunk_tracking import _frame_evidence
    from jaxpose.track.reprojection import SkeletonReprojection

    n_cams, legs, joints = 3, 2, 3
    rig = make_camera(
        np.zeros((n_cams, 3)),
        [[0.0, 0.0, 100.0]] * n_cams,
        [[500.0, 500.0]] * n_cams,
        [[15.0, 10.0]] * n_cams,
        names=tuple(f"c{i}" for i in range(n_cams)),
        sizes=((30, 20),) * n_cams,
    )
    pose = np.zeros((legs, joints, 3))
    pose[..., 0] = np.linspace(-0.1, 0.1, joints)  # every joint inside every image
    reproj = SkeletonReprojection(rig, legs, joints)

    def obs(distance_px, tip_found):
        dt = np.full((n_cams, 20, 30), distance_px, np.float32)
        return SimpleNamespace(
            skeleton_dt=dt, view_ok=np.ones(n_cams, bool), tip_found=np.array(tip_found)
        )

    on, off = 0.5, 10.0  # px from the skeleton: within and beyond SUPPORT_PX
    assert list(_frame_evidence(pose, obs(on, [False, False]), None, reproj)) == [0, 0]
    none = ev.NO_IMAGE_SUPPORT
    assert list(_frame_evidence(pose, obs(off, [False, False]), None, reproj)) == [none, none]
    assert list(_frame_evidence(pose, obs(off, [True, False]), None, reproj)) == [0, none]
    conf = np.zeros((n_cams, legs, joints))
    conf[:2, 1] = 0.9  # leg 1 detected in two views: its keypoints hold it
    kp = (np.zeros((n_cams, legs, joints, 2)), conf)
    assert list(_frame_evidence(pose, obs(off, [False, False]), kp, reproj)) == [ev.NO_DETECTION, 0]
