"""Pose files as their formats mean them: frame numbers, individuals, likelihood ranges.

DeepLabCut rows are placed by their index exactly as SLEAP frames are placed by their frame
numbers (``movement``'s SLEAP reader is the reference); several animals in a file are read
only by name; a likelihood is a probability; one detection is one joint.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxpose.errors import JaxposeError
from jaxpose.io.keypoints import read_keypoints, read_part_table
from jaxpose.io.session import parse_session, session_to_dict

PARTS = ("L1_a", "L1_b", "L1_c", "R1_a", "R1_b", "R1_c")
LEGS = {"L1": list(PARTS[:3]), "R1": list(PARTS[3:])}


def dlc_csv(path, values, index=None, parts=PARTS, individuals=None):
    """A DeepLabCut CSV: ``values`` ``(rows, [individuals,] parts, 3)``, NaN = empty cell,
    ``index`` the first column (default 0, 1, ...), ``individuals`` names an
    ``individuals`` header row (multi-animal)."""
    values = np.asarray(values, float)
    rows = values.shape[0]
    index = list(range(rows)) if index is None else list(index)
    animals = individuals or [None]
    cols = [(a, p, c) for a in animals for p in parts for c in ("x", "y", "likelihood")]
    lines = [",".join(["scorer"] + ["DLC_resnet50"] * len(cols))]
    if individuals:
        lines.append(",".join(["individuals"] + [a for a, _, _ in cols]))
    lines.append(",".join(["bodyparts"] + [p for _, p, _ in cols]))
    lines.append(",".join(["coords"] + [c for _, _, c in cols]))
    flat = values.reshape(rows, -1)
    for label, row in zip(index, flat, strict=True):
        lines.append(",".join([str(label)] + ["" if np.isnan(v) else repr(float(v)) for v in row]))
    path.write_text("\n".join(lines) + "\n")
    return path


def dlc_h5(path, values, index, parts=PARTS):
    """The same as a DeepLabCut .h5 (pandas, key df_with_missing, as DeepLabCut writes)."""
    import pandas as pd

    cols = pd.MultiIndex.from_tuples(
        [("DLC", p, c) for p in parts for c in ("x", "y", "likelihood")],
        names=["scorer", "bodyparts", "coords"],
    )
    df = pd.DataFrame(np.asarray(values, float).reshape(len(index), -1), index=index, columns=cols)
    df.to_hdf(path, key="df_with_missing", format="table", mode="w")
    return path


def sleap_slp(path, frames: dict[int, np.ndarray], tracks=None, parts=PARTS, user=()):
    """A SLEAP .slp: ``frames`` frame index -> ``(tracks, parts, 3)`` x, y, score;
    ``tracks`` their names (None: untracked, one instance); frames in ``user`` hold
    user-labelled instances (no scores)."""
    import sleap_io as sio

    skeleton = sio.Skeleton([sio.Node(p) for p in parts])
    video = sio.Video(filename="cam.mp4", open_backend=False)
    track_objs = [sio.Track(name) for name in tracks] if tracks else [None]
    labeled = []
    for f, per_track in sorted(frames.items()):
        instances = []
        for track, v in zip(track_objs, per_track, strict=True):
            if f in user:
                instances.append(sio.Instance.from_numpy(v[:, :2], skeleton, track=track))
            else:
                instances.append(
                    sio.PredictedInstance.from_numpy(
                        v[:, :2], skeleton, point_scores=v[:, 2], score=1.0, track=track
                    )
                )
        labeled.append(sio.LabeledFrame(video=video, frame_idx=f, instances=instances))
    labels = sio.Labels(
        labeled_frames=labeled,
        videos=[video],
        skeletons=[skeleton],
        tracks=[t for t in track_objs if t is not None],
    )
    sio.save_slp(labels, str(path))
    return path


def sleap_analysis(path, values, tracks=("track_0",), parts=PARTS):
    """A SLEAP analysis .h5 (``sleap-convert --format analysis``): ``values`` ``(frames,
    tracks, parts, 3)``."""
    import h5py

    values = np.asarray(values, float)
    with h5py.File(path, "w") as f:
        f["tracks"] = np.transpose(values[..., :2], (1, 3, 2, 0))  # tracks, 2, nodes, frames
        f["point_scores"] = np.transpose(values[..., 2], (1, 2, 0))  # tracks, nodes, frames
        f["node_names"] = [p.encode() for p in parts]
        f["track_names"] = [t.encode() for t in tracks]
        f["track_occupancy"] = np.ones((values.shape[0], values.shape[1]), np.uint8)
    return path


def detections(frames, seed=0, animals=None):
    """Random detections ``(frames, [animals,] parts, 3)``, all confident."""
    rng = np.random.default_rng(seed)
    shape = (frames,) + ((animals,) if animals else ()) + (len(PARTS),)
    xy = rng.uniform(10, 500, shape + (2,))
    return np.concatenate([xy, rng.uniform(0.6, 1.0, shape + (1,))], axis=-1)


def session(root, individual=None, cameras=("cam0", "cam1")):
    keypoints = {**LEGS, "min_likelihood": 0.5}
    if individual is not None:
        keypoints["individual"] = individual
    data = {
        "recording": {"cameras": list(cameras), "fps": 70.0},
        "animal": {"legs": list(LEGS), "joints_per_leg": 3, "reference_points": 0},
        "keypoints": keypoints,
    }
    (root / "keypoints").mkdir(exist_ok=True)
    return parse_session(data, root)


# -- 1. the frame index of DeepLabCut files -------------------------------------------------


@st.composite
def frame_sets(draw):
    """Distinct frame numbers in any order: gaps, an offset start, reordered rows."""
    frames = draw(st.lists(st.integers(0, 40), min_size=1, max_size=12, unique=True))
    return draw(st.permutations(frames))


@settings(max_examples=25, deadline=None)
@given(frames=frame_sets(), h5=st.booleans())
def test_dlc_rows_are_placed_by_their_index(tmp_path_factory, frames, h5):
    values = detections(len(frames), seed=len(frames))
    folder = tmp_path_factory.mktemp("dlc")
    if h5:
        path = dlc_h5(folder / "cam0.h5", values, frames)
    else:
        path = dlc_csv(folder / "cam0.csv", values, frames)
    table = read_part_table(path)
    truth = np.full((max(frames) + 1, len(PARTS), 3), np.nan)
    truth[frames] = values
    np.testing.assert_allclose(table.values, truth, equal_nan=True)


def test_dlc_offset_index_is_placed_as_sleap_places_frames(tmp_path):
    """A clip's file whose index starts at 100: both formats give frames 0-99 empty."""
    frames = list(range(100, 106))
    values = detections(len(frames))
    dlc = read_part_table(dlc_csv(tmp_path / "cam0.csv", values, frames))
    slp = read_part_table(
        sleap_slp(tmp_path / "cam0.slp", {f: v[None] for f, v in zip(frames, values, strict=True)})
    )
    assert dlc.values.shape == slp.values.shape == (106, len(PARTS), 3)
    np.testing.assert_allclose(dlc.values, slp.values, rtol=1e-6, equal_nan=True)
    assert np.all(np.isnan(dlc.values[:100]))
    assert any("start at frame 100" in n for n in dlc.notes)


def test_reordered_rows_keep_their_file_lines_in_messages(tmp_path):
    """A detection far outside the image is named by the file line it is on, not its frame."""
    values = detections(4)
    values[0, 2, 0] = -1e7  # the first data row (file line 4) holds frame 3
    s = session(tmp_path, cameras=("cam0",))
    dlc_csv(tmp_path / "keypoints" / "cam0.csv", values, [3, 0, 1, 2])
    with pytest.raises(JaxposeError) as e:
        read_keypoints(s, image_sizes=((640, 480),))
    assert "line 4 (frame 3)" in str(e.value) and "L1_c" in str(e.value)


def test_duplicated_frame_is_refused_with_both_lines(tmp_path):
    path = dlc_csv(tmp_path / "cam0.csv", detections(4), [0, 1, 2, 1])
    with pytest.raises(JaxposeError) as e:
        read_part_table(path)
    text = str(e.value)
    assert "cam0.csv" in text and "frame 1" in text and "line 5" in text and "line 7" in text


@pytest.mark.parametrize(
    "index, frames",
    [
        (["labeled-data/vid/img012.png", "labeled-data/vid/img003.png"], [12, 3]),
        (["labeled-data\\vid\\frame_0007.png", "labeled-data\\vid\\frame_0008.png"], [7, 8]),
    ],
)
def test_image_path_index_is_placed_by_its_number(tmp_path, index, frames):
    values = detections(2)
    table = read_part_table(dlc_csv(tmp_path / "cam0.csv", values, index))
    np.testing.assert_allclose(table.values[frames], values)
    assert table.values.shape[0] == max(frames) + 1


@pytest.mark.parametrize("label", ["abc", "vid1", "-3", "2.5", "5e9", "labeled-data/vid/img.png"])
def test_index_without_a_frame_number_is_refused(tmp_path, label):
    path = dlc_csv(tmp_path / "cam0.csv", detections(3), [0, label, 2])
    with pytest.raises(JaxposeError) as e:
        read_part_table(path)
    text = str(e.value)
    assert "cam0.csv" in text and "line 5" in text and "frame number" in text


@pytest.mark.parametrize("cell", [1, 5])
def test_a_header_that_breaks_the_column_layout_is_refused(tmp_path, cell):
    """A body part renamed in one column: read by the layout, the frames would be garbled."""
    path = dlc_csv(tmp_path / "cam0.csv", detections(4))
    lines = path.read_text().splitlines()
    cells = lines[1].split(",")
    cells[cell] = "tail"
    lines[1] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(JaxposeError) as e:
        read_part_table(path)
    assert "cam0.csv" in str(e.value) and "tail" in str(e.value)
    assert f"column {cell + 1} " in str(e.value) and "header" in str(e.value)


def test_gaps_are_nan_frames_and_noted(tmp_path):
    s = session(tmp_path, cameras=("cam0",))
    values = detections(3)
    dlc_csv(tmp_path / "keypoints" / "cam0.csv", values, [0, 1, 4])
    kp = read_keypoints(s)
    assert kp.n_frames == 5
    assert np.all(np.isnan(kp.points[2:4])) and np.all(kp.confidence[2:4] == 0)
    np.testing.assert_allclose(kp.points[4, 0, 0], values[2, :3, :2])
    assert any("2 frames" in w and "no row" in w for w in kp.warnings)


# -- 2. several individuals ------------------------------------------------------------------


def test_dlc_multi_animal_is_refused_with_the_names_and_the_setting(tmp_path):
    s = session(tmp_path, cameras=("cam0",))
    dlc_csv(
        tmp_path / "keypoints" / "cam0.csv",
        detections(3, animals=2),
        individuals=["mouse1", "mouse2"],
    )
    with pytest.raises(JaxposeError) as e:
        read_keypoints(s)
    text = str(e.value)
    assert "cam0.csv" in text and "'mouse1'" in text and "'mouse2'" in text
    assert "[keypoints] individual" in text


def test_the_chosen_individual_is_read(tmp_path):
    values = detections(3, animals=2)
    s = session(tmp_path, individual="mouse2", cameras=("cam0",))
    dlc_csv(tmp_path / "keypoints" / "cam0.csv", values, individuals=["mouse1", "mouse2"])
    kp = read_keypoints(s)
    np.testing.assert_allclose(kp.points[:, 0, 1], values[:, 1, 3:, :2])  # R1 of mouse2
    np.testing.assert_allclose(kp.confidence[:, 0, 0], values[:, 1, :3, 2])


def test_an_unknown_individual_lists_the_names(tmp_path):
    s = session(tmp_path, individual="rat", cameras=("cam0",))
    dlc_csv(tmp_path / "keypoints" / "cam0.csv", detections(3, animals=2), individuals=["m1", "m2"])
    with pytest.raises(JaxposeError) as e:
        read_keypoints(s)
    assert "'rat'" in str(e.value) and "'m1', 'm2'" in str(e.value)


def test_sleap_tracks_are_refused_then_chosen(tmp_path):
    values = detections(4, animals=2)
    path = sleap_slp(tmp_path / "cam0.slp", dict(enumerate(values)), tracks=["fly0", "fly1"])
    with pytest.raises(JaxposeError) as e:
        read_part_table(path)
    assert "'fly0'" in str(e.value) and "'fly1'" in str(e.value) and "individual" in str(e.value)
    table = read_part_table(path, "fly1")
    np.testing.assert_allclose(table.values, values[:, 1], rtol=1e-6)


def test_sleap_untracked_animals_are_refused(tmp_path):
    """Two instances a frame without tracks: movement would keep the last, silently."""
    import sleap_io as sio

    path = sleap_slp(tmp_path / "cam0.slp", dict(enumerate(detections(3)[:, None])))
    labels = sio.load_slp(str(path))
    extra = detections(1, seed=5)[0]
    frame = labels.labeled_frames[1]
    frame.instances.append(
        sio.PredictedInstance.from_numpy(
            extra[:, :2], labels.skeletons[0], point_scores=extra[:, 2], score=1.0
        )
    )
    sio.save_slp(labels, str(path))
    with pytest.raises(JaxposeError) as e:
        read_part_table(path)
    assert "frame 1 holds 2 predicted instances" in str(e.value) and "tracks" in str(e.value)


def test_sleap_analysis_tracks_are_refused(tmp_path):
    path = sleap_analysis(tmp_path / "cam0.analysis.h5", detections(3, animals=2), ("a", "b"))
    with pytest.raises(JaxposeError, match="'a', 'b'"):
        read_part_table(path)
    np.testing.assert_allclose(
        read_part_table(path, "b").values, detections(3, animals=2)[:, 1], rtol=1e-6
    )


def test_a_single_animal_file_is_read_whatever_individual_says(tmp_path):
    """A file that names no animal holds one: the setting (for other cameras' files) is moot."""
    values = detections(3)
    path = dlc_csv(tmp_path / "cam0.csv", values)
    table = read_part_table(path, "mouse2")
    np.testing.assert_allclose(table.values, values)
    assert any("names no individuals" in n and "'mouse2'" in n for n in table.notes)


def test_individual_setting_is_parsed_and_written_back(tmp_path):
    s = session(tmp_path, individual="mouse2")
    assert s.keypoints.individual == "mouse2"
    assert session_to_dict(s)["keypoints"]["individual"] == "mouse2"
    with pytest.raises(JaxposeError, match="keypoints.individual"):
        session(tmp_path, individual=" ")
    with pytest.raises(JaxposeError, match="keypoints.individual"):
        session(tmp_path, individual=3)


# -- 3. likelihoods ---------------------------------------------------------------------------


@pytest.mark.parametrize("bad", [37.5, -0.2, 1.0001])
def test_likelihood_outside_0_1_is_refused_with_part_and_range(tmp_path, bad):
    values = detections(5)
    values[2, 4, 2] = bad
    path = dlc_csv(tmp_path / "cam0.csv", values)
    with pytest.raises(JaxposeError) as e:
        read_part_table(path)
    text = str(e.value)
    assert "cam0.csv" in text and "R1_b" in text and "likelihood" in text and "line 6" in text
    assert f"{bad:.6g}" in text  # the range found: the bad value is one of its ends


def test_sleap_peaks_a_little_above_1_are_read_as_1(tmp_path):
    values = detections(3, animals=1)
    values[1, 0, 2, 2] = 1.05  # a confidence-map peak
    table = read_part_table(sleap_analysis(tmp_path / "a.analysis.h5", values))
    assert table.values[1, 2, 2] == 1.0
    values[1, 0, 2, 2] = 3.0
    with pytest.raises(JaxposeError, match="L1_c"):
        read_part_table(sleap_analysis(tmp_path / "b.analysis.h5", values))


def test_likelihood_missing_beside_a_position(tmp_path):
    """DeepLabCut: x, y without a likelihood is not used, and said; SLEAP: a user label,
    trusted."""
    values = detections(3)
    values[1, 0, 2] = np.nan
    table = read_part_table(dlc_csv(tmp_path / "cam0.csv", values))
    assert any("empty likelihood" in n and "L1_a" in n for n in table.notes)
    slp = sleap_slp(tmp_path / "cam0.slp", {f: v[None] for f, v in enumerate(values)}, user=(2,))
    table = read_part_table(slp)
    np.testing.assert_allclose(table.values[2, :, 2], 1.0)
    np.testing.assert_allclose(table.values[2, :, :2], values[2, :, :2], rtol=1e-6)


# -- 4. one detection is one joint ------------------------------------------------------------


def _parse(tmp_path, legs, keypoints):
    data = {
        "recording": {"cameras": ["cam0"]},
        "animal": {"legs": legs, "joints_per_leg": 3, "reference_points": 0},
        "keypoints": keypoints,
    }
    return parse_session(data, tmp_path)


def test_a_body_part_on_two_legs_is_refused(tmp_path):
    with pytest.raises(JaxposeError) as e:
        _parse(tmp_path, ["L1", "R1"], {"L1": ["a", "b", "c"], "R1": ["d", "b", "e"]})
    text = str(e.value)
    assert "'b'" in text and "leg L1" in text and "leg R1" in text


def test_a_leg_copied_onto_another_says_so(tmp_path):
    with pytest.raises(JaxposeError, match="repeats leg L1"):
        _parse(tmp_path, ["L1", "R1"], {"L1": ["a", "b", "c"], "R1": ["a", "b", "c"]})


def test_a_leg_listed_twice_is_named(tmp_path):
    with pytest.raises(JaxposeError) as e:
        _parse(tmp_path, ["L1", "R1", "L1"], {"L1": ["a", "b", "c"]})
    assert "animal.legs" in str(e.value) and "'L1' twice" in str(e.value)


def test_a_body_part_twice_on_one_leg_is_refused(tmp_path):
    with pytest.raises(JaxposeError, match="'b' twice on leg L1"):
        _parse(tmp_path, ["L1"], {"L1": ["a", "b", "b"]})


# -- 5. a short file blames itself ------------------------------------------------------------


@pytest.mark.parametrize("short", ["cam0", "cam1"])
def test_a_short_sleap_file_blames_itself(tmp_path, short):
    s = session(tmp_path, cameras=("cam0", "cam1", "cam2"))
    for cam in s.cameras:
        frames = 7 if cam == short else 10
        sleap_analysis(tmp_path / "keypoints" / f"{cam}.analysis.h5", detections(frames)[:, None])
    with pytest.raises(JaxposeError) as e:
        read_keypoints(s)
    assert e.value.file.name == f"{short}.analysis.h5"
    assert "SLEAP" in str(e.value) and "last" in str(e.value)


# -- through `jaxpose check` -----------------------------------------------------------------


def test_check_names_the_individuals(tmp_path):
    from bad_inputs.build import build_valid_session

    from jaxpose.check import check_session, errors
    from jaxpose.config import read_toml

    root = build_valid_session(tmp_path / "s")
    data = read_toml(root / "session.toml")
    import tomli_w

    data["keypoints"] = {"L1": list(PARTS[:3]), "R1": list(PARTS[3:])}
    (root / "session.toml").write_text(tomli_w.dumps(data))
    (root / "keypoints").mkdir()
    for cam in data["recording"]["cameras"]:
        dlc_csv(root / "keypoints" / f"{cam}.csv", detections(4, animals=2), individuals=["a", "b"])
    text = "\n".join(str(p) for p in errors(check_session(root)))
    assert "'a', 'b'" in text and "individual" in text
