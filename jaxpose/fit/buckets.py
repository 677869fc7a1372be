"""Frame-count buckets: a sequence's frame axis padded to one of a few fixed lengths, so that
sessions of any length and a run's last, shorter chunk reuse one compiled tracking loop.

The lengths are the tracking loop's default chunk (25 frames) times 1, 1.5, 2, 3, 4, 6, …:
a sequence is padded by at most half its length (a third above 25 frames), and the default
chunk, a session shorter than it and a chunk remainder all run the 25-frame loop.
"""

from __future__ import annotations

import math

import jax
import numpy as np

SMALLEST = 25
"""The shortest bucket: ``[track] chunk_size``'s default (a shorter sequence is padded to it)."""


def frame_bucket(n_frames: int) -> int:
    """The padded length of a sequence of ``n_frames``: the smallest of 25·2ᵏ and 37.5·2ᵏ
    (rounded up) that holds it."""
    if n_frames <= SMALLEST:
        return SMALLEST
    k = max(0, math.floor(math.log2(n_frames / SMALLEST)) - 1)
    while True:
        for size in (SMALLEST * 2**k, math.ceil(1.5 * SMALLEST * 2**k)):
            if size >= n_frames:
                return size
        k += 1


def pad_frames(tree, length: int):
    """Every array of ``tree`` (leading frame axis) padded to ``length`` by repeating its last
    frame (host arrays: no compiled op per length). A causal loop's outputs for the real frames
    do not depend on the frames after them, so the pad needs no mask: it is dropped."""

    def pad(x):
        x = np.asarray(x)
        extra = length - x.shape[0]
        if extra <= 0:
            return x
        return np.concatenate([x, np.broadcast_to(x[-1:], (extra, *x.shape[1:]))])

    return jax.tree.map(pad, tree)


def first_frames(tree, n_frames: int):
    """The first ``n_frames`` of every array of ``tree`` (sliced on the host, as device arrays)."""
    return jax.tree.map(lambda x: jax.device_put(np.asarray(x)[:n_frames]), tree)
