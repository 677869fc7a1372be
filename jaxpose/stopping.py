"""A command stopped from outside (SIGTERM: a scheduler's time limit, `kill`, a closed
session) unwinds as Ctrl-C does, so the CLI can say what was kept and how to go on.

Python's default for SIGTERM ends the process at once and silently: the finished chunks of a
`jaxpose track` run are safe (each is written atomically) but nothing tells the user the run
can be resumed, nor with which command.
"""

from __future__ import annotations

import contextlib
import shlex
import signal
import threading
from collections.abc import Iterator, Sequence


class Terminated(KeyboardInterrupt):
    """SIGTERM arrived: unwinds like Ctrl-C (``finally`` blocks and locks run)."""

    exit_code = 128 + signal.SIGTERM


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Within: SIGTERM raises :class:`Terminated` in the main thread (elsewhere: unchanged)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def _raise(signum, frame):
        raise Terminated(signum)

    previous = signal.signal(signal.SIGTERM, _raise)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def command_line(*words: str | None, options: Sequence[tuple[str, object]] = ()) -> str:
    """A shell command line of ``words`` and the ``--option value`` pairs that are set."""
    parts = [str(w) for w in words if w is not None]
    for flag, value in options:
        if value is not None:
            parts += [flag, str(value)]
    return shlex.join(parts)
