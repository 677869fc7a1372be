"""`jaxpose check` of a session whose pose files carry its skeleton (no [keypoints] table)."""

from __future__ import annotations

import numpy as np
import tomli_w

from jaxpose.check import check_session, errors

NODES = ["head", "neck", "tail"]
EDGES = [("head", "neck"), ("neck", "tail")]


def _slp(path, nodes, edges, frames=4, seen=None):
    import sleap_io as sio

    sk = sio.Skeleton(list(nodes), edges=list(edges))
    video = sio.Video(filename=f"{path.stem}.mp4", open_backend=False)
    rng = np.random.default_rng(0)
    lfs = []
    for t in range(frames):
        pts = rng.uniform(50, 400, (len(nodes), 2))
        if seen is not None:
            pts[~np.asarray(seen)] = np.nan
        lfs.append(sio.LabeledFrame(video, t, [sio.Instance.from_numpy(pts, sk)]))
    sio.save_slp(sio.Labels(lfs, videos=[video], skeletons=[sk]), str(path))


def _session(root, cams=("cam0", "cam1"), table=None):
    data = {"recording": {"cameras": list(cams), "fps": 30.0}}
    if table is not None:
        data["skeleton"] = table
    (root / "keypoints").mkdir(parents=True, exist_ok=True)
    (root / "session.toml").write_text(tomli_w.dumps(data))
    return root


def _messages(problems):
    return [p.message for p in problems]


def test_a_good_skeleton_session_is_checked_without_a_word_about_its_skeleton(tmp_path):
    root = _session(tmp_path)
    for cam in ("cam0", "cam1"):
        _slp(root / "keypoints" / f"{cam}.slp", NODES, EDGES)
    problems = check_session(root)
    assert not [p for p in problems if "skeleton" in p.message or "keypoints" in p.message]


def test_files_that_disagree_are_an_error_naming_both(tmp_path):
    root = _session(tmp_path)
    _slp(root / "keypoints" / "cam0.slp", NODES, EDGES)
    _slp(
        root / "keypoints" / "cam1.slp",
        ["head", "neck", "tip"],
        [("head", "neck"), ("neck", "tip")],
    )
    bad = [p for p in errors(check_session(root)) if "different skeletons" in p.message]
    assert bad and "cam0.slp" in bad[0].message and bad[0].file.name == "cam1.slp"


def test_a_bad_skeleton_table_is_an_error(tmp_path):
    root = _session(tmp_path, table={"nodes": NODES, "edges": [["head", "neck"], ["neck", "tial"]]})
    for cam in ("cam0", "cam1"):
        _slp(root / "keypoints" / f"{cam}.slp", NODES, EDGES)
    bad = [p for p in errors(check_session(root)) if "'tial', which is not a node" in p.message]
    assert bad and bad[0].file.name == "session.toml"


def test_a_node_in_no_edge_is_an_error(tmp_path):
    root = _session(tmp_path, table={"edges": [["head", "neck"]]})
    for cam in ("cam0", "cam1"):
        _slp(root / "keypoints" / f"{cam}.slp", NODES, EDGES)
    msgs = _messages(errors(check_session(root)))
    assert any("'tail' are in no edge" in m for m in msgs)


def test_unknown_nodes_name_the_file(tmp_path):
    root = _session(
        tmp_path,
        table={"nodes": ["head", "neck", "paw"], "edges": [["head", "neck"], ["neck", "paw"]]},
    )
    for cam in ("cam0", "cam1"):
        _slp(root / "keypoints" / f"{cam}.slp", NODES, EDGES)
    bad = [p for p in errors(check_session(root)) if "not body parts" in p.message]
    assert bad and "'paw'" in bad[0].message and bad[0].file.name == "cam0.slp"


def test_no_node_seen_in_two_views_is_an_error_and_a_blind_node_a_warning(tmp_path):
    root = _session(tmp_path)
    _slp(root / "keypoints" / "cam0.slp", NODES, EDGES, seen=[True, True, False])
    _slp(root / "keypoints" / "cam1.slp", NODES, EDGES)
    problems = check_session(root)
    warn = [p.message for p in problems if p.severity == "warning"]
    assert any("'tail'" in m and "never detected by two cameras" in m for m in warn)
    root2 = _session(tmp_path / "b")
    _slp(root2 / "keypoints" / "cam0.slp", NODES, EDGES, seen=[False, False, False])
    _slp(root2 / "keypoints" / "cam1.slp", NODES, EDGES)
    assert any("no node of the skeleton" in m for m in _messages(errors(check_session(root2))))
