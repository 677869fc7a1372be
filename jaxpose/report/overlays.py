"""Reprojected skeletons drawn on the recording: a few PNG frames and one MP4 per camera.

The MP4s are H.264 (yuv420p, even width and height: a frame of odd size is padded by one
black pixel at its right or bottom edge) through PyAV, the format browsers play. Each frame
carries a key of the leg colours. With the run's covariances, each joint is ringed by the outline
of its 90% ellipsoid as seen by the camera (:func:`project_covariances`, :func:`ellipse_axes`).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from fractions import Fraction
from pathlib import Path

import jax
import numpy as np

from jaxpose.geometry import depth, project, project_rig
from jaxpose.io.atomic import write_image
from jaxpose.io.session import IMAGE_SUFFIXES, Session
from jaxpose.report.style import LEG_COLOURS_BGR

# BGR, one per leg (cycled): left legs warm, right legs cool
LEG_COLOURS = LEG_COLOURS_BGR
# chi-square quantile of 0.9 with 3 degrees of freedom: the 90% ellipsoid of a 3D Gaussian is
# x^T C^-1 x <= 6.2514 (the quantile `jaxpose evaluate` counts its coverage with)
CHI2_3DOF_90 = 6.251388631170325


# compiled once per process (per shape), for every camera and point at once
_project_rig = jax.jit(project_rig)
_depths = jax.jit(jax.vmap(depth, in_axes=(0, None)))
_pixel_jacobians = jax.jit(
    jax.vmap(jax.vmap(jax.jacfwd(project, argnums=1), in_axes=(None, 0)), in_axes=(0, None))
)


def project_joints(rig, joints: np.ndarray) -> np.ndarray:
    """Pixels ``(cams, frames, legs, J, 2)`` of joints ``(frames, legs, J, 3)``; NaN stays NaN.

    Points behind a camera are NaN as well (they would otherwise project mirrored).
    """
    flat = np.asarray(joints, float).reshape(-1, 3)
    finite = np.all(np.isfinite(flat), axis=1)
    safe = np.where(finite[:, None], flat, 0.0)
    # one compiled call for every camera and frame (eager op-by-op dispatch is far slower)
    px = np.array(_project_rig(rig, safe))
    z = np.asarray(_depths(rig, safe))
    px[~finite[None] | (z <= 0)] = np.nan
    return px.reshape((rig.n_cams,) + joints.shape[:-1] + (2,))


def project_covariances(rig, joints: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Pixel covariances ``(cams, frames, legs, J, 2, 2)`` px² of joints ``(frames, legs, J, 3)``
    with covariances ``cov`` ``(frames, legs, J, 3, 3)`` mm².

    First order: ``Σ2d = J Σ3d Jᵀ`` with ``J`` the 2x3 Jacobian of the camera's projection
    (:func:`jaxpose.geometry.project`, distortion included) at the joint, by ``jax.jacfwd``.
    NaN where the joint or its covariance is unknown, or the joint is behind the camera.
    """
    lead = np.shape(joints)[:-1]
    flat = np.asarray(joints, float).reshape(-1, 3)
    c3 = np.asarray(cov, float).reshape(-1, 3, 3)
    finite = np.all(np.isfinite(flat), axis=1) & np.all(np.isfinite(c3), axis=(1, 2))
    safe = np.where(finite[:, None], flat, 0.0)
    # d pixels / d point for every camera and point, in one compiled call
    jac = np.asarray(_pixel_jacobians(rig, safe))
    z = np.asarray(_depths(rig, safe))
    c2 = np.einsum("cnij,njk,cnlk->cnil", jac, np.where(finite[:, None, None], c3, 0.0), jac)
    c2[~finite[None] | (z <= 0)] = np.nan
    return c2.reshape((rig.n_cams,) + lead + (2, 2))


def ellipse_axes(
    cov: np.ndarray, quantile: float = CHI2_3DOF_90
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Semi-axes (px) and angle of the ellipse ``xᵀ C⁻¹ x = quantile`` of 2x2 covariances
    ``cov`` ``(..., 2, 2)`` px².

    The default is the 3-dof quantile (sqrt(6.251) = 2.50 sigma): with ``cov`` the projection
    ``J Σ Jᵀ`` of a 3D covariance, that ellipse is the outline of the 3D 90% ellipsoid in the
    image, i.e. of the region `jaxpose evaluate` counts coverage in. (The 90% region of the
    projected 2D marginal itself is smaller: the 2-dof quantile, 4.605, 2.15 sigma.)

    Returns:
        ``(major, minor, angle)``: semi-axis lengths in px and the major axis' angle in degrees
        from the image's +x towards +y (clockwise on screen, as ``cv2.ellipse`` takes it).
        NaN where ``cov`` is.
    """
    cov = np.asarray(cov, float)
    a, b, d = cov[..., 0, 0], 0.5 * (cov[..., 0, 1] + cov[..., 1, 0]), cov[..., 1, 1]
    mean, half = 0.5 * (a + d), np.hypot(0.5 * (a - d), b)
    major = np.sqrt(quantile * np.maximum(mean + half, 0.0))
    minor = np.sqrt(quantile * np.maximum(mean - half, 0.0))
    angle = np.degrees(0.5 * np.arctan2(2.0 * b, a - d))
    return major, minor, angle


def draw_skeleton(
    image: np.ndarray,
    points: np.ndarray,
    label: str | None = None,
    legs: tuple[str, ...] | None = None,
    covariances: np.ndarray | None = None,
) -> np.ndarray:
    """Draw legs ``(legs, J, 2)`` px on a copy of a BGR (or gray) image (with ``legs``, their
    colour key; with ``covariances`` ``(legs, J, 2, 2)`` px², each joint's ellipse of
    :func:`ellipse_axes` around it, none where NaN)."""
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
        if covariances is not None:
            _draw_ellipses(canvas, pts, covariances[leg], colour, scale, shift)
    if label:
        cv2.putText(
            canvas, label, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA
        )
    if legs:
        draw_leg_key(canvas, legs)
    return canvas


def _draw_ellipses(canvas, pts, cov, colour, scale: int, shift: int) -> None:
    import cv2

    major, minor, angle = ellipse_axes(cov)
    # at most twice the image's size: a huge covariance is a ring around the whole frame
    cap = 2 * max(canvas.shape[:2]) * scale
    for p, a, b, theta in zip(pts, major, minor, angle, strict=True):
        if np.all(np.isfinite(p)) and np.isfinite(a) and np.isfinite(b):
            axes = (int(min(round(a * scale), cap)), int(min(round(b * scale), cap)))
            centre = _fixed(p, scale)
            cv2.ellipse(canvas, centre, axes, float(theta), 0, 360, colour, 1, cv2.LINE_AA, shift)


def draw_leg_key(canvas: np.ndarray, legs: tuple[str, ...] | list[str]) -> np.ndarray:
    """Draw the key of the leg colours in place: a short line and the name per leg, bottom left
    on a dark box."""
    import cv2

    font, scale = cv2.FONT_HERSHEY_SIMPLEX, 0.4
    row = 13
    width = 28 + max(cv2.getTextSize(leg, font, scale, 1)[0][0] for leg in legs)
    top = canvas.shape[0] - 6 - row * len(legs)
    if top < 0 or width + 8 > canvas.shape[1]:
        return canvas  # too small an image for a key
    box = canvas[top - 4 : canvas.shape[0] - 2, 2 : width + 8]
    box[:] = (box * 0.35).astype(canvas.dtype)
    for k, leg in enumerate(legs):
        y = top + row * k + 6
        colour = LEG_COLOURS[k % len(LEG_COLOURS)]
        cv2.line(canvas, (6, y), (20, y), colour, 2, cv2.LINE_AA)
        cv2.putText(canvas, leg, (24, y + 4), font, scale, colour, 1, cv2.LINE_AA)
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
    cov: np.ndarray | None = None,
    legs: tuple[str, ...] | None = None,
) -> list[Path]:
    """Draw the run's joints on every camera's frames (``legs``: the colour key's names,
    default the session's legs; empty: no key).

    ``progress(done, total)`` is called after each drawn frame (total = cameras x frames).
    With ``cov`` ``(frames, legs, J, 3, 3)`` mm² (the run's ``joints_cov``), each joint is
    ringed by the outline of its 90% ellipsoid (see :func:`ellipse_axes`).

    Writes ``<cam>_NNNNNN.png`` for ``still_frames`` frames spread over the tracked range and,
    with ``video``, ``<cam>.mp4`` of every frame. Untracked frames are drawn bare.
    """
    pixels = project_joints(rig, joints)
    ellipses = None if cov is None else project_covariances(rig, joints, cov)
    tracked = np.flatnonzero(np.any(np.isfinite(joints), axis=(1, 2, 3)))
    if tracked.size:
        stills = set(
            np.unique(np.linspace(tracked[0], tracked[-1], still_frames).round().astype(int))
        )
    else:
        stills = set()
    fps = fps or session.recording.fps
    legs = tuple(session.animal.legs) if legs is None else tuple(legs)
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
        tmp = out_dir / f".{cam}.partial.mp4"
        out_dir.mkdir(parents=True, exist_ok=True)
        try:
            for t, image in enumerate(iter_frames(source)):
                if t >= len(joints):
                    break
                if image is None:
                    continue
                drawn = draw_skeleton(
                    image,
                    pixels[c, t],
                    f"{cam} frame {t}",
                    legs,
                    None if ellipses is None else ellipses[c, t],
                )
                done += 1
                if progress is not None:
                    progress(done, total)
                if t in stills:
                    written.append(write_image(out_dir / f"{cam}_{t:06d}.png", drawn))
                if video:
                    if writer is None:
                        writer = H264Writer(tmp, fps, drawn.shape[1], drawn.shape[0])
                    writer.write(drawn)
            if writer is not None:
                writer.close()
                writer = None
                os.replace(tmp, mp4)
                written.append(mp4)
        finally:
            if writer is not None:
                writer.close()
            tmp.unlink(missing_ok=True)
    return written


class H264Writer:
    """BGR frames to an H.264 MP4 (yuv420p, even size, +faststart) through PyAV."""

    def __init__(self, path: Path, fps: float, width: int, height: int, crf: int = 18):
        import av

        self.size = (width, height)
        # +faststart: the index first, so that a browser plays the file while it loads
        self.container = av.open(
            str(path), mode="w", format="mp4", container_options={"movflags": "+faststart"}
        )
        rate = Fraction(fps).limit_denominator(1001)
        self.stream = self.container.add_stream("libx264", rate=rate)
        # yuv420p halves the chroma resolution: width and height must be even
        self.stream.width, self.stream.height = width + width % 2, height + height % 2
        self.stream.pix_fmt = "yuv420p"
        self.stream.options = {"crf": str(crf), "preset": "veryfast"}

    def write(self, image: np.ndarray) -> None:
        import av

        h, w = image.shape[:2]
        if image.ndim == 2:
            image = np.repeat(image[..., None], 3, axis=2)
        if (w, h) != (self.stream.width, self.stream.height):
            padded = np.zeros((self.stream.height, self.stream.width, 3), np.uint8)
            padded[: min(h, self.stream.height), : min(w, self.stream.width)] = image[
                : self.stream.height, : self.stream.width
            ]
            image = padded
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="bgr24")
        self.container.mux(self.stream.encode(frame))

    def close(self) -> None:
        if self.container is None:
            return
        try:
            self.container.mux(self.stream.encode(None))
        finally:
            self.container.close()
            self.container = None
