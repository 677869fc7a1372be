"""Symmetries of a board: corner relabellings that leave the printed grid unchanged.

A detector cannot tell which end of a plain chessboard is its first corner, and a board seen
through glass from behind appears mirrored, which for a planar grid is the board turned over
(a 180° rotation about an in-plane axis). Each symmetry is a permutation ``perm`` of the corner
indices with a rigid map ``F`` of the board frame such that ``points[perm] = F(points)``.
*Correcting* a view by a symmetry means: its corners become ``corners[perm]`` and its solvePnP
pose ``T'`` becomes ``T' ∘ F`` (the pose solvePnP gives for the relabelled corners).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jaxpose.geometry.align import umeyama
from jaxpose.io.session import BoardSpec


@dataclass(frozen=True)
class Symmetry:
    """One relabelling: ``points[perm] == points @ rotation.T + translation``."""

    name: str
    perm: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray


def board_symmetries(spec: BoardSpec, points: np.ndarray) -> list[Symmetry]:
    """The relabellings a detection may have made (identity first).

    ChArUco corners carry ids: identity only. A chessboard of ``cols x rows`` inner corners:
    identity, the 180° turn and the two mirrors (turned-over board); a square grid adds the four
    transposing ones.
    """
    if spec.kind == "charuco":
        cands = [("identity", np.arange(len(points)))]
    else:
        cols, rows = spec.inner_corners
        jj, ii = np.mgrid[0:rows, 0:cols]
        ii, jj = ii.ravel(), jj.ravel()
        maps = {
            "identity": (ii, jj),
            "turn180": (cols - 1 - ii, rows - 1 - jj),
            "mirror_x": (cols - 1 - ii, jj),
            "mirror_y": (ii, rows - 1 - jj),
        }
        if cols == rows:
            maps.update(
                {
                    "transpose": (jj, ii),
                    "turn90": (jj, cols - 1 - ii),
                    "turn270": (rows - 1 - jj, ii),
                    "antitranspose": (rows - 1 - jj, cols - 1 - ii),
                }
            )
        cands = [(name, j * cols + i) for name, (i, j) in maps.items()]
    out = []
    for name, perm in cands:
        fit = umeyama(points, points[perm], with_scale=False)
        rot, t = fit.rotation, fit.translation
        if np.allclose(points @ rot.T + t, points[perm], atol=1e-6 * (1 + np.abs(points).max())):
            out.append(Symmetry(name, np.asarray(perm), rot, t))
    return out
