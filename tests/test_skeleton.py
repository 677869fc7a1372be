"""The skeleton type: validation, the derived layout (each node fitted once), presets, files."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxpose.errors import JaxposeError
from jaxpose.io.skeleton_files import (
    check_nodes_in_files,
    read_dannce_mat,
    read_dlc_config,
    read_skeleton_file,
    skeleton_from_table,
    skeleton_of_files,
)
from jaxpose.skeleton import Skeleton, fly, from_legs, layout, preset, rodent, spider


def _placed_once(s: Skeleton):
    """Every node is in the body, a free root or exactly one chain's nodes; every edge is a
    tree link, a loop or inside a rigid group."""
    lay = layout(s)
    placed = list(lay.body) + list(lay.roots) + [n for c in lay.chains for n in c.nodes]
    assert sorted(placed) == sorted(s.nodes)
    assert len(placed) == len(set(placed))
    links = {frozenset(p) for c in lay.chains for p in zip(c.path, c.path[1:], strict=False)}
    assert links == {frozenset(p) for p in lay.parent.items()}
    group = {n: g for g, ms in s.rigid.items() for n in ms}
    inside = {frozenset(e) for e in s.edges if e[0] in group and group.get(e[1]) == group[e[0]]}
    assert links | {frozenset(e) for e in lay.loops} | inside == {frozenset(e) for e in s.edges}
    assert not links & {frozenset(e) for e in lay.loops}
    return lay


@pytest.mark.parametrize("make", [spider, fly, rodent])
def test_presets_place_each_node_once(make):
    _placed_once(make())


def test_spider_preset_is_todays_legs():
    s = spider()
    lay = layout(s)
    assert [c.name for c in lay.chains] == ["L1", "L2", "L3", "L4", "R1", "R2", "R3", "R4"]
    assert all(c.limb and len(c.path) == 5 for c in lay.chains)
    assert lay.body == tuple(f"{leg}_0" for leg in ("L1", "L2", "L3", "L4", "R1", "R2", "R3", "R4"))
    assert s.priors == ("coxa_elevation", "leg_plane")
    assert ("L1_3", "R1_3") in s.symmetry


def test_fly_preset_has_deepfly3ds_38_points():
    s = fly()
    assert len(s.nodes) == 38
    assert (
        s.nodes[0] == "LF_BodyCoxa" and s.nodes[15] == "L_Antenna" and s.nodes[19] == "RF_BodyCoxa"
    )
    limbs = [c for c in layout(s).chains if c.limb]
    assert len(limbs) == 6 and all(len(c.path) == 5 for c in limbs)
    assert s.priors  # an arthropod


def test_rodent_preset_equals_dannces_file(shared_data):
    from_file = read_dannce_mat(shared_data / "dannce-mouse" / "mouse22_skeleton.mat")
    r = rodent()
    assert from_file.nodes == r.nodes
    assert {frozenset(e) for e in from_file.edges} == {frozenset(e) for e in r.edges}
    assert r.priors == ()  # never the arthropod priors on a mouse
    lay = _placed_once(r)
    # the head's four mutual links: two of SpineF's three close cycles
    assert {frozenset(e) for e in lay.loops} == {
        frozenset(("EarR", "SpineF")),
        frozenset(("Snout", "SpineF")),
    }
    limbs = {c.name: c for c in lay.chains if c.limb}
    assert limbs["hindlimb_L"].anchor == "SpineM" and len(limbs["hindlimb_L"].nodes) == 3
    assert limbs["forelimb_R"].anchor == "SpineF" and len(limbs["forelimb_R"].nodes) == 4


def test_node_shared_by_two_chains_is_fitted_once():
    # a lizard-like spine and tail both through the tail base, from a rigid head
    s = Skeleton(
        nodes=("snout", "eye", "neck", "mid", "tailbase", "tail1", "tail2", "hipL", "hipR"),
        edges=(
            ("snout", "neck"),
            ("eye", "neck"),
            ("neck", "mid"),
            ("mid", "tailbase"),
            ("tailbase", "tail1"),
            ("tail1", "tail2"),
            ("tailbase", "hipL"),
            ("tailbase", "hipR"),
        ),  # fmt: skip
        rigid={"head": ("snout", "eye")},
    )
    lay = _placed_once(s)
    through = [c for c in lay.chains if "tailbase" in c.path]
    assert len(through) == 4  # it ends the spine and anchors the tail and both hips
    assert sum("tailbase" in c.nodes for c in lay.chains) == 1  # but is one chain's node
    assert {c.anchor for c in through if "tailbase" not in c.nodes} == {"tailbase"}
    assert lay.loops == (("eye", "neck"),)  # neck hangs from the snout; the eye's link closes


def test_a_part_without_a_rigid_group_grows_from_its_busiest_node():
    s = Skeleton(("a", "b", "c", "d"), (("a", "b"), ("b", "c"), ("b", "d")))
    lay = _placed_once(s)
    assert lay.roots == ("b",) and lay.body == ()
    assert sorted(c.nodes for c in lay.chains) == [("a",), ("c",), ("d",)]


BAD = [
    (dict(nodes=("a", "b"), edges=(("a", "x"),)), "'x', which is not a node"),
    (dict(nodes=("a", "b", "c"), edges=(("a", "b"),)), "'c' are in no edge"),
    (dict(nodes=("a", "a"), edges=()), "listed twice"),
    (dict(nodes=("a", "b"), edges=(("a", "b"), ("b", "a"))), "edge 'b'-'a' is listed twice"),
    (dict(nodes=("a", "b"), edges=(("a", "a"),)), "joins a node to itself"),
    (dict(nodes=(), edges=()), "no nodes"),
    (
        dict(nodes=("a", "b"), edges=(("a", "b"),), rigid={"h": ("a",), "t": ("a", "b")}),
        "in two rigid groups",
    ),
    (
        dict(nodes=("a", "b", "c"), edges=(("a", "b"), ("b", "c")), limbs={"leg": ("a", "c")}),
        "which no edge joins",
    ),
    (dict(nodes=("a", "b"), edges=(("a", "b"),), priors=("leg_plan",)), "unknown prior"),
    (dict(nodes=("a", "b"), edges=(("a", "b"),), symmetry=(("a", "z"),)), "'z'"),
]


@pytest.mark.parametrize(("kwargs", "says"), BAD)
def test_bad_skeletons_are_refused_by_name(kwargs, says):
    with pytest.raises(JaxposeError, match="skeleton") as err:
        Skeleton(source="skel.toml", **kwargs)
    assert says in str(err.value)
    assert "skel.toml" in str(err.value)


def test_a_body_part_on_two_legs_is_refused():
    with pytest.raises(JaxposeError, match="'knee' is listed on leg 'L1' and on leg 'L2'"):
        from_legs({"L1": ("hip1", "knee"), "L2": ("hip2", "knee")})


@st.composite
def graphs(draw):
    n = draw(st.integers(2, 14))
    parents = [draw(st.integers(0, i - 1)) for i in range(1, n)]
    edges = {frozenset((i, p)) for i, p in zip(range(1, n), parents, strict=True)}
    for _ in range(draw(st.integers(0, 4))):
        a, b = draw(st.integers(0, n - 1)), draw(st.integers(0, n - 1))
        if a != b:
            edges.add(frozenset((a, b)))
    rigid_n = draw(st.integers(0, min(3, n)))
    names = [f"n{i}" for i in range(n)]
    rigid = {"body": tuple(names[:rigid_n])} if rigid_n else {}
    return Skeleton(tuple(names), tuple(tuple(names[i] for i in sorted(e)) for e in edges), rigid)


@settings(max_examples=150, deadline=None)
@given(graphs())
def test_any_graph_places_each_node_once(s):
    lay = _placed_once(s)
    # every chain's path runs along edges away from its anchor
    for c in lay.chains:
        for a, b in zip(c.path, c.path[1:], strict=False):
            assert lay.parent[b] == a


# --- files ------------------------------------------------------------------------------


def _write_slp(path, nodes, edges, symmetries=()):
    import sleap_io as sio

    sk = sio.Skeleton(list(nodes), edges=list(edges), symmetries=list(symmetries))
    video = sio.Video(filename="cam.mp4", open_backend=False)
    pts = np.arange(len(nodes) * 2, dtype=float).reshape(-1, 2)
    frame = sio.LabeledFrame(video=video, frame_idx=0, instances=[sio.Instance.from_numpy(pts, sk)])
    sio.save_slp(sio.Labels([frame], videos=[video], skeletons=[sk]), str(path))
    return path


def test_slp_skeleton_is_read(tmp_path):
    p = _write_slp(
        tmp_path / "cam0.slp", ["head", "neck", "tail"], [("head", "neck"), ("neck", "tail")]
    )
    s = read_skeleton_file(p)
    assert s.nodes == ("head", "neck", "tail")
    assert s.edges == (("head", "neck"), ("neck", "tail"))


def test_files_with_different_skeletons_are_refused_naming_both(tmp_path):
    a = _write_slp(tmp_path / "cam0.slp", ["head", "neck"], [("head", "neck")])
    b = _write_slp(tmp_path / "cam1.slp", ["head", "nose"], [("head", "nose")])
    assert skeleton_of_files([a, a]).nodes == ("head", "neck")
    with pytest.raises(JaxposeError, match="different skeletons") as err:
        skeleton_of_files([a, b])
    assert "cam0.slp" in str(err.value) and "cam1.slp" in str(err.value)
    assert "'neck'" in str(err.value) and "'nose'" in str(err.value)


def test_dlc_config_skeleton(tmp_path):
    cfg = tmp_path / "config.yaml"
    cfg.write_text(
        "Task: mouse\nbodyparts:\n- snout\n- earL\n- tailbase\n"
        "skeleton:\n- - snout\n  - earL\n- - earL\n  - tailbase\n"
    )
    s = read_dlc_config(cfg)
    assert s.nodes == ("snout", "earL", "tailbase")
    assert s.edges == (("snout", "earL"), ("earL", "tailbase"))
    ma = tmp_path / "ma" / "config.yaml"
    ma.parent.mkdir()
    ma.write_text(
        "multianimalproject: true\nbodyparts: MULTI!\nmultianimalbodyparts: [a, b]\n"
        "uniquebodyparts: [c]\nskeleton: [[a, b], [b, c]]\n"
    )
    assert read_dlc_config(ma).nodes == ("a", "b", "c")
    bad = tmp_path / "bad.yaml"
    bad.write_text("bodyparts: [a, b]\nskeleton: [[a, b, c]]\n")
    with pytest.raises(JaxposeError, match="pairs"):
        read_dlc_config(bad)


def test_skeleton_table_completes_and_overrides(tmp_path):
    base = Skeleton(("head", "neck", "tail"), (("head", "neck"), ("neck", "tail")))
    s = skeleton_from_table(
        {"rigid": {"head": ["head", "neck"]}, "limbs": {"tail": ["neck", "tail"]}}, base
    )
    assert s.rigid == {"head": ("head", "neck")} and s.edges == base.edges
    assert layout(s).chains[0].name == "tail"
    assert skeleton_from_table({"preset": "rodent"}).nodes == rodent().nodes
    with pytest.raises(JaxposeError, match="unknown key"):
        skeleton_from_table({"edge": []}, base, file=tmp_path / "session.toml")
    with pytest.raises(JaxposeError, match="session.toml.*'x', which is not a node"):
        skeleton_from_table({"edges": [["head", "x"]]}, base, file=tmp_path / "session.toml")
    with pytest.raises(JaxposeError, match="unknown skeleton preset"):
        preset("cat")


def test_unknown_nodes_name_the_file(tmp_path):
    s = Skeleton(("head", "neck"), (("head", "neck"),))
    check_nodes_in_files(s, {tmp_path / "cam0.csv": ("head", "neck", "tail")})
    with pytest.raises(JaxposeError, match="'neck'") as err:
        check_nodes_in_files(s, {tmp_path / "cam1.csv": ("head", "nek")})
    assert "cam1.csv" in str(err.value)
