"""``jaxpose check``: validate a session folder against the data-set layout, listing every problem.

Checks run independently and collect what they find rather than stopping at the first: the
session.toml, board images per camera (same instants across cameras), the videos (present,
readable first and last frames, equal frame counts, one image size per camera), init.toml,
calibration.toml (cameras and sizes), truth/ and keypoints/. Nothing is written.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from jaxpose.check.clicks import check_init
from jaxpose.check.keypoints import check_keypoints, check_sources
from jaxpose.check.media import check_board_images, check_board_spec, check_videos
from jaxpose.check.problems import Problem, Report
from jaxpose.check.rig import check_rig, check_rig_detections
from jaxpose.check.truth import check_truth
from jaxpose.errors import JaxposeError
from jaxpose.io.session import Session, load_session


def check_session(path: str | Path) -> list[Problem]:
    """Validate a session folder; returns every problem found (empty = usable).

    Problems of severity "warning" (no init.toml or calibration.toml yet) do not make the
    session unusable for the command that produces them; :func:`errors` filters the rest.
    """
    root = Path(path)
    report = Report()
    try:
        session = load_session(root)
    except JaxposeError as e:
        return [Problem.from_error(e, root / "session.toml")]
    for area, check in CHECKS:
        report.area = area
        check(session, report)
    return report.problems


# The checks, in order, each with the area its problems count against (a command heeds only
# the areas it reads: see `blocking`). A check is ``fn(session, report)``: it adds problems and
# may leave facts on the report (frame counts, image sizes, the usable rig) for later checks.
# A new check is a function here and one line below.
CHECKS: tuple[tuple[str, Callable[[Session, Report], None]], ...] = (
    ("videos", check_videos),
    ("videos", check_sources),
    ("board", check_board_spec),
    ("board", check_board_images),
    ("rig", check_rig),
    ("init", lambda session, report: check_init(session, report, report.rig)),
    ("truth", check_truth),
    ("keypoints", lambda session, report: check_keypoints(session, report, report.rig)),
    ("rig", check_rig_detections),
)
