"""The animal's skeleton as data (pure): nodes, edges, rigid groups, symmetry, limbs, presets."""

from jaxpose.skeleton.graph import ARTHROPOD_PRIORS, Chain, Layout, Skeleton, from_legs, layout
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
    "spider",
]
