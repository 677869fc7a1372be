"""Mask cleanup: hairs and specks go, broken-off leg tips come back attached."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from jaxpose.vision.config import SilhouetteConfig
from jaxpose.vision.silhouette import chroma_key, clean_mask
from jaxpose.vision.skeleton import dce_skeleton


def _animal() -> np.ndarray:
    """A body disc and one leg 5 px wide; uint8 0/255."""
    m = np.zeros((120, 200), np.uint8)
    cv2.circle(m, (45, 60), 35, 255, -1)
    cv2.line(m, (70, 60), (170, 60), 255, 5)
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


def test_chroma_key_cuts_a_dark_animal_from_the_blue_box():
    img = np.zeros((60, 80, 3), np.uint8)
    img[:] = (200, 90, 40)  # BGR blue
    img[20:40, 30:50] = (40, 50, 60)  # dark brown animal
    mask = chroma_key(img, 0.45, 25.0)
    assert mask[20:40, 30:50].all() and mask.sum() == 400
