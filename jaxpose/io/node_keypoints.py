"""2D detections of a skeleton session, by node: each camera's pose file read for the
skeleton's nodes (a session with no ``[keypoints]`` table, whose skeleton comes from its
files or ``[skeleton]``).

The result is a :class:`~jaxpose.io.keypoints.Keypoints` whose chains are the nodes, one point
each: points ``(frames, cams, N, 1, 2)`` px and confidences ``(frames, cams, N, 1)``, so the
rig's sanity check and the rest of the keypoint road read it as they read any keypoints.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxpose.io.keypoints import (
    Keypoints,
    _agreed_count,
    _check_inside,
    _count_error,
    keypoint_file,
    read_part_table,
)
from jaxpose.io.session import Session
from jaxpose.io.skeleton_files import check_nodes_in_files, session_skeleton
from jaxpose.skeleton import Skeleton

MIN_LIKELIHOOD = 0.5
"""Below this likelihood a detection is taken as missing (as ``[keypoints] min_likelihood``)."""


def read_node_keypoints(
    session: Session,
    skeleton: Skeleton | None = None,
    frames: int | None = None,
    image_sizes: tuple[tuple[int, int], ...] | None = None,
) -> tuple[Skeleton, Keypoints]:
    """The session's skeleton and its detections per camera and node.

    Args:
        skeleton: the session's skeleton (default: :func:`session_skeleton`).
        frames: the recording's frame count (None: the files' agreed count).
        image_sizes: each camera's (width, height), to refuse detections far outside it.

    Raises:
        JaxposeError: no skeleton, a node that is no body part of a file, files whose frame
            counts differ, or any file's own problem (:func:`read_part_table`).
    """
    from jaxpose.errors import JaxposeError

    skeleton = skeleton or session_skeleton(session)
    if skeleton is None:
        raise JaxposeError(
            "has no skeleton: no pose file carries one and session.toml has no [skeleton].",
            file=session.toml_path,
            key="skeleton",
            fix="Add [skeleton] (nodes and edges, or a preset), or [keypoints] legs.",
        )
    n_nodes = len(skeleton.nodes)
    per_cam: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    counts: dict[Path, int] = {}
    notes: list[str] = []
    for c, cam in enumerate(session.cameras):
        path = keypoint_file(session, cam)
        if path is None:
            notes.append(f"camera '{cam}' has no keypoints file: that view adds no keypoints.")
            continue
        table = read_part_table(path)
        notes += list(table.notes)
        check_nodes_in_files(skeleton, {path: table.parts})
        values = table.values[:, [table.parts.index(n) for n in skeleton.nodes]]
        uv = values[..., :2]
        like = np.nan_to_num(values[..., 2])
        ok = np.all(np.isfinite(uv), axis=-1) & (like >= MIN_LIKELIHOOD)
        if image_sizes is not None:
            for k, node in enumerate(skeleton.nodes):
                _check_inside(uv[:, k], ok[:, k], tuple(image_sizes[c]), path, node, table)
        per_cam[c] = (np.where(ok[..., None], uv, np.nan), np.where(ok, like, 0.0))
        counts[path] = uv.shape[0]
    if len(counts) < 2:
        raise JaxposeError(
            f"the skeleton ({n_nodes} nodes) needs pose files from two or more cameras; "
            f"{len(counts)} found.",
            file=session.root / "keypoints",
            fix="Add keypoints/<camera>.slp (or .csv, .h5) for each camera.",
        )
    n = frames if frames is not None else _agreed_count(list(counts.values()))
    wrong = {p: k for p, k in counts.items() if k != n}
    if wrong:
        raise _count_error(counts, wrong, n, frames is not None)
    points = np.full((n, session.n_cams, n_nodes, 1, 2), np.nan)
    conf = np.zeros((n, session.n_cams, n_nodes, 1))
    for c, (uv, like) in per_cam.items():
        points[:, c, :, 0], conf[:, c, :, 0] = uv, like
    return skeleton, Keypoints(points, conf, tuple(notes))
