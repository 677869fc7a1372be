"""How well the board views place each camera: the bundle adjustment's covariance.

At the solution, the normal equations with the board poses eliminated give the cameras'
marginal covariance (:func:`jaxpose.solvers.structured_covariance`): the corners' noise is one
σ estimated from the final residuals (robust weights included), the corners are taken as
independent, and the reference camera and the board's square size fix frame and scale. So a
camera centre's standard error is relative to the reference camera (whose own is 0), at the
board's printed scale.

What it does not see: corner errors shared between views (shading, blur, a lens the model
cannot follow) and an error in the printed square size. On nine rendered sessions through
known lenses (``experiments/lens_sessions.py``, which prints both) each centre's error from the
reference camera was 1.02 times its standard error (RMS over 45 cameras; at most 2.39).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from jaxpose.calib.bundle import (
    BundleData,
    BundleParams,
    Loss,
    camera_from_params,
    structured_problem,
)
from jaxpose.geometry.camera import camera_center
from jaxpose.solvers import structured_covariance


class CameraPrecision(eqx.Module):
    """Standard errors of each camera from the bundle adjustment.

    Attributes:
        centre_sd_mm: ``(cams,)`` the centre's 3D standard error (the square root of its
            covariance's trace), relative to the reference camera.
        centre_cov_mm2: ``(cams, 3, 3)`` the centre's covariance (world = reference camera).
        focal_sd_px: ``(cams, 2)`` of ``(fx, fy)``.
        center_sd_px: ``(cams, 2)`` of the principal point ``(cx, cy)``.
        sigma_px: the corners' noise per coordinate estimated from the residuals.
    """

    centre_sd_mm: Float[Array, " cams"]
    centre_cov_mm2: Float[Array, "cams 3 3"]
    focal_sd_px: Float[Array, "cams 2"]
    center_sd_px: Float[Array, "cams 2"]
    sigma_px: Float[Array, ""]


def _centre(cam: Float[Array, "15"]) -> Float[Array, "3"]:
    """A bundle-adjustment camera vector's centre (for its Jacobian)."""
    return camera_center(camera_from_params(cam))


@eqx.filter_jit
def camera_precision(
    params: BundleParams,
    data: BundleData,
    free: Float[Array, "cams 15"],
    loss: Loss = "linear",
    scale: float = 1.0,
) -> CameraPrecision:
    """The cameras' standard errors at the bundle adjustment's solution ``params`` (``data``
    masked as in the final solve; ``free`` as solved)."""
    problem = structured_problem(data, jnp.asarray(free, params.cams.dtype), loss, scale)
    cov = structured_covariance(problem, params.cams, params.boards)
    n_cams, p = params.cams.shape
    blocks = cov.cov.reshape(n_cams, p, n_cams, p)
    own = blocks[jnp.arange(n_cams), :, jnp.arange(n_cams), :]  # (cams, 15, 15)
    jac = jax.vmap(jax.jacfwd(_centre))(params.cams)  # (cams, 3, 15)
    centre = jnp.einsum("cik,ckl,cjl->cij", jac, own, jac)
    sd = jnp.sqrt(jnp.clip(jnp.diagonal(own, axis1=1, axis2=2), 0.0))
    return CameraPrecision(
        jnp.sqrt(jnp.clip(jnp.trace(centre, axis1=1, axis2=2), 0.0)),
        centre,
        sd[:, 6:8],
        sd[:, 8:10],
        jnp.sqrt(cov.sigma2),
    )
