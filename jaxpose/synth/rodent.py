"""The synthetic rodent and its walk: DANNCE's 22-node mouse as a quadruped tree with truth.

The skeleton is the ``rodent`` preset (:func:`jaxpose.skeleton.presets.rodent`, the nodes of
DANNCE's ``mouse22_skeleton.mat``): a rigid head (ears, snout) joined to the front spine node,
the spine, four limbs of unequal length (each forelimb 4 nodes from ``SpineF``, each hindlimb
3 from ``SpineM``) and a 3-node tail. Mouse-sized at scale 1 (snout to tail base 90 mm, tail
70 mm); every edge's length is exactly constant over the walk.

The body frame has x forward, y left, z up; its origin lies on the floor under the body. The
body walks the synthetic spider's slow circle (``[gait]``: speed, radius, start angle, bob),
turning as it goes, in a lateral-sequence walk (hind left, fore left, hind right, fore right a
quarter stride apart). A paw stays put on the floor through its stance, where its neutral
place lies at mid-stance, and swings to the next such place with the paw lifted (the spider's
footfall rule). A limb's last link keeps a fixed angle in the body frame and the two links
above it are solved by two-link inverse kinematics, the elbow bent backwards, the knee
forwards. The head turns and nods about the front spine node; the tail sways.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jaxpose.skeleton import Skeleton, preset
from jaxpose.synth.animal import _rot_z, _smooth
from jaxpose.synth.config import SynthConfig

LIMBS = ("forelimb_L", "forelimb_R", "hindlimb_L", "hindlimb_R")
"""The limbs of the preset, in the order of the truth's ``contacts`` and ``phase``."""

# lateral-sequence walk: hind left, fore left, hind right, fore right, a quarter stride apart
PHASE_OFFSETS = {"forelimb_L": 0.25, "forelimb_R": 0.75, "hindlimb_L": 0.0, "hindlimb_R": 0.5}

# body-frame places at scale 1 (mm); left side (+y), the right side mirrored
_BODY = {
    "SpineF": (18.0, 0.0, 28.0),
    "SpineM": (-18.0, 0.0, 30.0),
    "Tail(base)": (-40.0, 0.0, 24.0),
    "ShoulderL": (16.0, 9.0, 21.0),
}
_HEAD = {  # about SpineF, before the head turns
    "Snout": (32.0, 0.0, -8.0),
    "EarL": (14.0, 9.0, 6.0),
}
_TAIL_LINKS_MM = (35.0, 35.0)
_TAIL_DROP_DEG = (20.0, 10.0)
_FORE = {"links": (12.0, 12.0, 5.0), "paw": (24.0, 10.0, 0.0), "last": (-0.3, 0.0, 0.95)}
_HIND = {"links": (20.0, 16.0, 10.0), "paw": (-22.0, 13.0, 0.0), "last": (-0.6, 0.0, 0.8)}
_HEAD_YAW_DEG, _HEAD_PITCH_DEG = 20.0, 10.0
_TAIL_SWAY_DEG = (15.0, 25.0)


def rodent_skeleton() -> Skeleton:
    """The skeleton the rodent is made of (the ``rodent`` preset)."""
    return preset("rodent")


@dataclass(frozen=True)
class RodentMotion:
    """Ground truth of a walk (world frame, mm, scale 1).

    Attributes:
        points: ``(frames, N, 3)`` every node, in the skeleton's node order.
        contacts: ``(frames, 4)`` True where the paw is in stance, limbs in :data:`LIMBS` order.
        phase: ``(frames, 4)`` stride phase in [0, 1); stance while below the duty factor.
        body_position: ``(frames, 3)`` the body frame's origin.
        body_rotation: ``(frames, 3, 3)`` body→world rotation.
    """

    points: np.ndarray
    contacts: np.ndarray
    phase: np.ndarray
    body_position: np.ndarray
    body_rotation: np.ndarray


def _mirror(p) -> np.ndarray:
    return np.array([p[0], -p[1], p[2]], float)


def _side(name: str) -> float:
    return 1.0 if name.endswith("L") else -1.0


def body_pose(cfg: SynthConfig, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Body origin ``(n, 3)`` (on the floor, bobbing) and body→world rotation at times ``t``."""
    g = cfg.gait
    phi = np.radians(g.start_angle_deg) + g.speed_mm_s / g.path_radius_mm * t
    bob = g.body_bob_mm * np.sin(4.0 * np.pi * t / g.stride_period_s)
    pos = np.stack([g.path_radius_mm * np.cos(phi), g.path_radius_mm * np.sin(phi), bob], -1)
    return pos, _rot_z(phi + np.pi / 2.0)


def _rot_y(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros(angle.shape + (3, 3))
    out[..., 0, 0], out[..., 0, 2] = c, s
    out[..., 2, 0], out[..., 2, 2] = -s, c
    out[..., 1, 1] = 1.0
    return out


def two_link(root: np.ndarray, end: np.ndarray, l1: float, l2: float, pole: np.ndarray):
    """The middle joint ``(n, 3)`` of links ``l1``, ``l2`` from ``root`` to ``end`` (both
    ``(n, 3)``, within reach), bent towards ``pole`` ``(n, 3)``."""
    d_vec = end - root
    d = np.linalg.norm(d_vec, axis=-1, keepdims=True)
    u = d_vec / d
    along = (l1 * l1 - l2 * l2 + d * d) / (2.0 * d)
    height = np.sqrt(np.maximum(l1 * l1 - along * along, 0.0))
    side = pole - np.sum(pole * u, axis=-1, keepdims=True) * u
    side = side / np.linalg.norm(side, axis=-1, keepdims=True)
    return root + along * u + height * side


def limb_chain(root, paw, links, last, pole):
    """A 3-link limb ``(n, 4, 3)``: ``root``, middle, last joint, paw, links exactly ``links``.

    The last link points from the paw along ``last`` (unit, world, ``(n, 3)``); a paw beyond
    the two upper links' reach (0.97 of it) or too close is moved along the last link's
    direction line towards reach (the lengths stay exact; the paw then leaves the floor).
    """
    l1, l2, l3 = links
    joint = paw + l3 * last
    d_vec = joint - root
    d = np.linalg.norm(d_vec, axis=-1, keepdims=True)
    lo, hi = abs(l1 - l2) + 0.25 * min(l1, l2), 0.97 * (l1 + l2)
    fixed = root + d_vec / d * np.clip(d, lo, hi)
    paw = paw + (fixed - joint)
    middle = two_link(root, fixed, l1, l2, pole)
    return np.stack([root, middle, fixed, paw], axis=1)


def simulate_rodent(n_frames: int, seed: int, cfg: SynthConfig) -> RodentMotion:
    """Ground-truth motion of ``n_frames`` frames (the seed varies start, stride and head)."""
    if n_frames < 1:
        raise ValueError("n_frames must be >= 1")
    skeleton = rodent_skeleton()
    idx = {n: i for i, n in enumerate(skeleton.nodes)}
    g = cfg.gait
    rng = np.random.default_rng([seed, 202])
    t = np.arange(n_frames) / g.fps
    period = g.stride_period_s * (1.0 + rng.uniform(-0.05, 0.05))
    t0 = rng.uniform(0.0, period)
    head_phase = rng.uniform(0.0, 2.0 * np.pi, 3)
    offsets = np.array([PHASE_OFFSETS[limb] for limb in LIMBS]) + rng.uniform(-0.03, 0.03, 4)
    pos, rot = body_pose(cfg, t + t0)

    def world(p_body):  # (n, 3) or (3,) body frame -> (n, 3) world
        return pos + np.einsum("nij,nj->ni", rot, np.broadcast_to(p_body, pos.shape))

    body = dict(_BODY)
    body["ShoulderR"] = _mirror(_BODY["ShoulderL"])
    pts = np.zeros((n_frames, len(skeleton.nodes), 3))
    for name, p in body.items():
        pts[:, idx[name]] = world(np.asarray(p, float))
    yaw = np.radians(_HEAD_YAW_DEG) * np.sin(2.0 * np.pi * 0.5 * t + head_phase[0])
    pitch = np.radians(_HEAD_PITCH_DEG) * np.sin(2.0 * np.pi * 0.8 * t + head_phase[1])
    turn = _rot_z(yaw) @ _rot_y(pitch)
    head = {**_HEAD, "EarR": _mirror(_HEAD["EarL"])}
    spine_f = np.asarray(_BODY["SpineF"])
    for name, p in head.items():
        pts[:, idx[name]] = world(spine_f + np.einsum("nij,j->ni", turn, np.asarray(p, float)))
    base = np.asarray(_BODY["Tail(base)"])
    prev = base
    wave = 2.0 * np.pi * (t + t0) / period + head_phase[2]
    for k, name in enumerate(("Tail(mid)", "Tail(end)")):
        sway = np.radians(_TAIL_SWAY_DEG[k]) * np.sin(wave - 1.2 * k)
        drop = np.radians(_TAIL_DROP_DEG[k])
        direction = np.einsum("nij,j->ni", _rot_z(sway), [-np.cos(drop), 0.0, -np.sin(drop)])
        prev = prev + _TAIL_LINKS_MM[k] * direction
        pts[:, idx[name]] = world(prev)

    contacts = np.zeros((n_frames, len(LIMBS)), bool)
    phases = np.zeros((n_frames, len(LIMBS)))
    duty = g.duty_factor
    for i, limb in enumerate(LIMBS):
        fore = limb.startswith("fore")
        spec = _FORE if fore else _HIND
        side = _side(limb)
        paw_body = np.array(spec["paw"]) * (1.0, side, 1.0)
        cyc = (t + t0) / period + offsets[i]
        n = np.floor(cyc)
        phase = cyc - n
        stance = phase < duty

        def foot_at(episode, i=i, paw_body=paw_body):
            p, r = body_pose(cfg, (episode - offsets[i] + duty / 2.0) * period)
            f = p + np.einsum("nij,j->ni", r, paw_body)
            f[:, 2] = 0.0
            return f

        here, nxt = foot_at(n), foot_at(n + 1)
        s = _smooth(np.clip((phase - duty) / (1.0 - duty), 0.0, 1.0))
        swing = here + s[:, None] * (nxt - here)
        swing[:, 2] = g.swing_height_mm * np.sin(np.pi * s)
        paw = np.where(stance[:, None], here, swing)
        last = np.array(spec["last"]) / np.linalg.norm(spec["last"])
        # the elbow bends backwards and out, the knee forwards and out
        pole_body = np.array([-1.0, 0.3 * side, 0.0]) if fore else np.array([1.0, 0.5 * side, 0])
        path = skeleton.limbs[limb]
        root = pts[:, idx[path[0] if not fore else path[1]]]
        chain = limb_chain(
            root,
            paw,
            spec["links"],
            np.einsum("nij,j->ni", rot, last),
            np.einsum("nij,j->ni", rot, pole_body),
        )
        for k, name in enumerate(path[-3:]):
            pts[:, idx[name]] = chain[:, k + 1]
        contacts[:, i] = stance
        phases[:, i] = phase
    return RodentMotion(pts, contacts, phases, pos, rot)
