"""Detector-like errors on 2D labels that are exact projections (labels made in 3D, as
Label3D's): jitter, missing points and confident outliers, with a fixed seed.

``experiments/bench_skeleton_dannce.py`` draws its 2D with this function, so an imported
session and the benchmark see the same 2D for the same seed.
"""

from __future__ import annotations

import numpy as np


def noisy_labels(
    points_2d: np.ndarray,
    seed: int,
    *,
    noise_px: float = 1.0,
    missing: float = 0.05,
    outliers: float = 0.02,
) -> tuple[np.ndarray, np.ndarray]:
    """``(samples, cams, points, 2)`` px with Gaussian jitter (``noise_px``), a fraction
    ``missing`` set NaN and a fraction ``outliers`` placed on another point's label of the same
    view (a swapped part); returns the noisy labels and the outlier mask."""
    rng = np.random.default_rng(seed)
    uv = points_2d + rng.normal(0.0, noise_px, points_2d.shape)
    n_s, n_c, n_k, _ = uv.shape
    gone = rng.random((n_s, n_c, n_k)) < missing
    bad = (rng.random((n_s, n_c, n_k)) < outliers) & ~gone
    other = (np.arange(n_k)[None, None, :] + rng.integers(1, n_k, (n_s, n_c, n_k))) % n_k
    swapped = np.take_along_axis(uv, other[..., None].repeat(2, -1), axis=2)
    uv = np.where(bad[..., None], swapped, uv)
    uv[gone] = np.nan
    return uv, bad
