"""The tracking loop's front end with its per-view work on other processes.

:func:`jaxpose.track.views.compute_views_and_problems` computes the views of a piece of frames
anywhere; :class:`ViewsAhead` keeps a few pieces in flight on an executor (a
``concurrent.futures.ProcessPoolExecutor`` of ``[track] frontend_workers`` processes, or a
``dask.distributed`` client: anything with ``submit(fn, *args) -> future``) and hands the
views back in frame order; :class:`SplitFrontEnd` is the front end the loop sees: its
``process(t, images)`` associates the frame's views computed elsewhere (the marks, the roots,
the tips, and the distance maps from the views' bitmaps: the sequential part, ~40-50 ms of a
frame's ~150) and reads the root cameras' images only. The poses equal a one-process run's
exactly: the views are the same function of the same images.
"""

from __future__ import annotations

import collections
import dataclasses
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from jaxpose.errors import JaxposeError


class ViewsAhead:
    """The views of ``frames`` computed ahead: ``piece`` frames a task, ``ahead`` tasks in
    flight; :meth:`get` takes them in frame order.

    Args:
        submit: ``submit(fn, *args) -> future`` (an executor's or a Dask client's).
        args, tail: the arguments of
            :func:`~jaxpose.track.views.compute_views_and_problems` before ``frames`` and
            after it: ``(session_dir, rig, config)`` and ``(backgrounds,)``.
        frames: every frame to be asked for, in order.
        piece: frames a task.
        ahead: tasks kept in flight.
    """

    def __init__(self, submit, args: tuple, tail: tuple, frames: range, piece: int, ahead: int):
        from jaxpose.track.views import compute_views_and_problems

        self._fn = compute_views_and_problems
        self._submit, self._args, self._tail = submit, args, tail
        self._pieces = collections.deque(
            range(a, min(a + piece, frames.stop)) for a in range(frames.start, frames.stop, piece)
        )
        self._flight: collections.deque = collections.deque()
        self._ready: dict[int, Any] = {}
        for _ in range(max(1, ahead)):
            self._next()

    def _next(self) -> None:
        if self._pieces:
            frames = self._pieces.popleft()
            future = self._submit(self._fn, *self._args, frames, *self._tail)
            self._flight.append((frames, future))

    def get(self, t: int):
        """``(views, problems)`` of frame ``t`` (the reader's problems with its images)."""
        while t not in self._ready:
            if not self._flight:
                raise JaxposeError(
                    f"frame {t} was not among the frames whose views were computed ahead.",
                    key="frames",
                )
            frames, future = self._flight.popleft()
            for frame, item in zip(frames, future.result(), strict=True):
                self._ready[frame] = item
            self._next()
        return self._ready.pop(t)

    def close(self) -> None:
        for _, future in self._flight:
            future.cancel()
        self._flight.clear()
        self._ready.clear()


class SplitFrontEnd:
    """The front end of the tracking loop with its views computed ahead elsewhere.

    ``process(t, images)`` is the wrapped front end's ``associate`` of frame ``t``'s views;
    ``images`` need hold only the root cameras' (:class:`RootCameraFrames`). The reader's
    problems of the frame (every camera's, read with its views) lead its flags, where the
    one-process loop puts them.
    """

    def __init__(self, frontend, ahead: ViewsAhead, pool=None):
        self.frontend = frontend
        self.ahead = ahead
        self._pool = pool

    def process(self, t: int, images):
        views, problems = self.ahead.get(t)
        obs = self.frontend.associate(t, images, views)
        return dataclasses.replace(obs, flags=[*problems, *obs.flags]) if problems else obs

    def state(self):
        return self.frontend.state()

    def close(self) -> None:
        self.ahead.close()
        try:
            self.frontend.close()
        finally:
            if self._pool is not None:
                self._pool.shutdown(cancel_futures=True)


class RootCameraFrames:
    """The loop's reader in split mode: ``read(t)`` -> (the root cameras' images, the other
    entries None; no problems: the views' workers read every camera and report them)."""

    def __init__(self, session):
        from jaxpose.track.views import RootFrames

        self._frames = RootFrames(session)

    def read(self, t: int):
        images, _ = self._frames.read(t)
        return images, []

    def close(self) -> None:
        self._frames.close()


def split_frontend(session, rig, frontend, reader, config, frames: range, workers: int, submit):
    """``frontend`` (made and, where saved, restored by :func:`adapters.make_frontend`) with
    its views computed ahead: on ``submit`` where given (a Dask client's), else on a pool of
    ``workers`` processes started here (closed with the front end). Its backgrounds (if any)
    are fitted here once and sent to every worker.

    Returns:
        ``(SplitFrontEnd, RootCameraFrames)``: the loop's front end and reader.
    """
    from jaxpose.track.views import shared_backgrounds

    backgrounds = shared_backgrounds(frontend, reader._reader)
    pool = None
    if submit is None:
        pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"))
        submit = pool.submit
    # one thread a process: the processes are the parallelism (threads do not change results)
    one = dataclasses.replace(config, workers=1)
    n = max(1, workers)
    piece = max(1, min(8, -(-len(frames) // n)))
    ahead = ViewsAhead(submit, (str(session.root), rig, one), (backgrounds,), frames, piece, 2 * n)
    return SplitFrontEnd(frontend, ahead, pool), RootCameraFrames(session)


__all__ = ["RootCameraFrames", "SplitFrontEnd", "ViewsAhead", "split_frontend"]
