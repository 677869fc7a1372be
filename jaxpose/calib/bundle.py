"""Bundle adjustment of a camera rig on board corners (pure, jitted JAX).

Unknowns: per camera a 15-vector ``(rvec 3, tvec 3, fx, fy, cx, cy, k1, k2, p1, p2, k3)``
(world→camera, as :class:`jaxpose.geometry.Camera`), per board instant a 6-vector
``(rvec 3, tvec 3)`` of the board→world pose. Observations are packed by *view* (one camera
seeing one board instant): ``corners (views, n_corners, 2)`` with a 0/1 mask, static shapes.

Two solvers minimise the same cost ``sum_i rho(|r_i|)`` over corner residuals ``r_i`` (px):

- :func:`solve_structured`: Levenberg–Marquardt on the sparse structure. Each view's residual
  touches one camera and one board, so per-view Jacobian blocks (``jacfwd`` under ``vmap``) are
  assembled into the normal equations, the 6x6 board blocks are eliminated by the Schur
  complement, the small dense camera system is solved and the boards back-substituted. Robust
  losses enter as IRLS weights ``w = rho'(s)/s`` recomputed at every linearisation; steps are
  accepted or rejected (Nielsen's damping update) inside one ``lax.while_loop``.
- :func:`solve_optimistix`: ``optimistix.LevenbergMarquardt`` (dense) on the residual scaled by
  ``sqrt(2 rho(s)/s^2)``, whose squared norm is the same robust cost: the reference path.

Fixed parameters (the reference camera's pose, distortion terms not freed, all intrinsics when
they are not refined) are given by a 0/1 ``free`` mask of shape ``(cams, 15)``.
"""

from __future__ import annotations

from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx
from jaxtyping import Array, Bool, Float, Int

from jaxpose.geometry.camera import Camera, project
from jaxpose.geometry.rotation import rodrigues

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
    """

    board_points: Float[Array, "n 3"]
    view_cam: Int[Array, " views"]
    view_board: Int[Array, " views"]
    corners: Float[Array, "views n 2"]
    mask: Float[Array, "views n"]
    n_cams: int = eqx.field(static=True)
    n_boards: int = eqx.field(static=True)


class BundleParams(eqx.Module):
    """The unknowns: camera 15-vectors and board→world poses."""

    cams: Float[Array, "cams 15"]
    boards: Float[Array, "boards 6"]


class SolveInfo(eqx.Module):
    """What a solve did: final cost, iterations, accepted steps, and a status (0 = converged)."""

    cost: Float[Array, ""]
    initial_cost: Float[Array, ""]
    iterations: Int[Array, ""]
    accepted: Int[Array, ""]
    status: Int[Array, ""]


def camera_from_params(p: Float[Array, "15"]) -> Camera:
    """A Camera from a 15-vector."""
    return Camera(p[0:3], p[3:6], p[6:8], p[8:10], p[10:15])


def params_from_rig(rig: Camera) -> Float[Array, "cams 15"]:
    """The 15-vectors of a rig."""
    return jnp.concatenate([rig.rvec, rig.tvec, rig.focal, rig.center, rig.dist], axis=-1)


def rig_from_params(cams: Float[Array, "cams 15"], like: Camera) -> Camera:
    """A rig with the names and sizes of ``like`` and the parameters ``cams``."""
    return Camera(
        cams[:, 0:3],
        cams[:, 3:6],
        cams[:, 6:8],
        cams[:, 8:10],
        cams[:, 10:15],
        like.names,
        like.sizes,
    )


def view_residual(
    cam: Float[Array, "15"],
    board: Float[Array, "6"],
    board_points: Float[Array, "n 3"],
    corners: Float[Array, "n 2"],
    mask: Float[Array, " n"],
) -> Float[Array, "n 2"]:
    """Projected minus observed corners of one view (px), 0 where masked."""
    world = board_points @ rodrigues(board[:3]).T + board[3:]
    proj = project(camera_from_params(cam), world)
    return (proj - corners) * mask[:, None]


def residuals(params: BundleParams, data: BundleData) -> Float[Array, "views n 2"]:
    """Corner residuals of every view (px), 0 where masked."""
    return jax.vmap(view_residual, in_axes=(0, 0, None, 0, 0))(
        params.cams[data.view_cam],
        params.boards[data.view_board],
        data.board_points,
        data.corners,
        data.mask,
    )


def _safe_norm(r: Float[Array, "*n 2"]) -> Float[Array, "*n"]:
    # safe norm: the gradient of |r| is NaN at 0 (masked corners are exactly 0)
    s2 = jnp.sum(r * r, axis=-1)
    return jnp.where(s2 > 0, jnp.sqrt(jnp.where(s2 > 0, s2, 1.0)), 0.0)


def robust_cost_terms(s: Float[Array, "*n"], loss: Loss, scale: float) -> Float[Array, "*n"]:
    """Per-corner cost ``rho(s)`` of a residual norm ``s``; ``rho(s) = s^2/2`` near 0."""
    if loss == "linear":
        return 0.5 * s * s
    if loss == "huber":
        return jnp.where(s <= scale, 0.5 * s * s, scale * s - 0.5 * scale * scale)
    if loss == "soft_l1":
        return scale * scale * (jnp.sqrt(1.0 + (s / scale) ** 2) - 1.0)
    raise ValueError(f"unknown loss {loss!r}")


def irls_weights(s: Float[Array, "*n"], loss: Loss, scale: float) -> Float[Array, "*n"]:
    """IRLS weights ``rho'(s)/s``."""
    if loss == "linear":
        return jnp.ones_like(s)
    if loss == "huber":
        return jnp.where(s <= scale, 1.0, scale / jnp.maximum(s, scale))
    if loss == "soft_l1":
        return 1.0 / jnp.sqrt(1.0 + (s / scale) ** 2)
    raise ValueError(f"unknown loss {loss!r}")


def _lsq_factor(s: Float[Array, "*n"], loss: Loss, scale: float) -> Float[Array, "*n"]:
    """``sqrt(2 rho(s) / s^2)``, written so that it is smooth at ``s = 0``."""
    if loss == "linear":
        return jnp.ones_like(s)
    if loss == "huber":
        big = jnp.maximum(s, scale)
        return jnp.where(s <= scale, 1.0, jnp.sqrt(2.0 * scale * big - scale * scale) / big)
    if loss == "soft_l1":
        x = (s / scale) ** 2
        return jnp.sqrt(2.0 / (jnp.sqrt(1.0 + x) + 1.0))
    raise ValueError(f"unknown loss {loss!r}")


def total_cost(
    params: BundleParams, data: BundleData, loss: Loss = "linear", scale: float = 1.0
) -> Float[Array, ""]:
    """The cost both solvers minimise: ``sum rho(|r_i|)`` over observed corners."""
    s = _safe_norm(residuals(params, data))
    return jnp.sum(robust_cost_terms(s, loss, scale) * data.mask)


class _Normal(eqx.Module):
    u: Float[Array, "cams 15 15"]
    v: Float[Array, "boards 6 6"]
    w: Float[Array, "cams boards 15 6"]
    gc: Float[Array, "cams 15"]
    gb: Float[Array, "boards 6"]


def _normal_equations(
    params: BundleParams, data: BundleData, free: Float[Array, "cams 15"], loss: Loss, scale: float
) -> _Normal:
    """Blocks of ``J^T W J`` and ``J^T W r`` from per-view Jacobians."""

    def one(cam, board, corners, mask):
        def f(c, b):
            return view_residual(c, b, data.board_points, corners, mask).reshape(-1)

        r = f(cam, board)
        jc, jb = jax.jacfwd(f, argnums=(0, 1))(cam, board)
        return r, jc, jb

    r, jc, jb = jax.vmap(one)(
        params.cams[data.view_cam], params.boards[data.view_board], data.corners, data.mask
    )
    n_views = r.shape[0]
    s = _safe_norm(r.reshape(n_views, -1, 2))
    sw = jnp.repeat(jnp.sqrt(irls_weights(s, loss, scale)), 2, axis=1)
    r = r * sw
    jc = jc * sw[..., None] * free[data.view_cam][:, None, :]
    jb = jb * sw[..., None]
    seg = jax.ops.segment_sum
    u = seg(jnp.einsum("vri,vrj->vij", jc, jc), data.view_cam, data.n_cams)
    v = seg(jnp.einsum("vri,vrj->vij", jb, jb), data.view_board, data.n_boards)
    gc = seg(jnp.einsum("vri,vr->vi", jc, r), data.view_cam, data.n_cams)
    gb = seg(jnp.einsum("vri,vr->vi", jb, r), data.view_board, data.n_boards)
    w = jnp.zeros((data.n_cams, data.n_boards, N_CAM, N_BOARD), r.dtype)
    w = w.at[data.view_cam, data.view_board].add(jnp.einsum("vri,vrj->vij", jc, jb))
    return _Normal(u, v, w, gc, gb)


def _diag(m: Float[Array, "... k k"]) -> Float[Array, "... k"]:
    return jnp.diagonal(m, axis1=-2, axis2=-1)


def _damped_step(
    ne: _Normal, lam: Float[Array, ""], free: Float[Array, "cams 15"]
) -> tuple[Float[Array, "cams 15"], Float[Array, "boards 6"]]:
    """Solve ``(H + lam D) delta = -g`` by eliminating the boards (Schur complement)."""
    n_cams, n_boards = ne.gc.shape[0], ne.gb.shape[0]
    # Marquardt scaling: damping proportional to the curvature keeps px, mm and rad comparable
    dc = jnp.clip(_diag(ne.u), 1e-6, 1e32)
    db = jnp.clip(_diag(ne.v), 1e-6, 1e32)
    eye_c, eye_b = jnp.eye(N_CAM), jnp.eye(N_BOARD)
    u = ne.u + eye_c * (lam * dc + (1.0 - free))[:, :, None]
    v = ne.v + eye_b * (lam * db)[:, :, None]
    v_inv = jnp.linalg.inv(v)
    y = jnp.einsum("cbik,bkj->cbij", ne.w, v_inv)
    s = -jnp.einsum("cbik,dbjk->cidj", y, ne.w)
    idx = jnp.arange(n_cams)
    s = s.at[idx, :, idx, :].add(u)
    rhs = -ne.gc + jnp.einsum("cbik,bk->ci", y, ne.gb)
    n = n_cams * N_CAM
    delta_c = jnp.linalg.solve(s.reshape(n, n), rhs.reshape(n)).reshape(n_cams, N_CAM)
    delta_c = delta_c * free
    rhs_b = -ne.gb - jnp.einsum("cbik,ci->bk", ne.w, delta_c)
    delta_b = jnp.einsum("bij,bj->bi", v_inv, rhs_b)
    del n_boards
    return delta_c, delta_b


class _LMState(eqx.Module):
    params: BundleParams
    cost: Float[Array, ""]
    ne: _Normal
    fresh: Bool[Array, ""]
    lam: Float[Array, ""]
    nu: Float[Array, ""]
    iteration: Int[Array, ""]
    accepted: Int[Array, ""]
    done: Bool[Array, ""]
    status: Int[Array, ""]


def _zeros_normal(n_cams: int, n_boards: int, dtype) -> _Normal:
    z = jnp.zeros
    return _Normal(
        z((n_cams, N_CAM, N_CAM), dtype),
        z((n_boards, N_BOARD, N_BOARD), dtype),
        z((n_cams, n_boards, N_CAM, N_BOARD), dtype),
        z((n_cams, N_CAM), dtype),
        z((n_boards, N_BOARD), dtype),
    )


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
) -> tuple[BundleParams, SolveInfo]:
    """Levenberg–Marquardt with the board poses eliminated by Schur complement.

    Returns the solution and a :class:`SolveInfo`; ``status`` 0 = converged (relative cost
    change < ftol, relative step < xtol or gradient < gtol), 1 = iteration cap, 2 = damping
    blew up (no step reduces the cost).
    """
    free = jnp.asarray(free, params.cams.dtype)
    cost0 = total_cost(params, data, loss, scale)
    state = _LMState(
        params,
        cost0,
        _zeros_normal(data.n_cams, data.n_boards, params.cams.dtype),
        jnp.asarray(False),
        jnp.asarray(lam0),
        jnp.asarray(2.0),
        jnp.asarray(0),
        jnp.asarray(0),
        jnp.asarray(False),
        jnp.asarray(1),
    )

    def cond(st: _LMState):
        return (~st.done) & (st.iteration < max_iterations)

    def body(st: _LMState):
        # one linearisation per accepted point: a rejected step only raises the damping
        ne = jax.lax.cond(
            st.fresh,
            lambda: st.ne,
            lambda: _normal_equations(st.params, data, free, loss, scale),
        )
        dc, db = _damped_step(ne, st.lam, free)
        cand = BundleParams(st.params.cams + dc, st.params.boards + db)
        cost_new = total_cost(cand, data, loss, scale)
        # predicted decrease of the (IRLS-weighted) Gauss–Newton model: (lam D d - g).d / 2
        dcd = jnp.clip(_diag(ne.u), 1e-6, 1e32)
        dbd = jnp.clip(_diag(ne.v), 1e-6, 1e32)
        pred = 0.5 * (
            jnp.sum(dc * (st.lam * dcd * dc - ne.gc)) + jnp.sum(db * (st.lam * dbd * db - ne.gb))
        )
        actual = st.cost - cost_new
        rho = actual / jnp.where(pred > 0, pred, 1.0)
        ok = jnp.isfinite(cost_new) & (actual > 0) & (pred > 0)
        params_new = jax.tree.map(lambda a, b: jnp.where(ok, a, b), cand, st.params)
        lam_ok = st.lam * jnp.maximum(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
        lam = jnp.where(ok, jnp.maximum(lam_ok, 1e-15), st.lam * st.nu)
        nu = jnp.where(ok, 2.0, st.nu * 2.0)
        x_norm = jnp.sqrt(jnp.sum(st.params.cams**2) + jnp.sum(st.params.boards**2))
        step_norm = jnp.sqrt(jnp.sum(dc**2) + jnp.sum(db**2))
        g_max = jnp.maximum(jnp.max(jnp.abs(ne.gc)), jnp.max(jnp.abs(ne.gb)))
        small_f = ok & (actual <= ftol * st.cost)
        small_x = step_norm <= xtol * (x_norm + xtol)
        small_g = g_max <= gtol
        converged = small_f | small_x | small_g
        blown = lam > 1e16
        status = jnp.where(converged, 0, jnp.where(blown, 2, 1))
        return _LMState(
            params_new,
            jnp.where(ok, cost_new, st.cost),
            ne,
            ~ok,
            lam,
            nu,
            st.iteration + 1,
            st.accepted + ok.astype(int),
            converged | blown,
            status,
        )

    out = jax.lax.while_loop(cond, body, state)
    info = SolveInfo(out.cost, cost0, out.iteration, out.accepted, out.status)
    return out.params, info


def parameter_scales(
    params: BundleParams, data: BundleData, free: Float[Array, "cams 15"]
) -> BundleParams:
    """Jacobi scaling ``1/sqrt(diag(J^T J))`` per unknown (1 where a column is empty)."""
    ne = _normal_equations(params, data, jnp.asarray(free, params.cams.dtype), "linear", 1.0)
    dc, db = _diag(ne.u), _diag(ne.v)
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
) -> tuple[BundleParams, SolveInfo]:
    """Dense ``optimistix.LevenbergMarquardt`` on the same cost (reference path).

    Unknowns are Jacobi-scaled (``x = x0 + scale * y``) so that one damping fits px, mm and rad.
    """
    free = jnp.asarray(free, params.cams.dtype)
    scales = parameter_scales(params, data, free)

    def unpack(y):
        cams = params.cams + free * scales.cams * y[0]
        boards = params.boards + scales.boards * y[1]
        return BundleParams(cams, boards)

    def fn(y, _):
        r = residuals(unpack(y), data)
        factor = _lsq_factor(_safe_norm(r), loss, scale)
        return (r * factor[..., None]).reshape(-1)

    y0 = (jnp.zeros_like(params.cams), jnp.zeros_like(params.boards))
    solver = optx.LevenbergMarquardt(rtol=rtol, atol=atol)
    sol = optx.least_squares(fn, solver, y0, max_steps=max_iterations, throw=False)
    out = unpack(sol.value)
    cost = total_cost(out, data, loss, scale)
    status = jnp.where(sol.result == optx.RESULTS.successful, 0, 1)
    steps = sol.stats["num_steps"]
    info = SolveInfo(cost, total_cost(params, data, loss, scale), steps, steps, status)
    return out, info


def solve(
    params: BundleParams,
    data: BundleData,
    free: Float[Array, "cams 15"],
    solver: Literal["structured", "optimistix"] = "structured",
    loss: Loss = "linear",
    scale: float = 1.0,
    max_iterations: int = 100,
) -> tuple[BundleParams, SolveInfo]:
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
    return jnp.where(data.mask > 0, _safe_norm(residuals(params, data)), jnp.nan)
