"""`check` of a session's skeleton: read from its pose files or ``[skeleton]``, before any work."""

from __future__ import annotations

from jaxpose.io.keypoints import keypoint_file, read_part_table
from jaxpose.io.node_keypoints import is_skeleton_session
from jaxpose.io.skeleton_files import node_coverage, session_skeleton


def check_skeleton(session, report) -> bool:
    """Add the skeleton's problems to ``report``; True where the session has a skeleton (from
    its files or ``[skeleton]``) and no ``[keypoints]`` table.

    Errors: files that disagree, a bad skeleton (unknown node, a node in no edge, ...), a node
    that is no body part of a file, no node seen by two cameras in any frame. A warning for
    each node never seen by two cameras (it can be placed only by its edges)."""
    if not is_skeleton_session(session):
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
