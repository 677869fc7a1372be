"""`check` of a skeleton session's truth: ``truth/joints.npz`` with ``node_names``.

The layout: ``joints`` ``(frames, nodes, 3)`` mm, NaN = unknown (a chain session's legs x
joints axes are one node axis), ``node_names`` ``(nodes,)`` in the skeleton's node order.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxpose.io.skeleton_files import session_skeleton

FIX = "Re-write the truth (joints (frames, nodes, 3) mm, node_names) or remove truth/."


def check_skeleton_truth(session, report, path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Add the problems of a skeleton truth file to ``report``: the arrays' shapes, and node
    names that are not the session skeleton's, in its order."""
    names = [str(n) for n in np.asarray(arrays["node_names"]).ravel()]
    joints = arrays.get("joints")
    if joints is None:
        report.add(path, "joints", "the array 'joints' is missing.", FIX)
        return
    if joints.ndim != 3 or joints.shape[1:] != (len(names), 3):
        report.add(
            path,
            "joints",
            f"has shape {list(joints.shape)}, expected [frames, {len(names)}, 3] "
            f"({len(names)} node_names).",
            FIX,
        )
        return
    skeleton = report.guard(session.toml_path, lambda: session_skeleton(session))
    if skeleton is not None and tuple(names) != tuple(skeleton.nodes):
        report.add(
            path,
            "node_names",
            f"names nodes {names[:4]}... but the session's skeleton is "
            f"{list(skeleton.nodes[:4])}... ({len(skeleton.nodes)} nodes): the truth must follow "
            "the skeleton's node order.",
            FIX,
        )
