"""The figures of a skeleton run (any animal's named nodes), for `jaxpose plot`.

Each node's x, y, z over time (``trajectories``), the angle at each node with two or more
edges, named by its neighbours (``joint_angles``), and gait figures (``tip_heights``,
``gait``) only for the chains the skeleton marks as limbs, the tip being each limb's last
node; limbs of unequal node counts are measured group by group (each group its own ground
plane). ``gait.json`` holds each limb's step figures, as for a run of legs.
"""

from __future__ import annotations

import warnings

import numpy as np

from jaxpose.record.poses import Poses
from jaxpose.report.gait import GaitThresholds, gait_json, gait_summary
from jaxpose.report.style import AXIS_COLOURS
from jaxpose.skeleton import Skeleton
from jaxpose.skeleton.angles import angle_name, angle_triples, node_angles


def limb_gait(
    points: np.ndarray, skeleton: Skeleton, fps: float, thresholds: GaitThresholds
) -> dict | None:
    """:func:`gait_summary` of the skeleton's limbs over ``points`` ``(frames, N, 3)``, one
    call per group of limbs of one node count, joined; None without limbs (or too few
    frames). Keys as :func:`gait_summary`'s, ``contacts`` and ``tip_height`` ``(frames,
    limbs)`` in ``limbs``' order."""
    if not skeleton.limbs or len(points) < 3:
        return None
    idx = {n: i for i, n in enumerate(skeleton.nodes)}
    groups: dict[int, list[str]] = {}
    for name, path in skeleton.limbs.items():
        if len(path) >= 2:
            groups.setdefault(len(path), []).append(name)
    contacts, heights, per_limb, plane = [], [], {}, None
    order: list[str] = []
    for _, names in sorted(groups.items()):
        joints = np.stack(
            [points[:, [idx[n] for n in skeleton.limbs[name]]] for name in names], axis=1
        )
        try:
            g = gait_summary(joints, fps, tuple(names), thresholds)
        except ValueError:
            continue
        contacts.append(g["contacts"])
        heights.append(g["tip_height"])
        per_limb.update(g["legs"])
        plane = plane or g["plane"]
        order += names
    if not order:
        return None
    return {
        "contacts": np.concatenate(contacts, axis=1),
        "tip_height": np.concatenate(heights, axis=1),
        "legs": per_limb,
        "plane": plane,
        "limbs": tuple(order),
    }


def edge_chains(poses: Poses) -> np.ndarray:
    """A skeleton run's points as ``(frames, edges, 2, 3)``: each edge a chain of its two
    nodes, as the overlays draw chains."""
    idx = {n: i for i, n in enumerate(poses.skeleton.nodes)}
    pairs = np.array([(idx[a], idx[b]) for a, b in poses.skeleton.edges], int).reshape(-1, 2)
    return poses.points[:, pairs]


def overlay_chains(poses: Poses, ellipses: bool):
    """What the overlays draw: a run of legs' joints, its covariances where ``ellipses``
    and the session's leg key; a skeleton run's edges (:func:`edge_chains`), no key."""
    if poses.skeleton is None:
        return poses.joints, None, poses.cov if ellipses else None
    return edge_chains(poses), (), None


def draw_skeleton_figures(poses: Poses, fps: float, thresholds: GaitThresholds):
    """The figures of a skeleton run and its gait.json (a :class:`~jaxpose.report.plots.
    Figures`)."""
    from jaxpose.report.plots import Figures, _grid, _legend_below, _plot_gait, _plot_tip_heights

    skeleton = poses.skeleton
    points = poses.points
    tracked = np.flatnonzero(np.any(np.isfinite(points), axis=(1, 2)))
    t = np.arange(len(points)) / fps
    figures = {"trajectories": _trajectories(points, skeleton, t, _grid, _legend_below)}
    segment = slice(tracked[0], tracked[-1] + 1)
    gait = limb_gait(points[segment], skeleton, fps, thresholds)
    if gait is not None:
        limbs = gait["limbs"]
        figures["tip_heights"] = _plot_tip_heights(gait, t[segment], limbs)
        figures["gait"] = _plot_gait(gait["contacts"], None, t, tracked, limbs)
    if angle_triples(skeleton):
        figures["joint_angles"] = _angles(points, skeleton, t)
    return Figures(figures, gait_json(gait) if gait is not None else {"legs": {}})


def _trajectories(points, skeleton: Skeleton, t, grid, legend):
    fig, axes = grid(len(skeleton.nodes))
    for i, node in enumerate(skeleton.nodes):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            centre = np.nanmean(points[:, i], axis=0)
        for d, name in enumerate("xyz"):
            axes[i].plot(t, points[:, i, d] - centre[d], lw=1, color=AXIS_COLOURS[d], label=name)
        axes[i].set_title(node)
        axes[i].set_xlabel("time (s)")
        axes[i].set_ylabel("about its mean (mm)")
    fig.suptitle("node positions (world frame of calibration.toml)", fontsize=10)
    legend(fig, *axes[0].get_legend_handles_labels())
    return fig


def _angles(points, skeleton: Skeleton, t):
    from jaxpose.report.plots import _figure

    triples = angle_triples(skeleton)
    angles = node_angles(points, skeleton, triples)
    fig, ax = _figure(figsize=(10, 4.2))
    for k, triple in enumerate(triples):
        ax.plot(t, angles[:, k], lw=1, label=angle_name(triple))
    ax.set_xlabel("time (s)")
    ax.set_ylabel("angle (deg)")
    ax.set_title("the angle at each node between two of its edges (a-node-b; 180 = straight)")
    fig.legend(loc="outside right upper", fontsize=7, frameon=False)
    return fig
