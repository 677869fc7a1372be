"""Error statistics of poses against truth: per joint, per leg, overall (mm).

The numbers that the evaluation, its tables and the figures show; pure NumPy.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def error_stats(values: np.ndarray) -> dict[str, float]:
    v = values[np.isfinite(values)]
    if v.size == 0:
        return {
            "mean": float("nan"),
            "median": float("nan"),
            "p95": float("nan"),
            "max": float("nan"),
            "n": 0,
        }
    return {
        "mean": float(v.mean()),
        "median": float(np.median(v)),
        "p95": float(np.percentile(v, 95)),
        "max": float(v.max()),
        "n": int(v.size),
    }


def error_summary(errors: np.ndarray, legs: tuple[str, ...]) -> dict[str, Any]:
    """Mean, median, p95, max of joint errors (frames, legs, J) overall, per leg, per joint."""
    out = error_stats(errors)
    out["per_leg"] = {leg: error_stats(errors[:, i]) for i, leg in enumerate(legs)}
    out["per_joint"] = {str(j): error_stats(errors[:, :, j]) for j in range(errors.shape[2])}
    out["frames_lost"] = int(np.sum(~np.all(np.isfinite(errors), axis=(1, 2))))
    return out


def joint_errors(pred: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Euclidean distance per frame, leg and joint (NaN where either side is unknown)."""
    n = min(len(pred), len(truth))
    return np.linalg.norm(pred[:n] - truth[:n], axis=-1)
