"""Packing detections (cams, instants, corners, 2) into the views a bundle adjustment reads."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jaxpose.calib.bundle import BundleData


def view_index(corners: np.ndarray, min_corners: int) -> tuple[np.ndarray, np.ndarray]:
    """``(cam, instant)`` of every view with at least ``min_corners`` corners."""
    count = np.sum(np.all(np.isfinite(corners), axis=-1), axis=-1)
    cam, inst = np.nonzero(count >= min_corners)
    return cam, inst


def pack_views(
    corners: np.ndarray,
    board_points: np.ndarray,
    min_corners: int = 4,
    view_mask: np.ndarray | None = None,
    fisheye: np.ndarray | None = None,
) -> tuple[BundleData, np.ndarray, np.ndarray]:
    """A :class:`BundleData` of the views of ``corners`` (NaN = unseen).

    Args:
        corners: ``(cams, instants, n_corners, 2)`` pixels.
        board_points: ``(n_corners, 3)`` mm.
        min_corners: fewest corners for a view to be packed.
        view_mask: optional ``(cams, instants, n_corners)`` bool of corners to use.
        fisheye: optional ``(cams,)`` lens flags (a rig's ``fisheye``); default all pinhole.

    Returns:
        The data (board index = instant index) and the ``(cam, instant)`` of each view.
    """
    n_cams, n_inst = corners.shape[:2]
    cam, inst = view_index(corners, min_corners)
    obs = corners[cam, inst]
    mask = np.all(np.isfinite(obs), axis=-1)
    if view_mask is not None:
        mask &= view_mask[cam, inst]
    data = BundleData(
        jnp.asarray(board_points, dtype=float),
        jnp.asarray(cam, dtype=jnp.int32),
        jnp.asarray(inst, dtype=jnp.int32),
        jnp.asarray(np.where(mask[..., None], obs, 0.0), dtype=float),
        jnp.asarray(mask, dtype=float),
        int(n_cams),
        int(n_inst),
        jnp.zeros(n_cams) if fisheye is None else jnp.asarray(fisheye, dtype=float).reshape(n_cams),
    )
    return data, cam, inst


def with_mask(data: BundleData, mask: np.ndarray) -> BundleData:
    """The same views with another corner mask (same shapes: no recompilation)."""
    return BundleData(
        data.board_points,
        data.view_cam,
        data.view_board,
        data.corners,
        jnp.asarray(mask, dtype=float),
        data.n_cams,
        data.n_boards,
        data.cam_fisheye,
    )
