"""Reference-mark tracking (template matching, sub-pixel peak, refresh) and the root carry."""

from __future__ import annotations

import cv2
import numpy as np

from jaxpose.vision.roots import (
    MarkTracker,
    carry_points,
    level_rotation,
    match_template,
    refine_mark,
    similarity,
)

SHIFT = 4


def _scene(marks, angle_deg=0.0, size=(200, 160), gain=1.0, offset=0.0, seed=0):
    """A textured dark body with a white disc and a light ring, drawn at sub-pixel positions."""
    w, h = size
    rng = np.random.default_rng(seed)
    img = np.full((h, w), 60, np.float32)
    centre = np.mean(marks, axis=0)
    axes = (int(55 * 16), int(35 * 16))
    cv2.ellipse(
        img, tuple(int(v * 16) for v in centre), axes, angle_deg, 0, 360, 35, -1, cv2.LINE_AA, SHIFT
    )
    a, b = marks
    cv2.circle(img, tuple(int(round(v * 16)) for v in a), 4 * 16, 180, -1, cv2.LINE_AA, SHIFT)
    cv2.circle(img, tuple(int(round(v * 16)) for v in b), 4 * 16, 140, 2, cv2.LINE_AA, SHIFT)
    img = cv2.GaussianBlur(img, (0, 0), 0.7)
    img = img * gain + offset + rng.normal(0, 1.0, img.shape).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)


def test_template_match_is_subpixel_and_brightness_invariant():
    base = np.array([[80.0, 70.0], [110.0, 78.0]])
    first = _scene(base)
    tracker = MarkTracker(first, base, template_px=12, search_px=28)
    rng = np.random.default_rng(1)
    errors = []
    for k in range(20):
        shift = rng.uniform(-3, 3, 2)
        img = _scene(base + shift, gain=1.25, offset=15.0, seed=k + 1)
        for m, tmpl in zip(base + shift, tracker.first, strict=True):
            pos, corr = match_template(img.astype(np.float32), tmpl, m.round() + 1.0, 28)
            assert corr > 0.8
            errors.append(np.linalg.norm(pos - m))
    errors = np.array(errors)
    print(f"\nsub-pixel mark error: median {np.median(errors):.3f} px, max {errors.max():.3f}")
    assert np.median(errors) < 0.25
    assert errors.max() < 0.6


def test_similarity_is_one_complex_multiply():
    rng = np.random.default_rng(2)
    theta, scale, t = 0.3, 1.07, np.array([5.0, -3.0])
    rot = scale * np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    marks0 = rng.uniform(0, 100, (2, 2))
    marks1 = marks0 @ rot.T + t
    pts = rng.uniform(0, 100, (8, 2))
    np.testing.assert_allclose(carry_points(marks0, marks1, pts), pts @ rot.T + t, atol=1e-9)
    alpha, _ = similarity(*(marks0[:, 0] + 1j * marks0[:, 1]), *(marks1[:, 0] + 1j * marks1[:, 1]))
    assert np.isclose(abs(alpha), scale) and np.isclose(np.angle(alpha), theta)


def test_tracking_over_a_long_walk_does_not_drift():
    base = np.array([[70.0, 70.0], [100.0, 74.0]])
    tracker = MarkTracker(_scene(base), base, template_px=12, search_px=28)
    final_err = []
    for f in range(1, 151):
        # the body walks and turns 60 degrees over the run, ~0.4 px per frame
        ang = np.deg2rad(0.4 * f)
        c, s = np.cos(ang), np.sin(ang)
        centre = base.mean(axis=0)
        marks = (base - centre) @ np.array([[c, -s], [s, c]]).T + centre + [0.25 * f, 0.1 * f]
        new, found = tracker.track(_scene(marks, angle_deg=np.rad2deg(ang), seed=f))
        assert found.all(), f
        final_err.append(np.linalg.norm(new - marks, axis=1).max())
    final_err = np.array(final_err)
    print(
        f"\nmark error over 150 frames: median {np.median(final_err):.3f} px, "
        f"last 10 max {final_err[-10:].max():.3f}"
    )
    assert final_err.max() < 0.6
    assert final_err[-10:].max() < 0.6


def test_a_lost_mark_is_reported_not_invented():
    base = np.array([[80.0, 70.0], [110.0, 78.0]])
    tracker = MarkTracker(_scene(base), base, template_px=12, search_px=28)
    blank = np.full((160, 200), 60, np.uint8) + np.random.default_rng(0).integers(
        0, 3, (160, 200), dtype=np.uint8
    )
    before = tracker.marks.copy()
    new, found = tracker.track(blank)
    assert not found.any()
    np.testing.assert_array_equal(new, before)


def test_clicked_marks_move_to_the_blob_centre():
    rng = np.random.default_rng(5)
    for k in range(10):
        true = np.array([[80.0, 70.0], [110.0, 78.0]]) + rng.uniform(-1, 1, (2, 2))
        clicks = true + rng.uniform(-1.5, 1.5, (2, 2))
        img = _scene(true, seed=k).astype(np.float32)
        for c, t in zip(clicks, true, strict=True):
            assert np.linalg.norm(refine_mark(img, c) - t) < 0.35
        # a click 3-4.5 px off (a 1-px-noise click now and then) comes back too
        far = rng.uniform(3.0, 4.5) * np.array([np.cos(k), np.sin(k)])
        assert np.linalg.norm(refine_mark(img, true[0] + far) - true[0]) < 0.35


def test_a_click_far_from_any_mark_stays_where_it_is():
    true = np.array([[80.0, 70.0], [110.0, 78.0]])
    img = _scene(true).astype(np.float32)
    for click in ([60.0, 50.0], [140.0, 100.0]):
        np.testing.assert_array_equal(refine_mark(img, np.array(click)), click)


def test_level_rotation_turns_the_axis_and_keeps_the_body_level():
    rng = np.random.default_rng(3)
    up = np.array([0.0, 0.0, 1.0])
    for _ in range(10):
        a, b = rng.normal(size=3), rng.normal(size=3)
        R = level_rotation(a, b, up)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.isclose(np.linalg.det(R), 1.0)
        np.testing.assert_allclose(R @ (a / np.linalg.norm(a)), b / np.linalg.norm(b), atol=1e-12)
    # a level body turning about the vertical, by any angle up to a half turn and beyond: the
    # rotation is that turn (the smallest rotation is undefined at a half turn and rolls the
    # body when the mark axis is a little tilted)
    a = np.array([1.0, 0.0, 0.05])
    for deg in (30.0, 120.0, 179.0, 180.0, 250.0):
        t = np.radians(deg)
        yaw = np.array([[np.cos(t), -np.sin(t), 0.0], [np.sin(t), np.cos(t), 0.0], [0, 0, 1.0]])
        np.testing.assert_allclose(level_rotation(a, yaw @ a, up), yaw, atol=1e-12)
    # pitching the axis up tilts the body by that pitch, without roll
    b = np.array([np.cos(0.2), 0.0, np.sin(0.2)])
    R = level_rotation(np.array([1.0, 0.0, 0.0]), b, up)
    assert abs((R @ up)[1]) < 1e-12 and np.isclose((R @ up) @ up, np.cos(0.2))
