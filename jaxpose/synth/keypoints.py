"""Synthetic 2D keypoints: the truth's projections with the errors a pose network makes.

``detect`` turns true projections into detections (px jitter, missing points, confident
outliers, left/right legs swapped; see :class:`~jaxpose.synth.config.KeypointNoise`);
``write_dlc_csv`` writes one camera's detections in DeepLabCut's CSV layout (header rows
scorer, bodyparts, coords; one row a frame; x, y, likelihood per body part), the layout
``jaxpose.io.keypoints`` reads. Body parts are named ``<leg>_j<k>``, k = 0 (root) .. tip.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jaxpose.io.atomic import write_text
from jaxpose.synth.config import LEGS, KeypointNoise, SynthConfig, camera_names

# what happened to each detection (truth/keypoints.npz ``kind``)
GOOD, MISSING, OUTLIER, OUTSIDE = 0, 1, 2, 3
SCORER = "jaxpose_synth"
MISSING_LIKELIHOOD = (0.0, 0.2)


@dataclass(frozen=True)
class Detections:
    """A network's output for every view and frame.

    Attributes:
        points: ``(cams, frames, legs, J, 2)`` px, always inside the image (as a network writes).
        likelihood: ``(cams, frames, legs, J)`` in [0, 1].
        kind: ``(cams, frames, legs, J)`` int8: GOOD, MISSING, OUTLIER or OUTSIDE.
        swapped: ``(cams, frames, legs)`` bool: this leg's row holds its partner leg's joints.
    """

    points: np.ndarray
    likelihood: np.ndarray
    kind: np.ndarray
    swapped: np.ndarray

    def kept(self, min_likelihood: float = 0.5) -> np.ndarray:
        """The points a reader keeps (NaN below ``min_likelihood``)."""
        keep = self.likelihood >= min_likelihood
        return np.where(keep[..., None], self.points, np.nan)


def mirror_partners(legs: tuple[str, ...]) -> np.ndarray:
    """Index of each leg's mirror leg (``L2`` <-> ``R2``); a leg without one is its own."""
    flip = {"L": "R", "R": "L"}
    out = np.arange(len(legs))
    for i, leg in enumerate(legs):
        mirror = flip.get(leg[:1], "") + leg[1:]
        if leg[:1] in flip and mirror in legs:
            out[i] = legs.index(mirror)
    return out


def detect(
    joints_2d: np.ndarray,
    image_sizes: np.ndarray,
    noise: KeypointNoise,
    rng: np.random.Generator,
    partners: np.ndarray | None = None,
    unseen: np.ndarray | None = None,
) -> Detections:
    """Noisy detections from true projections.

    Args:
        joints_2d: ``(cams, frames, legs, J, 2)`` true projections (px).
        image_sizes: ``(cams, 2)`` width, height.
        noise: the error model.
        rng: the random stream (seeded by the caller).
        partners: ``(legs,)`` the leg each leg is swapped with (default: none swapped).
        unseen: ``(cams, frames, legs)`` legs a view does not show at all (a black frame, a leg
            left out of the images): detected nowhere, written with a low likelihood.
    """
    uv = np.array(joints_2d, dtype=float)
    n_cams, n_frames, n_legs = uv.shape[:3]
    shape = uv.shape[:-1]
    swapped = np.zeros((n_cams, n_frames, n_legs), bool)
    if partners is not None and noise.swap > 0:
        partners = np.asarray(partners)
        first = np.arange(n_legs) < partners  # one draw per pair
        draw = rng.random((n_cams, n_frames, n_legs)) < noise.swap
        pair = draw & first
        swapped = pair | pair[..., partners]
        uv = np.where(swapped[..., None, None], uv[:, :, partners], uv)
    uv = uv + rng.normal(0.0, noise.jitter_px, uv.shape)
    kind = np.full(shape, GOOD, np.int8)
    outlier = rng.random(shape) < noise.outliers
    angle = rng.uniform(0.0, 2.0 * np.pi, shape)
    radius = rng.uniform(*noise.outlier_px, shape)
    offset = np.stack([np.cos(angle), np.sin(angle)], -1) * radius[..., None]
    uv = np.where(outlier[..., None], uv + offset, uv)
    kind[outlier] = OUTLIER
    missing = rng.random(shape) < noise.missing
    kind[missing] = MISSING
    likelihood = rng.uniform(*noise.likelihood, shape)
    low = rng.uniform(*MISSING_LIKELIHOOD, shape)
    size = np.asarray(image_sizes, dtype=float)[:, None, None, None, :]
    true_inside = np.all((joints_2d >= 0) & (joints_2d <= size - 1), axis=-1)
    kind[~true_inside] = OUTSIDE
    if unseen is not None:
        kind[np.broadcast_to(np.asarray(unseen)[..., None], shape)] = MISSING
    likelihood = np.where(kind == MISSING, low, likelihood)
    likelihood = np.where(kind == OUTSIDE, low, likelihood)
    # a network answers inside the image; an outlier thrown beyond the border stays on it
    uv = np.clip(np.nan_to_num(uv, nan=0.0), 0.0, size - 1)
    return Detections(uv, likelihood, kind, swapped)


def part_names(legs: tuple[str, ...], n_joints: int) -> dict[str, list[str]]:
    """The body part names of each leg, root to tip (session.toml ``[keypoints]``)."""
    return {leg: [f"{leg}_j{k}" for k in range(n_joints)] for leg in legs}


def dlc_csv_text(points: np.ndarray, likelihood: np.ndarray, parts: list[str]) -> str:
    """DeepLabCut CSV text of one camera: ``points (frames, parts, 2)``, ``likelihood``."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["scorer"] + [SCORER] * (3 * len(parts)))
    w.writerow(["bodyparts"] + [p for p in parts for _ in range(3)])
    w.writerow(["coords"] + ["x", "y", "likelihood"] * len(parts))
    for f in range(points.shape[0]):
        row = [str(f)]
        for p in range(len(parts)):
            x, y = points[f, p]
            row += [f"{x:.3f}", f"{y:.3f}", f"{likelihood[f, p]:.4f}"]
        w.writerow(row)
    return buf.getvalue()


def body_part_names(n_points: int) -> list[str]:
    """The body part names of the body's reference marks (session.toml ``[keypoints] body``)."""
    return [f"body_{k}" for k in range(n_points)]


def write_keypoint_files(
    folder: Path,
    cameras: tuple[str, ...],
    detections: Detections,
    legs: tuple[str, ...],
    body: Detections | None = None,
) -> list[Path]:
    """``folder/<camera>.csv`` for every camera, the legs' body parts then the body points'
    (``body``: detections of the marks, one "leg" of the marks); returns the paths."""
    n_cams, n_frames, n_legs, n_joints = detections.likelihood.shape
    names = part_names(legs, n_joints)
    parts = [p for leg in legs for p in names[leg]]
    n_body = 0 if body is None else body.likelihood.shape[-1]
    parts += body_part_names(n_body)
    paths = []
    for c, cam in enumerate(cameras):
        pts = detections.points[c].reshape(n_frames, n_legs * n_joints, 2)
        like = detections.likelihood[c].reshape(n_frames, n_legs * n_joints)
        if n_body:
            pts = np.concatenate([pts, body.points[c].reshape(n_frames, n_body, 2)], axis=1)
            like = np.concatenate([like, body.likelihood[c].reshape(n_frames, n_body)], axis=1)
        paths.append(write_text(folder / f"{cam}.csv", dlc_csv_text(pts, like, parts)))
    return paths


__all__ = [
    "Detections",
    "GOOD",
    "MISSING",
    "OUTLIER",
    "OUTSIDE",
    "KeypointScene",
    "detect",
    "dlc_csv_text",
    "keypoint_scene",
    "mirror_partners",
    "body_part_names",
    "network_body_detections",
    "network_detections",
    "part_names",
    "write_keypoint_files",
]


def _bad_views(cfg: SynthConfig, n_cams: int, n_frames: int) -> np.ndarray:
    """``(cams, frames)``: the views and frames ``noise.bad_frames`` blanks (nothing seen)."""
    out = np.zeros((n_cams, n_frames), bool)
    names = camera_names(cfg)
    for b in cfg.noise.bad_frames:
        out[names.index(b.camera), b.start : b.stop] = True
    return out


def network_detections(
    cfg: SynthConfig, joints_2d: np.ndarray, image_sizes: np.ndarray, hidden: np.ndarray, seed: int
) -> Detections:
    """A session's detections: ``detect`` with its ``[keypoints]`` noise and random stream,
    left/right mirror legs swapped, nothing seen of hidden legs (``(frames, legs)``) or in the
    views and frames of ``noise.bad_frames``."""
    n_cams = joints_2d.shape[0]
    unseen = np.asarray(hidden, bool)[None] | _bad_views(cfg, n_cams, hidden.shape[0])[..., None]
    rng = np.random.default_rng([seed, 606])
    return detect(joints_2d, image_sizes, cfg.keypoints, rng, mirror_partners(LEGS), unseen)


def network_body_detections(
    cfg: SynthConfig, reference_2d: np.ndarray, image_sizes: np.ndarray, seed: int
) -> Detections:
    """The body's reference marks ``(cams, frames, n_ref, 2)`` as a network detects them
    (the legs' noise, nothing swapped, nothing seen in the views and frames of
    ``noise.bad_frames``), as one "leg" of ``n_ref`` points."""
    unseen = _bad_views(cfg, *reference_2d.shape[:2])[..., None]
    rng = np.random.default_rng([seed, 607])
    return detect(reference_2d[:, :, None], image_sizes, cfg.keypoints, rng, None, unseen)


@dataclass(frozen=True)
class KeypointScene:
    """A walk's truth and its detections, as a keypoints session holds them (nothing written).

    Attributes:
        rig: the true rig (a Camera Module, scaled).
        joints: ``(frames, legs, J, 3)`` mm (scaled).
        joints_2d: ``(cams, frames, legs, J, 2)`` true projections.
        detections: what ``keypoints/<camera>.csv`` would hold.
    """

    rig: object
    joints: np.ndarray
    joints_2d: np.ndarray
    detections: Detections


def keypoint_scene(frames: int, seed: int = 0, config=None, overrides=None) -> KeypointScene:
    """The truth and detections that ``write_synthetic_session`` with keypoints would write
    for the same arguments (same rig, walk and noise), in memory (for benchmarks)."""
    from jaxpose.synth.animal import hidden_legs, simulate_walk
    from jaxpose.synth.config import load_config
    from jaxpose.synth.rays import cameras_from_arrays
    from jaxpose.synth.rig import make_rig, rig_arrays, scale_rig

    cfg = load_config(config, overrides)
    rig = make_rig(cfg, seed)
    cameras = cameras_from_arrays(rig_arrays(rig), rig.sizes)
    joints = simulate_walk(frames, seed, cfg).joints
    uv = np.stack(
        [c.project(joints.reshape(-1, 3)).reshape(joints.shape[:-1] + (2,)) for c in cameras]
    )
    sizes = np.array([c.size for c in cameras])
    det = network_detections(cfg, uv, sizes, hidden_legs(cfg, frames), seed)
    return KeypointScene(scale_rig(rig, cfg.scale), joints * cfg.scale, uv, det)
