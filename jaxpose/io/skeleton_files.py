"""The skeleton from a lab's own files, and ``[skeleton]`` in session.toml.

Read: SLEAP ``.slp`` (its skeleton, through sleap-io) and SLEAP analysis ``.h5`` (``node_names``,
``edge_inds``); a DeepLabCut project's ``config.yaml`` (``bodyparts``/``multianimalbodyparts``,
``skeleton`` pairs); DANNCE's skeleton ``.mat`` (``joint_names``, 1-based ``joints_idx``).
``[skeleton]`` names a ``preset`` or gives ``nodes``/``edges`` and completes the rest
(``rigid``, ``symmetry``, ``limbs``, ``priors``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from jaxpose.errors import JaxposeError
from jaxpose.skeleton import Skeleton, preset

_TABLE_KEYS = {"preset", "nodes", "edges", "rigid", "symmetry", "limbs", "priors"}


def _names(values) -> list[str]:
    return [v.decode() if isinstance(v, bytes) else str(v) for v in values]


def read_slp(path: Path) -> Skeleton | None:
    """The skeleton of a SLEAP ``.slp`` file (None if it has none); one skeleton per file."""
    import sleap_io

    try:
        labels = sleap_io.load_slp(str(path), open_videos=False)
    except Exception as err:  # sleap-io raises many kinds for a damaged file
        raise JaxposeError(
            f"cannot read the SLEAP file ({type(err).__name__}: {err}).", file=path
        ) from err
    skeletons = list(labels.skeletons)
    if not skeletons:
        return None
    if len(skeletons) > 1:
        raise JaxposeError(
            f"the file holds {len(skeletons)} skeletons "
            f"({', '.join(repr(s.name) for s in skeletons)}); jaxpose fits one animal's.",
            file=path,
            fix="Export the labels of one skeleton, or give [skeleton] in session.toml.",
        )
    sk = skeletons[0]
    edges = tuple((e.source.name, e.destination.name) for e in sk.edges)
    sym = tuple(tuple(n.name for n in s.nodes) for s in sk.symmetries)
    return Skeleton(tuple(sk.node_names), edges, symmetry=sym, source=str(path))


def read_analysis_h5(path: Path) -> Skeleton | None:
    """The skeleton of a SLEAP analysis ``.h5`` (None if it stores no edges)."""
    import h5py

    with h5py.File(path, "r") as f:
        if "node_names" not in f:
            return None
        nodes = tuple(_names(f["node_names"][()]))
        if "edge_inds" not in f:
            return None
        inds = np.asarray(f["edge_inds"][()], int).reshape(-1, 2)
    edges = tuple((nodes[a], nodes[b]) for a, b in inds)
    return Skeleton(nodes, edges, source=str(path))


def read_dlc_config(path: Path) -> Skeleton:
    """The skeleton of a DeepLabCut project's ``config.yaml``."""
    import yaml

    try:
        cfg = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as err:
        raise JaxposeError(f"cannot read the DeepLabCut config ({err}).", file=path) from err
    if not isinstance(cfg, dict):
        raise JaxposeError("the DeepLabCut config is not a YAML mapping.", file=path)
    parts = cfg.get("bodyparts")
    if parts == "MULTI!" or cfg.get("multianimalproject"):
        parts = list(cfg.get("multianimalbodyparts") or []) + list(cfg.get("uniquebodyparts") or [])
    if not isinstance(parts, list) or not parts:
        raise JaxposeError("the DeepLabCut config lists no bodyparts.", file=path, key="bodyparts")
    edges = cfg.get("skeleton") or []
    if not isinstance(edges, list) or any(
        not isinstance(e, list | tuple) or len(e) != 2 for e in edges
    ):
        raise JaxposeError(
            "the DeepLabCut config's skeleton is not a list of [part, part] pairs.",
            file=path,
            key="skeleton",
        )
    return Skeleton(
        tuple(map(str, parts)), tuple((str(a), str(b)) for a, b in edges), source=str(path)
    )


def read_dannce_mat(path: Path) -> Skeleton:
    """The skeleton of a DANNCE skeleton ``.mat`` (``joint_names``, 1-based ``joints_idx``)."""
    import scipy.io

    try:
        m = scipy.io.loadmat(str(path))
    except (OSError, ValueError) as err:
        raise JaxposeError(f"cannot read the DANNCE skeleton ({err}).", file=path) from err
    for key in ("joint_names", "joints_idx"):
        if key not in m:
            raise JaxposeError(f"the DANNCE skeleton has no {key!r}.", file=path, key=key)
    names = tuple(
        str(np.asarray(v).ravel()[0]) if np.asarray(v).size else ""
        for v in m["joint_names"].ravel()
    )
    idx = np.asarray(m["joints_idx"], int).reshape(-1, 2)
    if idx.min() < 1 or idx.max() > len(names):
        raise JaxposeError(
            f"joints_idx holds {idx.min()}..{idx.max()}, outside 1..{len(names)} (1-based).",
            file=path,
            key="joints_idx",
        )
    edges = tuple((names[a - 1], names[b - 1]) for a, b in idx)
    return Skeleton(names, edges, source=str(path))


READERS = {
    ".slp": read_slp,
    ".yaml": read_dlc_config,
    ".yml": read_dlc_config,
    ".mat": read_dannce_mat,
}


def read_skeleton_file(path: str | Path) -> Skeleton | None:
    """The skeleton a pose or project file carries (None where the format carries none)."""
    path = Path(path)
    if path.name.endswith(".analysis.h5"):
        return read_analysis_h5(path)
    reader = READERS.get(path.suffix.lower())
    return None if reader is None else reader(path)


def _same(a: Skeleton, b: Skeleton) -> bool:
    return a.nodes == b.nodes and {frozenset(e) for e in a.edges} == {frozenset(e) for e in b.edges}


def skeleton_of_files(paths: list[Path]) -> Skeleton | None:
    """The one skeleton that the files carry (None if none does); files that disagree are
    an error naming both and what differs."""
    found: list[Skeleton] = []
    for p in paths:
        s = read_skeleton_file(p)
        if s is not None:
            found.append(s)
    for s in found[1:]:
        if not _same(found[0], s):
            only_a = sorted(set(found[0].nodes) - set(s.nodes))
            only_b = sorted(set(s.nodes) - set(found[0].nodes))
            what = (
                f"nodes only in the first: {only_a}; only in the second: {only_b}"
                if only_a or only_b
                else "the same nodes, different edges or order"
            )
            raise JaxposeError(
                f"the pose files carry different skeletons ({found[0].source} and "
                f"{s.source}: {what}).",
                file=s.source,
                fix="Track every camera with the same skeleton, or give [skeleton] in "
                "session.toml.",
            )
    return found[0] if found else None


def _pairs(value: Any, key: str, file) -> tuple[tuple[str, str], ...]:
    if not isinstance(value, list) or any(
        not isinstance(p, list) or len(p) != 2 or not all(isinstance(x, str) for x in p)
        for p in value
    ):
        raise JaxposeError(
            f"[skeleton] {key} must be a list of [name, name] pairs.",
            file=file,
            key=f"skeleton.{key}",
        )
    return tuple((a, b) for a, b in value)


def _groups(value: Any, key: str, file) -> dict[str, tuple[str, ...]]:
    if not isinstance(value, dict) or any(
        not isinstance(v, list) or not all(isinstance(x, str) for x in v) for v in value.values()
    ):
        raise JaxposeError(
            f"[skeleton] {key} must be a table of name = [node, ...].",
            file=file,
            key=f"skeleton.{key}",
        )
    return {k: tuple(v) for k, v in value.items()}


def skeleton_from_table(
    table: dict[str, Any], base: Skeleton | None = None, *, file: Path | None = None
) -> Skeleton:
    """``[skeleton]`` of session.toml over ``base`` (the files' skeleton, or None).

    ``preset`` starts from a preset instead of the files; ``nodes``/``edges`` replace the
    base's; ``rigid``, ``limbs`` and ``symmetry`` add to it; ``priors`` replaces it.
    """
    unknown = sorted(set(table) - _TABLE_KEYS)
    if unknown:
        raise JaxposeError(
            f"unknown key(s) {', '.join(unknown)} in [skeleton].",
            file=file,
            key=f"skeleton.{unknown[0]}",
            fix=f"Known keys: {', '.join(sorted(_TABLE_KEYS))}.",
        )
    if "preset" in table:
        base = preset(str(table["preset"]))
    nodes = base.nodes if base else ()
    if "nodes" in table:
        if not isinstance(table["nodes"], list) or not all(
            isinstance(n, str) for n in table["nodes"]
        ):
            raise JaxposeError(
                "[skeleton] nodes must be a list of names.", file=file, key="skeleton.nodes"
            )
        nodes = tuple(table["nodes"])
    edges = (
        _pairs(table["edges"], "edges", file) if "edges" in table else (base.edges if base else ())
    )
    if not nodes:
        raise JaxposeError(
            "[skeleton] gives no nodes and no pose file carries a skeleton.",
            file=file,
            key="skeleton.nodes",
            fix="Give nodes and edges, or a preset (spider, fly, rodent).",
        )
    rigid = dict(base.rigid if base else {})
    rigid.update(_groups(table.get("rigid", {}), "rigid", file))
    limbs = dict(base.limbs if base else {})
    limbs.update(_groups(table.get("limbs", {}), "limbs", file))
    symmetry = (base.symmetry if base else ()) + _pairs(table.get("symmetry", []), "symmetry", file)
    priors = tuple(table["priors"]) if "priors" in table else (base.priors if base else ())
    try:
        return Skeleton(nodes, edges, rigid, symmetry, limbs, priors, str(file or ""))
    except JaxposeError as err:
        if file is None or err.file is not None:
            raise
        raise JaxposeError(err.problem, file=file, key=err.key, fix=err.fix) from None


def check_nodes_in_files(skeleton: Skeleton, parts: dict[Path, tuple[str, ...]]) -> None:
    """Every skeleton node must be a body part of every pose file: name the file and node."""
    for path, names in parts.items():
        missing = [n for n in skeleton.nodes if n not in names]
        if missing:
            raise JaxposeError(
                f"the skeleton's node(s) {', '.join(map(repr, missing))} are not body parts of "
                f"this file (it has {', '.join(names)}).",
                file=path,
                key="skeleton.nodes",
                fix="Fix the node names in [skeleton], or track the missing parts.",
            )


def skeleton_sources(session) -> list[Path]:
    """The files of a session that may carry its skeleton: each camera's pose file, a
    DeepLabCut ``config.yaml`` and DANNCE skeleton ``.mat`` files placed in ``keypoints/``."""
    from jaxpose.io.keypoints import keypoint_file

    files = [p for cam in session.cameras if (p := keypoint_file(session, cam)) is not None]
    folder = session.root / "keypoints"
    for name in ("config.yaml", "config.yml"):
        if (folder / name).is_file():
            files.append(folder / name)
    if folder.is_dir():
        files += sorted(folder.glob("*.mat"))
    return files


def session_skeleton(session) -> Skeleton | None:
    """The session's skeleton: what its files carry, completed or overridden by
    ``[skeleton]`` in session.toml; None where neither gives one."""
    base = skeleton_of_files(skeleton_sources(session))
    if session.skeleton is None:
        return base
    return skeleton_from_table(session.skeleton, base, file=session.toml_path)


def node_coverage(
    skeleton: Skeleton, parts: dict[Path, tuple[tuple[str, ...], np.ndarray]], min_likelihood=0.5
) -> np.ndarray:
    """Per node, the number of frames in which two or more cameras detected it confidently.

    Args:
        parts: per camera's file, its body part names and ``(frames, parts, 3)`` x, y,
            likelihood (as :func:`jaxpose.io.keypoints.read_part_table` gives).
    """
    check_nodes_in_files(skeleton, {p: names for p, (names, _) in parts.items()})
    n_frames = max((v.shape[0] for _, v in parts.values()), default=0)
    views = np.zeros((n_frames, len(skeleton.nodes)), int)
    for names, values in parts.values():
        cols = [names.index(n) for n in skeleton.nodes]
        v = values[:, cols]
        ok = np.all(np.isfinite(v[..., :2]), axis=-1) & (np.nan_to_num(v[..., 2]) >= min_likelihood)
        views[: len(ok)] += ok
    return np.sum(views >= 2, axis=0)
