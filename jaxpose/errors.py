"""The one user-facing error type: it names the file, the key and the fix."""

from __future__ import annotations

from pathlib import Path


class JaxposeError(Exception):
    """An error in the user's input or setup, with what to do about it.

    Args:
        problem: what is wrong, in one sentence.
        file: the file or folder concerned.
        key: the key, camera, leg or joint concerned.
        fix: what the user should do.
    """

    def __init__(
        self,
        problem: str,
        *,
        file: str | Path | None = None,
        key: str | None = None,
        fix: str | None = None,
    ):
        self.problem = problem
        self.file = None if file is None else Path(file)
        self.key = key
        self.fix = fix
        super().__init__(self.message)

    @property
    def message(self) -> str:
        """The one-paragraph message the CLI prints."""
        where = ""
        if self.file is not None:
            where = f"{self.file}"
            if self.key:
                where += f" [{self.key}]"
            where += ": "
        elif self.key:
            where = f"[{self.key}]: "
        text = where + self.problem
        if self.fix:
            text += " " + self.fix
        return text
