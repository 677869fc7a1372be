"""One look for every figure: a colour and a readable name per method, joint names, frames.

Every figure of ``jaxpose plot`` (and any script drawing a run's methods) takes its colours and
names from here, so a method has the same colour and words in all of them. Colours are the
Okabe-Ito set (distinguishable with the common colour-vision deficiencies).
"""

from __future__ import annotations

from jaxpose.report.gait import segment_names

# method key (poses.npz joints_<key>, report.json evaluation) -> (readable name, colour)
METHODS: dict[str, tuple[str, str]] = {
    "joint": ("joint fit", "#0072B2"),
    "paper_only": ("seed method", "#E69F00"),
    "fabrik_only": ("FABRIK only", "#D55E00"),
    "paper": ("seed step of the joint fit", "#56B4E9"),
    "fabrik": ("FABRIK step of the joint fit", "#CC79A7"),
    "keypoints": ("2D keypoints", "#009E73"),
}
# colours for methods not listed above, in order of first use
_SPARE = ("#009E73", "#F0E442", "#000000", "#999999", "#8C564B", "#17BECF")
# x, y, z of a trajectory
AXIS_COLOURS = ("#D55E00", "#009E73", "#0072B2")
# the matching BGR colour per leg for the overlays (left legs warm, right legs cool)
LEG_COLOURS_BGR = (
    (40, 40, 230),
    (40, 140, 250),
    (40, 220, 250),
    (120, 230, 120),
    (250, 160, 40),
    (250, 80, 160),
    (200, 60, 250),
    (230, 230, 230),
)

_extra: dict[str, str] = {}


def method_name(method: str) -> str:
    """The readable name of a method key ("joint" -> "joint fit")."""
    key = method.removeprefix("joints_")
    if key in METHODS:
        return METHODS[key][0]
    return key.replace("_", " ") if key and key != "joints" else "result"


def method_colour(method: str) -> str:
    """The one colour of a method in every figure (unknown methods get a spare colour)."""
    key = method.removeprefix("joints_")
    if key in METHODS:
        return METHODS[key][1]
    if key not in _extra:
        _extra[key] = _SPARE[len(_extra) % len(_SPARE)]
    return _extra[key]


def method_order(methods) -> list[str]:
    """Methods in the figures' order: the listed ones first (as in :data:`METHODS`)."""
    known = [m for m in METHODS if m in methods]
    return known + [m for m in methods if m not in METHODS]


def joint_names(n_joints: int) -> list[str]:
    """Names of a leg's joints root to tip: "root", then by the segments they join, "tip"."""
    seg = segment_names(n_joints)
    middle = [f"{a}-{b}" for a, b in zip(seg[:-1], seg[1:], strict=True)]
    return ["root", *middle, "tip"]


def frame_name(aligned_to_truth: bool) -> str:
    """Which world frame a figure's coordinates are in."""
    if aligned_to_truth:
        return "world frame of truth/calibration.toml (run aligned by a similarity)"
    return "world frame of calibration.toml"
