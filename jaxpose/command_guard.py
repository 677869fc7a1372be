"""Every command's guard: errors become one paragraph and an exit code.

Exit codes: 0 success; 2 bad input (a :class:`~jaxpose.errors.JaxposeError`, or a session that
``check`` finds unusable, or a folder the user cannot write); 1 an unexpected error (a bug: the
traceback is shown with ``--debug`` or ``JAXPOSE_DEBUG=1``); 130 interrupted; 143 SIGTERM (the
run can be resumed).
"""

from __future__ import annotations

import contextlib
import errno
import os
import traceback
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import typer

from jaxpose.console import console, escape, one_line
from jaxpose.errors import JaxposeError

STATE: dict[str, Any] = {"debug": False, "command": "", "cache_dir": None}


# OSErrors of the user's setup, not of jaxpose: no permission, read-only, disk or quota full
SETUP_ERRNOS = (errno.EACCES, errno.EPERM, errno.EROFS, errno.ENOSPC, errno.EDQUOT)


def debug_on() -> bool:
    return STATE["debug"] or os.environ.get("JAXPOSE_DEBUG", "") not in ("", "0")


def compiling(command: str) -> contextlib.AbstractContextManager:
    """Says once per machine (and JAX version) that `command` compiles, and for how long."""
    from jaxpose.compile_cache import compile_notice

    say = console(stderr=True).print
    return compile_notice(command, STATE.get("cache_dir"), lambda m: say(f"[dim]{escape(m)}[/]"))


@contextlib.contextmanager
def guard(command: str, resume: str | None = None, writes: Path | None = None) -> Iterator[None]:
    """Turn errors into one paragraph and an exit code (see this module's docstring).

    ``resume``: the command line that resumes this one; with it SIGTERM stops the command as
    Ctrl-C does, and both name that line. ``writes``: the folder the command writes into,
    named where a write fails and the system names no file.
    """
    from jaxpose.stopping import Terminated, sigterm_as_interrupt

    try:
        with sigterm_as_interrupt() if resume else contextlib.nullcontext():
            yield
    except typer.Exit:
        raise
    except JaxposeError as e:
        console(stderr=True).print(f"[bold red]error:[/] {escape(e.message)}")
        if debug_on():
            traceback.print_exc()
        raise typer.Exit(code=2) from None
    except KeyboardInterrupt as e:
        term = isinstance(e, Terminated)
        how = "run the same command again to continue where it stopped"
        if resume:
            how = f"the run can be resumed: `{escape(resume)}` continues where it stopped"
        console(stderr=True).print(
            f"[yellow]interrupted:[/] `jaxpose {command}` {'got SIGTERM' if term else 'stopped'}. "
            f"Finished work is kept; {how}."
        )
        raise typer.Exit(code=Terminated.exit_code if term else 130) from None
    except Exception as e:  # noqa: BLE001 - the last line of defence: one paragraph, exit 1
        if isinstance(e, OSError) and e.errno in SETUP_ERRNOS:
            # a folder the user cannot write (read-only session, full disk): not a bug
            where = f"{e.filename}: " if e.filename else ""
            if not e.filename:  # the system named no file: the folder the command writes
                where = f"{writes}: a file in it " if writes else f"a file of `jaxpose {command}` "
            console(stderr=True).print(
                f"[bold red]error:[/] {escape(where)}cannot be written ({escape(e.strerror)}). "
                "Make it writable (or free space), or work on a copy in a folder you can write."
            )
            raise typer.Exit(code=2) from None
        if debug_on():
            traceback.print_exc()
            advice = "please report it with the traceback above."
        else:
            advice = (
                "run it again with --debug (or JAXPOSE_DEBUG=1) to see the traceback, "
                "and please report it."
            )
        console(stderr=True).print(
            f"[bold red]unexpected error[/] in `jaxpose {command}`: {type(e).__name__}: "
            f"{escape(one_line(str(e)))}. This is most likely a bug in jaxpose, not a "
            f"problem with your data: {advice}"
        )
        raise typer.Exit(code=1) from None
