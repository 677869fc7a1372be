"""``calibration.toml``: the camera rig in the layout aniposelib and anipose read and write.

One table per camera, ``[cam_0]``, ``[cam_1]``, … (zero-padded once there are more than ten so
they sort in camera order), each with ``name, size, matrix, distortions, rotation,
translation``; a free-form ``[metadata]`` table.

Lenses and camera matrices as anipose has them: a pinhole camera's ``distortions`` are OpenCV's
``k1 k2 p1 p2 k3``; a fisheye camera (``cv2.fisheye``) has ``fisheye = true`` and four,
``k1 k2 k3 k4``. A matrix may carry a skew ``matrix[0][1]`` (Label3D/DANNCE calibrations have
one): it is kept in the projection, ``u = fx xd + skew yd + cx``, and written back. (aniposelib
itself projects with OpenCV, which ignores a skew: its pixels then differ from jaxpose's.)
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from jaxpose.config import read_toml
from jaxpose.errors import JaxposeError
from jaxpose.geometry.camera import Camera, make_camera
from jaxpose.io.atomic import write_text
from jaxpose.io.session import BoardSpec

_CAMERA_KEYS = {"name", "size", "matrix", "distortions", "rotation", "translation"}
# aniposelib writes ``fisheye = true`` for fisheye cameras (and nothing for pinhole ones)
_OPTIONAL_KEYS = {"fisheye"}
_PINHOLE_TERMS = "k1 k2 p1 p2 k3"
_FISHEYE_TERMS = "k1 k2 k3 k4"


def _section_names(n: int) -> list[str]:
    width = len(str(n - 1)) if n > 10 else 1
    return [f"cam_{i:0{width}d}" for i in range(n)]


def _array(value: Any, shape: tuple[int, ...], file: Path, key: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise JaxposeError(
            f"must be numbers of shape {list(shape)}, got {value!r}.", file=file, key=key
        ) from None
    if arr.shape != shape:
        raise JaxposeError(
            f"must have shape {list(shape)}, got {list(arr.shape)}.", file=file, key=key
        )
    if not np.all(np.isfinite(arr)):
        raise JaxposeError(
            "contains NaN or infinity.",
            file=file,
            key=key,
            fix="Re-run `jaxpose calibrate` or correct the value.",
        )
    return arr


# a rotation given as a matrix: how far R^T R may be from the identity (files print ~1e-8)
_ORTHONORMAL_TOL = 1e-5


def _rotation(value: Any, file: Path, key: str) -> np.ndarray:
    """A rotation vector (3 numbers), or a 3x3 rotation matrix (as some tools write it)."""
    arr = np.asarray(value, dtype=object)
    if arr.shape != (3, 3):
        return _array(value, (3,), file, key)
    R = _array(value, (3, 3), file, key)
    det = float(np.linalg.det(R))
    off = float(np.abs(R.T @ R - np.eye(3)).max())
    if off > _ORTHONORMAL_TOL or det <= 0:
        raise JaxposeError(
            f"is a 3x3 matrix but not a rotation (det {det:.6g}, R^T R off the identity by "
            f"{off:.3g}): a camera's rotation must be orthonormal with det +1.",
            file=file,
            key=key,
            fix="Write the rotation as a rotation vector (Rodrigues, 3 numbers), as "
            "`jaxpose calibrate` and aniposelib do, or correct the matrix.",
        )
    import cv2

    return cv2.Rodrigues(R)[0].ravel()


def rig_from_dict(data: dict[str, Any], file: Path) -> tuple[Camera, dict[str, Any]]:
    """Parse the tables of a calibration.toml into a rig and its metadata."""
    cam_keys = sorted((k for k in data if k.startswith("cam_")), key=lambda k: int(k[4:]))
    others = [k for k in data if not k.startswith("cam_") and k != "metadata"]
    if others:
        raise JaxposeError(
            f"unknown table(s) {others}; expected [cam_N] and [metadata].", file=file
        )
    if not cam_keys:
        raise JaxposeError("no [cam_N] tables.", file=file, fix="Is this a calibration.toml?")
    rvecs, tvecs, focals, centers, dists, names, sizes = [], [], [], [], [], [], []
    skews, lenses = [], []
    for key in cam_keys:
        table = data[key]
        if not isinstance(table, dict):
            raise JaxposeError("must be a table.", file=file, key=key)
        missing = _CAMERA_KEYS - set(table)
        if missing:
            raise JaxposeError(f"missing key(s) {sorted(missing)}.", file=file, key=key)
        unknown = set(table) - _CAMERA_KEYS - _OPTIONAL_KEYS
        if unknown:
            raise JaxposeError(f"unknown key(s) {sorted(unknown)}.", file=file, key=key)
        fisheye = table.get("fisheye", False)
        if not isinstance(fisheye, bool):
            raise JaxposeError(
                f"must be true or false, got {fisheye!r}.", file=file, key=f"{key}.fisheye"
            )
        k = _array(table["matrix"], (3, 3), file, f"{key}.matrix")
        if np.any(np.abs(k[2] - [0, 0, 1]) > 1e-9) or abs(k[1, 0]) > 1e-9:
            raise JaxposeError(
                "matrix must be [[fx, skew, cx], [0, fy, cy], [0, 0, 1]].",
                file=file,
                key=f"{key}.matrix",
            )
        if k[0, 0] <= 0 or k[1, 1] <= 0:
            raise JaxposeError("focal lengths must be positive.", file=file, key=f"{key}.matrix")
        dists.append(_distortions(table["distortions"], fisheye, file, f"{key}.distortions"))
        size = _array(table["size"], (2,), file, f"{key}.size")
        if np.any(size < 1) or np.any(size != np.round(size)):
            raise JaxposeError(
                f"is {[float(v) if v != int(v) else int(v) for v in size]}: a camera's image "
                "size is its [width, height] in whole px (the focal length, the principal "
                "point and the detections are judged against it).",
                file=file,
                key=f"{key}.size",
                fix="Set it to the calibration images' [width, height].",
            )
        rvecs.append(_rotation(table["rotation"], file, f"{key}.rotation"))
        tvecs.append(_array(table["translation"], (3,), file, f"{key}.translation"))
        focals.append([k[0, 0], k[1, 1]])
        centers.append([k[0, 2], k[1, 2]])
        skews.append(k[0, 1])
        lenses.append(fisheye)
        names.append(str(table["name"]))
        sizes.append((int(size[0]), int(size[1])))
    if len(set(names)) != len(names):
        raise JaxposeError(f"camera names repeat: {names}.", file=file)
    rig = make_camera(
        rvecs,
        tvecs,
        focals,
        centers,
        dists,
        names=tuple(names),
        sizes=tuple(sizes),
        skew=skews,
        fisheye=lenses,
    )
    return rig, dict(data.get("metadata", {}))


def _distortions(value: Any, fisheye: bool, file: Path, key: str) -> np.ndarray:
    """A camera's distortion terms as the core's 5-vector (a fisheye's k1..k4, then 0)."""
    terms = _FISHEYE_TERMS if fisheye else _PINHOLE_TERMS
    most = len(terms.split())
    lens = "a fisheye camera" if fisheye else "a pinhole camera (no `fisheye = true`)"
    try:
        d = np.asarray(value, dtype=float).ravel()
    except (TypeError, ValueError):
        raise JaxposeError(
            f"must be 1 to {most} numbers ({terms}), got {value!r}.", file=file, key=key
        ) from None
    if d.size > most or d.size == 0:
        raise JaxposeError(
            f"{lens} needs 1 to {most} distortion terms ({terms}), got {d.size}.",
            file=file,
            key=key,
            fix="A fisheye lens (cv2.fisheye) has four terms: remove `fisheye = true` if these "
            "are a pinhole camera's k1 k2 p1 p2 k3."
            if fisheye and d.size == 5
            else None,
        )
    return _array(np.pad(d, (0, 5 - d.size)), (5,), file, key)


def read_rig(path: str | Path) -> tuple[Camera, dict[str, Any]]:
    """Read a calibration.toml. Returns the rig (cameras in file order) and its metadata."""
    path = Path(path)
    return rig_from_dict(read_toml(path), path)


def rig_to_dict(rig: Camera, metadata: dict[str, Any] | None = None) -> dict[str, Any]:
    """The TOML tables of a rig (floats kept exactly: TOML floats round-trip via repr)."""
    n = rig.n_cams
    names = rig.names or tuple(f"cam{i}" for i in range(n))
    sizes = rig.sizes or tuple((0, 0) for _ in range(n))
    out: dict[str, Any] = {}
    for i, key in enumerate(_section_names(n)):
        cam = rig[i] if rig.rvec.ndim == 2 else rig
        fx, fy = (float(v) for v in np.asarray(cam.focal))
        cx, cy = (float(v) for v in np.asarray(cam.center))
        skew = float(np.asarray(cam.skew))
        fisheye = bool(np.asarray(cam.fisheye) > 0.5)
        dist = [float(v) for v in np.asarray(cam.dist)]
        out[key] = {
            "name": names[i],
            "size": [int(sizes[i][0]), int(sizes[i][1])],
            "matrix": [[fx, skew, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]],
            "distortions": dist[:4] if fisheye else dist,
            "rotation": [float(v) for v in np.asarray(cam.rvec)],
            "translation": [float(v) for v in np.asarray(cam.tvec)],
        }
        if fisheye:
            out[key]["fisheye"] = True
    out["metadata"] = _plain(metadata or {})
    return out


def _plain(value: Any) -> Any:
    """Metadata to TOML-able values (numpy scalars/arrays to Python, NaN kept as nan)."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items() if v is not None}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, float) and math.isinf(value):
        return str(value)
    return value


def board_metadata(spec: BoardSpec) -> dict[str, Any]:
    """``[metadata.board]``: every field of the board the rig was calibrated with.

    (``marker_mm``, ``dictionary`` and ``legacy_pattern`` only for a ChArUco board.)
    """
    out: dict[str, Any] = {
        "kind": spec.kind,
        "inner_corners": list(spec.inner_corners),
        "square_mm": float(spec.square_mm),
    }
    if spec.kind == "charuco":
        out["marker_mm"] = float(spec.marker_mm) if spec.marker_mm is not None else None
        out["dictionary"] = spec.dictionary
        out["legacy_pattern"] = bool(spec.legacy_pattern)
    return out


def board_from_metadata(metadata: dict[str, Any], file: Path | None = None) -> BoardSpec | None:
    """The board of a calibration.toml's ``[metadata.board]`` (None when it has none)."""
    from jaxpose.config import parse_section

    table = metadata.get("board")
    if table is None:
        return None
    return parse_section(BoardSpec, table, file=file, section="metadata.board")


def write_rig(path: str | Path, rig: Camera, metadata: dict[str, Any] | None = None) -> Path:
    """Write a calibration.toml atomically."""
    return write_text(path, tomli_w.dumps(rig_to_dict(rig, metadata)))
