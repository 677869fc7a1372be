"""The animal's skeleton as data (pure): nodes, edges, rigid groups, symmetry, limbs, presets."""

from jaxpose.skeleton.graph import (
    ARTHROPOD_PRIORS,
    Chain,
    Layout,
    Skeleton,
    from_legs,
    layout,
    skeleton_from_dict,
)
from jaxpose.skeleton.presets import PRESETS, fly, preset, rodent, spider

__all__ = [
    "ARTHROPOD_PRIORS",
    "PRESETS",
    "Chain",
    "Layout",
    "Skeleton",
    "fly",
    "from_legs",
    "layout",
    "preset",
    "rodent",
    "skeleton_from_dict",
    "spider",
]
