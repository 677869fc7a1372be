"""The maps the fit reads from a view: exact L2 distance to the skeleton and to the
silhouette, and the nearest skeleton pixel."""

from __future__ import annotations

import cv2
import numpy as np


def distance_maps(
    skeleton: np.ndarray, mask: np.ndarray, nearest: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Exact L2 distance to the skeleton and to the silhouette, and the nearest skeleton pixel.

    The distances are OpenCV's exact transform (``DIST_MASK_PRECISE``). The nearest pixel comes
    from ``distanceTransformWithLabels`` (OpenCV has no exact labelled variant; its 5x5 mask
    picks a pixel at most a fraction of a pixel farther than the nearest one); None when
    ``nearest`` is False.
    """
    src = np.bitwise_xor(skeleton.view(np.uint8), 1)
    skel_dt = cv2.distanceTransform(src, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    outside = cv2.compare(mask, 0, cv2.CMP_EQ)
    sil_dt = cv2.distanceTransform(outside, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    if not nearest:
        return skel_dt, sil_dt, None
    _, labels = cv2.distanceTransformWithLabels(src, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
    ys, xs = np.nonzero(skeleton)
    lut = np.full((int(labels.max()) + 1, 2), -1, np.int16)
    lut[labels[ys, xs]] = np.stack([xs, ys], axis=1)
    return skel_dt, sil_dt, np.take(lut, labels, axis=0)
