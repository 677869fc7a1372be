"""Calibration boards as anipose and sleap-anipose state them, as jaxpose's ``[board]`` table.

anipose's ``config.toml`` ``[calibration]``: ``board_type`` (``"charuco"``, ``"checkerboard"``),
``board_size`` = [width, height]: *squares* for a ChArUco board, *inner corners* for a
checkerboard (anipose's documentation; aniposelib's ``Checkerboard`` hands it to
``findChessboardCorners``), ``board_square_side_length``, ``board_marker_length``,
``board_marker_bits``, ``board_marker_dict_number``. sleap-anipose's ``board.toml``:
``board_width``/``board_height`` (``board_x``/``board_y`` in older files), squares,
``square_length``, ``marker_length``, ``marker_bits``, ``dict_size``. jaxpose's
``inner_corners`` is squares - 1; lengths are taken as mm.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from jaxpose.errors import JaxposeError


def _number(table: dict, key: str, file: Path, kind=float, where: str = "") -> Any:
    value = table.get(key)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise JaxposeError(
            f"{key} is {'missing' if value is None else repr(value)}; a board needs it as a "
            "number.",
            file=file,
            key=f"{where}{key}",
        )
    if kind is int and value != int(value):
        raise JaxposeError(f"{key} = {value} is not a whole number.", file=file, key=key)
    return kind(value)


def _dictionary(bits: int, size: int, file: Path, key: str) -> str:
    name = f"DICT_{bits}X{bits}_{size}"
    if bits not in (4, 5, 6, 7) or size not in (50, 100, 250, 1000):
        raise JaxposeError(
            f"marker bits {bits} and dictionary size {size} name no ArUco dictionary "
            "(bits 4-7, sizes 50, 100, 250, 1000).",
            file=file,
            key=key,
        )
    return name


def _squares(value: Any, file: Path, key: str) -> tuple[int, int]:
    if (
        not isinstance(value, list | tuple)
        or len(value) != 2
        or not all(isinstance(v, int) and not isinstance(v, bool) for v in value)
    ):
        raise JaxposeError(f"must be [width, height], got {value!r}.", file=file, key=key)
    return int(value[0]), int(value[1])


def charuco_table(
    squares: tuple[int, int], square: float, marker: float, dictionary: str, file: Path, key: str
) -> dict[str, Any]:
    if min(squares) < 3:
        raise JaxposeError(
            f"a ChArUco board of {squares[0]}x{squares[1]} squares has too few inner corners.",
            file=file,
            key=key,
        )
    return {
        "kind": "charuco",
        "inner_corners": [squares[0] - 1, squares[1] - 1],
        "square_mm": square,
        "marker_mm": marker,
        "dictionary": dictionary,
    }


def anipose_board(calibration: dict[str, Any], file: Path) -> dict[str, Any] | None:
    """``[board]`` from anipose's ``[calibration]`` table (None where it names no board)."""
    if "board_type" not in calibration:
        return None
    kind = str(calibration["board_type"]).lower()
    where = "calibration."
    size = _squares(calibration.get("board_size"), file, where + "board_size")
    square = _number(calibration, "board_square_side_length", file, where=where)
    if kind == "charuco":
        bits = _number(calibration, "board_marker_bits", file, int, where)
        n = _number(calibration, "board_marker_dict_number", file, int, where)
        marker = _number(calibration, "board_marker_length", file, where=where)
        return charuco_table(
            size, square, marker, _dictionary(bits, n, file, where + "board_marker_bits"), file,
            where + "board_size",
        )  # fmt: skip
    if kind == "checkerboard":
        return {"kind": "chessboard", "inner_corners": list(size), "square_mm": square}
    raise JaxposeError(
        f"board_type {calibration['board_type']!r} is not one jaxpose calibrates with "
        "(charuco, checkerboard).",
        file=file,
        key=where + "board_type",
        fix="Calibrate with a ChArUco board or a chessboard, or give calibration.toml.",
    )


def sleap_anipose_board(table: dict[str, Any], file: Path) -> dict[str, Any]:
    """``[board]`` from sleap-anipose's ``board.toml`` (a ChArUco board; without markers, a
    chessboard of the same squares)."""
    wide, high = (
        ("board_width", "board_height") if "board_width" in table else ("board_x", "board_y")
    )
    squares = (_number(table, wide, file, int), _number(table, high, file, int))
    square = _number(table, "square_length", file)
    if "marker_length" not in table:
        if min(squares) < 3:
            raise JaxposeError(f"{squares} squares make no chessboard.", file=file, key=wide)
        return {
            "kind": "chessboard",
            "inner_corners": [squares[0] - 1, squares[1] - 1],
            "square_mm": square,
        }
    bits = _number(table, "marker_bits", file, int)
    size = _number(table, "dict_size", file, int)
    marker = _number(table, "marker_length", file)
    return charuco_table(
        squares, square, marker, _dictionary(bits, size, file, "marker_bits"), file, wide
    )
