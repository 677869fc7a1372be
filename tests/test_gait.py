"""Gait analysis: contacts, ground plane, step frequency and stride length against known truth."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jaxpose.report.gait import (
    detect_contacts,
    fit_ground_plane,
    gait_json,
    gait_summary,
    joint_angles,
    leg_gait,
)

FPS = 70.0


def _walk(frames=400, period_s=0.9, duty=0.6, stride_mm=10.8, lift_mm=6.0, legs=8, seed=0):
    """Tips of a straight walk (stance still on z=0, swing a sine arc), true contacts."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / FPS
    phase_offsets = np.array([0.0, 0.5, 0.0, 0.5, 0.5, 0.0, 0.5, 0.0])[:legs] + rng.uniform(
        0, 0.05, legs
    )
    speed = stride_mm / period_s
    tips = np.zeros((frames, legs, 3))
    contacts = np.zeros((frames, legs), bool)
    for leg in range(legs):
        phase = (t / period_s + phase_offsets[leg]) % 1.0
        cycle = np.floor(t / period_s + phase_offsets[leg])
        stance = phase < duty
        # foothold k at x = k * stride; the swing carries the tip to the next one
        swing_frac = np.clip((phase - duty) / (1 - duty), 0, 1)
        x = (cycle + np.where(stance, 0.0, swing_frac)) * stride_mm
        x = x - np.sin(2 * np.pi * swing_frac) * stride_mm / (2 * np.pi) * (~stance)
        z = np.where(stance, 0.0, lift_mm * np.sin(np.pi * swing_frac))
        y = 30.0 * (1 if leg < legs // 2 else -1) + 5.0 * leg
        tips[:, leg] = np.stack([x + 3.0 * (leg % 4), np.full(frames, y), z], axis=-1)
        contacts[:, leg] = stance
    body = np.stack(
        [
            tips[:, :, 0] * 0 + speed * t[:, None],
            tips[:, :, 1] * 0.2,
            np.full((frames, legs), 12.0),
        ],
        axis=-1,
    )
    return tips, contacts, body


def _move(points, rot, shift):
    return points @ rot.T + shift


@pytest.fixture(scope="module")
def walk():
    tips, contacts, body = _walk()
    rot = Rotation.from_rotvec([0.4, -0.3, 1.1]).as_matrix()
    shift = np.array([20.0, -5.0, 140.0])
    rng = np.random.default_rng(1)
    noisy = _move(tips, rot, shift) + rng.normal(0, 0.1, tips.shape)
    return noisy, contacts, _move(body, rot, shift), rot, tips


def test_ground_plane_recovers_the_floor(walk):
    tips, _, body, rot, _ = walk
    plane = fit_ground_plane(tips, body)
    true_normal = rot @ np.array([0.0, 0.0, 1.0])
    assert np.degrees(np.arccos(np.clip(plane.normal @ true_normal, -1, 1))) < 1.0
    # stance tips sit on the plane
    h = plane.height(tips)
    assert abs(np.median(h[walk[1]])) < 0.2


def test_ground_plane_orientation_without_body(walk):
    tips, _, _, rot, _ = walk
    plane = fit_ground_plane(tips)
    assert plane.normal @ (rot @ np.array([0.0, 0.0, 1.0])) > 0.99


def test_contacts_match_truth(walk):
    tips, contacts, body, _, _ = walk
    found = detect_contacts(tips, FPS, body=body)
    agreement = np.mean(found == contacts)
    assert agreement > 0.93, agreement


def test_step_frequency_and_stride(walk):
    tips, contacts, body, _, clean = walk
    joints = np.stack([body, (body + tips) / 2, tips], axis=2)
    summary = gait_summary(joints, FPS, tuple(f"leg{i}" for i in range(tips.shape[1])))
    for g in summary["legs"].values():
        assert g.step_frequency_hz == pytest.approx(1 / 0.9, rel=0.04)
        assert g.stride_length_mm == pytest.approx(10.8, rel=0.05)
        assert g.duty_factor == pytest.approx(0.6, abs=0.08)
    # the same figures from the true contacts
    truth = leg_gait(contacts[:, 0], clean[:, 0], FPS)
    assert truth.step_frequency_hz == pytest.approx(1 / 0.9, rel=0.02)
    assert truth.stride_length_mm == pytest.approx(10.8, rel=0.01)
    out = gait_json(summary)
    assert out["mean_step_frequency_hz"] == pytest.approx(1 / 0.9, rel=0.04)


def test_contacts_are_free_of_the_scene_scale():
    """The same walk at full size and at a fly's size (x0.05, its noise scaled with it) gives the
    same contacts, whether the floors' leg length comes from the joints or from the tips alone;
    a still animal stays in stance at both sizes (fixed floors in mm made the small one all
    stance: its tips lift 0.3 mm, under a 0.5 mm floor)."""
    tips, contacts, body = _walk()
    rot = Rotation.from_rotvec([0.4, -0.3, 1.1]).as_matrix()
    shift = np.array([20.0, -5.0, 140.0])
    noise = np.random.default_rng(1).normal(0, 0.1, tips.shape)
    still = np.zeros((60, 2, 3)) + np.array([[0.0, 0.0, 0.0], [30.0, 5.0, 0.0]])
    still_noise = np.random.default_rng(0).normal(0, 0.05, still.shape)
    legs = tuple(f"leg{i}" for i in range(tips.shape[1]))
    found, summaries = {}, {}
    for scale in (1.0, 0.05):
        t = _move(tips, rot, shift) * scale + noise * scale
        b = _move(body, rot, shift) * scale
        found[scale] = detect_contacts(t, FPS, body=b)
        summaries[scale] = gait_summary(np.stack([b, (b + t) / 2, t], axis=2), FPS, legs)
        agreement = np.mean(found[scale] == contacts)
        assert agreement > 0.93, (scale, agreement)
        assert np.mean(summaries[scale]["contacts"] == contacts) > 0.93, scale
        held = (still + still_noise) * scale
        assert detect_contacts(held, FPS, body=held + [0, 0, 10.0 * scale]).mean() > 0.95, scale
    assert np.mean(found[1.0] == found[0.05]) > 0.995
    assert np.mean(summaries[1.0]["contacts"] == summaries[0.05]["contacts"]) > 0.995
    for leg in legs:
        big, small = summaries[1.0]["legs"][leg], summaries[0.05]["legs"][leg]
        assert small.steps == big.steps
        assert small.duty_factor == pytest.approx(big.duty_factor, abs=0.01)
        assert small.stride_length_mm == pytest.approx(0.05 * big.stride_length_mm, rel=0.01)


def test_standing_still_is_all_stance():
    tips = np.zeros((50, 2, 3)) + np.array([[0.0, 0.0, 0.0], [30.0, 5.0, 0.0]])
    tips += np.random.default_rng(0).normal(0, 0.05, tips.shape)
    tips[..., 2] += np.random.default_rng(1).normal(0, 0.05, tips.shape[:2])
    found = detect_contacts(tips, FPS, body=tips + [0, 0, 10.0])
    assert found.mean() > 0.95


def test_unknown_tips_are_not_contacts(walk):
    tips = walk[0].copy()
    tips[100:120, 2] = np.nan
    found = detect_contacts(tips, FPS, body=walk[2])
    assert not found[100:120, 2].any()


def test_joint_angles_against_numpy():
    rng = np.random.default_rng(3)
    joints = rng.normal(size=(4, 2, 5, 3))
    angles = joint_angles(joints)
    for f, leg, j in [(0, 0, 0), (3, 1, 2), (2, 0, 1)]:
        a = joints[f, leg, j] - joints[f, leg, j + 1]
        b = joints[f, leg, j + 2] - joints[f, leg, j + 1]
        ref = np.degrees(np.arccos(a @ b / np.linalg.norm(a) / np.linalg.norm(b)))
        assert angles[f, leg, j] == pytest.approx(ref)
    straight = np.zeros((1, 1, 3, 3))
    straight[0, 0, :, 0] = [0, 1, 2]
    assert joint_angles(straight)[0, 0, 0] == pytest.approx(180.0)


def test_against_the_synthetic_walk():
    """The generator's own stance flags and footholds are the reference (0.3 mm tracking noise)."""
    animal = pytest.importorskip("jaxpose.synth.animal")
    from jaxpose.synth.config import LEGS, load_config

    cfg = load_config()
    motion = animal.simulate_walk(300, 0, cfg)
    noisy = motion.joints + np.random.default_rng(0).normal(0, 0.3, motion.joints.shape)
    summary = gait_summary(noisy, cfg.gait.fps, LEGS)
    agreement = np.mean(summary["contacts"] == motion.contacts, axis=0)
    assert np.all(agreement > 0.92), agreement
    for i, leg in enumerate(LEGS):
        truth = leg_gait(motion.contacts[:, i], motion.joints[:, i, -1], cfg.gait.fps)
        found = summary["legs"][leg]
        assert found.step_frequency_hz == pytest.approx(truth.step_frequency_hz, rel=0.04)
        assert found.stride_length_mm == pytest.approx(truth.stride_length_mm, rel=0.05)
        # and the stride period is the generator's (±5% seed jitter)
        assert 1 / found.step_frequency_hz == pytest.approx(cfg.gait.stride_period_s, rel=0.08)


def test_short_walk_duty_and_stride_against_the_generator():
    """100 frames (about 1.5 cycles, most stances cut by the record's ends), tracking-like noise:
    the generator's stance flags and footholds are the reference."""
    animal = pytest.importorskip("jaxpose.synth.animal")
    from jaxpose.synth.config import LEGS, load_config

    cfg = load_config()
    motion = animal.simulate_walk(100, 1, cfg)
    noisy = motion.joints + np.random.default_rng(2).normal(0, 0.05, motion.joints.shape)
    summary = gait_summary(noisy, cfg.gait.fps, LEGS)
    duty_errors = []
    for i, leg in enumerate(LEGS):
        truth = leg_gait(motion.contacts[:, i], motion.joints[:, i, -1], cfg.gait.fps)
        found = summary["legs"][leg]
        # a stride from every pair of footholds, a stance cut by the ends included
        assert np.isfinite(truth.stride_length_mm)
        assert found.stride_length_mm == pytest.approx(truth.stride_length_mm, rel=0.05)
        duty_errors.append(found.duty_factor - truth.duty_factor)
    # the edges follow the speed ramps: no stance-long bias (it was +0.02..+0.05 per leg)
    assert abs(np.mean(duty_errors)) < 0.01, duty_errors
    assert np.max(np.abs(duty_errors)) < 0.035, duty_errors


def test_edges_from_rest_are_not_pushed_outwards():
    """A tip that leaves and reaches its foothold from rest (the generator's smoothstep swing):
    the refined lift-offs and touchdowns land on the true frames, so the duty factor carries no
    swing-long bias (the speed-ramp edges came out about two frames per cycle early/late)."""
    frames, period_s, duty, stride, lift = 300, 0.9, 0.6, 12.0, 5.0
    t = np.arange(frames) / FPS
    offsets = np.random.default_rng(1).uniform(0, 1, 8)  # edges at arbitrary sub-frame instants
    tips = np.zeros((frames, 8, 3))
    contacts = np.zeros((frames, 8), bool)
    for leg in range(8):
        cycle = t / period_s + offsets[leg]
        n, phase = np.floor(cycle), cycle - np.floor(cycle)
        stance = phase < duty
        u = np.clip((phase - duty) / (1 - duty), 0, 1)
        s = u * u * (3 - 2 * u)
        tips[:, leg, 0] = (n + np.where(stance, 0.0, s)) * stride
        tips[:, leg, 1] = 20.0 * leg
        tips[:, leg, 2] = np.where(stance, 0.0, lift * np.sin(np.pi * s))
        contacts[:, leg] = stance
    found = detect_contacts(tips, FPS, body=tips + [0.0, 0.0, 15.0])
    errors = [
        leg_gait(found[:, i], tips[:, i], FPS).duty_factor
        - leg_gait(contacts[:, i], tips[:, i], FPS).duty_factor
        for i in range(8)
    ]
    assert abs(np.mean(errors)) < 0.01, errors
    assert np.max(np.abs(errors)) < 0.02, errors
    assert np.mean(found == contacts) > 0.985


@pytest.mark.parametrize("scale", [1.0, 0.05])
def test_duty_factor_within_a_hundredth_of_the_generator(scale):
    """100-frame walks (one complete cycle per leg at most), tracking-like noise (0.06 mm), at
    full size and at a fly's (x0.05): every leg with a complete cycle between onsets gives the
    generator's duty factor within 0.01, one between lift-offs within 0.015, and the generator's
    own contact flags within 0.01. Counting whole frames
    was off by up to a frame per edge, 1/64 of the duty factor (the flags gave 0.609 for 0.6)."""
    animal = pytest.importorskip("jaxpose.synth.animal")
    from jaxpose.synth.config import LEGS, load_config

    cfg = load_config()
    fps, duty = cfg.gait.fps, cfg.gait.duty_factor
    found_errors, flag_errors = {"onset": [], "lift-off": []}, []
    for seed in range(6):
        motion = animal.simulate_walk(100, seed, cfg)
        noise = np.random.default_rng(seed + 10).normal(0, 0.06, motion.joints.shape)
        joints = (motion.joints + noise) * scale
        summary = gait_summary(joints, fps, LEGS)
        for i, leg in enumerate(LEGS):
            flags = leg_gait(motion.contacts[:, i], motion.joints[:, i, -1] * scale, fps)
            found = summary["legs"][leg]
            if _cycles(motion.contacts[:, i]):
                flag_errors.append(flags.duty_factor - duty)
            kind = _cycles(summary["contacts"][:, i])
            if kind:
                found_errors[kind].append(found.duty_factor - duty)
    assert len(found_errors["onset"]) >= 20 and len(flag_errors) >= 40
    assert np.max(np.abs(flag_errors)) < 0.01, flag_errors
    assert np.max(np.abs(found_errors["onset"])) < 0.01, found_errors
    # two lift-offs but one onset (the record's stance share gave 0.74 for 0.6): a cycle
    # between lift-offs, whose instants the tips place less sharply than touchdowns
    assert len(found_errors["lift-off"]) >= 10
    assert np.max(np.abs(found_errors["lift-off"])) < 0.015, found_errors


def _cycles(contact: np.ndarray) -> str | None:
    """The edges a leg's complete cycles run between: two onsets, else two lift-offs."""
    change = np.diff(contact.astype(int))
    if np.sum(change == 1) >= 2:
        return "onset"
    return "lift-off" if np.sum(change == -1) >= 2 else None
