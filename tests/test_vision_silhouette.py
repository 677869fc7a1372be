"""Mask cleanup: hairs and specks go, torn and broken-off leg tips come back."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from jaxpose.vision.config import SilhouetteConfig
from jaxpose.vision.silhouette import chroma_key, clean_mask, key_outline
from jaxpose.vision.skeleton import dce_skeleton


def _animal(leg_end: int = 170) -> np.ndarray:
    """A body disc and one leg 5 px wide ending at x = ``leg_end``; uint8 0/255."""
    m = np.zeros((120, 200), np.uint8)
    cv2.circle(m, (45, 60), 35, 255, -1)
    cv2.line(m, (70, 60), (leg_end, 60), 255, 5)
    return m


def _components(mask: np.ndarray) -> int:
    return cv2.connectedComponents((mask > 0).astype(np.uint8), connectivity=8)[0] - 1


def test_a_broken_off_tip_is_kept_and_bridged_a_far_speck_dropped():
    m = _animal()
    m[:, 157:160] = 0  # a 3 px crack, and beyond it the thin end of the leg
    m[55:66, 160:175] = 0
    cv2.line(m, (161, 60), (172, 60), 255, 3)
    cv2.circle(m, (180, 15), 2, 255, -1)  # a speck of dust far from the animal
    cfg = SilhouetteConfig()
    out = clean_mask(m, cfg)
    assert _components(out) == 1
    assert out[60, 170] and not out[15, 180]
    # the leg's skeleton ends at the true end, not at the crack
    ends = dce_skeleton(out, 8).endpoints
    assert np.min(np.linalg.norm(ends - [172, 60], axis=1)) <= 3.0
    # without the attachment the piece is lost (the leg ends at the crack)
    lost = clean_mask(m, dataclasses.replace(cfg, attach_px=0))
    assert not lost[60, 170] and lost[60, 150]


def test_a_tip_broken_twice_is_attached_through_its_middle_piece():
    m = _animal()
    m[:, 145:148] = 0
    m[:, 157:160] = 0
    out = clean_mask(m, SilhouetteConfig())
    assert _components(out) == 1
    assert out[60, 140] and out[60, 152] and out[60, 168]


def test_one_pixel_hairs_go_and_the_leg_stays():
    m = _animal()
    for x in range(85, 160, 8):
        cv2.line(m, (x, 58), (x + 3, 50), 255, 1)
    out = clean_mask(m, SilhouetteConfig())
    assert not out[51, 88:165].any()
    assert out[60, 82:168].all()


def _ragged_tip(middle: bool) -> np.ndarray:
    """The animal with a 4-px-wide tip ending at x = 176 whose edge rows lost every other
    pixel (and, with ``middle``, its middle rows every third): a key torn by 1 px noise."""
    m = _animal(leg_end=150)
    m[59:63, 150:177] = 255
    m[59, 150:177:2] = 0
    m[62, 151:177:2] = 0
    if middle:
        m[60, 153:177:3] = 0
        m[61, 154:177:3] = 0
    return m


def _end_error(mask: np.ndarray, outline: np.ndarray | None = None) -> float:
    ends = dce_skeleton(mask, 8, outline=outline).endpoints
    return float(np.min(np.linalg.norm(ends - [176.0, 60.5], axis=1)))


def test_the_majority_vote_keeps_a_torn_tip_that_an_opening_cuts():
    key = _ragged_tip(middle=True)
    voted = clean_mask(key, SilhouetteConfig())
    assert voted[60:62, 150:174].any(axis=0).all()
    assert _end_error(voted, key_outline(key, voted)) <= 3.0
    opened = clean_mask(key, SilhouetteConfig(smooth_px=0.0, open_px=1))
    assert not opened[59:63, 155:177].any()
    assert _end_error(opened) > 10.0


def test_the_tip_end_is_placed_against_the_key_outline():
    key = _ragged_tip(middle=False)
    voted = clean_mask(key, SilhouetteConfig())
    outline = key_outline(key, voted)
    # the vote shaved the tip's ragged edge rows and its end; the outline has them back
    assert not voted[59, 160:177].any() and not voted[59:63, 176].any()
    assert outline[59, 161:177:2].all() and outline[59:63, 176].any()
    on_outline, on_mask = _end_error(voted, outline), _end_error(voted)
    assert on_outline <= 1.0 and on_outline < on_mask


def test_the_key_outline_takes_back_only_what_touches_the_silhouette():
    key = _animal()
    key[60, 172] = 255  # a pixel at the leg's end
    key[60, 176] = 255  # a speck 3 px beyond it
    cleaned = clean_mask(key, SilhouetteConfig())
    outline = key_outline(key, cleaned)
    assert outline[60, 172] and not outline[60, 176] and not cleaned[60, 176]
    assert (outline >= cleaned).all()


def test_chroma_key_cuts_a_dark_animal_from_the_blue_box():
    img = np.zeros((60, 80, 3), np.uint8)
    img[:] = (200, 90, 40)  # BGR blue
    img[20:40, 30:50] = (40, 50, 60)  # dark brown animal
    mask = chroma_key(img, 0.45, 25.0)
    assert mask[20:40, 30:50].all() and mask.sum() == 400
