"""Pinhole camera with OpenCV distortion, as an equinox Module pytree.

A single camera holds arrays of shape (3,), (2,), (5,); a rig is the same Module with a
leading camera axis on every array (``rig.rvec.shape == (n_cams, 3)``). World→camera is
``x_cam = R(rvec) X + t``; pixels follow OpenCV (x right, y down, pixel centres at integers).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from jaxpose.geometry.rotation import rodrigues


class Camera(eqx.Module):
    """A camera (or, with a leading axis on every array, a rig of cameras).

    Attributes:
        rvec: Rodrigues vector of the world→camera rotation, ``(*cams, 3)``.
        tvec: world→camera translation in mm, ``(*cams, 3)``.
        focal: ``(fx, fy)`` in px, ``(*cams, 2)``.
        center: principal point ``(cx, cy)`` in px, ``(*cams, 2)``.
        dist: OpenCV distortion ``(k1, k2, p1, p2, k3)``, ``(*cams, 5)``.
        names: camera names (static metadata; one per camera of a rig).
        sizes: image sizes ``(width, height)`` (static metadata; one per camera).
    """

    rvec: Float[Array, "*cams 3"]
    tvec: Float[Array, "*cams 3"]
    focal: Float[Array, "*cams 2"]
    center: Float[Array, "*cams 2"]
    dist: Float[Array, "*cams 5"]
    names: tuple[str, ...] = eqx.field(static=True, default=())
    sizes: tuple[tuple[int, int], ...] = eqx.field(static=True, default=())

    @property
    def n_cams(self) -> int:
        """Number of cameras along the leading axis (1 for an unbatched camera)."""
        return 1 if self.rvec.ndim == 1 else self.rvec.shape[0]

    def __getitem__(self, i: int) -> Camera:
        """Camera ``i`` of a rig (keeps its own name and size)."""
        names = (self.names[i],) if self.names else ()
        sizes = (self.sizes[i],) if self.sizes else ()
        return Camera(
            self.rvec[i], self.tvec[i], self.focal[i], self.center[i], self.dist[i], names, sizes
        )


def make_camera(
    rvec,
    tvec,
    focal,
    center,
    dist=None,
    names: tuple[str, ...] = (),
    sizes: tuple[tuple[int, int], ...] = (),
) -> Camera:
    """Build a Camera (or rig) from array-likes; ``dist`` defaults to zeros."""
    rvec = jnp.asarray(rvec, dtype=float)
    if dist is None:
        dist = jnp.zeros(rvec.shape[:-1] + (5,))
    return Camera(
        rvec,
        jnp.asarray(tvec, dtype=float),
        jnp.asarray(focal, dtype=float),
        jnp.asarray(center, dtype=float),
        jnp.asarray(dist, dtype=float),
        tuple(names),
        tuple(tuple(int(v) for v in s) for s in sizes),
    )


def stack_cameras(cameras: list[Camera]) -> Camera:
    """Stack single cameras into a rig (leading camera axis)."""
    arrays = [jnp.stack([getattr(c, k) for c in cameras]) for k in _ARRAY_FIELDS]
    names = tuple(n for c in cameras for n in c.names)
    sizes = tuple(s for c in cameras for s in c.sizes)
    return Camera(*arrays, names, sizes)


_ARRAY_FIELDS = ("rvec", "tvec", "focal", "center", "dist")


def intrinsic_matrix(camera: Camera) -> Float[Array, "3 3"]:
    """The 3x3 matrix K of one camera."""
    fx, fy = camera.focal
    cx, cy = camera.center
    zero = jnp.zeros_like(fx)
    one = jnp.ones_like(fx)
    return jnp.array([[fx, zero, cx], [zero, fy, cy], [zero, zero, one]])


def rotation_matrix(camera: Camera) -> Float[Array, "3 3"]:
    """World→camera rotation of one camera."""
    return rodrigues(camera.rvec)


def camera_center(camera: Camera) -> Float[Array, "3"]:
    """Camera centre in world coordinates, ``-R^T t``."""
    return -rotation_matrix(camera).T @ camera.tvec


def world_to_camera(camera: Camera, points: Float[Array, "*n 3"]) -> Float[Array, "*n 3"]:
    """Points in the camera frame, ``R X + t``."""
    return points @ rotation_matrix(camera).T + camera.tvec


def distort(camera: Camera, xy: Float[Array, "*n 2"]) -> Float[Array, "*n 2"]:
    """Apply OpenCV's radial-tangential distortion to normalized image coordinates."""
    k1, k2, p1, p2, k3 = camera.dist
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return jnp.stack([xd, yd], axis=-1)


def normalized_to_pixels(camera: Camera, xy: Float[Array, "*n 2"]) -> Float[Array, "*n 2"]:
    """Distort normalized coordinates and map them to pixels."""
    return distort(camera, xy) * camera.focal + camera.center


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
    k1, k2, p1, p2, k3 = camera.dist
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    d_radial = 2.0 * (k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2))  # d radial / d r2, times 2
    a = radial + x * x * d_radial + 2.0 * p1 * y + 6.0 * p2 * x
    b = x * y * d_radial + 2.0 * p1 * x + 2.0 * p2 * y
    d = radial + y * y * d_radial + 6.0 * p1 * y + 2.0 * p2 * x
    return jnp.stack([jnp.stack([a, b], axis=-1), jnp.stack([b, d], axis=-1)], axis=-2)


def undistort_normalized(
    camera: Camera, pixels: Float[Array, "*n 2"], iterations: int = UNDISTORT_ITERATIONS
) -> Float[Array, "*n 2"]:
    """Pixels → undistorted normalized coordinates (inverse of :func:`normalized_to_pixels`).

    Gauss–Newton on the distortion model, started from the distorted point, with the 2x2
    steps in closed form (elementwise: batched LAPACK calls are slow on CPU); exact to ~1e-13
    px within the image, more precise than OpenCV's default fixed-point iteration.
    """
    target = (pixels - camera.center) / camera.focal

    def step(xy, _):
        r = distort(camera, xy) - target
        jac = distortion_jacobian(camera, xy)
        a, b, d = jac[..., 0, 0], jac[..., 0, 1], jac[..., 1, 1]
        det = a * d - b * b
        dx = (d * r[..., 0] - b * r[..., 1]) / det
        dy = (a * r[..., 1] - b * r[..., 0]) / det
        return xy - jnp.stack([dx, dy], axis=-1), None

    xy, _ = jax.lax.scan(step, target, None, length=iterations)
    return xy


def undistort_points(
    camera: Camera, pixels: Float[Array, "*n 2"], iterations: int = UNDISTORT_ITERATIONS
) -> Float[Array, "*n 2"]:
    """Pixels → undistorted pixels of the same K (like ``cv2.undistortPoints(..., P=K)``)."""
    return undistort_normalized(camera, pixels, iterations) * camera.focal + camera.center


def projection_matrix(camera: Camera) -> Float[Array, "3 4"]:
    """``K [R | t]`` of one camera (distortion not included)."""
    rt = jnp.concatenate([rotation_matrix(camera), camera.tvec[:, None]], axis=1)
    return intrinsic_matrix(camera) @ rt
