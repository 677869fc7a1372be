"""``jaxpose import anipose``: one session of an anipose project as a jaxpose session.

anipose's layout: ``config.toml`` in the project folder (a session folder's own
``config.toml`` overrides it, table by table), and per session ``pose-2d/<trial><cam>.h5``
(DeepLabCut's 2D, one file per camera and trial), ``videos-raw/`` (the same names, videos),
``calibration/`` (board videos named per camera, and ``calibration.toml`` once calibrated).
The camera's name is parsed from a file name by ``[triangulation] cam_regex`` (anipose's
default ``-cam([A-Z])$``): its first group is the camera, and the name without the match is
the trial, as anipose does.

Written: ``session.toml`` (cameras in calibration.toml's order, else by name; ``[board]`` from
``[calibration]``; ``[skeleton]`` from ``[labeling] scheme``), ``keypoints/<camera>.h5`` (the
chosen trial's), ``calibration/<camera>.<ext>``, ``calibration.toml`` where given,
``keypoints/config.yaml`` (the DeepLabCut project's, for its skeleton) where no scheme is
given, ``videos/<camera>.<ext>`` with ``videos``.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from jaxpose.errors import JaxposeError
from jaxpose.importers.boards import anipose_board
from jaxpose.importers.camera_files import copy_video, is_video
from jaxpose.importers.destination import copy_file, new_session_folder, write_record, write_toml
from jaxpose.importers.session_files import checked_board, copy_rig, order_cameras

DEFAULT_CAM_REGEX = "-cam([A-Z])$"
CONFIG = "config.toml"
_PARENTS = 4  # how far above the session a project's config.toml is looked for


def read_config(session: Path) -> tuple[dict[str, Any], Path]:
    """The session's anipose config: the project's ``config.toml`` (the nearest above), each
    nearer one's tables over it. Returns the config and the nearest file."""
    from jaxpose.config import read_toml

    files = [
        d / CONFIG for d in [session, *session.parents][: _PARENTS + 1] if (d / CONFIG).is_file()
    ]
    if not files:
        raise JaxposeError(
            f"no anipose {CONFIG} in this folder or the {_PARENTS} above it.",
            file=session,
            fix="Give a session folder of an anipose project (it holds pose-2d/).",
        )
    config: dict[str, Any] = {}
    for f in reversed(files):
        for key, value in read_toml(f).items():
            if isinstance(value, dict) and isinstance(config.get(key), dict):
                config[key] = {**config[key], **value}
            else:
                config[key] = value
    return config, files[0]


def cam_regex(config: dict[str, Any], file: Path) -> re.Pattern:
    text = config.get("triangulation", {}).get("cam_regex", DEFAULT_CAM_REGEX)
    try:
        pattern = re.compile(str(text))
    except re.error as err:
        raise JaxposeError(
            f"cam_regex {text!r} is no regular expression ({err}).",
            file=file,
            key="triangulation.cam_regex",
        ) from None
    if pattern.groups < 1:
        raise JaxposeError(
            f"cam_regex {text!r} has no group: its first group is the camera's name.",
            file=file,
            key="triangulation.cam_regex",
            fix="Write it as anipose does, e.g. '-cam([A-Z])$'.",
        )
    return pattern


def split_name(stem: str, pattern: re.Pattern) -> tuple[str, str] | None:
    """(trial, camera) of a file name as anipose reads it; None where the regex finds none."""
    match = pattern.search(stem)
    if match is None or match.group(1) is None:
        return None
    return pattern.sub("", stem).strip(), match.group(1).strip()


def _by_trial(files: list[Path], pattern: re.Pattern, config_file: Path) -> dict[str, dict]:
    trials: dict[str, dict[str, Path]] = {}
    for p in files:
        parts = split_name(p.stem, pattern)
        if parts is None:
            raise JaxposeError(
                f"cam_regex {pattern.pattern!r} finds no camera in the name {p.name!r}.",
                file=p,
                key="triangulation.cam_regex",
                fix=f"Fix cam_regex in {config_file} or rename the file (e.g. trial1-camA.h5).",
            )
        trial, cam = parts
        if cam in trials.setdefault(trial, {}):
            raise JaxposeError(
                f"{trials[trial][cam].name} and {p.name} are both trial {trial!r}, camera {cam!r}.",
                file=p.parent,
            )
        trials[trial][cam] = p
    return trials


def _pick_trial(trials: dict[str, dict], trial: str | None, folder: Path) -> str:
    names = sorted(trials)
    if trial is not None:
        if trial not in trials:
            raise JaxposeError(
                f"has no trial {trial!r} (it has {', '.join(map(repr, names))}).",
                file=folder,
                key="--trial",
            )
        return trial
    if len(names) > 1:
        raise JaxposeError(
            f"holds {len(names)} trials ({', '.join(map(repr, names[:6]))}"
            f"{', ...' if len(names) > 6 else ''}); a jaxpose session is one recording.",
            file=folder,
            key="--trial",
            fix="Choose one with --trial NAME (import each trial into its own session).",
        )
    return names[0]


def _skeleton(config: dict[str, Any], file: Path) -> dict | None:
    scheme = config.get("labeling", {}).get("scheme")
    if not scheme:
        return None
    if not isinstance(scheme, list) or not all(
        isinstance(line, list) and all(isinstance(n, str) for n in line) for line in scheme
    ):
        raise JaxposeError(
            "must be a list of lists of body parts.", file=file, key="labeling.scheme"
        )
    nodes: list[str] = []
    edges: list[list[str]] = []
    for line in scheme:
        for n in line:
            if n not in nodes:
                nodes.append(n)
        edges += [[a, b] for a, b in zip(line, line[1:], strict=False) if [a, b] not in edges]
    return {"nodes": nodes, "edges": edges}


def _camera_videos(folder: Path, pattern: re.Pattern) -> dict[str, list[Path]]:
    out: dict[str, list[Path]] = {}
    for p in sorted(folder.iterdir()) if folder.is_dir() else ():
        parts = split_name(p.stem, pattern) if is_video(p) else None
        if parts is not None:
            out.setdefault(parts[1], []).append(p)
    return out


def import_anipose(
    src: Path,
    dest: Path,
    *,
    trial: str | None = None,
    fps: float | None = None,
    videos: bool = False,
    force: bool = False,
) -> list[str]:
    """Write the session; returns the notes (what was decided, for the console)."""
    src = Path(src)
    pose_dir = src / "pose-2d"
    if not pose_dir.is_dir():
        inner = sorted(p.parent.parent.name for p in src.glob("*/pose-2d/") if p.is_dir())
        raise JaxposeError(
            "has no pose-2d/ folder (anipose's 2D detections)"
            + (f"; its sessions are {', '.join(inner)}." if inner else "."),
            file=src,
            fix="Give one session folder of the anipose project (run `anipose analyze` first).",
        )
    config, config_file = read_config(src)
    pattern = cam_regex(config, config_file)
    trials = _by_trial(sorted(pose_dir.glob("*.h5")), pattern, config_file)
    if not trials:
        raise JaxposeError("holds no .h5 files.", file=pose_dir, fix="Run `anipose analyze`.")
    chosen = _pick_trial(trials, trial, pose_dir)
    poses = trials[chosen]
    rig_file = src / "calibration" / "calibration.toml"
    rig_file = rig_file if rig_file.is_file() else None
    cameras = order_cameras(list(poses), rig_file)
    if len(cameras) < 2:
        raise JaxposeError(
            f"trial {chosen!r} has the 2D of {len(cameras)} camera(s); 3D needs two or more.",
            file=pose_dir,
        )
    notes = [f"trial {chosen!r}: cameras {', '.join(cameras)} (cam_regex {pattern.pattern!r})"]
    session: dict[str, Any] = {"recording": {"cameras": list(cameras)}}
    if fps is not None:
        session["recording"]["fps"] = float(fps)
    board = anipose_board(config.get("calibration", {}), config_file)
    if board is not None:
        session["board"] = checked_board(board, config_file)
        notes.append(f"board: {board['kind']}, inner_corners {board['inner_corners']}")
    skeleton = _skeleton(config, config_file)
    if skeleton is not None:
        session["skeleton"] = skeleton
        notes.append(f"skeleton from [labeling] scheme: {len(skeleton['nodes'])} nodes")
    dlc_config = Path(str(config.get("model_folder", ""))) / "config.yaml"
    if not dlc_config.is_absolute():
        dlc_config = config_file.parent / dlc_config
    board_videos = _camera_videos(src / "calibration", pattern)
    recordings = _camera_videos(src / "videos-raw", pattern) if videos else {}
    if videos:
        recordings = {
            cam: [v for v in vs if split_name(v.stem, pattern)[0] == chosen]
            for cam, vs in recordings.items()
        }
        missing = [cam for cam in cameras if not recordings.get(cam)]
        if missing:
            raise JaxposeError(
                f"--videos, but videos-raw/ has no video of trial {chosen!r} for camera(s) "
                f"{', '.join(missing)}.",
                file=src / "videos-raw",
                fix="Import without --videos (the 2D detections are enough to track).",
            )
    with new_session_folder(Path(dest), src, force) as tmp:
        write_toml(tmp / "session.toml", session)
        for cam in cameras:
            copy_file(poses[cam], tmp / "keypoints" / f"{cam}.h5")
            if board_videos.get(cam):
                copy_video(board_videos[cam][0], tmp, "calibration", cam)
                if len(board_videos[cam]) > 1:
                    notes.append(f"{cam}: board video {board_videos[cam][0].name} used, of "
                                 f"{len(board_videos[cam])}")  # fmt: skip
            if videos:
                copy_video(recordings[cam][0], tmp, "videos", cam)
        copy_rig(rig_file, tmp)
        if skeleton is None and dlc_config.is_file():
            copy_file(dlc_config, tmp / "keypoints" / "config.yaml")
            notes.append(f"skeleton from the DeepLabCut project's {dlc_config}")
        notes.append(
            "calibration.toml copied" if rig_file else "no calibration.toml: run jaxpose calibrate"
        )
        write_record(tmp, "anipose", src, notes, trial=chosen)
    return notes
