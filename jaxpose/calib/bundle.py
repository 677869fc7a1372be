"""Bundle adjustment of a camera rig on board corners (pure, jitted JAX).

Unknowns: per camera a 15-vector ``(rvec 3, tvec 3, fx, fy, cx, cy, k1, k2, p1, p2, k3)``
(world→camera, as :class:`jaxpose.geometry.Camera`), per board instant a 6-vector
``(rvec 3, tvec 3)`` of the board→world pose. Observations are packed by *view* (one camera
seeing one board instant): ``corners (views, n_corners, 2)`` with a 0/1 mask, static shapes.

Two solvers minimise the same cost ``sum_i rho(|r_i|)`` over corner residuals ``r_i`` (px):

- :func:`solve_structured`: :class:`jaxpose.solvers.StructuredLM` on the sparse structure.
  Each view's residual touches one camera and one board, so the cameras are the solver's
  global groups and the board poses its local blocks, eliminated by the Schur complement.
  Robust losses (:mod:`jaxpose.solvers.robust`) enter as IRLS weights ``w = rho'(s)/s``.
- :func:`solve_optimistix`: ``optimistix.LevenbergMarquardt`` (dense) on the residual scaled by
  ``sqrt(2 rho(s)/s^2)``, whose squared norm is the same robust cost: the reference path.

Both return the solution and the solver family's :class:`jaxpose.solvers.SolveResult` (status
codes of :data:`jaxpose.solvers.STATUS_NAMES`).

Fixed parameters (the reference camera's pose, distortion terms not freed, all intrinsics when
they are not refined) are given by a 0/1 ``free`` mask of shape ``(cams, 15)``.

A fisheye camera (``BundleData.cam_fisheye``) reads its 15-vector's distortion entries as
``(k1, k2, k3, k4, unused)``: the last should be held fixed. The bundle models no skew.
"""

from __future__ import annotations

from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from jaxpose.geometry.camera import Camera, any_fisheye, project
from jaxpose.geometry.rotation import rodrigues
from jaxpose.solvers import OptimistixLM, SolveResult, StructuredLM, robust_loss, safe_norm
from jaxpose.solvers.schur import (
    AbstractAutodiffBlockResidual,
    StructuredProblem,
    normal_equations,
)

N_CAM = 15
N_BOARD = 6
CAM_PARAM_NAMES = ("rx", "ry", "rz", "tx", "ty", "tz", "fx", "fy", "cx", "cy") + (
    "k1",
    "k2",
    "p1",
    "p2",
    "k3",
)
Loss = Literal["linear", "huber", "soft_l1"]


class BundleData(eqx.Module):
    """Board-corner observations packed by view.

    Attributes:
        board_points: corner positions in the board frame (mm), ``(n_corners, 3)``.
        view_cam: camera index of each view, ``(views,)``.
        view_board: board-instant index of each view, ``(views,)``.
        corners: observed pixels (0 where missing), ``(views, n_corners, 2)``.
        mask: 1 where a corner is observed and used, ``(views, n_corners)``.
        n_cams: number of cameras (static).
        n_boards: number of board instants (static).
        cam_fisheye: 1.0 for each fisheye camera, ``(cams,)``; all pinhole by default.
    """

    board_points: Float[Array, "n 3"]
    view_cam: Int[Array, " views"]
    view_board: Int[Array, " views"]
    corners: Float[Array, "views n 2"]
    mask: Float[Array, "views n"]
    n_cams: int = eqx.field(static=True)
    n_boards: int = eqx.field(static=True)
    cam_fisheye: Float[Array, " cams"] = None  # type: ignore[assignment]
    has_fisheye: bool = eqx.field(static=True, default=None)  # type: ignore[assignment]

    def __post_init__(self):
        if self.cam_fisheye is None:
            self.cam_fisheye = jnp.zeros(self.n_cams)
        if self.has_fisheye is None:
            self.has_fisheye = any_fisheye(self.cam_fisheye)

    @property
    def view_fisheye(self) -> Float[Array, " views"] | None:
        """The lens flag of each view's camera (None when every camera is pinhole)."""
        return self.cam_fisheye[self.view_cam] if self.has_fisheye else None


class BundleParams(eqx.Module):
    """The unknowns: camera 15-vectors and board→world poses."""

    cams: Float[Array, "cams 15"]
    boards: Float[Array, "boards 6"]


def camera_from_params(p: Float[Array, "15"], fisheye=None) -> Camera:
    """A Camera from a 15-vector (``fisheye``: 1.0 for a fisheye lens; None: pinhole)."""
    fish = None if fisheye is None else jnp.asarray(fisheye, p.dtype)
    return Camera(p[0:3], p[3:6], p[6:8], p[8:10], p[10:15], fisheye=fish)


def params_from_rig(rig: Camera) -> Float[Array, "cams 15"]:
    """The 15-vectors of a rig."""
    return jnp.concatenate([rig.rvec, rig.tvec, rig.focal, rig.center, rig.dist], axis=-1)


def rig_from_params(cams: Float[Array, "cams 15"], like: Camera) -> Camera:
    """A rig with the names, sizes and lenses of ``like`` and the parameters ``cams``."""
    return Camera(
        cams[:, 0:3],
        cams[:, 3:6],
        cams[:, 6:8],
        cams[:, 8:10],
        cams[:, 10:15],
        like.names,
        like.sizes,
        fisheye=jnp.asarray(like.fisheye, cams.dtype),
        has_fisheye=like.has_fisheye,
    )


def view_residual(
    cam: Float[Array, "15"],
    board: Float[Array, "6"],
    board_points: Float[Array, "n 3"],
    corners: Float[Array, "n 2"],
    mask: Float[Array, " n"],
    fisheye=None,
) -> Float[Array, "n 2"]:
    """Projected minus observed corners of one view (px), 0 where masked."""
    world = board_points @ rodrigues(board[:3]).T + board[3:]
    proj = project(camera_from_params(cam, fisheye), world)
    return (proj - corners) * mask[:, None]


def residuals(params: BundleParams, data: BundleData) -> Float[Array, "views n 2"]:
    """Corner residuals of every view (px), 0 where masked."""
    return jax.vmap(view_residual, in_axes=(0, 0, None, 0, 0, 0))(
        params.cams[data.view_cam],
        params.boards[data.view_board],
        data.board_points,
        data.corners,
        data.mask,
        data.view_fisheye,
    )


class _ViewResidual(AbstractAutodiffBlockResidual):
    """One view's flat corner residuals as a block of the structured problem."""

    board_points: Float[Array, "n 3"]

    def __call__(self, cam, board, block):
        corners, mask, fisheye = block
        return view_residual(cam, board, self.board_points, corners, mask, fisheye).reshape(-1)


def structured_problem(
    data: BundleData, free: Float[Array, "cams 15"], loss: Loss = "linear", scale: float = 1.0
) -> StructuredProblem:
    """The bundle adjustment as a :class:`~jaxpose.solvers.schur.StructuredProblem`: cameras
    are the global groups, board instants the eliminated local blocks, corners the robust
    groups of two residuals."""
    return StructuredProblem(
        _ViewResidual(data.board_points),
        (data.corners, data.mask, data.view_fisheye),
        data.view_cam,
        data.view_board,
        free,
        robust_loss(loss, scale),
        data.n_cams,
        data.n_boards,
        2,
    )


def total_cost(
    params: BundleParams, data: BundleData, loss: Loss = "linear", scale: float = 1.0
) -> Float[Array, ""]:
    """The cost both solvers minimise: ``sum rho(|r_i|^2)`` over observed corners."""
    z = jnp.sum(residuals(params, data) ** 2, axis=-1)
    return jnp.sum(robust_loss(loss, scale).cost(z) * data.mask)


def _with_params(result: SolveResult, params: BundleParams) -> SolveResult:
    return eqx.tree_at(lambda r: r.params, result, params)


@eqx.filter_jit
def solve_structured(
    params: BundleParams,
    data: BundleData,
    free: Float[Array, "cams 15"],
    loss: Loss = "linear",
    scale: float = 1.0,
    max_iterations: int = 100,
    ftol: float = 1e-12,
    xtol: float = 1e-12,
    gtol: float = 1e-10,
    lam0: float = 1e-3,
) -> tuple[BundleParams, SolveResult]:
    """Levenberg–Marquardt with the board poses eliminated by Schur complement
    (:class:`jaxpose.solvers.StructuredLM`).

    Returns the solution and the :class:`~jaxpose.solvers.SolveResult`; ``status`` 0 =
    converged (relative cost change < ftol, relative step < xtol or gradient < gtol),
    ``MAX_STEPS`` = iteration cap, ``DIVERGED`` = damping blew up (no step reduces the cost).
    """
    problem = structured_problem(data, jnp.asarray(free, params.cams.dtype), loss, scale)
    solver = StructuredLM(max_iterations, ftol, xtol, gtol, lam0)
    result = solver.solve(problem, (params.cams, params.boards))
    out = BundleParams(*result.params)
    return out, _with_params(result, out)


def parameter_scales(
    params: BundleParams, data: BundleData, free: Float[Array, "cams 15"]
) -> BundleParams:
    """Jacobi scaling ``1/sqrt(diag(J^T J))`` per unknown (1 where a column is empty)."""
    problem = structured_problem(data, jnp.asarray(free, params.cams.dtype))
    ne = normal_equations(problem, params.cams, params.boards)
    dc = jnp.diagonal(ne.u, axis1=-2, axis2=-1)
    db = jnp.diagonal(ne.v, axis1=-2, axis2=-1)
    sc = jnp.where(dc > 0, 1.0 / jnp.sqrt(jnp.where(dc > 0, dc, 1.0)), 1.0)
    sb = jnp.where(db > 0, 1.0 / jnp.sqrt(jnp.where(db > 0, db, 1.0)), 1.0)
    return BundleParams(sc, sb)


@eqx.filter_jit
def solve_optimistix(
    params: BundleParams,
    data: BundleData,
    free: Float[Array, "cams 15"],
    loss: Loss = "linear",
    scale: float = 1.0,
    max_iterations: int = 100,
    rtol: float = 1e-10,
    atol: float = 1e-10,
) -> tuple[BundleParams, SolveResult]:
    """Dense ``optimistix.LevenbergMarquardt`` on the same cost (reference path).

    Unknowns are Jacobi-scaled (``x = x0 + scale * y``) so that one damping fits px, mm and rad.
    """
    free = jnp.asarray(free, params.cams.dtype)
    scales = parameter_scales(params, data, free)

    def unpack(y):
        cams = params.cams + free * scales.cams * y[0]
        boards = params.boards + scales.boards * y[1]
        return BundleParams(cams, boards)

    robust = robust_loss(loss, scale)

    def fn(y, _):
        # reweighted residuals: their squared norm is 2 rho, so ½|r|² is the robust cost
        return robust(residuals(unpack(y), data)).reshape(-1)

    y0 = (jnp.zeros_like(params.cams), jnp.zeros_like(params.boards))
    solver = OptimistixLM(max_iterations, rtol, atol, cholesky=False)
    result = solver.solve(fn, y0)
    out = unpack(result.params)
    return out, _with_params(result, out)


def solve(
    params: BundleParams,
    data: BundleData,
    free: Float[Array, "cams 15"],
    solver: Literal["structured", "optimistix"] = "structured",
    loss: Loss = "linear",
    scale: float = 1.0,
    max_iterations: int = 100,
) -> tuple[BundleParams, SolveResult]:
    """Run the chosen solver (see the module docstring)."""
    if solver == "structured":
        return solve_structured(params, data, free, loss, scale, max_iterations)
    if solver == "optimistix":
        return solve_optimistix(params, data, free, loss, scale, max_iterations)
    raise ValueError(f"unknown solver {solver!r}")


@eqx.filter_jit
def view_rms(params: BundleParams, data: BundleData) -> Float[Array, " views"]:
    """RMS corner error of each view (px); NaN for a view with no corner used."""
    r = residuals(params, data)
    n = jnp.sum(data.mask, axis=1)
    sq = jnp.sum(r * r, axis=(1, 2))
    return jnp.where(n > 0, jnp.sqrt(sq / jnp.where(n > 0, n, 1.0)), jnp.nan)


@eqx.filter_jit
def corner_errors(params: BundleParams, data: BundleData) -> Float[Array, "views n"]:
    """Corner error norms (px), NaN where not observed."""
    return jnp.where(data.mask > 0, safe_norm(residuals(params, data)), jnp.nan)
