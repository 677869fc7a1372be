"""The animal's skeleton as data: named nodes, edges, rigid groups, symmetry pairs, limbs.

A :class:`Skeleton` is what a lab's files say of its animal (a SLEAP ``.slp``, a DeepLabCut
``config.yaml``, a DANNCE skeleton ``.mat``, a preset). :func:`layout` derives from it what the
fit needs: each node's one index, the body (the rigid groups), the chains that hang from the body
or from another chain's node, and the edges that close a cycle (kept as length constraints).
Pure: no files, no JAX.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from jaxpose.errors import JaxposeError

ARTHROPOD_PRIORS = ("coxa_elevation", "leg_plane")
"""The opt-in prior terms a skeleton may declare (the spider preset does; a mouse never)."""


@dataclass(frozen=True)
class Skeleton:
    """An animal's skeleton.

    Attributes:
        nodes: node names, in the order of the pose arrays.
        edges: pairs of node names (undirected).
        rigid: named groups of nodes that move together rigidly (a thorax, a head).
        symmetry: left/right pairs of node names.
        limbs: named paths of nodes, root to tip, along edges: the chains gait is measured on.
        priors: opt-in prior terms (of :data:`ARTHROPOD_PRIORS`).
        source: where the skeleton was read from (for messages).
    """

    nodes: tuple[str, ...]
    edges: tuple[tuple[str, str], ...]
    rigid: dict[str, tuple[str, ...]] = field(default_factory=dict)
    symmetry: tuple[tuple[str, str], ...] = ()
    limbs: dict[str, tuple[str, ...]] = field(default_factory=dict)
    priors: tuple[str, ...] = ()
    source: str = ""

    def __post_init__(self):
        validate(self)

    def to_dict(self) -> dict:
        """The skeleton as plain lists and dicts (JSON-able; :func:`skeleton_from_dict`)."""
        return {
            "nodes": list(self.nodes),
            "edges": [list(e) for e in self.edges],
            "rigid": {g: list(m) for g, m in self.rigid.items()},
            "symmetry": [list(p) for p in self.symmetry],
            "limbs": {k: list(v) for k, v in self.limbs.items()},
            "priors": list(self.priors),
            "source": self.source,
        }

    def index(self, name: str) -> int:
        """The position of node ``name`` in the pose arrays."""
        try:
            return self.nodes.index(name)
        except ValueError:
            raise JaxposeError(
                f"the skeleton has no node {name!r}.",
                file=self.source or None,
                fix=f"Use one of: {', '.join(self.nodes)}.",
            ) from None


@dataclass(frozen=True)
class Chain:
    """A chain of links: ``anchor`` (a body node, another chain's node, or a free root) and the
    nodes after it, each one link further out. ``name`` is a limb's name where the chain is one."""

    name: str
    anchor: str
    nodes: tuple[str, ...]
    limb: bool = False

    @property
    def path(self) -> tuple[str, ...]:
        return (self.anchor, *self.nodes)


@dataclass(frozen=True)
class Layout:
    """What the fit derives from a skeleton (:func:`layout`).

    Attributes:
        body: the nodes posed as rigid groups (the groups' union, in node order).
        roots: the first node of each part of the graph that holds no rigid group: a free point.
        chains: every non-body, non-root node lies in exactly one chain's ``nodes``.
        parent: each chain node's parent (one link towards the body or its root).
        loops: edges outside the spanning tree and outside any rigid group: each closes a cycle
            and is kept as a length constraint.
    """

    body: tuple[str, ...]
    roots: tuple[str, ...]
    chains: tuple[Chain, ...]
    parent: dict[str, str]
    loops: tuple[tuple[str, str], ...]


def skeleton_from_dict(data: dict) -> Skeleton:
    """The inverse of :meth:`Skeleton.to_dict` (validated like any skeleton)."""
    return Skeleton(
        tuple(data["nodes"]),
        tuple(tuple(e) for e in data.get("edges", ())),
        {g: tuple(m) for g, m in data.get("rigid", {}).items()},
        tuple(tuple(p) for p in data.get("symmetry", ())),
        {k: tuple(v) for k, v in data.get("limbs", {}).items()},
        tuple(data.get("priors", ())),
        str(data.get("source", "")),
    )


def _fail(skeleton: Skeleton, problem: str, fix: str) -> None:
    raise JaxposeError(problem, file=skeleton.source or None, key="skeleton", fix=fix)


def validate(skeleton: Skeleton) -> None:
    """Raise a :class:`JaxposeError` for a skeleton the fit cannot use, naming the node or edge."""
    s = skeleton
    if not s.nodes:
        _fail(s, "the skeleton has no nodes.", "List the animal's body parts.")
    seen: set[str] = set()
    for n in s.nodes:
        if not isinstance(n, str) or not n:
            _fail(s, f"a node name is empty or not text ({n!r}).", "Name every node.")
        if n in seen:
            _fail(s, f"node {n!r} is listed twice.", "List each node once.")
        seen.add(n)
    pairs: set[frozenset] = set()
    for e in s.edges:
        if len(e) != 2:
            _fail(s, f"edge {e!r} does not join two nodes.", "Give each edge as [a, b].")
        a, b = e
        for n in (a, b):
            if n not in seen:
                _fail(
                    s,
                    f"edge {a!r}-{b!r} names {n!r}, which is not a node.",
                    f"Add {n!r} to the nodes or fix the edge; nodes: {', '.join(s.nodes)}.",
                )
        if a == b:
            _fail(s, f"edge {a!r}-{b!r} joins a node to itself.", "Remove it.")
        key = frozenset(e)
        if key in pairs:
            _fail(s, f"edge {a!r}-{b!r} is listed twice.", "List each edge once.")
        pairs.add(key)
    in_group: dict[str, str] = {}
    for g, members in s.rigid.items():
        if len(members) < 1:
            _fail(s, f"rigid group {g!r} has no nodes.", "Give it its nodes or remove it.")
        for n in members:
            if n not in seen:
                _fail(s, f"rigid group {g!r} names {n!r}, which is not a node.", "Fix the group.")
            if n in in_group:
                _fail(
                    s,
                    f"node {n!r} is in two rigid groups ({in_group[n]!r} and {g!r}).",
                    "Put each node in one rigid group at most.",
                )
            in_group[n] = g
    linked = {n for e in s.edges for n in e} | set(in_group)
    lonely = [n for n in s.nodes if n not in linked]
    if lonely and len(s.nodes) > 1:
        _fail(
            s,
            f"node(s) {', '.join(map(repr, lonely))} are in no edge and no rigid group, so "
            "nothing ties them to the animal.",
            "Add an edge joining each to the node it hangs from, or put it in a rigid group.",
        )
    for a, b in s.symmetry:
        for n in (a, b):
            if n not in seen:
                _fail(s, f"symmetry pair {a!r}/{b!r} names {n!r}, which is not a node.", "Fix it.")
    for name, path in s.limbs.items():
        for n in path:
            if n not in seen:
                _fail(s, f"limb {name!r} names {n!r}, which is not a node.", "Fix the limb.")
        for a, b in zip(path, path[1:], strict=False):
            if frozenset((a, b)) not in pairs:
                _fail(
                    s,
                    f"limb {name!r} steps from {a!r} to {b!r}, which no edge joins.",
                    "A limb runs along edges, root to tip.",
                )
    unknown = [p for p in s.priors if p not in ARTHROPOD_PRIORS]
    if unknown:
        _fail(
            s,
            f"unknown prior term(s) {', '.join(map(repr, unknown))}.",
            f"Known: {', '.join(ARTHROPOD_PRIORS)}.",
        )


def _neighbours(s: Skeleton) -> dict[str, list[str]]:
    nb: dict[str, list[str]] = {n: [] for n in s.nodes}
    for a, b in s.edges:
        nb[a].append(b)
        nb[b].append(a)
    order = {n: i for i, n in enumerate(s.nodes)}
    for n in nb:
        nb[n].sort(key=order.__getitem__)
    return nb


def layout(skeleton: Skeleton) -> Layout:
    """Derive the body, chains and cycle-closing edges of a skeleton.

    A breadth-first spanning forest grows from the rigid groups (all their nodes at once); a part
    of the graph that holds no rigid group grows from its node of most edges (the first such in
    node order), a free root. Chains start at a body node, a root or a node where the tree
    branches, and run outwards while the tree does not branch. A node is in one chain at most
    however many edges pass through it, so it is fitted once.
    """
    s = skeleton
    nb = _neighbours(s)
    group_of = {n: g for g, members in s.rigid.items() for n in members}
    body = tuple(n for n in s.nodes if n in group_of)
    parent: dict[str, str] = {}
    reached = set(body)
    roots: list[str] = []

    def grow(sources):
        queue = deque(sources)
        while queue:
            n = queue.popleft()
            for m in nb[n]:
                if m not in reached:
                    reached.add(m)
                    parent[m] = n
                    queue.append(m)

    grow(body)
    while len(reached) < len(s.nodes):
        rest = [n for n in s.nodes if n not in reached]
        root = max(rest, key=lambda n: len(nb[n]))  # max keeps the first of equals
        roots.append(root)
        reached.add(root)
        grow([root])

    children: dict[str, list[str]] = {n: [] for n in s.nodes}
    for n in s.nodes:  # node order, so chains come out in a stable order
        if n in parent:
            children[parent[n]].append(n)
    tree = {frozenset((c, p)) for c, p in parent.items()}
    loops = tuple(
        (a, b)
        for a, b in s.edges
        if frozenset((a, b)) not in tree and not (a in group_of and group_of.get(b) == group_of[a])
    )

    limb_of = {path[1:]: name for name, path in s.limbs.items() if len(path) > 1}
    limb_paths = {path: name for name, path in s.limbs.items()}
    chains: list[Chain] = []
    anchors = deque(n for n in s.nodes if n in body or n in roots)
    while anchors:
        anchor = anchors.popleft()
        for child in children[anchor]:
            run = [child]
            while len(children[run[-1]]) == 1:
                run.append(children[run[-1]][0])
            if len(children[run[-1]]) > 1:
                anchors.append(run[-1])
            path = (anchor, *run)
            name = limb_paths.get(path) or limb_of.get(tuple(run)) or f"{anchor}-{run[-1]}"
            chains.append(Chain(name, anchor, tuple(run), limb=name in s.limbs))
    return Layout(body, tuple(roots), tuple(chains), parent, loops)


def from_legs(
    legs: dict[str, tuple[str, ...]],
    body: tuple[str, ...] = (),
    *,
    priors: tuple[str, ...] = (),
    source: str = "",
) -> Skeleton:
    """The skeleton of today's ``[keypoints] L1 = [...]`` tables: each leg a chain root to tip,
    the roots and the ``body`` parts one rigid group (the body), each leg a limb.

    A body part named on two legs is refused unless it is the same root (legs may share a root
    node only where the file says so through a skeleton)."""
    where: dict[str, str] = {}
    for leg, parts in legs.items():
        for p in parts:
            if p in where:
                raise JaxposeError(
                    f"body part {p!r} is listed on leg {where[p]!r} and on leg {leg!r}.",
                    file=source or None,
                    key=f"keypoints.{leg}",
                    fix="Name each body part on one leg only.",
                )
            where[p] = leg
    for p in body:
        if p in where:
            raise JaxposeError(
                f"body part {p!r} is listed both as a body point and on leg {where[p]!r}.",
                file=source or None,
                key="keypoints.body",
                fix="List it in one place only.",
            )
    nodes = tuple(p for parts in legs.values() for p in parts) + tuple(body)
    edges = tuple((a, b) for parts in legs.values() for a, b in zip(parts, parts[1:], strict=False))
    rigid = {"body": tuple(parts[0] for parts in legs.values() if parts) + tuple(body)}
    limbs = {leg: tuple(parts) for leg, parts in legs.items()}
    return Skeleton(nodes, edges, rigid, (), limbs, tuple(priors), source)
