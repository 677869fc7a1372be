"""DeepLabCut / SLEAP keypoint files → (frames, cams, legs, J, 2) points and confidences."""

from __future__ import annotations

import numpy as np
import pytest

from jaxpose.errors import JaxposeError
from jaxpose.io.keypoints import read_dlc_csv, read_keypoints, read_sleap_analysis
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
    table = read_dlc_csv(path)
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
        read_dlc_csv(path)


def test_no_keypoints_table_gives_none(tmp_path):
    assert read_keypoints(make_session(tmp_path, with_keypoints=False)) is None


def test_sleap_analysis(tmp_path):
    path = tmp_path / "cam0.analysis.h5"
    try:
        import h5py
    except ImportError:
        path.write_bytes(b"")
        with pytest.raises(JaxposeError, match="h5py"):
            read_sleap_analysis(path)
        return
    rng = np.random.default_rng(2)
    xy = rng.uniform(0, 500, (6, 4, 2))  # frames, nodes, 2
    scores = rng.uniform(0, 1, (6, 4))
    with h5py.File(path, "w") as f:
        f["tracks"] = np.transpose(xy, (2, 1, 0))[None]
        f["point_scores"] = scores.T[None]
        f["node_names"] = [b"a", b"b", b"c", b"d"]
    table = read_sleap_analysis(path)
    assert table.parts == ("a", "b", "c", "d")
    np.testing.assert_allclose(table.values[..., :2], xy)
    np.testing.assert_allclose(table.values[..., 2], scores)
