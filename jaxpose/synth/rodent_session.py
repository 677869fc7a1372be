"""The synthetic rodent as a keypoint session: detections with a network's errors, and files.

What ``jaxpose synth OUT --animal rodent`` writes (no images: the rodent is not rendered):

- ``session.toml``: ``[recording]`` and the skeleton as a ``[skeleton]`` table (nodes, edges,
  the rigid head, the limbs, the left/right pairs): no ``[keypoints]`` or ``[animal]`` table;
- ``calibration.toml``: the true rig (as ``truth/calibration.toml``);
- ``keypoints/<camera>.csv``: DeepLabCut CSVs, one body part per node (named as the skeleton's
  nodes), with the errors of :func:`jaxpose.synth.keypoints.detect` (px jitter, missing points
  written with a low likelihood, confident outliers, left/right swaps: a whole limb's nodes
  trade places with the other side's, or one node with its partner, as the ears);
- ``truth/joints.npz``: ``joints`` ``(frames, N, 3)`` mm and ``nodes`` ``(N,)`` (a skeleton
  session's truth: one point per node), ``joints_2d`` ``(cams, frames, N, 2)`` true
  projections, ``in_image`` ``(cams, frames, N)``, ``contacts`` and ``phase`` ``(frames, 4)``
  per limb (``limbs``), ``body_position``/``body_rotation`` (body→world), ``cameras``;
- ``truth/keypoints.npz``: ``points``, ``likelihood``, ``kind`` (good, missing, outlier,
  outside the image), ``swapped`` ``(cams, frames, N)``, ``cameras``, ``nodes``;
- ``truth/synth.toml``, as every synthetic session.

``scale`` scales every length (the walk, the rig's centres) and keeps the intrinsics, so the
2D (and their errors) are the same at every scale.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from jaxpose.io.atomic import save_npz, write_text
from jaxpose.io.rigfile import write_rig
from jaxpose.skeleton import Skeleton
from jaxpose.synth.config import SynthConfig, camera_names, load_config
from jaxpose.synth.keypoints import Detections, _bad_views, detect, dlc_csv_text
from jaxpose.synth.marker import write_marker
from jaxpose.synth.rays import cameras_from_arrays
from jaxpose.synth.rig import make_rig, rig_arrays, scale_rig
from jaxpose.synth.rodent import LIMBS, RodentMotion, rodent_skeleton, simulate_rodent


def detection_groups(skeleton: Skeleton) -> tuple[list[tuple[int, ...]], np.ndarray]:
    """The node groups a network swaps together and each group's partner.

    Each limb's nodes below its anchor are one group, every other node its own; a group's
    partner is the group of its nodes' symmetry partners (itself where there is none).
    """
    idx = {n: i for i, n in enumerate(skeleton.nodes)}
    groups = [tuple(idx[n] for n in path[1:]) for path in skeleton.limbs.values()]
    grouped = {i for g in groups for i in g}
    groups += [(i,) for i in range(len(skeleton.nodes)) if i not in grouped]
    mirror = {}
    for a, b in skeleton.symmetry:
        mirror[idx[a]], mirror[idx[b]] = idx[b], idx[a]
    where = {g: k for k, g in enumerate(groups)}
    partners = np.arange(len(groups))
    for k, g in enumerate(groups):
        other = tuple(mirror.get(i, -1) for i in g)
        partners[k] = where.get(other, k)
    return groups, partners


def node_detections(
    cfg: SynthConfig, points_2d: np.ndarray, sizes: np.ndarray, skeleton: Skeleton, seed: int
) -> Detections:
    """Every node's detections in every view: ``points`` ``(cams, frames, N, 2)``,
    ``likelihood``/``kind``/``swapped`` ``(cams, frames, N)`` (the ``[keypoints]`` noise, the
    groups of :func:`detection_groups` swapped with their partners, nothing seen in the views
    and frames of ``noise.bad_frames``)."""
    groups, partners = detection_groups(skeleton)
    n_cams, n_frames, n_nodes = points_2d.shape[:3]
    width = max(len(g) for g in groups)
    # groups padded to one length (the padding repeats a group's last node and is dropped)
    pad = np.array([g + (g[-1],) * (width - len(g)) for g in groups])
    unseen = _bad_views(cfg, n_cams, n_frames)[..., None]
    unseen = np.broadcast_to(unseen, (n_cams, n_frames, len(groups)))
    rng = np.random.default_rng([seed, 606])
    det = detect(points_2d[:, :, pad], sizes, cfg.keypoints, rng, partners, unseen)
    points = np.zeros((n_cams, n_frames, n_nodes, 2))
    likelihood = np.zeros((n_cams, n_frames, n_nodes))
    kind = np.zeros((n_cams, n_frames, n_nodes), np.int8)
    swapped = np.zeros((n_cams, n_frames, n_nodes), bool)
    for k, g in enumerate(groups):
        for j, node in enumerate(g):
            points[:, :, node] = det.points[:, :, k, j]
            likelihood[:, :, node] = det.likelihood[:, :, k, j]
            kind[:, :, node] = det.kind[:, :, k, j]
            swapped[:, :, node] = det.swapped[:, :, k]
    return Detections(points, likelihood, kind, swapped)


@dataclass(frozen=True)
class RodentScene:
    """A rodent session's truth and detections, in memory (what the files hold).

    Attributes:
        rig: the true rig (scaled).
        skeleton: the rodent's skeleton.
        motion: the walk at scale 1 (``points`` scaled: :attr:`points`).
        points: ``(frames, N, 3)`` mm (scaled).
        points_2d: ``(cams, frames, N, 2)`` true projections; ``in_image`` ``(cams, frames, N)``.
        detections: what ``keypoints/<camera>.csv`` hold.
    """

    rig: object
    skeleton: Skeleton
    motion: RodentMotion
    points: np.ndarray
    points_2d: np.ndarray
    in_image: np.ndarray
    detections: Detections


def rodent_scene(frames: int, seed: int = 0, config=None, overrides=None) -> RodentScene:
    """The rodent session's truth and detections for these arguments (as the writer writes
    them); ``config``/``overrides`` as :func:`jaxpose.synth.config.load_config`, the rodent
    chosen whatever they say of ``animal.kind``."""
    over = dict(overrides or {})
    over["animal"] = {**over.get("animal", {}), "kind": "rodent"}
    cfg = load_config(config, over)
    return scene_of(cfg, frames, seed)


def scene_of(cfg: SynthConfig, frames: int, seed: int) -> RodentScene:
    """:func:`rodent_scene` of a resolved config."""
    skeleton = rodent_skeleton()
    rig = make_rig(cfg, seed)
    cameras = cameras_from_arrays(rig_arrays(rig), rig.sizes)
    motion = simulate_rodent(frames, seed, cfg)
    flat = motion.points.reshape(-1, 3)
    uv, inside = [], []
    for cam in cameras:
        w, h = cam.size
        p = cam.project(flat)
        ok = np.all((p >= 0) & (p <= np.array([w - 1, h - 1])), axis=-1) & (cam.depth(flat) > 0)
        uv.append(p.reshape(motion.points.shape[:-1] + (2,)))
        inside.append(ok.reshape(motion.points.shape[:-1]))
    uv, inside = np.stack(uv), np.stack(inside)
    sizes = np.array([c.size for c in cameras])
    det = node_detections(cfg, uv, sizes, skeleton, seed)
    s = cfg.scale
    return RodentScene(scale_rig(rig, s), skeleton, motion, motion.points * s, uv, inside, det)


def session_dict(cfg: SynthConfig, skeleton: Skeleton) -> dict[str, Any]:
    """The session.toml of a rodent session: the recording and the skeleton, nothing else."""
    cams = camera_names(cfg)
    return {
        "recording": {
            "fps": float(cfg.gait.fps),
            "cameras": list(cams),
            "root_cameras": list(cams[: cfg.rig.floor_cameras]),
        },
        "skeleton": {
            "nodes": list(skeleton.nodes),
            "edges": [list(e) for e in skeleton.edges],
            "rigid": {k: list(v) for k, v in skeleton.rigid.items()},
            "limbs": {k: list(v) for k, v in skeleton.limbs.items()},
            "symmetry": [list(p) for p in skeleton.symmetry],
        },
    }


def write_rodent_files(tmp: Path, cfg: SynthConfig, frames: int, seed: int) -> None:
    """Write a rodent session's files into ``tmp`` (the writer moves them into place)."""
    scene = scene_of(cfg, frames, seed)
    s = cfg.scale
    cams = camera_names(cfg)
    nodes = np.array(scene.skeleton.nodes)
    write_text(tmp / "session.toml", tomli_w.dumps(session_dict(cfg, scene.skeleton)))
    meta = {"generator": "jaxpose.synth", "animal": "rodent", "seed": seed, "frames": frames}
    write_rig(tmp / "truth" / "calibration.toml", scene.rig, meta | {"scale": s})
    write_rig(tmp / "calibration.toml", scene.rig, meta | {"scale": s, "source": "truth"})
    det = scene.detections
    for c, cam in enumerate(cams):
        text = dlc_csv_text(det.points[c], det.likelihood[c], list(scene.skeleton.nodes))
        write_text(tmp / "keypoints" / f"{cam}.csv", text)
    m = scene.motion
    save_npz(
        tmp / "truth" / "joints.npz",
        joints=scene.points,
        nodes=nodes,
        joints_2d=scene.points_2d,
        in_image=scene.in_image,
        contacts=m.contacts,
        phase=m.phase,
        limbs=np.array(LIMBS),
        body_position=m.body_position * s,
        body_rotation=m.body_rotation,
        cameras=np.array(cams),
    )
    save_npz(
        tmp / "truth" / "keypoints.npz",
        points=det.points,
        likelihood=det.likelihood,
        kind=det.kind,
        swapped=det.swapped,
        cameras=np.array(cams),
        nodes=nodes,
    )
    write_marker(tmp, cfg, seed, frames)


def planned_files(cfg: SynthConfig) -> list[str]:
    """The files a rodent session writes (to refuse a clash before writing)."""
    names = ["session.toml", "calibration.toml", "truth/calibration.toml", "truth/joints.npz"]
    return names + ["truth/keypoints.npz"] + [f"keypoints/{c}.csv" for c in camera_names(cfg)]
