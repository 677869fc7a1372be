"""The checks of the recording's media: video files or frame folders per camera (present,
readable first and last frames, equal frame counts, one image size per camera) and the board
images (the same instants across cameras)."""

from __future__ import annotations

from pathlib import Path

from jaxpose.check.keypoints import observation_sources
from jaxpose.check.problems import Report, few
from jaxpose.io.images import image_header_size
from jaxpose.io.session import IMAGE_SUFFIXES, Session

# -- images ---------------------------------------------------------------------------------

# a camera shorter than the others by more than this share of the frames is an error, not a
# few damaged frames: tracking would go on without it for much of the recording
MAX_SHORT_FRACTION = 0.1


def _decode_size(path: Path) -> tuple[int, int] | None:
    import cv2

    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None or image.size == 0:
        return None
    return int(image.shape[1]), int(image.shape[0])


def _check_image_files(
    files: list[Path], report: Report, camera: str, what: str
) -> tuple[int, int] | None:
    """Header-check every file, decode the first and last; returns the camera's image size."""
    sizes: dict[tuple[int, int], list[Path]] = {}
    bad: list[Path] = []
    for p in files:
        size = image_header_size(p) if p.suffix.lower() in (".png", ".jpg", ".jpeg") else (0, 0)
        if size is None or (size != (0, 0) and min(size) <= 0):
            bad.append(p)
        elif size != (0, 0):
            sizes.setdefault(size, []).append(p)
    for p in {files[0], files[-1]} - set(bad):
        decoded = _decode_size(p)
        if decoded is None:
            bad.append(p)
        else:
            sizes.setdefault(decoded, [])
            if p not in sizes[decoded]:
                sizes[decoded].append(p)
    for p in sorted(bad)[:5]:
        report.add(
            p,
            camera,
            f"this {what} image cannot be read (empty, truncated or no image).",
            "Replace or re-export it.",
            "defect",
        )
    if len(bad) > 5:
        report.add(
            files[0].parent,
            camera,
            f"{len(bad) - 5} more unreadable {what} images.",
            "Replace or re-export them.",
            "defect",
        )
    if len(sizes) > 1:
        ranked = sorted(sizes.items(), key=lambda kv: -len(kv[1]))
        main = ranked[0][0]
        for size, paths in ranked[1:]:
            report.add(
                paths[0] if paths else files[0].parent,
                camera,
                f"image is {size[0]}x{size[1]} px but the other {what} images of "
                f"this camera are {main[0]}x{main[1]} px.",
                "All images of one camera must have one size.",
                "defect",
            )
        return main
    return next(iter(sizes)) if sizes else None


# -- videos ---------------------------------------------------------------------------------


def _frame_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)


def _check_frame_folder(folder: Path, camera: str, report: Report) -> int | None:
    files = _frame_files(folder)
    if not files:
        report.add(
            folder,
            camera,
            "the frame folder holds no images (png or jpg).",
            "Put one image per frame here, named 000000.png, 000001.png, ...",
        )
        return None
    names = [p.stem for p in files]
    not_numbers = [p for p, n in zip(files, names, strict=True) if not n.isdigit()]
    if not_numbers:
        report.add(
            not_numbers[0],
            camera,
            f"frame images must be named by frame number (NNNNNN.png); "
            f"{len(not_numbers)} file(s) are not, e.g. '{not_numbers[0].name}'.",
            "Rename them.",
        )
    else:
        numbers = sorted(int(n) for n in names)
        expected = set(range(numbers[0], numbers[0] + len(numbers)))
        if set(numbers) != expected or len(set(numbers)) != len(numbers):
            missing = sorted(set(range(numbers[0], numbers[-1] + 1)) - set(numbers))
            report.add(
                folder,
                camera,
                f"frame numbers are not contiguous: missing {few(missing)}.",
                "Every frame must have an image; re-export the frames.",
                "defect",
            )
    size = _check_image_files(files, report, camera, "frame")
    if size is not None:
        report.video_sizes[camera] = size
    return len(files)


def _check_video_file(
    path: Path, camera: str, report: Report, sizes: dict[str, tuple[int, int]]
) -> int | None:
    import cv2

    capture = cv2.VideoCapture(str(path))
    try:
        if not capture.isOpened():
            report.add(
                path,
                camera,
                "the video cannot be opened (truncated or not a video).",
                "Re-export it (mp4, H.264 or mp4v), or give a folder of frame images.",
            )
            return None
        count = int(round(capture.get(cv2.CAP_PROP_FRAME_COUNT)))
        ok, first = capture.read()
        if not ok or first is None:
            report.add(
                path, camera, "the video's first frame cannot be decoded.", "Re-export the video."
            )
            return None
        sizes[camera] = (int(first.shape[1]), int(first.shape[0]))
        if count <= 0:
            report.add(path, camera, "the video reports no frame count.", "Re-export the video.")
            return None
        if count > 1:
            capture.set(cv2.CAP_PROP_POS_FRAMES, count - 1)
            ok, last = capture.read()
            if not ok or last is None:
                report.add(
                    path,
                    camera,
                    f"the video claims {count} frames but its last frame cannot be decoded "
                    "(truncated?).",
                    "Re-export or re-copy the video.",
                    "defect",
                )
        return count
    finally:
        capture.release()


def _missing_videos(session: Session, report: Report) -> None:
    """No videos/: a calibration-only session (board images, no recording yet) is usable for
    `jaxpose calibrate`, so that is a step still to do; without board images it is an error."""
    if "keypoints" in observation_sources(session):
        return  # a keypoints session: the fit observes the detections alone
    calibration_only = (session.root / "calibration").is_dir()
    report.add(
        session.root / "videos",
        None,
        "no videos/ yet (a calibration-only session)."
        if calibration_only
        else "the videos/ folder is missing.",
        "Put videos/<camera>.mp4 or videos/<camera>/NNNNNN.png there for every camera"
        + (" before annotate and track." if calibration_only else "."),
        "warning" if calibration_only else "error",
    )


def check_board_spec(session: Session, report: Report) -> None:
    """``[board]`` as calibrate will read it (dictionary, marker size, marker count)."""
    from jaxpose.calib.boards import validate_board

    report.guard(session.toml_path, lambda: validate_board(session.board, session.toml_path))


def check_videos(session: Session, report: Report) -> None:
    videos = session.root / "videos"
    if not videos.is_dir():
        _missing_videos(session, report)
        return
    for cam in session.cameras:
        source = session.video_source(cam)
        if source is None:
            others = sorted(p.name for p in videos.iterdir())
            report.add(
                videos,
                cam,
                f"no video for camera '{cam}': expected videos/{cam}.mp4 or videos/{cam}/ "
                f"(found: {few(others) or 'nothing'}).",
                "Add it, or fix the camera name in session.toml [recording] cameras.",
            )
            continue
        count = (
            _check_frame_folder(source, cam, report)
            if source.is_dir()
            else _check_video_file(source, cam, report, report.video_sizes)
        )
        if count is not None:
            report.frame_counts[cam] = count
    counts = report.frame_counts
    if len(set(counts.values())) > 1:
        listing = ", ".join(f"{c}: {n}" for c, n in counts.items())
        longest = max(counts.values())
        short = [c for c, n in counts.items() if n < (1 - MAX_SHORT_FRACTION) * longest]
        report.add(
            videos,
            ", ".join(short) or None,
            f"cameras have different frame counts ({listing}); the videos must be "
            "frame-synchronized."
            + (
                f" {', '.join(short)} would be missing from more than "
                f"{MAX_SHORT_FRACTION:.0%} of the frames."
                if short
                else ""
            ),
            "Trim them to the same frames (or re-export the short ones whole).",
            "error" if short else "defect",
        )


# -- calibration images ---------------------------------------------------------------------


def check_board_images(session: Session, report: Report) -> None:
    folder = session.root / "calibration"
    has_rig = session.calibration_toml.is_file()
    if not folder.is_dir():
        if not has_rig:
            report.add(
                folder,
                None,
                "neither calibration/ (board images) nor calibration.toml is present.",
                "Add board images per camera (calibration/<camera>/NNNN.png) or a "
                "calibration.toml.",
            )
        return
    instants: dict[str, set[str]] = {}
    for cam in session.cameras:
        images = session.calibration_images(cam)
        video = session.calibration_video(cam)
        if images:
            instants[cam] = {p.stem for p in images}
            size = _check_image_files(images, report, cam, "board")
            if size is not None:
                report.board_sizes[cam] = size
        elif video is not None:
            _check_video_file(video, cam, report, report.board_sizes)
        else:
            present = sorted(p.name for p in folder.iterdir())
            report.add(
                folder,
                cam,
                f"no board images for camera '{cam}': expected calibration/{cam}/ with "
                f"images or calibration/{cam}.mp4 (found: {few(present) or 'nothing'}).",
                "Add them, or fix the camera name in session.toml.",
                "error" if not has_rig else "warning",
            )
    if len(instants) > 1:
        union = set().union(*instants.values())
        for cam, names in instants.items():
            missing = sorted(union - names)
            if missing:
                report.add(
                    folder / cam,
                    cam,
                    f"board images of instants {few(missing)} exist for other cameras but "
                    "not this one; a file name is one instant shared by all cameras.",
                    "Name the images of one instant the same in every camera folder.",
                )
    for cam, size in report.board_sizes.items():
        video = report.video_sizes.get(cam)
        if video is not None and video != size:
            report.add(
                folder / cam,
                cam,
                f"board images are {size[0]}x{size[1]} px but the videos are "
                f"{video[0]}x{video[1]} px.",
                "Calibrate with the camera at the recording's resolution.",
            )
