"""``init.toml``: the first frame's joints and reference marks, clicked in each view."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tomli_w

from jaxpose.config import read_toml, unknown_key_error
from jaxpose.errors import JaxposeError
from jaxpose.io.atomic import write_text
from jaxpose.io.session import Session


@dataclass(frozen=True)
class InitClicks:
    """Hand-clicked 2D points of one frame.

    Attributes:
        frame: the frame index the clicks belong to.
        joints_2d: ``(cams, legs, joints_per_leg, 2)`` px, NaN where not visible.
        reference_2d: ``(cams, reference_points, 2)`` px, NaN where not visible.
    """

    frame: int
    joints_2d: np.ndarray
    reference_2d: np.ndarray


def _points(value, n: int, file: Path, key: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise JaxposeError(
            f"must be a list of [x, y] points, got {value!r}.", file=file, key=key
        ) from None
    if n == 0 and arr.size == 0:
        arr = arr.reshape(0, 2)  # `reference = []` of a session without reference marks
    if arr.shape != (n, 2):
        raise JaxposeError(
            f"must hold {n} points [x, y] (nan for unseen), got shape {list(arr.shape)}.",
            file=file,
            key=key,
        )
    if np.any(np.isinf(arr)) or np.any(np.isnan(arr[:, 0]) != np.isnan(arr[:, 1])):
        raise JaxposeError(
            "each point must be two finite numbers or [nan, nan].", file=file, key=key
        )
    return arr


def parse_init(data: dict, session: Session, file: Path) -> InitClicks:
    """Validate the tables of an init.toml against the session's cameras and animal."""
    legs, n_joints = session.animal.legs, session.animal.joints_per_leg
    n_ref = session.animal.reference_points
    cams = session.cameras
    joints = np.full((len(cams), len(legs), n_joints, 2), np.nan)
    reference = np.full((len(cams), n_ref, 2), np.nan)
    frame = data.get("frame", 0)
    if not isinstance(frame, int) or isinstance(frame, bool) or frame < 0:
        raise JaxposeError(f"must be a frame index >= 0, got {frame!r}.", file=file, key="frame")
    for key, table in data.items():
        if key == "frame":
            continue
        if key not in cams:
            raise unknown_key_error(key, list(cams) + ["frame"], file, "")
        if not isinstance(table, dict):
            raise JaxposeError("must be a table of legs.", file=file, key=key)
        c = cams.index(key)
        for leg, value in table.items():
            where = f"{key}.{leg}"
            if leg == "reference":
                reference[c] = _points(value, n_ref, file, where)
            elif leg in legs:
                joints[c, legs.index(leg)] = _points(value, n_joints, file, where)
            else:
                raise unknown_key_error(leg, list(legs) + ["reference"], file, key)
    seen = np.all(np.isfinite(joints), axis=-1)
    for li, leg in enumerate(legs):
        for j in range(n_joints):
            views = [cams[c] for c in range(len(cams)) if seen[c, li, j]]
            if len(views) < 2:
                raise JaxposeError(
                    f"leg {leg} joint {j} is clicked in {len(views)} view(s) "
                    f"({', '.join(views) or 'none'}); at least two are needed to triangulate it.",
                    file=file,
                    key=leg,
                    fix="Click it in another view (`jaxpose annotate`).",
                )
    ref_seen = np.all(np.isfinite(reference), axis=-1)
    for r in range(n_ref):
        views = [cams[c] for c in range(len(cams)) if ref_seen[c, r]]
        if len(views) < 2:
            raise JaxposeError(
                f"reference point {r} is clicked in {len(views)} view(s) "
                f"({', '.join(views) or 'none'}); at least two are needed.",
                file=file,
                key="reference",
                fix="Click it in another view (`jaxpose annotate`).",
            )
    return InitClicks(frame, joints, reference)


def read_init(path: str | Path, session: Session) -> InitClicks:
    """Read and validate an init.toml."""
    path = Path(path)
    return parse_init(read_toml(path), session, path)


def init_to_dict(clicks: InitClicks, session: Session) -> dict:
    """TOML tables of the clicks (NaN written as nan)."""
    out: dict = {"frame": int(clicks.frame)}
    for c, cam in enumerate(session.cameras):
        table = {"reference": clicks.reference_2d[c].tolist()}
        for li, leg in enumerate(session.animal.legs):
            table[leg] = clicks.joints_2d[c, li].tolist()
        out[cam] = table
    return out


def write_init(path: str | Path, clicks: InitClicks, session: Session) -> Path:
    """Write an init.toml atomically."""
    return write_text(path, tomli_w.dumps(init_to_dict(clicks, session)))
