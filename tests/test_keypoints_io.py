"""DeepLabCut / SLEAP keypoint files → (frames, cams, legs, J, 2) points and confidences."""

from __future__ import annotations

import numpy as np
import pytest

from jaxpose.errors import JaxposeError
from jaxpose.io.keypoints import read_keypoints, read_part_table
from jaxpose.io.session import parse_session


def write_dlc_csv(path, parts, values, scorer="DLC_resnet50"):
    """values: (frames, parts, 3) x, y, likelihood; NaN written as an empty cell."""
    lines = [
        ",".join(["scorer"] + [scorer] * (3 * len(parts))),
        ",".join(["bodyparts"] + [p for p in parts for _ in range(3)]),
        ",".join(["coords"] + ["x", "y", "likelihood"] * len(parts)),
    ]
    for f, row in enumerate(values):
        cells = ["" if np.isnan(v) else repr(float(v)) for v in row.ravel()]
        lines.append(",".join([str(f)] + cells))
    path.write_text("\n".join(lines) + "\n")


def make_session(root, legs=("L1", "R1"), with_keypoints=True):
    data = {
        "recording": {"cameras": ["cam0", "cam1", "cam2"], "fps": 70.0},
        "animal": {"legs": list(legs), "joints_per_leg": 3, "reference_points": 0},
    }
    if with_keypoints:
        data["keypoints"] = {
            "L1": ["L1_a", "L1_b", "L1_c"],
            "R1": ["R1_a", "R1_b", "R1_c"],
            "min_likelihood": 0.5,
        }
    return parse_session(data, root)


PARTS = ["L1_a", "L1_b", "L1_c", "R1_a", "R1_b", "R1_c", "extra"]


def test_dlc_csv_roundtrip(tmp_path):
    rng = np.random.default_rng(0)
    values = np.concatenate(
        [rng.uniform(0, 600, (5, len(PARTS), 2)), rng.uniform(0, 1, (5, len(PARTS), 1))], axis=-1
    )
    values[2, 1, :2] = np.nan
    path = tmp_path / "a.csv"
    write_dlc_csv(path, PARTS, values)
    table = read_part_table(path)
    assert table.parts == tuple(PARTS)
    np.testing.assert_allclose(table.values, values, equal_nan=True)


def test_read_keypoints_maps_parts_and_thresholds(tmp_path):
    rng = np.random.default_rng(1)
    session = make_session(tmp_path)
    (tmp_path / "keypoints").mkdir()
    per_cam = {}
    for cam in ("cam0", "cam2"):  # cam1 has no file: no detections there
        values = np.concatenate(
            [rng.uniform(0, 600, (4, len(PARTS), 2)), rng.uniform(0, 1, (4, len(PARTS), 1))],
            axis=-1,
        )
        # shuffled column order: the mapping must go by name
        order = rng.permutation(len(PARTS))
        write_dlc_csv(
            tmp_path / "keypoints" / f"{cam}.csv", [PARTS[i] for i in order], values[:, order]
        )
        per_cam[cam] = values
    kp = read_keypoints(session)
    assert kp.points.shape == (4, 3, 2, 3, 2) and kp.confidence.shape == (4, 3, 2, 3)
    assert np.all(np.isnan(kp.points[:, 1])) and np.all(kp.confidence[:, 1] == 0)
    for c, cam in ((0, "cam0"), (2, "cam2")):
        v = per_cam[cam]
        for li, leg in enumerate(("L1", "R1")):
            for j, suffix in enumerate("abc"):
                src = v[:, PARTS.index(f"{leg}_{suffix}")]
                ok = src[:, 2] >= 0.5
                np.testing.assert_allclose(kp.points[ok, c, li, j], src[ok, :2])
                np.testing.assert_allclose(kp.confidence[ok, c, li, j], src[ok, 2])
                assert np.all(np.isnan(kp.points[~ok, c, li, j]))
                assert np.all(kp.confidence[~ok, c, li, j] == 0)


def test_missing_body_part_names_the_file_and_leg(tmp_path):
    session = make_session(tmp_path)
    (tmp_path / "keypoints").mkdir()
    parts = [p for p in PARTS if p != "R1_b"]
    write_dlc_csv(tmp_path / "keypoints" / "cam0.csv", parts, np.ones((2, len(parts), 3)))
    with pytest.raises(JaxposeError) as e:
        read_keypoints(session)
    assert "R1_b" in str(e.value) and "cam0.csv" in str(e.value) and "keypoints.R1" in str(e.value)


def test_not_a_dlc_csv(tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text("a,b,c\n1,2,3\n")
    with pytest.raises(JaxposeError, match="DeepLabCut"):
        read_part_table(path)


def test_no_keypoints_table_gives_none(tmp_path):
    assert read_keypoints(make_session(tmp_path, with_keypoints=False)) is None


def test_sleap_analysis(tmp_path):
    import h5py

    path = tmp_path / "cam0.analysis.h5"
    rng = np.random.default_rng(2)
    xy = rng.uniform(0, 500, (6, 4, 2))  # frames, nodes, 2
    scores = rng.uniform(0, 1, (6, 4))
    with h5py.File(path, "w") as f:  # the layout of `sleap-convert --format analysis`
        f["tracks"] = np.transpose(xy, (2, 1, 0))[None]
        f["point_scores"] = scores.T[None]
        f["node_names"] = [b"a", b"b", b"c", b"d"]
        f["track_names"] = [b"track_0"]
        f["tracking_scores"] = np.ones((1, 6))
        f["instance_scores"] = np.ones((1, 6))
        f["track_occupancy"] = np.ones((6, 1), np.uint8)
    table = read_part_table(path)
    assert table.parts == ("a", "b", "c", "d")
    np.testing.assert_allclose(table.values[..., :2], xy)
    np.testing.assert_allclose(table.values[..., 2], scores)


# -- bad input: each names the file and the column ------------------------------------------


def _session_with(tmp_path, files: dict):
    session = make_session(tmp_path)
    (tmp_path / "keypoints").mkdir()
    for cam, (parts, values) in files.items():
        write_dlc_csv(tmp_path / "keypoints" / f"{cam}.csv", parts, values)
    return session


def _values(frames=4, seed=0):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(10, 500, (frames, len(PARTS), 2))
    return np.concatenate([xy, rng.uniform(0.6, 1, (frames, len(PARTS), 1))], axis=-1)


def test_garbage_cell_names_file_line_and_part(tmp_path):
    session = _session_with(tmp_path, {"cam0": (PARTS, _values())})
    path = tmp_path / "keypoints" / "cam0.csv"
    lines = path.read_text().splitlines()
    cells = lines[5].split(",")  # file line 6 = frame 2
    cells[4] = "n/a?"  # second body part's x
    lines[5] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(JaxposeError) as e:
        read_keypoints(session)
    text = str(e.value)
    assert "cam0.csv" in text and "line 6" in text and "frame 2" in text
    assert "L1_b" in text and "'n/a?'" in text


@pytest.mark.parametrize("bad", [np.inf, -np.inf])
def test_infinite_coordinate_is_refused(tmp_path, bad):
    values = _values()
    values[3, 0, 1] = bad
    session = _session_with(tmp_path, {"cam0": (PARTS, values)})
    with pytest.raises(JaxposeError) as e:
        read_keypoints(session)
    assert "cam0.csv" in str(e.value) and "line 7" in str(e.value) and "L1_a" in str(e.value)


def test_far_outside_the_image_is_refused(tmp_path):
    values = _values()
    values[1, 3, 0] = -5e9
    session = _session_with(tmp_path, {"cam0": (PARTS, values)})
    with pytest.raises(JaxposeError) as e:
        read_keypoints(session, image_sizes=((640, 480),) * 3)
    assert "R1_a" in str(e.value) and "line 5" in str(e.value) and "640x480" in str(e.value)
    # without the image sizes (no rig yet) the same file is read
    assert read_keypoints(session) is not None


def test_frame_counts_that_differ_name_the_files(tmp_path):
    session = _session_with(
        tmp_path, {"cam0": (PARTS, _values(4)), "cam1": (PARTS, _values(3, seed=1))}
    )
    with pytest.raises(JaxposeError) as e:
        read_keypoints(session)
    assert "cam0.csv: 4" in str(e.value) and "cam1.csv: 3" in str(e.value)
    with pytest.raises(JaxposeError, match="videos' frame count"):
        read_keypoints(make_session(tmp_path), frames=5)


def test_no_likelihood_column(tmp_path):
    session = make_session(tmp_path)
    (tmp_path / "keypoints").mkdir()
    lines = [
        ",".join(["scorer"] + ["DLC"] * (2 * len(PARTS))),
        ",".join(["bodyparts"] + [p for p in PARTS for _ in range(2)]),
        ",".join(["coords"] + ["x", "y"] * len(PARTS)),
        ",".join(["0"] + ["1.0"] * (2 * len(PARTS))),
    ]
    (tmp_path / "keypoints" / "cam0.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(JaxposeError) as e:
        read_keypoints(session)
    assert "cam0.csv" in str(e.value) and "likelihood" in str(e.value)


def test_all_likelihoods_below_threshold_warn_by_part(tmp_path):
    values = _values()
    values[:, PARTS.index("R1_c"), 2] = 0.2
    session = _session_with(tmp_path, {"cam0": (PARTS, values), "cam2": (PARTS, _values())})
    kp = read_keypoints(session)
    notes = " ".join(kp.warnings)
    assert "cam0.csv" in notes and "'R1_c'" in notes and "0.20" in notes
    assert "'cam1' has no keypoints file" in notes
    assert np.all(kp.confidence[:, 0, 1, 2] == 0)


def test_missing_part_suggests_the_closest_name(tmp_path):
    parts = [p if p != "L1_b" else "L1-b" for p in PARTS]
    session = _session_with(tmp_path, {"cam0": (parts, _values())})
    with pytest.raises(JaxposeError, match="did you mean 'L1-b'"):
        read_keypoints(session)
