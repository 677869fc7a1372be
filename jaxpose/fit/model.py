"""The animal model: legs as chains of rigid links, measured on the hand-clicked first frame."""

from __future__ import annotations

from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from jaxpose.errors import JaxposeError
from jaxpose.geometry.align import umeyama
from jaxpose.geometry.camera import Camera
from jaxpose.geometry.rotation import kabsch
from jaxpose.geometry.triangulate import triangulate, triangulate_robust_many


class AnimalModel(eqx.Module):
    """Legs of ``J`` joints root→tip with fixed link lengths.

    Attributes:
        lengths: ``(legs, J - 1)`` link lengths (mm).
        rest_joints: ``(legs, J, 3)`` the pose the model was measured on (the first frame).
        rest_reference: ``(n_ref, 3)`` the body's reference points in that pose (may be empty).
        legs: leg names in leg-axis order (static).
        rest_cov: ``(legs, J, 3, 3)`` mm², the covariance of ``rest_joints`` where they were
            measured (the clicks' triangulation, :func:`click_covariance`), or None. The fit
            holds the roots and link lengths from them fixed; each frame's joint covariance
            then inherits their uncertainty (:func:`jaxpose.fit.pipeline.fit_frame`).
        anchor_cov: ``(legs, 3 + links, 3 + links)`` mm², per leg the covariance of what the
            fit holds fixed, its root and its link lengths, in the rest pose, where it was
            estimated directly (the sequence solve's anatomy,
            :func:`jaxpose.fit.sequence.fit_sequence`), or None: then derived from
            ``rest_cov`` (:func:`anchor_covariance`).
    """

    lengths: Float[Array, "legs links"]
    rest_joints: Float[Array, "legs J 3"]
    rest_reference: Float[Array, "n_ref 3"]
    legs: tuple[str, ...] = eqx.field(static=True)
    rest_cov: Float[Array, "legs J 3 3"] | None = None
    anchor_cov: Float[Array, "legs k k"] | None = None

    @property
    def n_legs(self) -> int:
        return len(self.legs)

    @property
    def n_joints(self) -> int:
        return self.rest_joints.shape[1]

    @property
    def reach(self) -> Float[Array, " legs"]:
        """Length of each leg stretched straight."""
        return jnp.sum(self.lengths, axis=-1)


def rest_pose_at(model: AnimalModel, roots) -> np.ndarray:
    """The rest pose ``(legs, J, 3)`` moved rigidly onto this frame's ``roots`` ``(legs, 3)``
    (least squares; with fewer than three legs, translated only)."""
    rest = np.asarray(model.rest_joints, float)
    roots = np.asarray(roots, float)
    if len(roots) < 3:
        return rest + (roots - rest[:, 0])[:, None, :]
    return umeyama(rest[:, 0], roots, with_scale=False).apply(rest)


def anchor_covariance(model: AnimalModel, roots: Float[Array, "legs 3"]):
    """Per leg ``(legs, 3 + links, 3 + links)``: the covariance of the inputs the fit holds
    fixed, its root (carried onto this frame: the rest covariance turned with the body) and
    its link lengths.

    From ``model.anchor_cov`` where the anatomy was estimated, else from the clicked joints'
    covariances ``rest_cov``: each link's length along the link (neighbouring links'
    correlation through their shared joint is kept, and so is the root's with the coxa's
    length, which is measured from the clicked root).
    """
    rest = model.rest_joints
    if model.anchor_cov is not None:
        c = model.anchor_cov
    else:
        cov = model.rest_cov
        d = rest[:, 1:] - rest[:, :-1]
        u = d / jnp.linalg.norm(d, axis=-1, keepdims=True)  # legs, links, 3
        # a length is |b - a|: its gradient is -u at a and u at b
        n_links = u.shape[1]
        g = jnp.zeros((u.shape[0], n_links, n_links + 1, 3))
        idx = jnp.arange(n_links)
        g = g.at[:, idx, idx].set(-u).at[:, idx, idx + 1].set(u)
        len_cov = jnp.einsum("laji,ljik,lbjk->lab", g, cov, g)
        cross = -jnp.einsum("ljk,lk->lj", cov[:, 0], u[:, 0])  # cov(root, coxa length)
        k = 3 + n_links
        c = jnp.zeros((u.shape[0], k, k))
        c = c.at[:, :3, :3].set(cov[:, 0]).at[:, 3:, 3:].set(len_cov)
        c = c.at[:, :3, 3].set(cross).at[:, 3, :3].set(cross)
    # the root turned with the body onto this frame; the lengths do not turn
    rot = kabsch(rest[:, 0], roots) if model.n_legs >= 3 else jnp.eye(3)
    t = jax.scipy.linalg.block_diag(rot, jnp.eye(c.shape[-1] - 3, dtype=rot.dtype))
    return jnp.einsum("ij,ljk,mk->lim", t, c, t)


def model_from_joints(joints, legs: tuple[str, ...], reference=None, cov=None) -> AnimalModel:
    """A model whose link lengths are those of the given pose ``(legs, J, 3)`` (``cov``: its
    joints' covariance, ``(legs, J, 3, 3)``, or None)."""
    joints = jnp.asarray(joints, dtype=float)
    if joints.ndim != 3 or joints.shape[0] != len(legs) or joints.shape[2] != 3:
        raise ValueError(f"joints must be (legs={len(legs)}, J, 3), got {joints.shape}")
    lengths = jnp.linalg.norm(jnp.diff(joints, axis=1), axis=-1)
    ref = jnp.zeros((0, 3)) if reference is None else jnp.asarray(reference, dtype=float)
    cov = None if cov is None else jnp.asarray(cov, dtype=float)
    return AnimalModel(lengths, joints, ref, tuple(legs), cov)


def click_covariance(rig: Camera, points_2d, points) -> np.ndarray:
    """The covariance ``(..., 3, 3)`` mm² of points triangulated from 2D clicks.

    Per point ``A⁻¹ (Σ_v σ_v² J_vᵀ J_v) A⁻¹`` with ``A = Σ_v J_vᵀ J_v`` over the views ``v``
    that clicked it (``J_v`` its projection's Jacobian; the triangulation weighs every view
    alike). The clicks' noise ``σ_v²`` is estimated per camera and joint index from the
    triangulation's own reprojection errors, pooled over the legs: a person guesses a joint in
    the views where it is hidden and clicks it where it is seen, and which views those are
    depends mostly on the camera. The expected squared error of camera ``c``'s clicks,
    ``Σ_u σ_u² Σ_legs |δ_cu I − H_cu|²`` (``H`` the triangulation's hat matrix), is matched
    to the observed one by non-negative least squares. Where that cannot separate the cameras
    (fewer than three clicked this joint index, or the system is ill-conditioned) one noise
    per joint index is used: ``|r|²`` over ``2k − 3`` degrees of freedom for ``k`` views. A
    point of one view only gets NaN.

    Args:
        rig: the cameras.
        points_2d: ``(cams, legs, J, 2)`` px clicks, NaN where not clicked.
        points: ``(legs, J, 3)`` their triangulation.
    """
    uv = np.asarray(points_2d, float)
    x = jnp.asarray(points, float)
    seen = np.all(np.isfinite(uv), axis=-1)  # cams, legs, J
    proj, jac = map(np.asarray, _project_with_jacobian(rig, x))
    jac = np.where(seen[..., None, None], np.moveaxis(jac, 2, 0), 0.0)  # cams, legs, J, 2, 3
    r2 = np.where(seen, np.sum((np.where(seen[..., None], uv, 0.0) - proj) ** 2, -1), 0.0)
    k = seen.sum(0)  # legs, J
    ok = k >= 2
    info = np.einsum("cljai,cljak->ljik", jac, jac)
    inv = np.full(info.shape, np.nan)
    inv[ok] = np.linalg.inv(info[ok])
    sigma2 = _click_noise(jac, inv, r2, seen, ok)  # cams, J
    meat = np.einsum("cj,cljai,cljak->ljik", np.nan_to_num(sigma2), jac, jac)
    return np.where(ok[..., None, None], inv @ meat @ inv, np.nan)


@jax.jit
def _project_with_jacobian(rig: Camera, points: Float[Array, "legs J 3"]):
    """The points' projections ``(cams, legs, J, 2)`` and each one's Jacobian ``(legs, J,
    cams, 2, 3)`` (jitted: run eagerly, the nested vmap of jacfwd compiles dozens of ops)."""
    from jaxpose.geometry.camera import project_rig

    jac = jax.vmap(jax.vmap(jax.jacfwd(lambda p: project_rig(rig, p))))(points)
    return project_rig(rig, points), jac


def _click_noise(jac, inv, r2, seen, ok) -> np.ndarray:
    """``(cams, J)`` the clicks' noise variance per camera and joint index (see
    :func:`click_covariance`); NaN where no point of that index triangulates."""
    from scipy.optimize import nnls

    n_cams, _, n_j = seen.shape
    safe = np.where(ok[..., None, None], inv, 0.0)
    # hat-matrix blocks H_cu = J_c A⁻¹ J_uᵀ per leg and joint: (legs, J, cams, cams, 2, 2)
    hat = np.einsum("cljai,ljik,uljbk->ljcuab", jac, safe, jac)
    eye = np.eye(n_cams)[:, :, None, None] * np.eye(2)
    spread = np.sum((eye - hat) ** 2, axis=(-1, -2))  # legs, J, cams, cams
    used = (seen & ok[None]).transpose(1, 2, 0)  # legs, J, cams
    spread = spread * used[..., :, None] * used[..., None, :]
    out = np.full((n_cams, n_j), np.nan)
    for j in range(n_j):
        rows = used[:, j].any(0)
        if not rows.any():
            continue
        m = spread[:, j].sum(0)[np.ix_(rows, rows)]
        rhs = np.where(used[:, j].T, r2[:, :, j], 0.0).sum(1)[rows]
        dof = max(int(np.sum(2 * seen[:, ok[:, j], j].sum(0) - 3)), 1)
        pooled = rhs.sum() / dof
        out[rows, j] = pooled
        if rows.sum() >= 3 and np.linalg.cond(m) < 1e8:
            out[rows, j] = nnls(m, rhs)[0]
    return out


def model_from_clicks(clicks, rig: Camera, legs: tuple[str, ...], file=None) -> AnimalModel:
    """Triangulate an :class:`~jaxpose.io.init_file.InitClicks` and measure the links.

    Args:
        clicks: joints_2d ``(cams, legs, J, 2)`` and reference_2d ``(cams, n_ref, 2)``, NaN unseen.
        rig: the calibrated cameras (order of the session's cameras).
        legs: leg names.
        file: the init file (for messages).

    Raises:
        JaxposeError: a joint that cannot be triangulated, or a link of zero length.
    """
    joints_2d = jnp.asarray(clicks.joints_2d, dtype=float)
    if joints_2d.shape[0] != rig.n_cams:
        raise JaxposeError(
            f"has clicks for {joints_2d.shape[0]} cameras but the rig has {rig.n_cams}.",
            file=file,
            fix="Use the calibration.toml of this session.",
        )
    joints = np.asarray(jax.jit(triangulate)(rig, joints_2d))
    ref_2d = np.asarray(clicks.reference_2d, dtype=float)
    reference = None
    if ref_2d.shape[1]:
        reference = np.asarray(jax.jit(triangulate)(rig, jnp.asarray(ref_2d)))
    bad = ~np.all(np.isfinite(joints), axis=-1)
    if bad.any():
        leg, j = np.argwhere(bad)[0]
        raise JaxposeError(
            f"leg {legs[leg]} joint {j} could not be triangulated.",
            file=file,
            key=legs[leg],
            fix="Click it in at least two views (`jaxpose annotate`).",
        )
    lengths = np.linalg.norm(np.diff(joints, axis=1), axis=-1)
    _refuse_zero_links(lengths, 1e-6, legs, file, "Re-click them (`jaxpose annotate`).")
    cov = click_covariance(rig, joints_2d, joints)
    return model_from_joints(joints, legs, reference, cov)


def _refuse_zero_links(lengths, tol: float, legs, file, fix: str) -> None:
    """A link shorter than ``tol`` (mm): its two joints are one point, no animal."""
    if np.any(lengths < tol):
        leg, j = np.argwhere(lengths < tol)[0]
        raise JaxposeError(
            f"leg {legs[leg]} joints {j} and {j + 1} triangulate to the same point.",
            file=file,
            key=legs[leg],
            fix=fix,
        )


def load_model(session, rig: Camera, init_path: str | Path | None = None) -> AnimalModel:
    """Read the session's init.toml and build the model from it."""
    from jaxpose.io.init_file import read_init

    path = Path(init_path) if init_path is not None else session.init_toml
    if not path.is_file():
        raise JaxposeError(
            "init.toml is missing: tracking needs the first frame's joints.",
            file=path,
            fix="Click them with `jaxpose annotate SESSION`.",
        )
    clicks = read_init(path, session)
    return model_from_clicks(clicks, rig, tuple(session.animal.legs), file=path)


LENGTH_TOLERANCE = 0.1
"""A triangulated leg is trusted where every link is within this fraction of its length: a
detection swapped or misplaced in views that happen to agree bends a link out of shape."""


def consistent_legs(joints, lengths) -> np.ndarray:
    """``(frames, legs)``: the legs triangulated whole with every link within
    :data:`LENGTH_TOLERANCE` of ``lengths`` ``(legs, links)``."""
    joints = np.asarray(joints, float)
    link = np.linalg.norm(np.diff(joints, axis=-2), axis=-1)
    with np.errstate(invalid="ignore"):
        ok = np.abs(link / np.asarray(lengths, float) - 1.0) <= LENGTH_TOLERANCE
    return np.all(ok, axis=-1)


def nearest_consistent(joints, good, frame: int, fallback) -> np.ndarray:
    """Each leg at ``frame`` from ``joints`` ``(frames, legs, J, 3)`` where ``good``
    ``(frames, legs)``, else from the nearest frame where it is, else ``fallback``'s."""
    out = np.array(fallback, float, copy=True)
    for leg in range(out.shape[0]):
        frames = np.flatnonzero(good[:, leg])
        if frames.size:
            out[leg] = joints[frames[np.argmin(np.abs(frames - frame))], leg]
    return out


def model_from_keypoints(
    points_2d,
    confidence,
    rig: Camera,
    legs: tuple[str, ...],
    *,
    threshold_px: float,
    min_frames: int = 3,
    file=None,
    pad_to: int | None = None,
) -> tuple[AnimalModel, np.ndarray]:
    """The animal measured on 2D detections over the whole recording (no clicks needed).

    Every frame's joints are triangulated robustly (view subsets, reprojection gating at
    ``threshold_px``, :func:`jaxpose.geometry.triangulate.triangulate_robust_many`); each link's
    length is the median of its length over the frames where both its ends triangulated;
    the rest pose is the frame with the most legs triangulated consistently (whole, every link
    within :data:`LENGTH_TOLERANCE` of its median; a leg that is not is taken from the frame
    nearest in time where it is). The roots are the chains' first joints.

    Args:
        points_2d: ``(frames, cams, legs, J, 2)`` px, NaN = not detected.
        confidence: ``(frames, cams, legs, J)``, 0 = not detected.
        rig: the calibrated cameras.
        legs: leg names.
        threshold_px: reprojection error (px) above which a view disagrees.
        min_frames: a link measured in fewer frames is an error.
        file: what to name in messages (the keypoints folder).
        pad_to: :func:`~jaxpose.geometry.triangulate.triangulate_robust_many`'s.

    Returns:
        The model and the triangulated joints ``(frames, legs, J, 3)`` (NaN where no two
        views agree).
    """
    points_2d = np.asarray(points_2d, float)
    n_frames, n_cams, n_legs, n_joints, _ = points_2d.shape
    uv = np.moveaxis(points_2d, 1, 0).reshape(n_cams, -1, 2)
    w = np.moveaxis(np.asarray(confidence, float), 1, 0).reshape(n_cams, -1)
    tri = triangulate_robust_many(rig, uv, w, threshold_px=threshold_px, pad_to=pad_to)
    joints = np.asarray(tri.points).reshape(n_frames, n_legs, n_joints, 3)
    link = np.linalg.norm(np.diff(joints, axis=2), axis=-1)  # frames, legs, links
    counts = np.sum(np.isfinite(link), axis=0)
    if np.any(counts < min_frames):
        leg, j = np.argwhere(counts < min_frames)[0]
        raise JaxposeError(
            f"leg {legs[leg]} joints {j} and {j + 1} are triangulated together in only "
            f"{counts[leg, j]} of {n_frames} frames (two views that agree within "
            f"{threshold_px:g} px are needed): their link length cannot be measured.",
            file=file,
            key=legs[leg],
            fix="Check [keypoints] names those body parts in at least two cameras, lower "
            "min_likelihood, or click the first frame (init.toml).",
        )
    lengths = np.nanmedian(link, axis=0)
    _refuse_zero_links(
        lengths,
        1e-9,
        legs,
        file,
        "Two body parts of [keypoints] name the same detection: fix the names.",
    )
    good = consistent_legs(joints, lengths)
    best = int(np.argmax(good.sum(axis=1)))
    for leg in np.flatnonzero(~np.any(good, axis=0)):
        raise JaxposeError(
            f"leg {legs[leg]} is never triangulated whole, with its links within "
            f"{LENGTH_TOLERANCE:.0%} of their median lengths, in any frame.",
            file=file,
            key=legs[leg],
            fix="Check the detections of that leg (`jaxpose check` lists the body parts "
            "that are never confident).",
        )
    rest = nearest_consistent(joints, good, best, joints[best])
    model = AnimalModel(jnp.asarray(lengths), jnp.asarray(rest), jnp.zeros((0, 3)), tuple(legs))
    return model, joints
