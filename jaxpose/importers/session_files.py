"""What every importer writes the same way: ``[board]`` checked as `calibrate` reads it, a
given ``calibration.toml`` checked and copied, the cameras' order."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from jaxpose.errors import JaxposeError
from jaxpose.importers.destination import copy_file


def checked_board(table: dict[str, Any], file: Path) -> dict[str, Any]:
    """``[board]`` as jaxpose parses and validates it (the error names the lab's file)."""
    from jaxpose.calib.boards import validate_board
    from jaxpose.config import parse_section
    from jaxpose.io.session import BoardSpec

    try:
        validate_board(parse_section(BoardSpec, table, file=file, section="board"), file)
    except JaxposeError as err:
        raise JaxposeError(
            f"its board, as jaxpose's [board] {table}, is refused: {err.problem}",
            file=file,
            fix=err.fix,
        ) from None
    return table


def rig_cameras(path: Path) -> tuple[str, ...]:
    """The camera names of a calibration.toml, in its order (read and checked by jaxpose)."""
    from jaxpose.io.rigfile import read_rig

    rig = read_rig(path)[0]
    return tuple(rig.names)


def order_cameras(found: list[str], rig_file: Path | None) -> tuple[str, ...]:
    """The session's cameras: the rig file's order where there is one (it must name the same
    cameras as the folders or files found), else sorted."""
    if rig_file is None:
        return tuple(sorted(found))
    names = rig_cameras(rig_file)
    if set(names) != set(found):
        raise JaxposeError(
            f"names cameras {list(names)} but the source has files of {sorted(found)}.",
            file=rig_file,
            fix="Give the calibration of these cameras, or remove it and calibrate in jaxpose.",
        )
    return names


def copy_rig(rig_file: Path | None, session: Path) -> None:
    if rig_file is not None:
        copy_file(rig_file, session / "calibration.toml")
