"""Are the first frame's clicks one animal? Each view's clicks against where the others put them.

Every clicked joint of a view is compared with the projection, into that view, of the point
that the *other* views' clicks of it triangulate to (leave one view out). A view whose clicks
of a whole leg lie far from there, while the other views agree among themselves, has that leg
wrong; two such legs that each lie where the other views put the other are swapped. NumPy
only (a few dozen points: nothing to compile), on the rig in session.toml's camera order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jaxpose.geometry.numpy_twin import RigGeometry

# A careful click is within 1-3 px of the joint and a calibrated rig reprojects within 1 px, so
# an honest click lies a few px from where the other views put it (1.5 px median, 4.4 px at
# most on the default session); a leg clicked as another lies tens of px away.
FLAG_PX = 10.0
# ... or, for noisier clicks, this many times their own scale: the median over the joints of
# how well the most consistent set of all views but one agree (a mistake in one view is left
# out of that set). On the default session with 0-5 px of click noise the worst honest leg
# (median over its joints) lies 2.4-3.7 scales away, the worst single joint 3.7-7.8.
LEG_RATIO = 6.0
JOINT_RATIO = 10.0
# ... and the other views must agree this much better among themselves than with the one view
# (otherwise the mistake may be theirs, or the joint is placed too loosely to tell)
AGREEMENT_RATIO = 3.0


@dataclass(frozen=True)
class ClickFinding:
    """One view's clicks that disagree with the other views.

    Attributes:
        kind: "swapped" (legs ``leg`` and ``other`` exchanged in ``camera``), "leg" (the
            whole leg lies elsewhere), "joint" (one joint lies elsewhere) or "pair" (a joint
            clicked in two views only, ``camera`` = "camA+camB", whose rays miss each other).
        camera: the view that disagrees.
        leg: the leg concerned.
        other: for "swapped", the other leg.
        joint: for "joint", the joint index (root = 0); for a leg, its worst joint.
        offset_px: median (leg) or single (joint) distance from where the other views put it.
        swapped_px: for "swapped", the distance after exchanging the two legs' clicks.
    """

    kind: str
    camera: str
    leg: str
    other: str | None = None
    joint: int | None = None
    offset_px: float = float("nan")
    swapped_px: float = float("nan")


def _leave_one_out(geometry: RigGeometry, pixels: np.ndarray):
    """For each view c: where the other views put every point, in every view.

    Returns (cams, cams, n, 2): ``out[c, v]`` = projection into view v of the point
    triangulated without view c (NaN where fewer than two other views see it).
    """
    n_cams = pixels.shape[0]
    out = np.full((n_cams, *pixels.shape), np.nan)
    for c in range(n_cams):
        others = pixels.copy()
        others[c] = np.nan
        out[c] = geometry.project(geometry.triangulate(others))
    return out


def _nanmedian(values: np.ndarray, axis: int) -> np.ndarray:
    finite = np.isfinite(values)
    filled = np.where(finite, values, np.inf)
    sorted_ = np.sort(filled, axis=axis)
    count = finite.sum(axis=axis)
    lo = np.take_along_axis(sorted_, np.expand_dims(np.maximum((count - 1) // 2, 0), axis), axis)
    hi = np.take_along_axis(sorted_, np.expand_dims(np.maximum(count // 2, 0), axis), axis)
    median = 0.5 * (np.squeeze(lo, axis) + np.squeeze(hi, axis))
    return np.where(count > 0, median, np.nan)


def _distances(geometry: RigGeometry, clicked: np.ndarray):
    """own (c, legs, joints): view c's click from where the other views put it; rest: the
    other views' worst distance to that same point; cross (c, a, b): the median distance of
    view c's clicks of leg b from where the other views put leg a."""
    n_cams, n_legs, n_joints, _ = clicked.shape
    pixels = clicked.reshape(n_cams, n_legs * n_joints, 2)
    placed = _leave_one_out(geometry, pixels)  # (c, v, n, 2)
    with np.errstate(invalid="ignore"):
        dist = np.linalg.norm(placed - pixels[None], axis=-1)  # (c, v, n)
    views = np.arange(n_cams)
    own = dist[views, views].reshape(n_cams, n_legs, n_joints)
    eye = np.eye(n_cams, dtype=bool)[:, :, None]
    rest = np.where(eye | ~np.isfinite(dist), -np.inf, dist).max(axis=1)
    rest = np.where(np.isfinite(rest), rest, np.nan).reshape(n_cams, n_legs, n_joints)
    mine = placed[views, views].reshape(n_cams, n_legs, n_joints, 2)
    with np.errstate(invalid="ignore"):
        cross = np.linalg.norm(mine[:, :, None] - clicked[:, None, :], axis=-1)  # (c, a, b, j)
    return own, rest, _nanmedian(cross, axis=3)


def click_findings(
    geometry: RigGeometry,
    joints_2d: np.ndarray,
    cameras: tuple[str, ...],
    legs: tuple[str, ...],
    flag_px: float = FLAG_PX,
) -> list[ClickFinding]:
    """Views whose clicks disagree with the other views: swapped legs, a wrong leg, a joint.

    Legs first (swapped pairs, then whole legs elsewhere); then, with those legs set right
    (swapped back, a wrong leg left out), single joints, so that one mistake is told once.

    Args:
        geometry: the rig (cameras in the clicks' order).
        joints_2d: ``(cams, legs, joints, 2)`` clicked pixels, NaN where not clicked.
        cameras, legs: their names.
        flag_px: the least distance (px) from where the other views put a click that is
            reported (more where the clicks are noisier: see LEG_RATIO, JOINT_RATIO).
    """
    clicked = np.array(joints_2d, float)
    n_cams, n_legs = clicked.shape[:2]
    findings: list[ClickFinding] = []
    done: set[tuple[int, int]] = set()
    leg_px = joint_px = None
    # one mistake at a time, the worst first: it also pulls the other views' points astray,
    # so it is set right (swapped back, or left out) before the next is looked for
    for _ in range(n_cams * n_legs):
        own, rest, cross = _distances(geometry, clicked)
        if leg_px is None:
            best = np.where(np.isfinite(rest), rest, np.inf).min(axis=0)
            scale = float(np.median(best[np.isfinite(best)])) if np.isfinite(best).any() else 0.0
            leg_px, joint_px = max(flag_px, LEG_RATIO * scale), max(flag_px, JOINT_RATIO * scale)
        own_leg, rest_leg = _nanmedian(own, axis=2), _nanmedian(rest, axis=2)  # (c, legs)
        with np.errstate(invalid="ignore"):
            bad = (own_leg > leg_px) & (own_leg > AGREEMENT_RATIO * rest_leg)
        for key in done:
            bad[key] = False
        if not bad.any():
            break
        c, a = np.unravel_index(np.argmax(np.where(bad, own_leg, -1.0)), bad.shape)
        swaps = [
            (max(cross[c, a, b], cross[c, b, a]), b)
            for b in range(n_legs)
            if b != a and (c, b) not in done
        ]
        swaps = [(cost, b) for cost, b in swaps if np.isfinite(cost) and cost <= leg_px]
        if swaps:
            cost, b = min(swaps)
            done |= {(c, a), (c, b)}
            clicked[c, [a, b]] = clicked[c, [b, a]]
            first, second = sorted((a, b))
            finding = ClickFinding(
                "swapped",
                cameras[c],
                legs[first],
                legs[second],
                offset_px=float(own_leg[c, a]),
                swapped_px=float(cost),
            )
        else:
            done.add((c, a))
            worst = int(np.nanargmax(np.where(np.isfinite(own[c, a]), own[c, a], -1.0)))
            clicked[c, a] = np.nan
            finding = ClickFinding(
                "leg", cameras[c], legs[a], joint=worst, offset_px=float(own_leg[c, a])
            )
        findings.append(finding)
    else:
        own, rest, _ = _distances(geometry, clicked)
    # a single joint only where three other views place it: two always agree with each other,
    # and a point from two narrow views lands far off in a third on honest clicks alone
    placed_by = np.all(np.isfinite(clicked), axis=-1).sum(axis=0) - 1  # (legs, joints)
    with np.errstate(invalid="ignore"):
        bad_joint = (own > joint_px) & (own > AGREEMENT_RATIO * rest) & (placed_by >= 3)
    for c, a, j in np.argwhere(bad_joint):
        findings.append(
            ClickFinding("joint", cameras[c], legs[a], joint=int(j), offset_px=float(own[c, a, j]))
        )
    findings.extend(_two_view_findings(geometry, clicked, cameras, legs, joint_px))
    return findings


def _two_view_findings(geometry, clicked, cameras, legs, limit_px) -> list[ClickFinding]:
    """Joints clicked in two views only: no third to tell which is wrong, but their rays must
    meet; ``camera`` names both views ("cam0+cam1")."""
    n_cams, n_legs, n_joints, _ = clicked.shape
    pixels = clicked.reshape(n_cams, -1, 2)
    seen = np.all(np.isfinite(pixels), axis=-1)
    two = np.flatnonzero(seen.sum(axis=0) == 2)
    if two.size == 0:
        return []
    placed = geometry.project(geometry.triangulate(pixels[:, two]))
    with np.errstate(invalid="ignore"):
        miss = np.nanmax(np.linalg.norm(placed - pixels[:, two], axis=-1), axis=0)
    out = []
    for k, n in enumerate(two):
        if np.isfinite(miss[k]) and miss[k] > limit_px:
            a, j = divmod(int(n), n_joints)
            views = "+".join(cameras[c] for c in np.flatnonzero(seen[:, n]))
            out.append(ClickFinding("pair", views, legs[a], joint=j, offset_px=float(miss[k])))
    return out


__all__ = ["FLAG_PX", "ClickFinding", "click_findings"]
