"""Initial camera poses from per-view board poses: pairwise averaging and a spanning tree.

World frame = the reference camera's frame (x right, y down, z along its optical axis; mm).
For every camera pair the relative pose is measured at each instant both see the board
(``T_j<-i = T_j<-board T_i<-board^-1``) and averaged robustly (chordal mean of rotations after
discarding those far from the chordal median, component-wise median of translations). Cameras are
nodes of a graph weighted by shared views; every camera is chained to the reference along the
maximum spanning tree (the path whose weakest link shares the most views).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from jaxpose.calib.symmetry import Symmetry
from jaxpose.errors import JaxposeError


def _mat(rvec: np.ndarray) -> np.ndarray:
    return Rotation.from_rotvec(np.asarray(rvec, float)).as_matrix()


def _rvec(mat: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(mat).as_rotvec()


def project_to_so3(m: np.ndarray) -> np.ndarray:
    """The rotation closest to a 3x3 matrix (Frobenius)."""
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def average_rotations(rots: np.ndarray, max_deg: float = 5.0) -> tuple[np.ndarray, np.ndarray]:
    """Robust chordal mean of rotations ``(n, 3, 3)``.

    Starts from the member with the smallest median angle to all others (a medoid, robust to
    up to half outliers), keeps members within ``max(max_deg, 3 x median angle)`` of it and
    returns their chordal mean and the kept mask.
    """
    n = len(rots)
    if n == 1:
        return rots[0], np.ones(1, bool)
    rel = np.einsum("aij,bkj->abik", rots, rots)
    ang = np.degrees(np.arccos(np.clip((np.trace(rel, axis1=2, axis2=3) - 1) / 2, -1, 1)))
    medoid = int(np.argmin(np.median(ang, axis=1)))
    dev = ang[medoid]
    keep = dev <= max(max_deg, 3.0 * np.median(dev))
    return project_to_so3(rots[keep].sum(0)), keep


@dataclass(frozen=True)
class PairPose:
    """Relative pose ``x_j = R x_i + t`` of camera j from camera i, from ``count`` views.

    ``relabel`` maps each inlier instant to the board symmetry that j's detection has relative
    to i's.
    """

    rotation: np.ndarray
    translation: np.ndarray
    count: int
    relabel: dict[int, int]


def _angles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise rotation angles (deg) between ``(n, 3, 3)`` and ``(m, 3, 3)``."""
    tr = np.einsum("aij,bij->ab", a, b)
    return np.degrees(np.arccos(np.clip((tr - 1) / 2, -1, 1)))


def pairwise_poses(
    board_rot: np.ndarray,
    board_t: np.ndarray,
    valid: np.ndarray,
    symmetries: list[Symmetry] | None = None,
    tol_deg: float = 3.0,
) -> dict[tuple[int, int], PairPose]:
    """Relative poses of all camera pairs that share views.

    For each shared instant, camera j's board pose is tried under every board symmetry; the
    relative rotation that most instants agree on (within ``tol_deg``) wins, its inliers are
    averaged (chordal mean, median translation).

    Args:
        board_rot: ``(cams, instants, 3, 3)`` board→camera rotations.
        board_t: ``(cams, instants, 3)`` board→camera translations (mm).
        valid: ``(cams, instants)`` a pose exists.
        symmetries: board relabellings (default: identity only).
    """
    n_cams = valid.shape[0]
    if not symmetries:
        symmetries = [Symmetry("identity", np.arange(1), np.eye(3), np.zeros(3))]
    a = np.stack([s.rotation for s in symmetries])
    off = np.stack([s.translation for s in symmetries])
    n_sym = len(symmetries)
    out = {}
    for i in range(n_cams):
        for j in range(i + 1, n_cams):
            shared = np.nonzero(valid[i] & valid[j])[0]
            if len(shared) == 0:
                continue
            ri, ti = board_rot[i, shared], board_t[i, shared]
            rj = np.einsum("nab,sbc->nsac", board_rot[j, shared], a)
            tj = np.einsum("nab,sb->nsa", board_rot[j, shared], off) + board_t[j, shared][:, None]
            r_ji = np.einsum("nsab,ncb->nsac", rj, ri)
            t_ji = tj - np.einsum("nsab,nb->nsa", r_ji, ti)
            flat = r_ji.reshape(-1, 3, 3)
            ang = _angles(flat, flat).reshape(-1, len(shared), n_sym).min(axis=2)
            support = np.sum(ang <= tol_deg, axis=1)
            q = flat[int(np.argmax(support))]
            to_q = _angles(flat, q[None])[:, 0].reshape(len(shared), n_sym)
            best = np.argmin(to_q, axis=1)
            inl = to_q[np.arange(len(shared)), best] <= tol_deg
            if not np.any(inl):
                continue
            rots = r_ji[np.nonzero(inl)[0], best[inl]]
            trans = t_ji[np.nonzero(inl)[0], best[inl]]
            rot = project_to_so3(rots.sum(0))
            t = np.median(trans, axis=0)
            relabel = {int(b): int(s) for b, s in zip(shared[inl], best[inl], strict=False)}
            out[(i, j)] = PairPose(rot, t, int(inl.sum()), relabel)
            out[(j, i)] = PairPose(rot.T, -rot.T @ t, int(inl.sum()), relabel)
    return out


def spanning_tree(n_cams: int, weights: np.ndarray, root: int) -> np.ndarray:
    """Parent of each camera in the maximum spanning tree from ``root`` (Prim); -1 = root or
    unreachable."""
    parent = np.full(n_cams, -1)
    in_tree = np.zeros(n_cams, bool)
    in_tree[root] = True
    best = np.where(weights[root] > 0, weights[root], 0).astype(float)
    best_from = np.full(n_cams, root)
    for _ in range(n_cams - 1):
        cand = np.where(~in_tree & (best > 0), best, -1)
        k = int(np.argmax(cand))
        if cand[k] <= 0:
            break
        in_tree[k] = True
        parent[k] = best_from[k]
        better = ~in_tree & (weights[k] > best)
        best[better] = weights[k][better]
        best_from[better] = k
    return parent


def connection_table(names: tuple[str, ...], weights: np.ndarray) -> str:
    """'cam0: cam1 (12), cam2 (3); cam3: none; ...' of shared views."""
    parts = []
    for i, name in enumerate(names):
        others = [
            f"{names[j]} ({int(weights[i, j])})"
            for j in range(len(names))
            if j != i and weights[i, j] > 0
        ]
        parts.append(f"{name}: {', '.join(others) if others else 'none'}")
    return "; ".join(parts)


@dataclass(frozen=True)
class ExtrinsicInit:
    """Initial world→camera poses (world = reference camera frame) and board→world poses.

    Attributes:
        rvecs, tvecs: ``(cams, 3)`` world→camera.
        board_poses: ``(instants, 6)`` board→world ``(rvec, tvec)``; NaN where no camera sees it.
        parent: ``(cams,)`` spanning-tree parent (-1 for the reference).
        shared: ``(cams, cams)`` number of consistent shared views.
        correction: ``(cams, instants)`` index of the board symmetry that makes each view
            consistent with the others of its instant (0 = identity); -1 = no pose, or a view
            that agrees with no other view of its instant (an outlier).
    """

    rvecs: np.ndarray
    tvecs: np.ndarray
    board_poses: np.ndarray
    parent: np.ndarray
    shared: np.ndarray
    correction: np.ndarray


def init_extrinsics(
    names: tuple[str, ...],
    board_rvecs: np.ndarray,
    board_tvecs: np.ndarray,
    valid: np.ndarray,
    view_errors: np.ndarray,
    reference: int = 0,
    symmetries: list[Symmetry] | None = None,
    file=None,
    tol_deg: float = 5.0,
) -> ExtrinsicInit:
    """Chain every camera to the reference along the best path of shared views.

    Args:
        names: camera names.
        board_rvecs, board_tvecs: ``(cams, instants, 3)`` board→camera poses (solvePnP).
        valid: ``(cams, instants)`` where those poses exist.
        view_errors: ``(cams, instants)`` RMS of each view under its camera's intrinsics (px).
        reference: the camera whose frame is the world.
        symmetries: relabellings the detector may have made (see :mod:`jaxpose.calib.symmetry`).
        file: the calibration folder (for error messages).
        tol_deg: how far (deg) a view's board orientation may be from its instant's.

    Raises:
        JaxposeError: a camera shares no chain of board views with the reference.
    """
    n_cams, n_inst = valid.shape
    if not symmetries:
        symmetries = [Symmetry("identity", np.arange(1), np.eye(3), np.zeros(3))]
    rot = np.zeros((n_cams, n_inst, 3, 3))
    rot[valid] = _mat(board_rvecs[valid])
    pairs = pairwise_poses(rot, board_tvecs, valid, symmetries)
    shared = np.zeros((n_cams, n_cams))
    for (i, j), p in pairs.items():
        shared[i, j] = p.count
    parent = spanning_tree(n_cams, shared, reference)
    lost = [names[c] for c in range(n_cams) if c != reference and parent[c] < 0]
    if lost:
        raise JaxposeError(
            f"camera(s) {', '.join(lost)} share no chain of board views with the reference "
            f"camera '{names[reference]}', so their poses cannot be found. Shared views: "
            f"{connection_table(names, shared)}.",
            file=file,
            key=", ".join(lost),
            fix="Take board images that these cameras see together with a connected camera.",
        )
    r_world = np.zeros((n_cams, 3, 3))
    t_world = np.zeros((n_cams, 3))
    r_world[reference] = np.eye(3)
    done = np.zeros(n_cams, bool)
    done[reference] = True

    def place(c: int) -> None:
        if done[c]:
            return
        p = parent[c]
        place(p)
        rel = pairs[(p, c)]
        r_world[c] = rel.rotation @ r_world[p]
        t_world[c] = rel.rotation @ t_world[p] + rel.translation
        done[c] = True

    for c in range(n_cams):
        place(c)

    # per instant: the board orientation in the world under every correction of every view;
    # the view that most others agree with anchors the instant
    a = np.stack([s.rotation for s in symmetries])
    off = np.stack([s.translation for s in symmetries])
    correction = np.full((n_cams, n_inst), -1)
    board_poses = np.full((n_inst, 6), np.nan)
    for b in range(n_inst):
        cams = np.nonzero(valid[:, b])[0]
        if len(cams) == 0:
            continue
        # world board rotation of view c under correction s: R_world[c]^T R'_cb A_s
        w = np.einsum("cji,cjk,skl->csil", r_world[cams], rot[cams, b], a)
        anchor_ang = _angles(w[:, 0], w.reshape(-1, 3, 3)).reshape(len(cams), len(cams), -1)
        best_s = np.argmin(anchor_ang, axis=2)
        agree = np.min(anchor_ang, axis=2) <= tol_deg
        score = agree.sum(1) - 1e-3 * view_errors[cams, b]
        k = int(np.argmax(score))
        c_anchor = cams[k]
        correction[cams[agree[k]], b] = best_s[k][agree[k]]
        r_b = w[k, 0]
        t_b = r_world[c_anchor].T @ (board_tvecs[c_anchor, b] - t_world[c_anchor])
        board_poses[b] = np.concatenate([_rvec(r_b), t_b])
    del off
    return ExtrinsicInit(_rvec(r_world), t_world, board_poses, parent, shared, correction)
