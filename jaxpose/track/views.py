"""The front end split across workers: the views of chunks of frames anywhere, then in order.

A frame's per-view work (:meth:`FrontEnd.observe_views`: silhouettes, skeletons, endpoints, tip
candidates; most of the front end's time) depends on the images alone, so
:func:`compute_views` computes a chunk of frames on any worker from picklable values: the
session folder (the images are read there), the rig or its calibration.toml, the
``[frontend]`` settings and the background models. The caller fits those once
(:func:`shared_backgrounds`), so every worker uses the same ones, and hands each frame's views
to one front end in frame order (:meth:`FrontEnd.associate`, with the root cameras' images
from :class:`RootFrames`)::

    backgrounds = shared_backgrounds(frontend, reader)
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = [
            pool.submit(compute_views, root, rig, config, range(a, b), backgrounds)
            for a, b in chunks
        ]
        for future in futures:  # in frame order
            for views in future.result():
                images, _ = roots.read(views.frame)
                obs = frontend.associate(views.frame, images, views)

A ``dask.distributed`` client takes the same call (``client.submit(compute_views, ...)``).
The views of a frame are ~0.5 MB (six 659x494 views; the distance maps are made in
``associate``). The views equal those of the one-process front end bit for bit where OpenCV
runs with the same threading in the workers as there: single-threaded
(``cv2.setNumThreads(1)``) it takes other code paths, whose distance transforms differ in the
last bits (and so, now and then, a retracted tip's endpoint).
"""

from __future__ import annotations

import threading
from functools import lru_cache
from pathlib import Path

import numpy as np

from jaxpose.errors import JaxposeError
from jaxpose.geometry.camera import Camera
from jaxpose.io.rigfile import read_rig
from jaxpose.io.session import Session, load_session
from jaxpose.vision.config import FrontendConfig, SilhouetteConfig
from jaxpose.vision.frames import FrameReader, open_source
from jaxpose.vision.frontend import FrontEnd
from jaxpose.vision.observations import FrameViews

Backgrounds = tuple[np.ndarray | None, ...] | None


def compute_views_and_problems(
    session_dir: str | Path,
    rig: Camera | str | Path,
    config: FrontendConfig | None,
    frames: range,
    backgrounds: Backgrounds,
    silhouette_settings: SilhouetteConfig | None = None,
) -> list[tuple[FrameViews, list[str]]]:
    """:func:`compute_views` (the same arguments and errors), each frame's views with the
    reader's problems of its images (``"cam3: no image for frame 7"``, as
    ``FrameReader.problems``): one ``(FrameViews, problems)`` per frame."""
    session = load_session(session_dir)
    rig_file = None if isinstance(rig, Camera) else Path(rig)
    if rig_file is not None:
        rig, _ = read_rig(rig_file)
    if rig.names and tuple(rig.names) != tuple(session.cameras):
        raise JaxposeError(
            f"the rig's cameras {list(rig.names)} differ from session.toml's "
            f"{list(session.cameras)}.",
            file=rig_file or session.calibration_toml,
            fix="Use the calibration of this session.",
        )
    frontend = FrontEnd(
        session,
        rig,
        config,
        silhouette_settings=silhouette_settings,
        backgrounds=None if backgrounds is None else list(backgrounds),
    )
    try:
        if frontend.sil_config.method == "background" and backgrounds is None:
            raise JaxposeError(
                "the silhouettes need background models, and none were given.",
                file=session.toml_path,
                key="silhouette.method",
                fix="Fit them once (shared_backgrounds) and pass them to every worker.",
            )
        reader = _reader(str(Path(session_dir).resolve()), threading.get_ident())
        out = []
        for t in frames:
            images = reader[int(t)]
            problems = list(reader.problems.pop(int(t), []))
            out.append((frontend.observe_views(int(t), images), problems))
        return out
    finally:
        frontend.close()


def compute_views(
    session_dir: str | Path,
    rig: Camera | str | Path,
    config: FrontendConfig | None,
    frames: range,
    backgrounds: Backgrounds,
    silhouette_settings: SilhouetteConfig | None = None,
) -> list[FrameViews]:
    """The :class:`FrameViews` of ``frames``, computed here (a worker process or thread).

    Args:
        session_dir: the session folder (its images are read here).
        rig: the cameras (session order), or the calibration.toml to read them from.
        config: the ``[frontend]`` settings (defaults if None); ``workers`` threads per call
            (``workers = 1`` with a worker process per core).
        frames: the frame indices, in the order wanted.
        backgrounds: per camera the background model, as :func:`shared_backgrounds` gave it
            (None unless the session's ``[silhouette] method`` is ``background``).
        silhouette_settings: overrides the session's ``[silhouette]`` table.

    Returns:
        One :class:`FrameViews` per frame, in the order of ``frames``.

    Raises:
        JaxposeError: the rig's cameras are not the session's, or the ``background`` method
            without background models.
    """
    args = (session_dir, rig, config, frames, backgrounds, silhouette_settings)
    return [views for views, _ in compute_views_and_problems(*args)]


@lru_cache(maxsize=8)
def _reader(root: str, thread: int) -> FrameReader:
    """A worker's reader of a session, kept for its next chunk (opening one reads every image
    file's header); one per thread, since a video reader seeks."""
    return FrameReader(load_session(root))


def shared_backgrounds(frontend: FrontEnd, reader) -> Backgrounds:
    """The background models every worker is to use: fitted once on ``reader`` (a
    :class:`FrameReader`) where the session's ``[silhouette] method`` is ``background`` and
    ``frontend`` has none yet; None for the other methods."""
    if frontend.sil_config.method != "background":
        return None
    if frontend.backgrounds is None:
        frontend.fit_backgrounds(reader)
    return tuple(frontend.backgrounds)


class RootFrames:
    """What :meth:`FrontEnd.associate` reads of each frame: the root cameras' images, the
    other entries None (decoding the other views again would cost more than the association).

    ``read(t)`` -> (images (session order), problems of the root cameras).
    """

    def __init__(self, session: Session):
        roots = tuple(session.recording.root_cameras)
        # numbered image folders count frames from the lowest number of the folders read:
        # read every camera where the root cameras alone would start elsewhere
        cams = roots if _first_number(session, roots) == _first_number(session) else None
        self._reader = FrameReader(session, cameras=cams)
        self._index = [session.camera_index(c) for c in self._reader.cameras]
        self._keep = {session.camera_index(c) for c in roots}
        self._n_cams = session.n_cams

    def read(self, t: int) -> tuple[list[np.ndarray | None], list[str]]:
        images: list[np.ndarray | None] = [None] * self._n_cams
        for c, image in zip(self._index, self._reader[t], strict=True):
            if c in self._keep:
                images[c] = image
        return images, list(self._reader.problems.pop(t, []))

    def close(self) -> None:
        self._reader.close()

    def __enter__(self) -> RootFrames:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _first_number(session: Session, cameras: tuple[str, ...] | None = None) -> int | None:
    """The lowest file number of the cameras' numbered image folders (None: none)."""
    firsts = []
    for cam in cameras or session.cameras:
        src = session.video_source(cam)
        if src is not None and src.is_dir():
            folder = open_source(src)
            if folder.numbered:
                firsts.append(folder.first)
    return min(firsts, default=None)


__all__ = ["RootFrames", "compute_views", "compute_views_and_problems", "shared_backgrounds"]
