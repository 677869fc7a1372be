"""Files named per camera, as lab layouts name them, placed where a jaxpose session wants
them: ``calibration/<camera>/<instant>.png``, ``calibration/<camera>.mp4``,
``videos/<camera>.mp4``, ``keypoints/<camera>.<suffix>``.

A session's board images of one instant share a file name across cameras, so the camera's
name is taken out of each image's name (``back-0224-3.jpg`` of camera ``back`` is instant
``0224-3``). Video suffixes are written in lower case (``.MOV`` -> ``.mov``): the session
looks for ``<camera>.mov``.
"""

from __future__ import annotations

import re
from pathlib import Path

from jaxpose.errors import JaxposeError
from jaxpose.importers.destination import copy_file
from jaxpose.io.session import IMAGE_SUFFIXES, VIDEO_SUFFIXES

_SEPARATORS = "-_. "


def is_image(path: Path) -> bool:
    return path.is_file() and path.suffix.lower() in IMAGE_SUFFIXES


def is_video(path: Path) -> bool:
    return path.is_file() and path.suffix.lower() in VIDEO_SUFFIXES


def instant_name(stem: str, camera: str) -> str:
    """An image's name without its camera's name (the instant it shows)."""
    pattern = rf"(?:^|(?<=[{_SEPARATORS}])){re.escape(camera)}(?=$|[{_SEPARATORS}])"
    name = re.sub(pattern, "", stem).strip(_SEPARATORS)
    name = re.sub(rf"[{_SEPARATORS}]{{2,}}", "-", name)
    return name or stem


def copy_board_images(images: list[Path], camera: str, session: Path) -> int:
    """Copy one camera's board images to ``calibration/<camera>/<instant><suffix>``."""
    seen: dict[str, Path] = {}
    for image in sorted(images):
        name = instant_name(image.stem, camera) + image.suffix.lower()
        if name in seen:
            raise JaxposeError(
                f"board images {seen[name].name} and {image.name} of camera {camera} name the "
                f"same instant ({name}) once the camera's name is taken out.",
                file=image.parent,
                fix="Rename them so that each image's name, less the camera, is its instant.",
            )
        seen[name] = image
        copy_file(image, session / "calibration" / camera / name)
    return len(seen)


def copy_video(video: Path, session: Path, folder: str, camera: str) -> Path:
    """Copy a video to ``<folder>/<camera><suffix in lower case>``."""
    return copy_file(video, session / folder / f"{camera}{video.suffix.lower()}")


def shared_instants(session: Path, cameras: tuple[str, ...]) -> int:
    """How many board-image names two or more cameras share (the instants calibration uses)."""
    counts: dict[str, int] = {}
    for cam in cameras:
        folder = session / "calibration" / cam
        for p in folder.iterdir() if folder.is_dir() else ():
            counts[p.name] = counts.get(p.name, 0) + 1
    return sum(1 for n in counts.values() if n > 1)
