"""The checks of keypoints/: which cameras have pose files, and what `track` reads from them."""

from __future__ import annotations

from pathlib import Path

from jaxpose.check.problems import Report
from jaxpose.check.skeleton import check_skeleton, has_skeleton
from jaxpose.io.session import Session


def keypoint_files(session: Session) -> dict[str, Path]:
    """Camera → its keypoints file, for the cameras that have one."""
    from jaxpose.io.keypoints import keypoint_file

    found = {cam: keypoint_file(session, cam) for cam in session.cameras}
    return {cam: p for cam, p in found.items() if p is not None}


def observation_sources(session: Session) -> list[str]:
    """What the fit can observe: ``"videos"`` (the image front end), ``"keypoints"``."""
    sources = []
    if (session.root / "videos").is_dir():
        sources.append("videos")
    if keypoint_files(session) and (session.keypoints is not None or has_skeleton(session)):
        sources.append("keypoints")
    return sources


def check_sources(session: Session, report: Report) -> None:
    """What `track` would crash on: the image front end without reference marks."""
    if "videos" in observation_sources(session) and session.animal.reference_points < 1:
        report.add(
            session.toml_path,
            "animal.reference_points",
            "is 0, but the image front end carries the roots with the body's reference marks "
            "(at least one).",
            "Set reference_points >= 1 and click the marks (`jaxpose annotate`), or track "
            "from the keypoints alone: move videos/ out of the session.",
        )


def check_keypoints(session: Session, report: Report, rig=None) -> None:
    """The DeepLabCut/SLEAP files, read exactly as `track` reads them (one validation)."""
    folder = session.root / "keypoints"
    if session.keypoints is None:
        if check_skeleton(session, report):
            return
        if folder.is_dir() and any(folder.iterdir()):
            report.add(
                session.toml_path,
                "keypoints",
                "keypoints/ holds files but session.toml has no [keypoints] table, so no term "
                "uses them.",
                "Add [keypoints] naming each leg's body parts root to tip, e.g. "
                'L1 = ["L1_coxa", "L1_femur", ...] (or remove keypoints/).',
                "warning",
            )
        return
    from jaxpose.io.keypoints import read_keypoints

    if not keypoint_files(session):
        report.add(
            folder,
            None,
            "session.toml has [keypoints] but no camera has a keypoints file.",
            "Add keypoints/<camera>.csv (DeepLabCut) or remove [keypoints].",
        )
        return
    frames = max(report.frame_counts.values(), default=None)
    sizes = None if rig is None else tuple(tuple(int(v) for v in s) for s in rig.sizes)
    kp = report.guard(folder, lambda: read_keypoints(session, frames, sizes))
    report.keypoints = kp
    for note in getattr(kp, "warnings", ()):
        report.add(folder, None, note, None, "warning")
