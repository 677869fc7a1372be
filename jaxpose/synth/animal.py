"""The synthetic tarantula and its walk: body, 8 four-link legs, alternating tetrapod gait.

The body frame has x forward, y left, z up; its origin is ``body_height_mm`` above the floor.
The body walks a slow circle about the world origin. Each foot stays put on the floor (z = 0)
for the stance part of its stride, at the spot where the leg's neutral foot position lies at
mid-stance, and swings to the next such spot with the tip lifted. Each leg lies in the
vertical plane through its root and tip (the coxa yaws), the knee up: a short coxa, then
femur and tibia solved by two-link inverse kinematics with the last link at a comfortable
angle to the floor. Link lengths are exactly constant.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jaxpose.synth.config import LEGS, SynthConfig

# tetrapod groups: (L1 R2 L3 R4) in antiphase to (R1 L2 R3 L4)
GROUP_A = ("L1", "R2", "L3", "R4")
GROUP_B = ("R1", "L2", "R3", "L4")


@dataclass(frozen=True)
class AnimalMotion:
    """Ground truth of a walk (world frame, mm).

    Attributes:
        joints: ``(frames, 8, 5, 3)`` root→tip, legs in ``LEGS`` order.
        reference: ``(frames, 2, 3)`` the two body marks (underside of the cephalothorax).
        contacts: ``(frames, 8)`` True where the foot is in stance on the floor.
        body_position: ``(frames, 3)`` body-frame origin.
        body_rotation: ``(frames, 3, 3)`` body→world rotation.
        pedipalps: ``(frames, 2, 4, 3)`` left and right pedipalp, root→tip (rendered only).
        phase: ``(frames, 8)`` stride phase in [0, 1); stance while below the duty factor.
    """

    joints: np.ndarray
    reference: np.ndarray
    contacts: np.ndarray
    body_position: np.ndarray
    body_rotation: np.ndarray
    pedipalps: np.ndarray
    phase: np.ndarray

    @property
    def n_frames(self) -> int:
        return self.joints.shape[0]


def _rot_z(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros(angle.shape + (3, 3))
    out[..., 0, 0], out[..., 0, 1] = c, -s
    out[..., 1, 0], out[..., 1, 1] = s, c
    out[..., 2, 2] = 1.0
    return out


def body_pose(cfg: SynthConfig, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Body position ``(n, 3)`` and body→world rotation ``(n, 3, 3)`` at times ``t`` (s)."""
    g = cfg.gait
    omega = g.speed_mm_s / g.path_radius_mm
    phi = np.radians(g.start_angle_deg) + omega * t
    pos = np.stack(
        [
            g.path_radius_mm * np.cos(phi),
            g.path_radius_mm * np.sin(phi),
            cfg.animal.body_height_mm + g.body_bob_mm * np.sin(4.0 * np.pi * t / g.stride_period_s),
        ],
        axis=-1,
    )
    return pos, _rot_z(phi + np.pi / 2.0)


def leg_layout(cfg: SynthConfig) -> tuple[np.ndarray, np.ndarray]:
    """Leg roots ``(8, 3)`` and neutral foot positions ``(8, 3)`` in the body frame."""
    a = cfg.animal
    cx, cy, cz = a.cephalothorax_center_mm
    roots, feet = [], []
    for leg in LEGS:
        side = 1.0 if leg[0] == "L" else -1.0
        k = int(leg[1]) - 1
        th = np.radians(a.root_angles_deg[k])
        root = np.array(
            [
                cx + a.root_radius_mm * np.cos(th),
                cy + side * a.root_radius_mm * np.sin(th),
                cz - 1.5,
            ]
        )
        fa = np.radians(a.foot_angles_deg[k])
        foot = root + a.foot_reach_mm[k] * np.array([np.cos(fa), side * np.sin(fa), 0.0])
        foot[2] = -a.body_height_mm
        roots.append(root)
        feet.append(foot)
    return np.array(roots), np.array(feet)


def link_lengths(cfg: SynthConfig) -> np.ndarray:
    """``(8, 4)`` link lengths in ``LEGS`` order (left and right legs alike)."""
    return np.array([cfg.animal.link_lengths_mm[int(leg[1]) - 1] for leg in LEGS], dtype=float)


def leg_ik(
    root: np.ndarray, tip: np.ndarray, lengths: np.ndarray, coxa_elev: float, alpha0: float
) -> np.ndarray:
    """Joints ``(n, 5, 3)`` of one leg from root and tip ``(n, 3)``: vertical leg plane, knee up."""
    l0, l1, l2, l3 = lengths
    d = tip[:, :2] - root[:, :2]
    u = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    u3 = np.concatenate([u, np.zeros((len(u), 1))], axis=1)
    z = np.array([0.0, 0.0, 1.0])
    j1 = root + l0 * (np.cos(coxa_elev) * u3 + np.sin(coxa_elev) * z)
    r = np.sum((tip - j1) * u3, axis=1)
    h = tip[:, 2] - j1[:, 2]
    # the last link's angle below the horizontal: the reachable one closest to the preferred
    cand = np.radians(np.arange(15.0, 89.0, 0.5))
    wr = r[:, None] - l3 * np.cos(cand)[None]
    wz = h[:, None] + l3 * np.sin(cand)[None]
    dist = np.hypot(wr, wz)
    ok = (dist < 0.97 * (l1 + l2)) & (dist > abs(l1 - l2) + 0.25 * min(l1, l2))
    dd = np.clip(dist, abs(l1 - l2) + 1e-6, l1 + l2 - 1e-6)
    cos_in = np.clip((l1**2 + dd**2 - l2**2) / (2 * l1 * dd), -1, 1)
    beta_c = np.arctan2(wz, wr) + np.arccos(cos_in)
    # the knee (femur-patella joint) must stay the highest joint of the leg
    knee_z = l1 * np.sin(beta_c)
    ok &= knee_z > wz + 1.0
    cost = np.abs(cand[None] - alpha0) + np.where(ok, 0.0, 100.0 + dist)
    best = np.argmin(cost, axis=1)
    idx = np.arange(len(r))
    alpha = cand[best]
    beta = beta_c[idx, best]
    j2 = j1 + l1 * (np.cos(beta)[:, None] * u3 + np.sin(beta)[:, None] * z)
    j3 = tip + l3 * (-np.cos(alpha)[:, None] * u3 + np.sin(alpha)[:, None] * z)
    # j2-j3 has length l2 only if the two-link solve was exact; re-place j3 on the circle
    v = j3 - j2
    j3 = j2 + l2 * v / np.linalg.norm(v, axis=1, keepdims=True)
    tip_fixed = j3 + l3 * (tip - j3) / np.linalg.norm(tip - j3, axis=1, keepdims=True)
    return np.stack([root, j1, j2, j3, tip_fixed], axis=1)


def _smooth(s: np.ndarray) -> np.ndarray:
    return s * s * (3.0 - 2.0 * s)


def leg_phase_offsets() -> np.ndarray:
    """Stride phase offset of each leg: 0 for group A, 0.5 for group B."""
    return np.array([0.0 if leg in GROUP_A else 0.5 for leg in LEGS])


def simulate_walk(n_frames: int, seed: int, cfg: SynthConfig) -> AnimalMotion:
    """Ground-truth motion of ``n_frames`` frames (the seed varies the start and the stride)."""
    if n_frames < 1:
        raise ValueError("n_frames must be >= 1")
    g, a = cfg.gait, cfg.animal
    rng = np.random.default_rng([seed, 202])
    t = np.arange(n_frames) / g.fps
    period = g.stride_period_s * (1.0 + rng.uniform(-0.05, 0.05))
    t0 = rng.uniform(0.0, period)
    pos, rot = body_pose(cfg, t + t0)
    roots_b, feet_b = leg_layout(cfg)
    lengths = link_lengths(cfg)
    offsets = leg_phase_offsets() + rng.uniform(-0.03, 0.03, len(LEGS))
    joints = np.zeros((n_frames, len(LEGS), 5, 3))
    contacts = np.zeros((n_frames, len(LEGS)), dtype=bool)
    phases = np.zeros((n_frames, len(LEGS)))
    duty = g.duty_factor
    for i in range(len(LEGS)):
        cyc = (t + t0) / period + offsets[i]
        n = np.floor(cyc)
        phase = cyc - n
        stance = phase < duty

        def foot_at(episode, i=i):
            tm = (episode - offsets[i] + duty / 2.0) * period
            p, r = body_pose(cfg, tm)
            f = p + np.einsum("nij,j->ni", r, feet_b[i])
            f[:, 2] = 0.0
            return f

        here, nxt = foot_at(n), foot_at(n + 1)
        s = _smooth(np.clip((phase - duty) / (1.0 - duty), 0.0, 1.0))
        swing_pos = here + s[:, None] * (nxt - here)
        swing_pos[:, 2] = g.swing_height_mm * np.sin(np.pi * s)
        tip = np.where(stance[:, None], here, swing_pos)
        root = pos + np.einsum("nij,j->ni", rot, roots_b[i])
        joints[:, i] = leg_ik(
            root,
            tip,
            lengths[i],
            np.radians(a.coxa_elevation_deg),
            np.radians(a.metatarsus_angle_deg),
        )
        contacts[:, i] = stance
        phases[:, i] = phase
    reference = np.einsum("nij,kj->nki", rot, reference_body(cfg)) + pos[:, None]
    palps = _pedipalps(cfg, pos, rot)
    return AnimalMotion(joints, reference, contacts, pos, rot, palps, phases)


def reference_body(cfg: SynthConfig) -> np.ndarray:
    """The marks ``(n_ref, 3)`` on the underside of the cephalothorax, body frame."""
    a = cfg.animal
    c = np.asarray(a.cephalothorax_center_mm)
    ax = np.asarray(a.cephalothorax_axes_mm)
    out = []
    for x, y in a.reference_mm:
        q = 1.0 - ((x - c[0]) / ax[0]) ** 2 - ((y - c[1]) / ax[1]) ** 2
        out.append([x, y, c[2] - ax[2] * np.sqrt(max(q, 0.0))])
    return np.array(out, dtype=float).reshape(-1, 3)


def _pedipalps(cfg: SynthConfig, pos: np.ndarray, rot: np.ndarray) -> np.ndarray:
    a = cfg.animal
    cx, _, cz = a.cephalothorax_center_mm
    ax = a.cephalothorax_axes_mm
    out = []
    for side in (1.0, -1.0):
        pts = [np.array([cx + 0.85 * ax[0], side * 2.5, cz - 1.5])]
        dirs = [(0.8, side * 0.35, 0.25), (0.9, side * 0.25, -0.55), (0.6, side * 0.1, -0.8)]
        for length, d in zip(a.pedipalp_lengths_mm, dirs, strict=True):
            d = np.asarray(d) / np.linalg.norm(d)
            pts.append(pts[-1] + length * d)
        out.append(np.array(pts))
    body = np.array(out)  # (2, 4, 3)
    return np.einsum("nij,pkj->npki", rot, body) + pos[:, None, None]


def hidden_legs(cfg: SynthConfig, n_frames: int) -> np.ndarray:
    """``(frames, 8)`` True where ``gait.hide`` removes a leg from every view."""
    out = np.zeros((n_frames, len(LEGS)), dtype=bool)
    for h in cfg.gait.hide:
        out[max(h.start, 0) : max(min(h.stop, n_frames), 0), LEGS.index(h.leg)] = True
    return out
