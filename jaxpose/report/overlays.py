"""Reprojected skeletons drawn on the recording: a few PNG frames and one MP4 per camera."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from jaxpose.io.atomic import write_image
from jaxpose.io.session import IMAGE_SUFFIXES, Session

# BGR, one per leg (cycled): left legs warm, right legs cool
LEG_COLOURS = (
    (40, 40, 230),
    (40, 140, 250),
    (40, 220, 250),
    (120, 230, 120),
    (250, 160, 40),
    (250, 80, 160),
    (200, 60, 250),
    (230, 230, 230),
)


def project_joints(rig, joints: np.ndarray) -> np.ndarray:
    """Pixels ``(cams, frames, legs, J, 2)`` of joints ``(frames, legs, J, 3)``; NaN stays NaN.

    Points behind a camera are NaN as well (they would otherwise project mirrored).
    """
    import jax

    from jaxpose.geometry import depth, project_rig

    flat = np.asarray(joints, float).reshape(-1, 3)
    finite = np.all(np.isfinite(flat), axis=1)
    safe = np.where(finite[:, None], flat, 0.0)
    # one compiled call for every camera and frame (eager op-by-op dispatch is far slower)
    px = np.array(jax.jit(project_rig)(rig, safe))
    z = np.asarray(jax.jit(jax.vmap(depth, in_axes=(0, None)))(rig, safe))
    px[~finite[None] | (z <= 0)] = np.nan
    return px.reshape((rig.n_cams,) + joints.shape[:-1] + (2,))


def draw_skeleton(image: np.ndarray, points: np.ndarray, label: str | None = None) -> np.ndarray:
    """Draw legs ``(legs, J, 2)`` px on a copy of a BGR (or gray) image."""
    import cv2

    canvas = image.copy() if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    shift = 4  # sub-pixel drawing: coordinates in 1/16 px
    scale = 1 << shift
    for leg, pts in enumerate(points):
        colour = LEG_COLOURS[leg % len(LEG_COLOURS)]
        for a, b in zip(pts[:-1], pts[1:], strict=True):
            if np.all(np.isfinite(a)) and np.all(np.isfinite(b)):
                cv2.line(canvas, _fixed(a, scale), _fixed(b, scale), colour, 1, cv2.LINE_AA, shift)
        for j, p in enumerate(pts):
            if np.all(np.isfinite(p)):
                radius = 3 if j == len(pts) - 1 else 2
                cv2.circle(canvas, _fixed(p, scale), radius * scale, colour, 1, cv2.LINE_AA, shift)
    if label:
        cv2.putText(
            canvas, label, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA
        )
    return canvas


def _fixed(p: np.ndarray, scale: int) -> tuple[int, int]:
    big = 1 << 24
    return (
        int(np.clip(round(p[0] * scale), -big, big)),
        int(np.clip(round(p[1] * scale), -big, big)),
    )


def iter_frames(source: Path) -> Iterator[np.ndarray]:
    """Frames of a video file or of a folder of numbered images, in order (BGR)."""
    import cv2

    if source.is_dir():
        for p in sorted(q for q in source.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES):
            image = cv2.imread(str(p), cv2.IMREAD_COLOR)
            yield image
        return
    capture = cv2.VideoCapture(str(source))
    try:
        while True:
            ok, image = capture.read()
            if not ok:
                return
            yield image
    finally:
        capture.release()


def write_overlays(
    session: Session,
    rig,
    joints: np.ndarray,
    out_dir: Path,
    still_frames: int = 4,
    video: bool = True,
    fps: float | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> list[Path]:
    """Draw the run's joints on every camera's frames.

    ``progress(done, total)`` is called after each drawn frame (total = cameras x frames).

    Writes ``<cam>_NNNNNN.png`` for ``still_frames`` frames spread over the tracked range and,
    with ``video``, ``<cam>.mp4`` of every frame. Untracked frames are drawn bare.
    """
    import cv2

    pixels = project_joints(rig, joints)
    tracked = np.flatnonzero(np.any(np.isfinite(joints), axis=(1, 2, 3)))
    if tracked.size:
        stills = set(
            np.unique(np.linspace(tracked[0], tracked[-1], still_frames).round().astype(int))
        )
    else:
        stills = set()
    fps = fps or session.recording.fps
    written: list[Path] = []
    names = list(rig.names)
    done, total = 0, len(session.cameras) * len(joints)
    for cam in session.cameras:
        source = session.video_source(cam)
        if source is None:
            continue
        c = names.index(cam)
        writer = None
        mp4 = out_dir / f"{cam}.mp4"
        # the container follows the suffix, so the temporary keeps ".mp4"
        tmp = out_dir / f".{cam}.partial.mp4"
        out_dir.mkdir(parents=True, exist_ok=True)
        try:
            for t, image in enumerate(iter_frames(source)):
                if t >= len(joints):
                    break
                if image is None:
                    continue
                drawn = draw_skeleton(image, pixels[c, t], f"{cam} frame {t}")
                done += 1
                if progress is not None:
                    progress(done, total)
                if t in stills:
                    written.append(write_image(out_dir / f"{cam}_{t:06d}.png", drawn))
                if video:
                    if writer is None:
                        size = (drawn.shape[1], drawn.shape[0])
                        fourcc = cv2.VideoWriter_fourcc(*"mp4v")
                        writer = cv2.VideoWriter(str(tmp), fourcc, fps, size)
                    writer.write(drawn)
            if writer is not None:
                writer.release()
                writer = None
                os.replace(tmp, mp4)
                written.append(mp4)
        finally:
            if writer is not None:
                writer.release()
            tmp.unlink(missing_ok=True)
    return written
