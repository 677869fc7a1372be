"""Camera with OpenCV's lenses (pinhole radial-tangential or fisheye), as an equinox Module pytree.

A single camera holds arrays of shape (3,), (2,), (5,) and two scalars; a rig is the same
Module with a leading camera axis on every array (``rig.rvec.shape == (n_cams, 3)``).
World→camera is ``x_cam = R(rvec) X + t``; pixels follow OpenCV (x right, y down, pixel
centres at integers): ``u = fx xd + skew yd + cx``, ``v = fy yd + cy`` for the distorted
normalized point ``(xd, yd)``.

The lens is a per-camera array flag, so one rig may mix pinhole and fisheye cameras and stay
one stackable pytree: both formulas are evaluated and ``jnp.where`` keeps the camera's, each
fed neutral inputs where it is not the camera's so neither can put a NaN into the gradient.
A static ``has_fisheye`` (whether any camera may be fisheye) lets all-pinhole rigs skip the
fisheye formulas: it is worked out from the flags when they are concrete (True when they are
traced, the safe side), so change a lens with :func:`make_camera`, not ``eqx.tree_at``.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from jaxpose.geometry.fisheye import fisheye_distort, fisheye_jacobian, fisheye_undistort
from jaxpose.geometry.rotation import rodrigues


class Camera(eqx.Module):
    """A camera (or, with a leading axis on every array, a rig of cameras).

    Attributes:
        rvec: Rodrigues vector of the world→camera rotation, ``(*cams, 3)``.
        tvec: world→camera translation in mm, ``(*cams, 3)``.
        focal: ``(fx, fy)`` in px, ``(*cams, 2)``.
        center: principal point ``(cx, cy)`` in px, ``(*cams, 2)``.
        dist: OpenCV distortion, ``(*cams, 5)``: ``(k1, k2, p1, p2, k3)`` for a pinhole
            camera, ``(k1, k2, k3, k4, 0)`` for a fisheye one (its fifth entry is unused).
        names: camera names (static metadata; one per camera of a rig).
        sizes: image sizes ``(width, height)`` (static metadata; one per camera).
        skew: the camera matrix's ``K[0, 1]`` in px, ``(*cams,)``; 0 by default.
        fisheye: 1.0 for OpenCV's fisheye lens (``cv2.fisheye``), 0.0 for the pinhole one,
            ``(*cams,)``; 0 by default. A float, not a bool, so that ``jax.grad`` and
            ``jax.jacfwd`` over a camera accept it (its derivative is 0).
        has_fisheye: static; False when no camera is fisheye (the pinhole formulas only).
    """

    rvec: Float[Array, "*cams 3"]
    tvec: Float[Array, "*cams 3"]
    focal: Float[Array, "*cams 2"]
    center: Float[Array, "*cams 2"]
    dist: Float[Array, "*cams 5"]
    names: tuple[str, ...] = eqx.field(static=True, default=())
    sizes: tuple[tuple[int, int], ...] = eqx.field(static=True, default=())
    skew: Float[Array, "*cams"] = None  # type: ignore[assignment]
    fisheye: Float[Array, "*cams"] = None  # type: ignore[assignment]
    has_fisheye: bool = eqx.field(static=True, default=None)  # type: ignore[assignment]

    def __post_init__(self):
        cams = jnp.shape(self.rvec)[:-1]
        if self.skew is None:
            self.skew = jnp.zeros(cams, dtype=jnp.result_type(self.rvec))
        if self.fisheye is None:
            self.fisheye = jnp.zeros(cams, dtype=jnp.result_type(self.rvec))
            if self.has_fisheye is None:
                self.has_fisheye = False
        if self.has_fisheye is None:
            self.has_fisheye = any_fisheye(self.fisheye)

    @property
    def n_cams(self) -> int:
        """Number of cameras along the leading axis (1 for an unbatched camera)."""
        return 1 if self.rvec.ndim == 1 else self.rvec.shape[0]

    def __getitem__(self, i: int) -> Camera:
        """Camera ``i`` of a rig (keeps its own name and size)."""
        names = (self.names[i],) if self.names else ()
        sizes = (self.sizes[i],) if self.sizes else ()
        return Camera(
            **{k: getattr(self, k)[i] for k in _ARRAY_FIELDS},
            names=names,
            sizes=sizes,
            has_fisheye=self.has_fisheye,
        )


def any_fisheye(flags) -> bool:
    """Whether any of these lens flags may be fisheye (True for traced flags: unknown)."""
    try:
        return bool(np.any(np.asarray(flags) > 0.5))
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return True


def make_camera(
    rvec,
    tvec,
    focal,
    center,
    dist=None,
    names: tuple[str, ...] = (),
    sizes: tuple[tuple[int, int], ...] = (),
    skew=None,
    fisheye=None,
) -> Camera:
    """Build a Camera (or rig) from array-likes.

    ``dist`` and ``skew`` default to zeros, the lens to pinhole; ``fisheye`` may be booleans
    (one per camera, or one for all).
    """
    rvec = jnp.asarray(rvec, dtype=float)
    cams = rvec.shape[:-1]
    if dist is None:
        dist = jnp.zeros(cams + (5,))
    skew = jnp.broadcast_to(jnp.asarray(0.0 if skew is None else skew, dtype=float), cams)
    fisheye = jnp.broadcast_to(jnp.asarray(0.0 if fisheye is None else fisheye, dtype=float), cams)
    return Camera(
        rvec,
        jnp.asarray(tvec, dtype=float),
        jnp.asarray(focal, dtype=float),
        jnp.asarray(center, dtype=float),
        jnp.asarray(dist, dtype=float),
        tuple(names),
        tuple(tuple(int(v) for v in s) for s in sizes),
        skew,
        fisheye,
    )


def stack_cameras(cameras: list[Camera]) -> Camera:
    """Stack single cameras into a rig (leading camera axis)."""
    arrays = [jnp.stack([getattr(c, k) for c in cameras]) for k in _ARRAY_FIELDS]
    names = tuple(n for c in cameras for n in c.names)
    sizes = tuple(s for c in cameras for s in c.sizes)
    return Camera(
        **dict(zip(_ARRAY_FIELDS, arrays, strict=True)),
        names=names,
        sizes=sizes,
        has_fisheye=any(c.has_fisheye for c in cameras),
    )


_ARRAY_FIELDS = ("rvec", "tvec", "focal", "center", "dist", "skew", "fisheye")


def intrinsic_matrix(camera: Camera) -> Float[Array, "3 3"]:
    """The 3x3 matrix K of one camera (its skew included)."""
    fx, fy = camera.focal
    cx, cy = camera.center
    zero = jnp.zeros_like(fx)
    one = jnp.ones_like(fx)
    skew = jnp.asarray(camera.skew, dtype=jnp.result_type(fx))
    return jnp.array([[fx, skew, cx], [zero, fy, cy], [zero, zero, one]])


def rotation_matrix(camera: Camera) -> Float[Array, "3 3"]:
    """World→camera rotation of one camera."""
    return rodrigues(camera.rvec)


def camera_center(camera: Camera) -> Float[Array, "3"]:
    """Camera centre in world coordinates, ``-R^T t``."""
    return -rotation_matrix(camera).T @ camera.tvec


def world_to_camera(camera: Camera, points: Float[Array, "*n 3"]) -> Float[Array, "*n 3"]:
    """Points in the camera frame, ``R X + t``."""
    return points @ rotation_matrix(camera).T + camera.tvec


def _is_fisheye(camera: Camera):
    return camera.fisheye > 0.5


def _pinhole_distort(dist, xy):
    k1, k2, p1, p2, k3 = dist[0], dist[1], dist[2], dist[3], dist[4]
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return jnp.stack([xd, yd], axis=-1)


def _pinhole_jacobian(dist, xy):
    k1, k2, p1, p2, k3 = dist[0], dist[1], dist[2], dist[3], dist[4]
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    d_radial = 2.0 * (k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2))  # d radial / d r2, times 2
    a = radial + x * x * d_radial + 2.0 * p1 * y + 6.0 * p2 * x
    b = x * y * d_radial + 2.0 * p1 * x + 2.0 * p2 * y
    d = radial + y * y * d_radial + 6.0 * p1 * y + 2.0 * p2 * x
    return jnp.stack([jnp.stack([a, b], axis=-1), jnp.stack([b, d], axis=-1)], axis=-2)


def _split(camera: Camera, xy):
    """Each lens' inputs: the camera's own, or neutral ones (zeros) for the other lens."""
    fish = _is_fisheye(camera)
    pin_dist = jnp.where(fish, 0.0, camera.dist)
    pin_xy = jnp.where(fish, 0.0, xy)
    fish_k = jnp.where(fish, camera.dist[:4], 0.0)
    fish_xy = jnp.where(fish, xy, 0.0)
    return fish, (pin_dist, pin_xy), (fish_k, fish_xy)


def distort(camera: Camera, xy: Float[Array, "*n 2"]) -> Float[Array, "*n 2"]:
    """Apply the camera's lens distortion to normalized image coordinates.

    OpenCV's radial-tangential model for a pinhole camera, ``cv2.fisheye``'s for a fisheye one.
    """
    if not camera.has_fisheye:
        return _pinhole_distort(camera.dist, xy)
    fish, pin, fe = _split(camera, xy)
    return jnp.where(fish, fisheye_distort(*fe), _pinhole_distort(*pin))


def normalized_to_pixels(camera: Camera, xy: Float[Array, "*n 2"]) -> Float[Array, "*n 2"]:
    """Distort normalized coordinates and map them to pixels (skew included)."""
    return _to_pixels(camera, distort(camera, xy))


def _to_pixels(camera: Camera, xy):
    """Normalized → pixels through K: ``u = fx x + skew y + cx``, ``v = fy y + cy``."""
    u = xy[..., 0] * camera.focal[0] + camera.skew * xy[..., 1] + camera.center[0]
    v = xy[..., 1] * camera.focal[1] + camera.center[1]
    return jnp.stack([u, v], axis=-1)


def _from_pixels(camera: Camera, pixels):
    """Pixels → normalized through K⁻¹ (the inverse of :func:`_to_pixels`)."""
    y = (pixels[..., 1] - camera.center[1]) / camera.focal[1]
    x = (pixels[..., 0] - camera.center[0] - camera.skew * y) / camera.focal[0]
    return jnp.stack([x, y], axis=-1)


def project(camera: Camera, points: Float[Array, "*n 3"]) -> Float[Array, "*n 2"]:
    """Project world points (mm) to pixels of one camera, with distortion.

    Points behind the camera are projected all the same (as ``cv2.projectPoints`` does);
    use :func:`depth` to mask them.
    """
    p = world_to_camera(camera, points)
    z = p[..., 2:3]
    # safe divide: a point on the camera plane must not make the gradient NaN elsewhere
    z = jnp.where(jnp.abs(z) < 1e-12, 1e-12, z)
    return normalized_to_pixels(camera, p[..., :2] / z)


def depth(camera: Camera, points: Float[Array, "*n 3"]) -> Float[Array, "*n"]:
    """Depth of world points along the optical axis of one camera (mm)."""
    return world_to_camera(camera, points)[..., 2]


def project_rig(rig: Camera, points: Float[Array, "*n 3"]) -> Float[Array, "cams *n 2"]:
    """Project the same world points into every camera of a rig."""
    return jax.vmap(project, in_axes=(0, None))(rig, points)


# Gauss–Newton from the distorted point converges quadratically: 4 steps reach 1e-13 px at the
# corners of lenses with k1 = -0.25; 8 leave room for stronger ones. The numpy twin uses the same.
UNDISTORT_ITERATIONS = 8


def distortion_jacobian(camera: Camera, xy: Float[Array, "*n 2"]) -> Float[Array, "*n 2 2"]:
    """Jacobian of :func:`distort` with respect to the normalized point (closed form)."""
    if not camera.has_fisheye:
        return _pinhole_jacobian(camera.dist, xy)
    fish, pin, fe = _split(camera, xy)
    return jnp.where(fish, fisheye_jacobian(*fe), _pinhole_jacobian(*pin))


def undistort_normalized(
    camera: Camera, pixels: Float[Array, "*n 2"], iterations: int = UNDISTORT_ITERATIONS
) -> Float[Array, "*n 2"]:
    """Pixels → undistorted normalized coordinates (inverse of :func:`normalized_to_pixels`).

    Pinhole: Gauss–Newton on the distortion model, started from the distorted point, with the
    2x2 steps in closed form (elementwise: batched LAPACK calls are slow on CPU); exact to
    ~1e-13 px within the image, more precise than OpenCV's default fixed-point iteration.
    Fisheye: Newton on the ray's angle (:func:`jaxpose.geometry.fisheye.fisheye_undistort`).
    """
    normalized = _from_pixels(camera, pixels)
    if camera.has_fisheye:
        fish, (pin_dist, target), (fish_k, fish_target) = _split(camera, normalized)
    else:
        pin_dist, target = camera.dist, normalized

    def step(xy, _):
        r = _pinhole_distort(pin_dist, xy) - target
        jac = _pinhole_jacobian(pin_dist, xy)
        a, b, d = jac[..., 0, 0], jac[..., 0, 1], jac[..., 1, 1]
        det = a * d - b * b
        dx = (d * r[..., 0] - b * r[..., 1]) / det
        dy = (a * r[..., 1] - b * r[..., 0]) / det
        return xy - jnp.stack([dx, dy], axis=-1), None

    xy, _ = jax.lax.scan(step, target, None, length=iterations)
    if not camera.has_fisheye:
        return xy
    return jnp.where(fish, fisheye_undistort(fish_k, fish_target, iterations), xy)


def undistort_points(
    camera: Camera, pixels: Float[Array, "*n 2"], iterations: int = UNDISTORT_ITERATIONS
) -> Float[Array, "*n 2"]:
    """Pixels → undistorted pixels of the same K (like ``cv2.undistortPoints(..., P=K)``).

    For a fisheye camera: the pinhole image of the same rays through K
    (``cv2.fisheye.undistortPoints(..., P=K)``), so triangulation treats both lenses alike.
    """
    return _to_pixels(camera, undistort_normalized(camera, pixels, iterations))


def projection_matrix(camera: Camera) -> Float[Array, "3 4"]:
    """``K [R | t]`` of one camera (skew included, distortion not)."""
    rt = jnp.concatenate([rotation_matrix(camera), camera.tvec[:, None]], axis=1)
    return intrinsic_matrix(camera) @ rt
