"""``jaxpose import deepfly3d``: DeepFly3D's result pickle as a jaxpose session of the fly.

DeepFly3D writes ``df3d_result_<folder>.pkl`` (``pose_result_<folder>.pkl`` in its older
releases) beside the images: a dict with

- ``points2d`` ``(cams, frames, 38, 2)``: **normalized** to ``[0, 1]`` by the image size and in
  (row, column) order, i.e. ``(y / height, x / width)``; a point a camera does not see is
  ``(0, 0)`` (DeepFly3D's own reader multiplies by ``image_shape[::-1]`` and swaps the axes);
- one entry per camera index ``0..cams-1``: ``{"R", "tvec", "intr", "distort"}`` (OpenCV's
  world-to-camera rotation and translation, 3x3 camera matrix, 5 distortion terms);
- ``points3d_wo_procrustes`` ``(frames, 38, 3)`` in the cameras' frame (``(0, 0, 0)`` where
  fewer than two cameras saw a point) and ``points3d``, the same aligned to a template fly
  (Procrustes): only the former is the rig's truth;
- ``image_shape`` ``[width, height]`` (newer releases; else give ``--size W H``).

Writes ``session.toml`` (``[skeleton] preset = "fly"``: DeepFly3D's 38 points, in its order),
``calibration.toml``, ``keypoints/camera_<i>.analysis.h5`` (pixels, unseen points NaN),
``truth/joints.npz`` + ``truth/calibration.toml`` where the pickle holds 3D in the rig's frame,
and ``import.toml``. A pickle can run code when it is read: import only files you trust.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np

from jaxpose.errors import JaxposeError
from jaxpose.importers.destination import new_session_folder, write_record, write_toml
from jaxpose.importers.sleap_files import write_analysis_h5
from jaxpose.io.atomic import save_npz
from jaxpose.io.rigfile import write_rig
from jaxpose.skeleton import preset

PATTERNS = ("df3d_result*.pkl", "pose_result*.pkl")
_CALIB_KEYS = ("R", "tvec", "intr", "distort")


def _result_file(src: Path) -> Path:
    if src.is_file():
        return src
    found = sorted({p for pattern in PATTERNS for p in src.glob(pattern)})
    if len(found) == 1:
        return found[0]
    raise JaxposeError(
        "holds no DeepFly3D result (df3d_result*.pkl, pose_result*.pkl)"
        + (f" but several ({', '.join(p.name for p in found)})." if found else "."),
        file=src,
        fix="Give the result file itself: jaxpose import deepfly3d PATH/df3d_result_X.pkl DEST.",
    )


def _load(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            data = pickle.load(f)  # noqa: S301 - DeepFly3D's format; the docstring warns
    except Exception as e:  # noqa: BLE001 - any unreadable pickle is the same user error
        raise JaxposeError(f"is not a readable pickle ({e}).", file=path) from e
    if not isinstance(data, dict) or "points2d" not in data:
        raise JaxposeError(
            "is no DeepFly3D result: a dict with 'points2d' was expected.",
            file=path,
            key="points2d",
        )
    return data


def _points2d(data: dict, path: Path, n_nodes: int) -> np.ndarray:
    p = np.asarray(data["points2d"], dtype=float)
    if p.ndim != 4 or p.shape[2] != n_nodes or p.shape[3] != 2 or p.shape[0] < 2:
        raise JaxposeError(
            f"points2d has shape {p.shape}; DeepFly3D's is (cameras >= 2, frames, {n_nodes}, 2).",
            file=path,
            key="points2d",
        )
    seen = np.isfinite(p).all(-1) & ~np.isclose(p, 0.0).any(-1)
    if seen.any() and (p[seen].min() < 0.0 or p[seen].max() > 1.0):
        raise JaxposeError(
            f"points2d runs from {p[seen].min():.4g} to {p[seen].max():.4g}: DeepFly3D writes "
            "them normalized to [0, 1] by the image size.",
            file=path,
            key="points2d",
            fix="Give the result pickle as DeepFly3D saved it (points2d divided by the size).",
        )
    return np.where(seen[..., None], p, np.nan)


def _size(data: dict, size: tuple[int, int] | None, path: Path) -> tuple[int, int]:
    stored = data.get("image_shape")
    wh = None if stored is None else tuple(int(v) for v in np.asarray(stored).ravel()[:2])
    if size is not None:
        given = tuple(int(v) for v in size)
        if wh is not None and given != wh:
            raise JaxposeError(
                f"--size {given[0]} {given[1]} disagrees with the file's image_shape "
                f"{list(wh)} (width, height).",
                file=path,
                key="--size",
                fix="Leave --size out, or give the size the images really have.",
            )
        wh = given
    if wh is None:
        raise JaxposeError(
            "the DeepFly3D result holds no image_shape.",
            file=path,
            key="--size",
            fix="Give the images' width and height: --size W H (e.g. --size 960 480).",
        )
    if min(wh) < 1:
        raise JaxposeError(f"image size {wh} is no image size.", file=path, key="--size")
    return wh  # type: ignore[return-value]


def _rig(data: dict, n_cams: int, names: list[str], wh: tuple[int, int], path: Path):
    import cv2

    from jaxpose.geometry.camera import make_camera

    rvec, tvec, focal, centre, dist, skew = [], [], [], [], [], []
    for c in range(n_cams):
        entry = data.get(c, data.get(str(c)))
        missing = [k for k in _CALIB_KEYS if not isinstance(entry, dict) or entry.get(k) is None]
        if missing:
            raise JaxposeError(
                f"camera {c} has no calibration ({', '.join(missing)} missing).",
                file=path,
                key=str(c),
                fix="Run DeepFly3D's calibration (df3d-cli ... ) so the result holds the "
                "cameras, then import it.",
            )
        k = np.asarray(entry["intr"], dtype=float).reshape(3, 3)
        rvec.append(cv2.Rodrigues(np.asarray(entry["R"], dtype=float).reshape(3, 3))[0].ravel())
        tvec.append(np.asarray(entry["tvec"], dtype=float).reshape(3))
        focal.append([k[0, 0], k[1, 1]])
        centre.append(k[:2, 2])
        d = np.zeros(5)
        raw = np.asarray(entry["distort"], dtype=float).ravel()[:5]
        d[: raw.size] = raw
        dist.append(d)
        skew.append(k[0, 1])
    return make_camera(
        np.array(rvec), np.array(tvec), np.array(focal), np.array(centre), np.array(dist),
        names=names, sizes=[wh] * n_cams, skew=np.array(skew),
    )  # fmt: skip


def _truth(data: dict, n_frames: int, n_nodes: int, notes: list[str]) -> np.ndarray | None:
    pts = data.get("points3d_wo_procrustes")
    if pts is None:
        if data.get("points3d") is not None:
            notes.append(
                "points3d is aligned to a template fly (Procrustes), not in the cameras' "
                "frame: no truth written"
            )
        return None
    pts = np.asarray(pts, dtype=float)
    if pts.shape != (n_frames, n_nodes, 3):
        notes.append(f"points3d_wo_procrustes has shape {pts.shape}: no truth written")
        return None
    unseen = np.all(pts == 0.0, axis=-1)
    notes.append(
        f"truth from points3d_wo_procrustes ({int(unseen.sum())} point-frames at (0,0,0) "
        "taken as missing)"
    )
    return np.where(unseen[..., None], np.nan, pts)


def import_deepfly3d(
    src: Path,
    dest: Path,
    *,
    size: tuple[int, int] | None = None,
    fps: float | None = None,
    force: bool = False,
) -> list[str]:
    """Write the session; returns the notes (what was decided, for the console).

    Args:
        size: the images' width and height, where the result holds no ``image_shape``.
    """
    path = _result_file(Path(src))
    data = _load(path)
    skeleton = preset("fly")
    norm = _points2d(data, path, len(skeleton.nodes))
    wh = _size(data, size, path)
    n_cams, n_frames = norm.shape[:2]
    names = [f"camera_{c}" for c in range(n_cams)]
    rig = _rig(data, n_cams, names, wh, path)
    # (row, column) / size -> (x, y) px
    uv = np.stack([norm[..., 1] * wh[0], norm[..., 0] * wh[1]], axis=-1)
    notes = [
        f"{n_cams} cameras, {n_frames} frames, DeepFly3D's 38 points (the fly preset); "
        f"points2d (normalized row, column) scaled by {wh[0]}x{wh[1]} to pixels, (0, 0) as unseen "
        f"({int(np.isnan(uv[..., 0]).sum())} camera-point-frames)"
    ]
    truth = _truth(data, n_frames, len(skeleton.nodes), notes)
    recording: dict = {"cameras": names}
    if fps is not None:
        recording["fps"] = float(fps)
    meta = {"source": str(path.resolve()), "imported_from": "DeepFly3D result pickle"}
    with new_session_folder(Path(dest), path.parent, force) as tmp:
        write_toml(tmp / "session.toml", {"recording": recording, "skeleton": {"preset": "fly"}})
        write_rig(tmp / "calibration.toml", rig, meta)
        for c, cam in enumerate(names):
            write_analysis_h5(
                tmp / "keypoints" / f"{cam}.analysis.h5", uv[c], skeleton.nodes, skeleton.edges
            )
        if truth is not None:
            write_rig(tmp / "truth" / "calibration.toml", rig, meta)
            save_npz(tmp / "truth" / "joints.npz", joints=truth, nodes=np.array(skeleton.nodes))
        write_record(tmp, "deepfly3d", path, notes, size=list(wh))
    return notes
