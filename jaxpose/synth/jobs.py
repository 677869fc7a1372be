"""Rendering jobs run in worker processes: one camera's video frames or board images.

Workers never touch JAX: the scene travels as numpy arrays. Ray maps are computed once per
camera (as jobs of their own) and shared through memory-mapped files in a scratch folder.
Every image gets its own random stream (seed, camera, instant), so the output does not
depend on how the work is split.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from jaxpose.io.atomic import atomic_path
from jaxpose.synth.compose import NoiseBank, add_hairs, background, finish, jitter_outline
from jaxpose.synth.config import SynthConfig
from jaxpose.synth.rays import CameraNp, pixel_rays
from jaxpose.synth.render_animal import FrameGeometry, joint_visibility, render_animal
from jaxpose.synth.render_board import render_board

# Huffman-only PNG with the SUB filter: about as small as full deflate on images with sensor
# noise, and several times faster
PNG_PARAMS = [
    cv2.IMWRITE_PNG_COMPRESSION,
    1,
    cv2.IMWRITE_PNG_STRATEGY,
    cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY,
    cv2.IMWRITE_PNG_FILTER,
    cv2.IMWRITE_PNG_FILTER_SUB,
]


@dataclass(frozen=True)
class Scene:
    """Everything a worker needs (picklable, numpy only)."""

    cfg: SynthConfig
    cameras: tuple[CameraNp, ...]
    names: tuple[str, ...]
    seed: int
    joints: np.ndarray  # (frames, 8, 5, 3)
    radii: np.ndarray  # (frames, 8, 5)
    hidden: np.ndarray  # (frames, 8)
    pedipalps: np.ndarray  # (frames, 2, 4, 3)
    body_position: np.ndarray
    body_rotation: np.ndarray
    reference: np.ndarray  # (frames, 2, 3)
    board_rotation: np.ndarray  # (instants, 3, 3)
    board_translation: np.ndarray
    out: Path
    scratch: Path

    def geometry(self, f: int) -> FrameGeometry:
        return FrameGeometry(
            self.joints[f],
            self.radii[f],
            self.hidden[f],
            self.pedipalps[f],
            self.body_position[f],
            self.body_rotation[f],
        )


_SCENE: Scene | None = None
_RAYS: dict[tuple[int, int], np.ndarray] = {}
_BACKDROPS: dict[int, np.ndarray] = {}
_NOISE: dict[int, NoiseBank] = {}


def init_worker(scene: Scene) -> None:
    """Process-pool initializer: keep the scene in this process."""
    global _SCENE
    _SCENE = scene
    _RAYS.clear()
    _BACKDROPS.clear()
    _NOISE.clear()
    cv2.setNumThreads(1)


def release_worker() -> None:
    """Drop the scene and the caches (ray maps are tens of MB a camera) of this process."""
    global _SCENE
    _SCENE = None
    _RAYS.clear()
    _BACKDROPS.clear()
    _NOISE.clear()


def _ray_file(scene: Scene, cam: int, ss: int) -> Path:
    return scene.scratch / f"rays_{cam}_{ss}.npy"


def ray_job(cam: int, ss: int) -> None:
    """Compute one camera's ray map into the scratch folder."""
    scene = _SCENE
    np.save(_ray_file(scene, cam, ss), pixel_rays(scene.cameras[cam], ss))


def _rays(cam: int, ss: int) -> np.ndarray:
    key = (cam, ss)
    if key not in _RAYS:
        path = _ray_file(_SCENE, cam, ss)
        _RAYS[key] = (
            np.load(path, mmap_mode="r") if path.exists() else pixel_rays(_SCENE.cameras[cam], ss)
        )
    return _RAYS[key]


def _backdrop(cam: int) -> np.ndarray:
    if cam not in _BACKDROPS:
        _BACKDROPS[cam] = background(_SCENE.cameras[cam].size, _SCENE.cfg, _SCENE.seed * 31 + cam)
    return _BACKDROPS[cam]


def _noise(cam: int) -> NoiseBank:
    if cam not in _NOISE:
        cfg = _SCENE.cfg
        _NOISE[cam] = NoiseBank(
            _SCENE.cameras[cam].size, cfg.noise.sensor_sigma, _SCENE.seed * 37 + cam
        )
    return _NOISE[cam]


def _defect(scene: Scene, cam: int, index: int) -> str | None:
    for b in scene.cfg.noise.bad_frames:
        if b.camera == scene.names[cam] and b.start <= index < b.stop:
            return b.kind
    return None


def _write_png(path: Path, image: np.ndarray) -> None:
    ok, buf = cv2.imencode(".png", image, PNG_PARAMS)
    if not ok:
        raise OSError(f"could not encode {path}")
    # atomic rename without fsync: the whole session folder is moved into place at the end
    with atomic_path(path) as tmp:
        tmp.write_bytes(buf.tobytes())


def render_frame(scene: Scene, cam: int, f: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """One video frame of one camera: the image and what it shows (visibility, silhouette)."""
    cfg = scene.cfg
    camera = scene.cameras[cam]
    ss = cfg.render.supersample
    geo = scene.geometry(f)
    layer = render_animal(camera, _rays(cam, ss), ss, geo, cfg)
    j2, jv, r2, rv = joint_visibility(camera, layer, ss, geo, scene.reference[f])
    color, alpha = layer.full()
    rng = np.random.default_rng([scene.seed, cam, f, 1])
    x0, y0 = layer.origin
    # outline jitter and hairs reach a few pixels beyond the rendered crop
    reach = int(np.ceil(3 * cfg.noise.boundary_px + max(cfg.noise.hair_length_px))) + 2
    region = (
        x0 - reach,
        y0 - reach,
        x0 + layer.alpha.shape[1] + reach,
        y0 + layer.alpha.shape[0] + reach,
    )
    if cfg.noise.boundary_px > 0:
        color, alpha = jitter_outline(
            color, alpha, cfg.noise.boundary_px, rng, cfg.noise.boundary_scale_px
        )
    if cfg.noise.hairs > 0:
        color, alpha = add_hairs(
            color, alpha, cfg.noise.hairs, cfg.noise.hair_length_px, cfg.render.leg_bgr, rng
        )
    image = finish(_backdrop(cam), color, alpha, cfg, rng, region, _noise(cam))
    info = {
        "joints_2d": j2,
        "visible": jv,
        "reference_2d": r2,
        "reference_visible": rv,
        "area": np.float64(alpha.sum()),
    }
    return image, info


def frame_visibility(cam: int, f: int) -> dict[str, np.ndarray]:
    """What camera ``cam`` shows of frame ``f`` (the depth buffer only; no image is made)."""
    scene = _SCENE
    ss = scene.cfg.render.supersample
    geo = scene.geometry(f)
    layer = render_animal(scene.cameras[cam], _rays(cam, ss), ss, geo, scene.cfg)
    j2, jv, r2, rv = joint_visibility(scene.cameras[cam], layer, ss, geo, scene.reference[f])
    if _defect(scene, cam, f) == "black":
        jv[:] = False
        rv[:] = False
    return {"joints_2d": j2, "visible": jv, "reference_2d": r2, "reference_visible": rv}


def video_job(cam: int, frames: list[int]) -> dict[str, np.ndarray]:
    """Render and write ``videos/<cam>/NNNNNN.png`` for ``frames``; return what each shows."""
    scene = _SCENE
    folder = scene.out / "videos" / scene.names[cam]
    infos = []
    for f in frames:
        image, info = render_frame(scene, cam, f)
        defect = _defect(scene, cam, f)
        if defect == "black":
            image = np.zeros_like(image)
            info["visible"][:] = False
            info["reference_visible"][:] = False
        if defect != "missing":
            _write_png(folder / f"{f:06d}.png", image)
        infos.append(info)
    return {k: np.stack([i[k] for i in infos]) for k in infos[0]} | {"frames": np.array(frames)}


def render_board_image(scene: Scene, cam: int, k: int) -> np.ndarray:
    """Board instant ``k`` seen by camera ``cam`` (blank backdrop if the board is not in view)."""
    cfg = scene.cfg
    img, region = render_board(
        scene.cameras[cam],
        _rays(cam, 1),
        scene.board_rotation[k],
        scene.board_translation[k],
        cfg,
        _backdrop(cam),
    )
    rng = np.random.default_rng([scene.seed, cam, k, 2])
    return finish(img, None, None, cfg, rng, region, _noise(cam))


def board_job(cam: int, instants: list[int]) -> int:
    """Render and write ``calibration/<cam>/NNNN.png`` for the given instants."""
    scene = _SCENE
    folder = scene.out / "calibration" / scene.names[cam]
    for k in instants:
        _write_png(folder / f"{k:04d}.png", render_board_image(scene, cam, k))
    return len(instants)
