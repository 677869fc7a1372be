"""``jaxpose import sleap-anipose``: a sleap-anipose session folder as a jaxpose session.

sleap-anipose's layout: one folder per camera view, each with its SLEAP predictions (``.slp``,
or an exported ``.analysis.h5``), its recording video and ``calibration_images/`` (board
images named per camera, e.g. ``back-0224-3.jpg``, and/or a board video such as
``<session>-back-calibration.MOV``); beside the views ``board.toml`` (the ChArUco board in
squares) and, once calibrated, ``calibration.toml`` (anipose's rig file, which jaxpose reads
as it is).

Written: ``session.toml`` (cameras in calibration.toml's order, else by name; ``[board]``),
``keypoints/<camera>.slp`` (the skeleton travels in the files, so no ``[skeleton]`` table),
``calibration/<camera>/<instant>.jpg`` (or ``calibration/<camera>.mov`` where a view has no
board images), ``calibration.toml`` where given, ``videos/<camera>.mp4`` with ``videos``.
"""

from __future__ import annotations

from pathlib import Path

from jaxpose.errors import JaxposeError
from jaxpose.importers.boards import sleap_anipose_board
from jaxpose.importers.camera_files import (
    copy_board_images,
    copy_video,
    is_image,
    is_video,
    shared_instants,
)
from jaxpose.importers.destination import copy_file, new_session_folder, write_record, write_toml
from jaxpose.importers.session_files import checked_board, copy_rig, order_cameras

CALIBRATION_IMAGES = "calibration_images"
_BOARD_VIDEO_ORDER = (".mov", ".mp4", ".avi", ".mkv")  # sleap-anipose calibrates from .MOV


def _pose_files(folder: Path) -> list[Path]:
    return sorted(
        p for p in folder.iterdir() if p.suffix == ".slp" or p.name.endswith(".analysis.h5")
    )


def _views(src: Path) -> list[Path]:
    return sorted(
        d
        for d in src.iterdir()
        if d.is_dir()
        and not d.name.startswith(".")
        and ((d / CALIBRATION_IMAGES).is_dir() or _pose_files(d))
    )


def _pose_file(view: Path) -> Path | None:
    """The view's predictions: its one .slp, else its one .analysis.h5."""
    files = _pose_files(view)
    slp = [p for p in files if p.suffix == ".slp"]
    pick = slp or files
    if len(pick) > 1:
        raise JaxposeError(
            f"camera folder {view.name} holds several pose files "
            f"({', '.join(p.name for p in pick)}): which is this recording's is unknown.",
            file=view,
            fix="Keep one .slp (or one .analysis.h5) per camera folder.",
        )
    return pick[0] if pick else None


def _board_file(src: Path) -> Path | None:
    import tomllib

    if (src / "board.toml").is_file():
        return src / "board.toml"
    for p in sorted(src.glob("*.toml")):
        if p.name == "calibration.toml":
            continue
        try:
            keys = tomllib.loads(p.read_text())
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
            continue
        if {"square_length"} <= set(keys) and ({"board_width"} <= set(keys) or "board_x" in keys):
            return p
    return None


def _board(src: Path, notes: list[str]) -> dict | None:
    from jaxpose.config import read_toml

    path = _board_file(src)
    if path is None:
        notes.append("no board.toml: [board] left at jaxpose's default; set it before calibrate")
        return None
    table = checked_board(sleap_anipose_board(read_toml(path), path), path)
    squares = [n + 1 for n in table["inner_corners"]]
    notes.append(
        f"board from {path.name}: {table['kind']} of {squares[0]}x{squares[1]} squares = "
        f"inner_corners {table['inner_corners']}"
        + (f", {table['dictionary']}" if table["kind"] == "charuco" else "")
    )
    return table


def _recording_video(view: Path) -> Path | None:
    videos = sorted(p for p in view.iterdir() if is_video(p))
    if len(videos) > 1:
        raise JaxposeError(
            f"camera folder {view.name} holds several videos "
            f"({', '.join(p.name for p in videos)}).",
            file=view,
            fix="Keep this recording's one video per camera folder, or import without --videos.",
        )
    return videos[0] if videos else None


def _copy_board(view: Path, camera: str, tmp: Path, notes: list[str]) -> None:
    folder = view / CALIBRATION_IMAGES
    if not folder.is_dir():
        return
    images = [p for p in folder.iterdir() if is_image(p)]
    if images:
        copy_board_images(images, camera, tmp)
        return
    videos = sorted(
        (p for p in folder.iterdir() if is_video(p)),
        key=lambda p: (_BOARD_VIDEO_ORDER.index(p.suffix.lower()), p.name),
    )
    if videos:
        copy_video(videos[0], tmp, "calibration", camera)
        if len(videos) > 1:
            notes.append(f"{camera}: board video {videos[0].name} used, of {len(videos)}")


def import_sleap_anipose(
    src: Path, dest: Path, *, fps: float | None = None, videos: bool = False, force: bool = False
) -> list[str]:
    """Write the session; returns the notes (what was decided, for the console)."""
    src = Path(src)
    if not src.is_dir():
        raise JaxposeError("is not a folder.", file=src, fix="Give the sleap-anipose session.")
    views = _views(src)
    if len(views) < 2:
        raise JaxposeError(
            f"found {len(views)} camera folder(s) (a folder with a .slp / .analysis.h5 or "
            f"{CALIBRATION_IMAGES}/); a sleap-anipose session has one per camera view.",
            file=src,
            fix="Give the session folder that holds the camera views.",
        )
    rig_file = src / "calibration.toml" if (src / "calibration.toml").is_file() else None
    cameras = order_cameras([v.name for v in views], rig_file)
    by_name = {v.name: v for v in views}
    notes: list[str] = []
    board = _board(src, notes)
    poses = {cam: _pose_file(by_name[cam]) for cam in cameras}
    no_pose = [cam for cam, p in poses.items() if p is None]
    if no_pose:
        notes.append(f"no pose file for {', '.join(no_pose)}")
    recordings = {cam: _recording_video(by_name[cam]) for cam in cameras} if videos else {}
    missing = [cam for cam, v in recordings.items() if v is None]
    if missing:
        raise JaxposeError(
            f"--videos, but camera folder(s) {', '.join(missing)} hold no video.",
            file=src,
            fix="Import without --videos (the keypoints are enough to track).",
        )
    recording: dict = {"cameras": list(cameras)}
    if fps is not None:
        recording["fps"] = float(fps)
    with new_session_folder(Path(dest), src, force) as tmp:
        write_toml(
            tmp / "session.toml", {"recording": recording, **({"board": board} if board else {})}
        )
        for cam in cameras:
            if poses[cam] is not None:
                suffix = ".analysis.h5" if poses[cam].name.endswith(".analysis.h5") else ".slp"
                copy_file(poses[cam], tmp / "keypoints" / f"{cam}{suffix}")
            _copy_board(by_name[cam], cam, tmp, notes)
            if cam in recordings:
                copy_video(recordings[cam], tmp, "videos", cam)
        copy_rig(rig_file, tmp)
        if (tmp / "calibration").is_dir():
            notes.append(
                f"board images: {shared_instants(tmp, cameras)} instants seen by 2+ cameras"
            )
        notes.append(
            "calibration.toml copied" if rig_file else "no calibration.toml: run jaxpose calibrate"
        )
        write_record(tmp, "sleap-anipose", src, notes)
    return notes
