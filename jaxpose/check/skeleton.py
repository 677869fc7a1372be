"""`check` of a session's skeleton: read from its pose files or ``[skeleton]``, before any work."""

from __future__ import annotations

from jaxpose.io.keypoints import keypoint_file, read_part_table
from jaxpose.io.skeleton_files import node_coverage, session_skeleton, skeleton_sources

__all__ = ["check_skeleton", "check_skeleton_truth", "has_skeleton"]


def has_skeleton(session) -> bool:
    """Whether the session is a skeleton session: no ``[keypoints]`` table, and ``[skeleton]``
    or a pose file of a format that carries a skeleton (nothing is read)."""
    if session.keypoints is not None:
        return False
    return session.skeleton is not None or any(
        p.suffix in (".slp", ".yaml", ".yml", ".mat") or p.name.endswith(".analysis.h5")
        for p in skeleton_sources(session)
    )


def check_skeleton_truth(session, arrays: dict, path, report) -> None:
    """``truth/joints.npz`` of a skeleton session: ``joints`` ``(frames, N, 3)``, one point per
    node, and ``nodes`` (where given) the skeleton's node names in its order."""
    skeleton = report.guard(session.toml_path, lambda: session_skeleton(session))
    if skeleton is None:
        return
    n = len(skeleton.nodes)
    joints = arrays.get("joints")
    fix = "Re-write the truth (the generator writes it) or remove truth/."
    if joints is None:
        report.add(path, "joints", "the array 'joints' is missing.", fix)
    elif joints.ndim != 3 or joints.shape[1:] != (n, 3):
        report.add(
            path,
            "joints",
            f"has shape {list(joints.shape)}, expected [frames, {n}, 3] (one point per node "
            "of the skeleton).",
            fix,
        )
    names = arrays.get("nodes")
    if names is not None and tuple(str(v) for v in names.ravel()) != skeleton.nodes:
        report.add(
            path,
            "nodes",
            f"names {', '.join(map(str, names.ravel()[:6]))}..., not the skeleton's nodes "
            f"({', '.join(skeleton.nodes[:6])}...) in its order.",
            fix,
        )


def check_skeleton(session, report) -> bool:
    """Add the skeleton's problems to ``report``; True where the session has a skeleton (from
    its files or ``[skeleton]``) and no ``[keypoints]`` table.

    Errors: files that disagree, a bad skeleton (unknown node, a node in no edge, ...), a node
    that is no body part of a file, no node seen by two cameras in any frame. A warning for
    each node never seen by two cameras (it can be placed only by its edges)."""
    if not has_skeleton(session):
        return False
    skeleton = report.guard(session.toml_path, lambda: session_skeleton(session))
    if skeleton is None:
        return session.skeleton is not None or bool(report.problems)
    parts = {}
    for cam in session.cameras:
        path = keypoint_file(session, cam)
        if path is None:
            continue
        table = report.guard(path, lambda path=path: read_part_table(path))
        if table is not None:
            parts[path] = (table.parts, table.values)
    if len(parts) < 2:
        report.add(
            session.root / "keypoints",
            None,
            f"the skeleton ({len(skeleton.nodes)} nodes) needs pose files from two or more "
            f"cameras; {len(parts)} could be read.",
            "Add keypoints/<camera>.slp (or .csv, .h5) for each camera.",
        )
        return True
    seen = report.guard(session.root / "keypoints", lambda: node_coverage(skeleton, parts))
    if seen is None:
        return True
    never = [n for n, k in zip(skeleton.nodes, seen, strict=True) if k == 0]
    if len(never) == len(skeleton.nodes):
        report.add(
            session.root / "keypoints",
            "skeleton",
            "no node of the skeleton is detected by two cameras in any frame, so nothing can "
            "be triangulated.",
            "Check that the pose files belong to this recording's cameras, or lower "
            "[keypoints] min_likelihood.",
        )
    elif never:
        report.add(
            session.root / "keypoints",
            "skeleton",
            f"node(s) {', '.join(map(repr, never))} are never detected by two cameras: `track` "
            "places them by their rigid group or one view and a seen neighbour where it can, "
            "else leaves them NaN (named in its report).",
            None,
            "warning",
        )
    return True
