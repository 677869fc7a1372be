"""A generator config's board corners without images: the rig's true lenses, the planned board
poses, the corners projected and disturbed by Gaussian noise (for calibration tests and
benchmarks that need the truth of a rendered session but not its rendering)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jaxpose.geometry.camera import Camera
from jaxpose.synth.boards import board_corners_local, corner_views, plan_board_poses
from jaxpose.synth.config import SynthConfig
from jaxpose.synth.rays import cameras_from_arrays
from jaxpose.synth.rig import make_rig, rig_arrays, scale_rig

# a view counts where the planner counts it: every corner inside, the board within 72 degrees
# of facing the camera
_MIN_COS = float(np.cos(np.radians(72.0)))


@dataclass(frozen=True)
class BoardCorners:
    """Truth and noisy corners, in the written session's units (mm times ``scale``).

    Attributes:
        rig: the true rig (as ``truth/calibration.toml`` holds it).
        board_points: ``(n_corners, 3)`` mm.
        corners: ``(cams, instants, n_corners, 2)`` px, NaN where the view does not count.
    """

    rig: Camera
    board_points: np.ndarray
    corners: np.ndarray


def board_corners(cfg: SynthConfig, seed: int, noise_px: float) -> BoardCorners:
    """The corners the generator's board images of ``seed`` show, with ``noise_px`` of
    Gaussian noise per coordinate (the board need not be rendered)."""
    rig = make_rig(cfg, seed)
    cams = cameras_from_arrays(rig_arrays(rig), rig.sizes)
    boards = plan_board_poses(cfg, cams, seed)
    local = board_corners_local(cfg)
    rng = np.random.default_rng([seed, 505])
    n_inst = len(boards.rotation)
    corners = np.full((len(cams), n_inst, len(local), 2), np.nan)
    for k in range(n_inst):
        px, inside, cos = corner_views(cams, boards.rotation[k], boards.translation[k], local)
        facing = np.abs(cos) if cfg.board.both_sides else cos
        good = inside.all(axis=1) & (facing > _MIN_COS)
        corners[good, k] = px[good] + rng.normal(0.0, noise_px, px[good].shape)
    return BoardCorners(scale_rig(rig, cfg.scale), local * cfg.scale, corners)
