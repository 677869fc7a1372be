"""DANNCE / Label3D's ``label3d_dannce.mat``: cameras and 2D/3D labels.

The layout (``scipy.io.loadmat``): ``camnames`` (1, C); ``params`` (C, 1) per camera ``K``
(3x3, MATLAB layout: the transpose of OpenCV's matrix, with a skew term), ``RDistort`` (k1 k2
k3), ``TDistort`` (p1 p2), ``r`` (3x3) and ``t`` (1x3, mm) with row vectors,
``x_cam = X @ r + t``; ``labelData`` (C, 1) per camera ``data_2d`` (S, 2K), ``data_3d`` (S, 3K),
``data_frame`` (S,).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jaxpose.errors import JaxposeError


@dataclass(frozen=True)
class DannceLabels:
    """What a ``label3d_dannce.mat`` holds, in OpenCV's conventions.

    Attributes:
        cameras: camera names.
        matrix: ``(C, 3, 3)`` camera matrices as OpenCV writes them (skew in ``[0, 1]``).
        dist: ``(C, 5)`` ``k1 k2 p1 p2 k3``.
        rvec, tvec: ``(C, 3)`` world→camera Rodrigues vector and translation (mm).
        points_2d: ``(S, C, K, 2)`` px, NaN where not labelled.
        points_3d: ``(S, K, 3)`` mm, NaN where not labelled.
        frames: ``(S,)`` the video frame of each labelled sample.
    """

    cameras: tuple[str, ...]
    matrix: np.ndarray
    dist: np.ndarray
    rvec: np.ndarray
    tvec: np.ndarray
    points_2d: np.ndarray
    points_3d: np.ndarray
    frames: np.ndarray

    @property
    def skew(self) -> np.ndarray:
        return self.matrix[:, 0, 1]

    def rig(self, size: tuple[int, int], *, skew: bool = True):
        """The cameras as a rig (``size``: the images' width and height, which the file does
        not hold); ``skew=False`` drops the matrices' skew term."""
        from jaxpose.geometry.camera import make_camera

        m = self.matrix
        return make_camera(
            self.rvec, self.tvec, np.stack([m[:, 0, 0], m[:, 1, 1]], -1), m[:, :2, 2],
            self.dist, names=self.cameras, sizes=[size] * len(self.cameras),
            skew=self.skew if skew else None,
        )  # fmt: skip


def _field(struct, name: str, path: Path, where: str) -> np.ndarray:
    try:
        return np.asarray(struct[name][0, 0], float)
    except (KeyError, ValueError, IndexError, TypeError):
        raise JaxposeError(f"{where} has no field {name!r}.", file=path, key=where) from None


def read_dannce_labels(path: str | Path) -> DannceLabels:
    """Read a ``label3d_dannce.mat`` (cameras, 2D and 3D labels)."""
    import cv2
    import scipy.io

    path = Path(path)
    try:
        m = scipy.io.loadmat(str(path))
    except (OSError, ValueError) as err:
        raise JaxposeError(f"cannot read the DANNCE file ({err}).", file=path) from err
    for key in ("camnames", "params", "labelData"):
        if key not in m:
            raise JaxposeError(f"the DANNCE file has no {key!r}.", file=path, key=key)
    names = tuple(str(np.asarray(c).ravel()[0]) for c in m["camnames"].ravel())
    params, labels = m["params"].ravel(), m["labelData"].ravel()
    if not len(params) == len(labels) == len(names):
        raise JaxposeError(
            f"{len(names)} camera names, {len(params)} params, {len(labels)} labelData.",
            file=path,
            fix="Each camera needs its params and labels.",
        )
    mats, dists, rvecs, tvecs, uv = [], [], [], [], []
    xyz = frames = None
    for i, (p, lab) in enumerate(zip(params, labels, strict=True)):
        where = f"params[{i}] ({names[i]})"
        k = _field(p, "K", path, where)
        rd = _field(p, "RDistort", path, where).ravel()
        td = _field(p, "TDistort", path, where).ravel()
        r = _field(p, "r", path, where)
        t = _field(p, "t", path, where).ravel()
        mats.append(k.T)
        rd = np.concatenate([rd, np.zeros(3 - len(rd))]) if len(rd) < 3 else rd
        dists.append([rd[0], rd[1], td[0], td[1], rd[2]])
        rvecs.append(cv2.Rodrigues(r.T)[0].ravel())
        tvecs.append(t)
        d2 = _field(lab, "data_2d", path, f"labelData[{i}] ({names[i]})")
        uv.append(d2.reshape(len(d2), -1, 2))
        if xyz is None:
            d3 = _field(lab, "data_3d", path, f"labelData[{i}]")
            xyz = d3.reshape(len(d3), -1, 3)
            frames = _field(lab, "data_frame", path, f"labelData[{i}]").ravel().astype(int)
    points_2d = np.stack(uv, axis=1)
    if points_2d.shape[2] != xyz.shape[1] or points_2d.shape[0] != xyz.shape[0]:
        raise JaxposeError(
            f"data_2d has {points_2d.shape[2]} points x {points_2d.shape[0]} samples but data_3d "
            f"{xyz.shape[1]} x {xyz.shape[0]}.",
            file=path,
        )
    return DannceLabels(
        names,
        np.array(mats),
        np.array(dists, float),
        np.array(rvecs),
        np.array(tvecs),
        points_2d,
        xyz,
        frames,
    )


def deskew(labels: DannceLabels, points_2d: np.ndarray) -> np.ndarray:
    """Pixels as a skew-free camera with the same ``fx, fy, cx, cy`` sees them:
    ``x - skew (y - cy) / fy`` (for a rig model without a skew term)."""
    s = labels.skew[None, :, None]
    fy = labels.matrix[:, 1, 1][None, :, None]
    cy = labels.matrix[:, 1, 2][None, :, None]
    out = np.array(points_2d, float)
    out[..., 0] = out[..., 0] - s * (out[..., 1] - cy) / fy
    return out
