"""``jaxpose check``: every problem of a session folder, per area, before any work.

One module per area (media, rig, clicks, truth, keypoints, skeleton), each a set of checks
``fn(session, report)`` registered in :data:`jaxpose.check.session.CHECKS`; the verdicts that
commands follow live in :mod:`jaxpose.check.problems`.
"""

from jaxpose.check.keypoints import keypoint_files, observation_sources
from jaxpose.check.problems import Problem, Report, blocking, errors
from jaxpose.check.session import CHECKS, check_session

__all__ = [
    "CHECKS",
    "Problem",
    "Report",
    "blocking",
    "check_session",
    "errors",
    "keypoint_files",
    "observation_sources",
]
