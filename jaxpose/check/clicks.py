"""The checks of init.toml: the first frame's clicks, their geometry across views and their
consistency with the rig."""

from __future__ import annotations

import numpy as np

from jaxpose.check.keypoints import observation_sources
from jaxpose.check.problems import Report
from jaxpose.io.session import Session


def check_init(session: Session, report: Report, rig) -> None:
    from jaxpose.check.skeleton import has_skeleton
    from jaxpose.io.init_file import read_init

    path = session.init_toml
    if not path.is_file() and has_skeleton(session):
        return  # a skeleton's nodes are fitted from the detections alone: nothing to click
    if not path.is_file() and observation_sources(session) == ["keypoints"]:
        report.add(
            path,
            None,
            "no init.toml: the animal (link lengths, rest pose) is measured on the keypoints "
            "of every frame.",
            "Nothing to do; click the first frame (`jaxpose annotate`) to give it by hand.",
            "advice",
        )
        return
    if not path.is_file():
        report.add(
            path,
            None,
            "no init.toml yet (the first frame's joints, clicked by hand).",
            "Run `jaxpose annotate` (needed before track).",
            "warning",
        )
        return
    clicks = report.guard(path, lambda: read_init(path, session))
    if clicks is None:
        return
    report.clicks = clicks
    counts = set(report.frame_counts.values())
    if counts and clicks.frame >= min(counts):
        report.add(
            path,
            "frame",
            f"frame {clicks.frame} is past the videos' {min(counts)} frames.",
            "Set frame to the annotated frame's index.",
        )
    for c, cam in enumerate(session.cameras):
        size = report.video_sizes.get(cam)
        if size is None:
            continue
        pts = np.concatenate([clicks.joints_2d[c].reshape(-1, 2), clicks.reference_2d[c]])
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        outside = (
            (pts[:, 0] < -0.5)
            | (pts[:, 1] < -0.5)
            | (pts[:, 0] > size[0] - 0.5)
            | (pts[:, 1] > size[1] - 0.5)
        )
        if np.any(outside):
            report.add(
                path,
                cam,
                f"{int(outside.sum())} clicked point(s) lie outside the {size[0]}x{size[1]} "
                "px image.",
                "Re-click them (`jaxpose annotate`).",
            )
    if rig is not None:
        _check_click_geometry(session, clicks, rig, report)
        _check_click_consistency(session, clicks, rig, report)


# a clicked joint this many times less certain along its rays than across them (two views
# whose rays meet at ~17 deg: 3.4x) gets an advice
SPREAD_WARN_RATIO = 3.0


_SPREAD = {}


def _spread(fn):
    """``fn`` vmapped over points and jitted once per process (the checks reuse it)."""
    if "fn" not in _SPREAD:
        import jax

        _SPREAD["fn"] = jax.jit(jax.vmap(fn, in_axes=(None, 0, 1)))
    return _SPREAD["fn"]


def _check_click_geometry(session: Session, clicks, rig, report: Report) -> None:
    """Advise on clicked joints whose views meet too narrowly to place them in depth."""
    from jaxpose.geometry.numpy_twin import RigArrays
    from jaxpose.geometry.triangulate import triangulation_spread

    if tuple(rig.names) != tuple(session.cameras):
        return  # the clicks follow session.toml's camera order
    pts2d = np.asarray(clicks.joints_2d, float)
    # the numpy twin: the core's triangulate traced under vmap took 3 s of every check
    points = RigArrays.from_rig(rig).triangulate(pts2d.reshape(pts2d.shape[0], -1, 2))
    seen = np.all(np.isfinite(pts2d), axis=-1).astype(float)  # (cams, legs, joints)
    worst, best = _spread(triangulation_spread)(
        rig, points.reshape(-1, 3), seen.reshape(seen.shape[0], -1)
    )
    spread = np.asarray(worst).reshape(seen.shape[1:])
    ratio = spread / np.asarray(best).reshape(seen.shape[1:])
    legs = session.animal.legs
    flagged = np.argwhere(np.isfinite(ratio) & (ratio > SPREAD_WARN_RATIO))
    for leg, j in flagged:
        views = [cam for c, cam in enumerate(session.cameras) if seen[c, leg, j] > 0]
        report.add(
            session.init_toml,
            f"{session.cameras[0] if not views else views[0]}.{legs[leg]}",
            f"leg {legs[leg]} joint {j} is clicked in {', '.join(views)} only, whose rays meet "
            f"narrowly: each px of click error moves it up to {spread[leg, j]:.2f} mm along "
            f"them ({ratio[leg, j]:.1f}x more than across).",
            "Click it in a view at a wide angle to these as well (a careful guess where it is "
            "hidden still narrows its depth).",
            "advice",
        )


def _check_click_consistency(session: Session, clicks, rig, report: Report) -> None:
    """Every clicked joint against where the other views put it: swapped legs, a wrong leg
    (errors: the run would start from them), a joint far off (advice)."""
    from jaxpose.check.click_consistency import click_findings
    from jaxpose.geometry.numpy_twin import RigGeometry

    if tuple(rig.names) != tuple(session.cameras):
        return  # the clicks follow session.toml's camera order
    legs = tuple(session.animal.legs)
    path = session.init_toml
    for f in click_findings(RigGeometry(rig), clicks.joints_2d, session.cameras, legs):
        if f.kind == "swapped":
            report.add(
                path,
                f"{f.camera}.{f.leg}",
                f"{f.camera}: {f.leg} and {f.other} look swapped: their clicks lie "
                f"{f.offset_px:.0f} px (median) from where the other views put them, "
                f"{f.swapped_px:.1f} px once exchanged.",
                f"Exchange the {f.leg} and {f.other} entries under [{f.camera}] in init.toml, "
                f"or re-click them in {f.camera} (`jaxpose annotate`).",
            )
        elif f.kind == "leg":
            report.add(
                path,
                f"{f.camera}.{f.leg}",
                f"{f.camera}: leg {f.leg} looks wrongly clicked: its clicks lie "
                f"{f.offset_px:.0f} px (median) from where the other views put them (worst: "
                f"joint {f.joint}), and no other leg's clicks fit there.",
                f"Re-click leg {f.leg} in {f.camera} (`jaxpose annotate`); is it another leg?",
            )
        elif f.kind == "pair":
            first, second = f.camera.split("+")
            report.add(
                path,
                f"{first}.{f.leg}",
                f"leg {f.leg} joint {f.joint} is clicked in {first} and {second} only, and the "
                f"two clicks' rays miss each other ({f.offset_px:.0f} px off in one view): one "
                "of them is off.",
                f"Check that joint in {first} and {second}, or click it in a third view "
                "(`jaxpose annotate`).",
                "advice",
            )
        else:
            report.add(
                path,
                f"{f.camera}.{f.leg}",
                f"{f.camera}: leg {f.leg} joint {f.joint} is clicked {f.offset_px:.0f} px from "
                "where the other views put it.",
                f"Check that click in {f.camera} (`jaxpose annotate`); a guess where the joint "
                "is hidden may stay.",
                "advice",
            )
