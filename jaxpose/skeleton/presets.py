"""Skeleton presets: the synthetic spider (today's default), DeepFly3D's fly, DANNCE's rodent."""

from __future__ import annotations

from jaxpose.errors import JaxposeError
from jaxpose.skeleton.graph import ARTHROPOD_PRIORS, Skeleton, from_legs

SPIDER_LEGS = ("L1", "L2", "L3", "L4", "R1", "R2", "R3", "R4")


def spider(legs: tuple[str, ...] = SPIDER_LEGS, joints_per_leg: int = 5) -> Skeleton:
    """The synthetic spider: each leg ``joints_per_leg`` nodes ``L1_0`` (root, on the body) to
    ``L1_4`` (tip); the roots one rigid body; the arthropod priors on; L/R legs symmetric."""
    chains = {leg: tuple(f"{leg}_{j}" for j in range(joints_per_leg)) for leg in legs}
    s = from_legs(chains, priors=ARTHROPOD_PRIORS, source="preset spider")
    pairs = tuple(
        (f"{leg}_{j}", f"R{leg[1:]}_{j}")
        for leg in legs
        if leg.startswith("L") and f"R{leg[1:]}" in legs
        for j in range(joints_per_leg)
    )
    return Skeleton(s.nodes, s.edges, s.rigid, pairs, s.limbs, s.priors, s.source)


_FLY_LEG = ("BodyCoxa", "CoxaFemur", "FemurTibia", "TibiaTarsus", "TarsusTip")


def fly() -> Skeleton:
    """DeepFly3D's 38 points, in its order: per side (left 0-18, right 19-37) the front, middle
    and hind legs' five joints (body-coxa to tarsus tip), the antenna and three abdominal
    stripes. The six body-coxa joints are the thorax (rigid); the antennae are joined to each
    other, each stripe to the next and to its other side's. Arthropod priors on."""
    nodes: list[str] = []
    for side in ("L", "R"):
        for leg in ("F", "M", "H"):
            nodes += [f"{side}{leg}_{j}" for j in _FLY_LEG]
        nodes += [f"{side}_Antenna"] + [f"{side}_Stripe{i}" for i in (1, 2, 3)]
    limbs = {
        f"{side}{leg}": tuple(f"{side}{leg}_{j}" for j in _FLY_LEG)
        for side in ("L", "R")
        for leg in ("F", "M", "H")
    }
    edges = [(a, b) for path in limbs.values() for a, b in zip(path, path[1:], strict=False)]
    edges.append(("L_Antenna", "R_Antenna"))
    for side in ("L", "R"):
        edges += [(f"{side}_Stripe1", f"{side}_Stripe2"), (f"{side}_Stripe2", f"{side}_Stripe3")]
    edges += [(f"L_Stripe{i}", f"R_Stripe{i}") for i in (1, 2, 3)]
    symmetry = tuple((a, "R" + a[1:]) for a in nodes if a.startswith("L"))
    rigid = {"thorax": tuple(path[0] for path in limbs.values())}
    return Skeleton(
        tuple(nodes), tuple(edges), rigid, symmetry, limbs, ARTHROPOD_PRIORS, "preset fly"
    )


RODENT_NODES = (
    "EarL", "EarR", "Snout", "SpineF", "SpineM", "Tail(base)", "Tail(mid)", "Tail(end)",
    "ForepawL", "WristL", "ElbowL", "ShoulderL", "ForepawR", "WristR", "ElbowR", "ShoulderR",
    "HindpawL", "AnkleL", "KneeL", "HindpawR", "AnkleR", "KneeR",
)  # fmt: skip
"""DANNCE's 22-point mouse (``mouse22_skeleton.mat``), in its order."""

RODENT_EDGES_1BASED = (
    (1, 2), (2, 3), (1, 3), (1, 4), (2, 4), (3, 4), (4, 5), (5, 6), (6, 7), (7, 8),
    (9, 10), (10, 11), (11, 12), (12, 4), (13, 14), (14, 15), (15, 16), (16, 4),
    (17, 18), (18, 19), (19, 5), (20, 21), (21, 22), (22, 5),
)  # fmt: skip
"""Its 24 edges, 1-based as in the file's ``joints_idx``."""


def rodent() -> Skeleton:
    """DANNCE's 22-point mouse: the head (ears, snout) rigid, the spine from it, four limbs of
    3-4 nodes hanging from the two spine nodes, the tail; no arthropod priors."""
    n = RODENT_NODES
    edges = tuple((n[a - 1], n[b - 1]) for a, b in RODENT_EDGES_1BASED)
    limbs = {
        "forelimb_L": ("SpineF", "ShoulderL", "ElbowL", "WristL", "ForepawL"),
        "forelimb_R": ("SpineF", "ShoulderR", "ElbowR", "WristR", "ForepawR"),
        "hindlimb_L": ("SpineM", "KneeL", "AnkleL", "HindpawL"),
        "hindlimb_R": ("SpineM", "KneeR", "AnkleR", "HindpawR"),
    }
    symmetry = tuple((a, a[:-1] + "R") for a in n if a.endswith("L") and a[:-1] + "R" in n)
    rigid = {"head": ("EarL", "EarR", "Snout")}
    return Skeleton(n, edges, rigid, symmetry, limbs, (), "preset rodent")


PRESETS = {"spider": spider, "fly": fly, "rodent": rodent}


def preset(name: str) -> Skeleton:
    """A preset by name (``spider``, ``fly``, ``rodent``)."""
    try:
        return PRESETS[name]()
    except KeyError:
        raise JaxposeError(
            f"unknown skeleton preset {name!r}.",
            key="skeleton.preset",
            fix=f"Use one of: {', '.join(PRESETS)}.",
        ) from None
