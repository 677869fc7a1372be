"""The checks of calibration.toml: cameras and sizes as the session states them, and the
calibration sanity check (lens, focal, centre, cameras at one pose; each camera's
reprojection of what the others triangulate)."""

from __future__ import annotations

from pathlib import Path

from jaxpose.check.problems import Report
from jaxpose.io.session import Session


def check_rig_file(path: Path, session: Session, report: Report, strict: bool = False):
    """The rig of ``path`` when it is usable with the session as it is, else None.

    ``strict`` (the session's own calibration.toml): its cameras must be session.toml's, in
    its order, as every command that reads the rig requires.
    """
    from jaxpose.io.rigfile import read_rig

    before = len(report.problems)
    result = report.guard(path, lambda: read_rig(path))
    if result is None:
        return None
    rig, _ = result
    names = list(rig.names)
    missing = [c for c in session.cameras if c not in names]
    extra = [c for c in names if c not in session.cameras]
    if missing:
        report.add(
            path,
            None,
            f"has no camera named {missing} (it has {names}).",
            "Re-run `jaxpose calibrate`, or rename the cameras to match session.toml.",
        )
    if extra:
        report.add(
            path,
            None,
            f"has camera(s) {extra} that session.toml does not list.",
            "Remove them or add them to [recording] cameras.",
            "error" if strict else "warning",
        )
    elif strict and not missing and tuple(names) != tuple(session.cameras):
        report.add(
            path,
            None,
            f"lists its cameras in the order {names} but session.toml [recording] cameras "
            f"in the order {list(session.cameras)}; the rig is read in session.toml's order "
            "(two names swapped?).",
            "Re-run `jaxpose calibrate`, or order (or rename) the [cam_N] tables of "
            "calibration.toml to follow session.toml.",
        )
    for name, size in zip(names, rig.sizes, strict=False):
        seen = report.video_sizes.get(name)
        if seen is not None and tuple(size) != seen:
            report.add(
                path,
                f"{name}.size",
                f"says {size[0]}x{size[1]} px but the camera's images are {seen[0]}x{seen[1]} px.",
                "Re-calibrate at the recording's resolution.",
            )
    return rig if len(report.problems) == before and not missing else None


def _check_calibration(session: Session, report: Report):
    path = session.calibration_toml
    if not path.is_file():
        report.add(
            path,
            None,
            "no calibration.toml yet.",
            "Run `jaxpose calibrate` (needed before annotate and track).",
            "warning",
        )
        return None
    return check_rig_file(path, session, report, strict=True)


def check_rig(session: Session, report: Report) -> None:
    from jaxpose.calib.sanity import rig_findings

    report.rig = _check_calibration(session, report)
    if report.rig is not None:  # a broken camera's rig is not built upon (clicks, keypoints)
        report.rig = _add_rig_findings(session, report, rig_findings(report.rig))


def check_rig_detections(session: Session, report: Report) -> None:
    """Each camera's reprojection of the points the others triangulate from the detections."""
    from jaxpose.check.rig_sanity import detection_findings

    if report.rig is not None:
        found = detection_findings(report.rig, report.keypoints, report.clicks)
        _add_rig_findings(session, report, found)


def _add_rig_findings(session: Session, report: Report, findings):
    """The calibration sanity findings as problems; the rig, or None where one is an error."""
    for f in findings:
        report.add(session.calibration_toml, f.camera, f.message, f.fix, f.severity)
    return None if any(f.severity == "error" for f in findings) else report.rig


# The checks, in order, each with the area its problems count against (a command heeds only
# the areas it reads: see `blocking`). A check is ``fn(session, report)``: it adds problems and
# may leave facts on the report (frame counts, image sizes, the usable rig) for later checks.
# A new check is a function here and one line below.
