"""``jaxpose import dannce``: DANNCE / Label3D's ``label3d_dannce.mat`` as a jaxpose session.

Writes ``session.toml`` (cameras; ``[skeleton] preset = "rodent"`` where the skeleton is
DANNCE's 22-point mouse, else its nodes and edges), ``calibration.toml`` (skew kept),
``keypoints/<camera>.analysis.h5`` (the 2D labels), ``truth/joints.npz`` and
``truth/calibration.toml`` (``data_3d``, for ``evaluate``) and ``import.toml``.

The 2D labels go to SLEAP analysis files: they keep an unlabelled point as NaN (a CSV keeps
it as an empty cell, which readers may fill), one row per frame and the skeleton's edges.
Frame ``k`` of the session is labelled sample ``k``; each sample's video frame
(``data_frame``) is kept in ``truth/joints.npz`` (``video_frames``) and ``import.toml``: the
samples are far apart in time, so they are not placed at their video frames (that would make
a session of ~18000 frames, 81 of them labelled).

Skeleton truth layout: ``truth/joints.npz`` holds ``joints`` ``(frames, nodes, 3)`` mm (the
legs x joints axes of a chain session are one node axis here) and ``nodes`` (names).

The file holds no image size: ``size`` (width, height) is required. The labels only bound it
from below, and a guessed size moves the image centre that `check` holds the cameras to.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxpose.errors import JaxposeError
from jaxpose.importers.destination import new_session_folder, write_record, write_toml
from jaxpose.importers.sleap_files import write_analysis_h5
from jaxpose.io.atomic import save_npz
from jaxpose.io.dannce import DannceLabels, read_dannce_labels
from jaxpose.io.rigfile import write_rig
from jaxpose.skeleton import Skeleton, preset

LABEL_FILE = "label3d_dannce.mat"


def _label_file(src: Path) -> Path:
    if src.is_file():
        return src
    if not src.is_dir():
        raise JaxposeError("not found.", file=src, fix=f"Give the {LABEL_FILE} or its folder.")
    if (src / LABEL_FILE).is_file():
        return src / LABEL_FILE
    found = sorted(src.glob("*dannce*.mat"))
    if len(found) == 1:
        return found[0]
    raise JaxposeError(
        f"holds no {LABEL_FILE}"
        + (f" but several DANNCE files ({', '.join(p.name for p in found)})." if found else "."),
        file=src,
        fix=f"Give the label file itself: jaxpose import dannce PATH/{LABEL_FILE} DEST.",
    )


def _skeleton_beside(label_file: Path) -> Path | None:
    """A DANNCE skeleton .mat (``joint_names``, ``joints_idx``) in the label file's folder."""
    import scipy.io

    found = []
    for p in sorted(label_file.parent.glob("*.mat")):
        if p == label_file:
            continue
        try:
            keys = scipy.io.whosmat(str(p))
        except Exception:  # noqa: BLE001 - not a MATLAB file: not a skeleton
            continue
        if {"joint_names", "joints_idx"} <= {k for k, *_ in keys}:
            found.append(p)
    if len(found) > 1:
        raise JaxposeError(
            f"several skeleton files beside the labels ({', '.join(p.name for p in found)}).",
            file=label_file.parent,
            fix="Name the one to use with --skeleton FILE.",
        )
    return found[0] if found else None


def _skeleton(label_file: Path, given: Path | None, n_points: int, notes: list[str]) -> Skeleton:
    from jaxpose.io.skeleton_files import read_dannce_mat

    path = given or _skeleton_beside(label_file)
    if path is None:
        rodent = preset("rodent")
        if n_points != len(rodent.nodes):
            raise JaxposeError(
                f"the labels have {n_points} points and no skeleton file is beside them "
                "(label3d_dannce.mat names no points).",
                file=label_file,
                fix="Give DANNCE's skeleton .mat (joint_names, joints_idx) with --skeleton FILE.",
            )
        notes.append(
            "no skeleton file beside the labels: their 22 points are taken for DANNCE's "
            "22-point mouse (the rodent preset), in its order"
        )
        return rodent
    if not path.is_file():
        raise JaxposeError("skeleton file not found.", file=path, key="--skeleton")
    skeleton = read_dannce_mat(path)
    if len(skeleton.nodes) != n_points:
        raise JaxposeError(
            f"the skeleton names {len(skeleton.nodes)} points but the labels have {n_points}.",
            file=path,
            fix="Give the skeleton the labels were made with (--skeleton FILE).",
        )
    notes.append(f"skeleton from {path.name}")
    return skeleton


def _skeleton_table(skeleton: Skeleton) -> dict:
    rodent = preset("rodent")
    same_edges = {frozenset(e) for e in skeleton.edges} == {frozenset(e) for e in rodent.edges}
    if skeleton.nodes == rodent.nodes and same_edges:
        return {"preset": "rodent"}
    return {"nodes": list(skeleton.nodes), "edges": [list(e) for e in skeleton.edges]}


def _check_size(labels: DannceLabels, size: tuple[int, int] | None, file: Path) -> tuple[int, int]:
    if size is None:
        raise JaxposeError(
            "the DANNCE file holds no image size.",
            file=file,
            key="--size",
            fix="Give the videos' width and height: --size W H (e.g. --size 1152 1024).",
        )
    w, h = (int(v) for v in size)
    if w < 1 or h < 1:
        raise JaxposeError(f"--size {w} {h} is no image size.", key="--size")
    uv = labels.points_2d
    for c, cam in enumerate(labels.cameras):
        xy = uv[:, c].reshape(-1, 2)
        xy = xy[np.all(np.isfinite(xy), axis=1)]
        out = (xy[:, 0] < -0.5) | (xy[:, 0] > w - 0.5) | (xy[:, 1] < -0.5) | (xy[:, 1] > h - 0.5)
        if out.any():
            far = xy[out][0]
            raise JaxposeError(
                f"camera {cam}: {int(out.sum())} labels lie outside a {w}x{h} image (e.g. "
                f"x={far[0]:.1f}, y={far[1]:.1f}).",
                file=file,
                key="--size",
                fix="Give the videos' true width and height with --size W H.",
            )
    return w, h


def import_dannce(
    src: Path,
    dest: Path,
    *,
    size: tuple[int, int] | None = None,
    skeleton_file: Path | None = None,
    noise_seed: int | None = None,
    fps: float | None = None,
    force: bool = False,
) -> list[str]:
    """Write the session; returns the notes (what was decided, for the console).

    Args:
        size: the images' width and height (required: the file does not hold them).
        skeleton_file: DANNCE's skeleton .mat (default: the one beside the labels).
        noise_seed: add 1 px jitter, 5% missing and 2% confident outliers to the 2D labels
            with this seed (:func:`jaxpose.importers.label_noise.noisy_labels`): Label3D's 2D
            are exact projections of its 3D labels.
    """
    src = Path(src)
    label_file = _label_file(src)
    labels = read_dannce_labels(label_file)
    wh = _check_size(labels, size, label_file)
    notes: list[str] = [
        f"{len(labels.frames)} labelled samples: session frame k is sample k (video frames "
        f"{int(labels.frames.min())}..{int(labels.frames.max())} kept in truth/joints.npz)"
    ]
    skeleton = _skeleton(label_file, skeleton_file, labels.points_3d.shape[1], notes)
    uv = labels.points_2d
    if noise_seed is not None:
        from jaxpose.importers.label_noise import noisy_labels

        uv, _ = noisy_labels(uv, noise_seed)
        notes.append(
            f"2D labels given detector-like errors (seed {noise_seed}: 1 px, 5% missing, 2% "
            "confident outliers)"
        )
    rig = labels.rig(wh, skew=True)
    recording: dict = {"cameras": list(labels.cameras)}
    if fps is not None:
        recording["fps"] = float(fps)
    meta = {"source": str(label_file.resolve()), "imported_from": "DANNCE label3d_dannce.mat"}
    with new_session_folder(Path(dest), label_file.parent, force) as tmp:
        write_toml(
            tmp / "session.toml", {"recording": recording, "skeleton": _skeleton_table(skeleton)}
        )
        write_rig(tmp / "calibration.toml", rig, meta)
        for c, cam in enumerate(labels.cameras):
            write_analysis_h5(
                tmp / "keypoints" / f"{cam}.analysis.h5", uv[:, c], skeleton.nodes, skeleton.edges
            )
        write_rig(tmp / "truth" / "calibration.toml", rig, meta)
        save_npz(
            tmp / "truth" / "joints.npz",
            joints=labels.points_3d,
            nodes=np.array(skeleton.nodes),
            video_frames=labels.frames,
        )
        write_record(
            tmp, "dannce", label_file, notes, size=list(wh),
            video_frames=[int(f) for f in labels.frames],
            noise_seed=-1 if noise_seed is None else int(noise_seed),
        )  # fmt: skip
    return notes
