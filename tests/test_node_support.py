"""Which node-frames of a skeleton run get a point (track/node_support.py), and the record's
skeleton layout (record/poses.py) round trip. Pure NumPy: milliseconds."""

from __future__ import annotations

import numpy as np

from jaxpose.record.poses import Names, Poses, poses_csv_text
from jaxpose.skeleton import Skeleton
from jaxpose.track.node_support import node_support, unplaced_lines

CHAIN = Skeleton(
    ("a", "b", "c", "d", "e"),
    (("a", "b"), ("b", "c"), ("c", "d"), ("a", "c"), ("d", "e")),
    rigid={"head": ("a", "b", "c")},
)


def test_a_short_gap_is_bridged_and_a_long_one_is_nan_by_name():
    views = np.full((30, 5), 3)
    views[5:8, 3] = 0  # 3 frames unseen: bridged by the step prior
    views[10:25, 4] = 0  # 15 frames: too long
    support = node_support(views, CHAIN, max_gap=10)
    assert support.placed[5:8, 3].all()
    assert not support.placed[10:25, 4].any() and support.placed[:10, 4].all()
    (entry,) = support.unplaced
    assert entry["node"] == "e" and entry["frames"] == 15 and "more than 10 frames" in entry["why"]
    assert "'e'" in unplaced_lines(support.summary())[0]


def test_a_rigid_group_places_its_unseen_member_and_one_view_needs_a_seen_neighbour():
    views = np.full((4, 5), 3)
    views[:, 1] = 0  # b unseen: its group has only a and c measured (2 of 3): not enough
    views[:, 0] = 1  # a seen once, its neighbour c measured: placed
    support = node_support(views, CHAIN, max_gap=0)
    assert support.placed[:, 0].all() and not support.placed[:, 1].any()
    views[:, 0] = 3
    views[:, 1] = 0
    four = Skeleton(CHAIN.nodes, CHAIN.edges, rigid={"head": ("a", "b", "c", "d")})
    assert node_support(views, four, max_gap=0).placed[:, 1].all()  # a, c, d measured
    never = np.full((4, 5), 3)
    never[:, 3] = 0
    never[:, 4] = 1  # e seen once, its one neighbour d never
    gone = node_support(never, CHAIN, max_gap=10)
    assert [u["node"] for u in gone.unplaced] == ["d", "e"]
    assert all("never seen by two cameras" in u["why"] for u in gone.unplaced)


def test_a_skeleton_run_stores_points_by_node_and_reads_back():
    rng = np.random.default_rng(0)
    joints = rng.normal(size=(3, 5, 1, 3))
    status = np.zeros((3, 5), np.int64)
    poses = Poses(
        joints=joints,
        methods={"skeleton": joints},
        status=status,
        steps=status + 4,
        cost=np.ones((3, 5)),
        names=Names.of_skeleton(CHAIN),
        skeleton=CHAIN,
    )
    arrays = poses.to_arrays()
    assert set(arrays) == {
        "points", "points_skeleton", "status", "steps", "cost", "node_names", "skeleton",
    }  # fmt: skip
    assert arrays["points"].shape == (3, 5, 3)
    back = Poses.from_arrays(arrays)
    assert back.skeleton == CHAIN and back.point_names == CHAIN.nodes
    np.testing.assert_array_equal(back.points, joints[:, :, 0])
    rows = poses_csv_text(back).splitlines()
    assert rows[0].startswith("frame,node,x,y,z") and rows[2].split(",")[1] == "b"


def test_a_run_of_legs_keeps_its_file_layout():
    joints = np.zeros((2, 2, 3, 3))
    poses = Poses(joints=joints, methods={"joint": joints}, names=Names.of(("L1", "R1"), 3))
    assert list(poses.to_arrays()) == ["joints_joint", "joints"]
    assert poses.point_names == ("L1_0", "L1_1", "L1_2", "R1_0", "R1_1", "R1_2")
    assert poses.points.shape == (2, 6, 3)
