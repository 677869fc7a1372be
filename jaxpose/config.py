"""TOML configuration → frozen dataclasses, with errors that name the file and the key.

Every subsystem declares its settings as a frozen dataclass with defaults; ``parse_section``
checks a TOML table against it: unknown keys (with a suggestion for typos), missing required
keys and wrong types are :class:`~jaxpose.errors.JaxposeError`.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import math
import sys
import types
import typing
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from jaxpose.errors import JaxposeError

T = TypeVar("T")


def read_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file; a missing or malformed file is a JaxposeError naming it."""
    path = Path(path)
    if not path.is_file():
        raise JaxposeError("file not found.", file=path, fix="Check the path.")
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise JaxposeError(f"is not valid TOML ({e}).", file=path, fix="Fix the syntax.") from e
    except (OSError, UnicodeDecodeError) as e:
        raise JaxposeError(f"cannot be read ({e}).", file=path) from e


def unknown_key_error(
    key: str, allowed: list[str], file: Path | None, section: str
) -> JaxposeError:
    """The error for a key that a section does not have, with the closest allowed key."""
    where = f"{section}.{key}" if section else key
    close = difflib.get_close_matches(key, allowed, n=1)
    hint = f"Did you mean '{close[0]}'?" if close else ""
    return JaxposeError(
        f"unknown key '{key}'. {hint} Allowed keys: {', '.join(sorted(allowed))}.",
        file=file,
        key=where,
        fix="Remove or rename it.",
    )


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _convert(value: Any, tp: Any, file: Path | None, where: str) -> Any:
    origin = get_origin(tp)
    if tp is Any:
        return value
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise JaxposeError(f"must be a table, got {value!r}.", file=file, key=where)
        return parse_section(tp, value, file=file, section=where)
    if origin is Literal:
        choices = get_args(tp)
        if value not in choices:
            raise JaxposeError(
                f"must be one of {', '.join(repr(c) for c in choices)}, got {value!r}.",
                file=file,
                key=where,
            )
        return value
    if origin in (typing.Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(value, arg, file, where)
            except JaxposeError as e:
                errors.append(e)
        raise errors[0]
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise JaxposeError(f"must be a list, got {value!r}.", file=file, key=where)
        args = get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise JaxposeError(
                    f"must have {len(args)} entries, got {len(value)}.", file=file, key=where
                )
            items = [
                _convert(v, a, file, f"{where}[{i}]")
                for i, (v, a) in enumerate(zip(value, args, strict=True))
            ]
        else:
            inner = args[0] if args else Any
            items = [_convert(v, inner, file, f"{where}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin is dict:
        if not isinstance(value, dict):
            raise JaxposeError(f"must be a table, got {value!r}.", file=file, key=where)
        _, vt = get_args(tp) or (str, Any)
        return {k: _convert(v, vt, file, f"{where}.{k}") for k, v in value.items()}
    if tp is bool:
        if not isinstance(value, bool):
            raise JaxposeError(f"must be true or false, got {value!r}.", file=file, key=where)
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise JaxposeError(f"must be an integer, got {value!r}.", file=file, key=where)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise JaxposeError(f"must be a number, got {value!r}.", file=file, key=where)
        if not math.isfinite(value):
            raise JaxposeError(
                f"must be a finite number, got {value}.",
                file=file,
                key=where,
                fix="Give a number such as 70.0.",
            )
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise JaxposeError(f"must be a string, got {value!r}.", file=file, key=where)
        return value
    if tp is Path:
        if not isinstance(value, str):
            raise JaxposeError(f"must be a path string, got {value!r}.", file=file, key=where)
        p = Path(value)
        if file is not None and not p.is_absolute():
            p = (Path(file).parent / p).resolve()
        return p
    raise TypeError(f"config type {_type_name(tp)} at {where} is not supported")


def parse_section(cls: type[T], data: dict[str, Any] | None, *, file=None, section: str = "") -> T:
    """Build dataclass ``cls`` from a TOML table, checking keys and types.

    Args:
        cls: a dataclass whose fields have defaults except the required ones.
        data: the TOML table (``None`` = empty).
        file: the file it came from (for messages; relative paths resolve against it).
        section: dotted name of the table (for messages).
    """
    file = None if file is None else Path(file)
    data = {} if data is None else data
    if not isinstance(data, dict):
        raise JaxposeError(
            f"must be a table ([{section}] with its keys), got {data!r}.",
            file=file,
            key=section or None,
            fix="Write it as a table of keys.",
        )
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for key in data:
        if key not in fields:
            raise unknown_key_error(key, list(fields), file, section)
    kwargs = {}
    for name, field in fields.items():
        where = f"{section}.{name}" if section else name
        if name in data:
            kwargs[name] = _convert(data[name], hints[name], file, where)
        elif field.default is dataclasses.MISSING and field.default_factory is dataclasses.MISSING:
            raise JaxposeError("required key is missing.", file=file, key=where, fix="Add it.")
    return cls(**kwargs)


def deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over`` merged onto ``base``: tables merge key by key, everything else replaces."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def to_dict(obj: Any) -> Any:
    """A dataclass config back to plain TOML-able data (paths as strings, None dropped)."""
    if dataclasses.is_dataclass(obj):
        out = {}
        for f in dataclasses.fields(obj):
            v = to_dict(getattr(obj, f.name))
            if v is not None:
                out[f.name] = v
        return out
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    if isinstance(obj, Path):
        return str(obj)
    return obj
