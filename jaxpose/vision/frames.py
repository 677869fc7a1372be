"""Frames of a session, streamed and synchronized by index across cameras.

Each camera's source is ``videos/<camera>.mp4`` (any video suffix) or ``videos/<camera>/``
with one image per frame (png or jpg, sorted by name). Nothing holds a whole video in memory:
a video is read forward frame by frame and re-opened only to seek backwards.

A missing source, an empty one or a video that cannot be opened is a :class:`JaxposeError`
naming it. Within a run, a frame that one camera lacks (a short video, a missing or corrupt
image) gives ``None`` for that view and a recorded reason, so the run degrades instead of
crashing.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from jaxpose.errors import JaxposeError
from jaxpose.io.session import IMAGE_SUFFIXES, Session

_NUMBER = re.compile(r"(\d+)")


def _frame_number(path: Path) -> int | None:
    found = _NUMBER.findall(path.stem)
    return int(found[-1]) if found else None


def _common_size(files: list[Path]) -> tuple[int, int] | None:
    """The camera's image size: the most common one in the files' headers (as `check` says)."""
    from collections import Counter

    from jaxpose.io.images import image_header_size

    sizes = Counter(s for s in map(image_header_size, files) if s is not None and min(s) > 0)
    return sizes.most_common(1)[0][0] if sizes else None


class _ImageFolder:
    """One image per frame; frame i is the file numbered i (or the i-th file if unnumbered)."""

    def __init__(self, folder: Path):
        files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise JaxposeError(
                "holds no images (png or jpg).",
                file=folder,
                fix="Put one image per frame in it, named by frame number (000000.png, ...).",
            )
        numbers = [_frame_number(p) for p in files]
        self.numbered = all(n is not None for n in numbers) and len(set(numbers)) == len(numbers)
        self._files = files
        self._numbers = numbers
        self.first = min(numbers) if self.numbered else 0
        self.set_first(self.first)
        self.source = folder
        self.size = _common_size(files)

    def set_first(self, first: int) -> None:
        """Number of the file that is frame 0 (shared by all cameras of a session)."""
        if self.numbered:
            self.by_index = {n - first: p for n, p in zip(self._numbers, self._files, strict=True)}
            self.n_frames = max(self._numbers) - first + 1
        else:
            self.by_index = dict(enumerate(self._files))
            self.n_frames = len(self._files)

    def read(self, index: int) -> tuple[np.ndarray | None, str | None]:
        path = self.by_index.get(index)
        if path is None:
            return None, f"{self.source.name}: no image for frame {index}"
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            return None, f"{path.name}: unreadable image"
        if self.size is not None and (image.shape[1], image.shape[0]) != self.size:
            # never padded into the fit: its pixels do not map onto the calibrated camera
            w, h = self.size
            return None, f"{path.name}: {image.shape[1]}x{image.shape[0]} px, not {w}x{h}"
        return image, None

    def close(self) -> None:
        pass


class _Video:
    """A video read forward; seeking backwards re-opens it (forward reads are sequential)."""

    def __init__(self, path: Path):
        self.source = path
        self._cap = cv2.VideoCapture(str(path))
        if not self._cap.isOpened():
            raise JaxposeError(
                "cannot be opened as a video.",
                file=path,
                fix="Check the file (is it complete?) or convert it to MP4 (H.264).",
            )
        self.n_frames = int(self._cap.get(cv2.CAP_PROP_FRAME_COUNT))
        self._next = 0
        ok, first = self._cap.read()
        if not ok:
            raise JaxposeError(
                "holds no readable frame.", file=path, fix="Check the file or re-encode it."
            )
        self._cached = (0, first)
        self._next = 1
        if self.n_frames <= 0:
            self.n_frames = 1 + self._count_rest()

    def _count_rest(self) -> int:
        n = 0
        while self._cap.grab():
            n += 1
        self._reopen()
        return n

    def _reopen(self) -> None:
        self._cap.release()
        self._cap = cv2.VideoCapture(str(self.source))
        self._next = 0

    def read(self, index: int) -> tuple[np.ndarray | None, str | None]:
        if self._cached is not None and self._cached[0] == index:
            return self._cached[1], None
        if index >= self.n_frames or index < 0:
            return None, f"{self.source.name}: no frame {index} (video has {self.n_frames})"
        if index < self._next:
            self._reopen()
        while self._next < index:
            if not self._cap.grab():
                return None, f"{self.source.name}: video ends before frame {index}"
            self._next += 1
        ok, image = self._cap.read()
        self._next += 1
        if not ok or image is None:
            return None, f"{self.source.name}: frame {index} unreadable"
        self._cached = (index, image)
        return image, None

    def close(self) -> None:
        self._cap.release()


def open_source(path: Path) -> _ImageFolder | _Video:
    """The reader of one camera's source (folder of images or video file)."""
    if path.is_dir():
        return _ImageFolder(path)
    if path.is_file():
        return _Video(path)
    raise JaxposeError("not found.", file=path, fix="Check the session's videos/ folder.")


@dataclass
class FrameReader:
    """Synchronized frames of every camera of a session.

    ``reader[i]`` is a list (camera order) of BGR images, ``None`` for a view without a
    readable frame ``i``; the reasons go to ``reader.problems[i]``. Iterating yields the
    frames in order. ``len(reader)`` is the longest camera's frame count (a shorter camera
    gives ``None`` past its end; ``frame_counts`` lists them).

    Args:
        session: the parsed session.
        cameras: the cameras to read (default: all, in session order).
    """

    session: Session
    cameras: tuple[str, ...] | None = None
    problems: dict[int, list[str]] = field(default_factory=dict)

    def __post_init__(self):
        cams = tuple(self.cameras or self.session.cameras)
        self.cameras = cams
        self._sources = []
        for cam in cams:
            src = self.session.video_source(cam)
            if src is None:
                raise JaxposeError(
                    f"no video for camera '{cam}'.",
                    file=self.session.root / "videos",
                    key=cam,
                    fix=f"Add videos/{cam}.mp4 or a folder videos/{cam}/ of images.",
                )
            self._sources.append(open_source(src))
        # numbered image folders share frame 0: a camera missing its first files stays in sync
        folders = [s for s in self._sources if isinstance(s, _ImageFolder) and s.numbered]
        if folders:
            first = min(f.first for f in folders)
            for f in folders:
                f.set_first(first)
        self.frame_counts = tuple(s.n_frames for s in self._sources)

    def __len__(self) -> int:
        return max(self.frame_counts)

    @property
    def n_common(self) -> int:
        """Frames that every camera has."""
        return min(self.frame_counts)

    def __getitem__(self, index: int) -> list[np.ndarray | None]:
        if index < 0:
            index += len(self)
        if not 0 <= index < len(self):
            raise IndexError(index)
        images, problems = [], []
        for cam, src in zip(self.cameras, self._sources, strict=True):
            try:
                image, why = src.read(index)
            except cv2.error as e:  # a corrupt stream; the other cameras go on
                image, why = None, f"{src.source.name}: {e}"
            images.append(image)
            if why is not None:
                problems.append(f"{cam}: {why}")
        if problems:
            self.problems[index] = problems
        return images

    def __iter__(self):
        for i in range(len(self)):
            yield self[i]

    def close(self) -> None:
        for s in self._sources:
            s.close()

    def __enter__(self) -> FrameReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def frame_counts(session: Session) -> dict[str, int]:
    """Frames per camera of a session."""
    with FrameReader(session) as reader:
        return dict(zip(reader.cameras, reader.frame_counts, strict=True))


__all__ = ["FrameReader", "frame_counts", "open_source"]
