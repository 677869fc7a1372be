"""What the annotation page may post, checked before any of it is used.

Each malformed request is a :class:`BadRequest`: the HTTP status and a reason the server sends
back as JSON. A body has a ``Content-Length`` (no chunked bodies) of at most
:data:`MAX_BODY` bytes, is UTF-8 JSON, and is an object; its ``clicks`` are
``{camera: {target: [x, y] | null}}`` with the session's cameras and targets and finite
numbers, its ``active`` a target id or null.
"""

from __future__ import annotations

import json
import math
from collections.abc import Collection
from email.message import Message
from http import HTTPStatus
from typing import Any

# the page's largest body, every target clicked in every camera at full float precision, is
# 12 kB for the default rig (6 cameras, 42 targets) and 31 kB for 16 cameras: 1 MiB leaves
# room for any rig and bounds what a stray client can make a handler hold
MAX_BODY = 1 << 20
# a client that sends less than its Content-Length gets its answer (408) after this long
READ_TIMEOUT_S = 10.0


class BadRequest(Exception):
    """A request the server answers with ``status`` and ``{"error": reason}``."""

    def __init__(self, status: HTTPStatus, reason: str):
        self.status = status
        self.reason = reason
        super().__init__(f"{int(status)} {reason}")


def content_length(headers: Message) -> int:
    """The body's length from the headers: 411 without one, 400 if not a whole number, 413
    above :data:`MAX_BODY`."""
    if headers.get("Transfer-Encoding"):
        raise BadRequest(
            HTTPStatus.LENGTH_REQUIRED,
            "chunked bodies are not accepted: send the body with a Content-Length",
        )
    values = headers.get_all("Content-Length") or []
    if not values:
        raise BadRequest(HTTPStatus.LENGTH_REQUIRED, "a POST needs a Content-Length header")
    texts = {v.strip() for v in values}
    if len(texts) > 1:
        raise BadRequest(HTTPStatus.BAD_REQUEST, f"conflicting Content-Length headers {values}")
    (text,) = texts
    if not (text.isascii() and text.isdigit()):
        raise BadRequest(
            HTTPStatus.BAD_REQUEST,
            f"Content-Length {text[:40]!r} is not a whole number of bytes (0 or more)",
        )
    length = int(text)
    if length > MAX_BODY:
        raise BadRequest(
            HTTPStatus.REQUEST_ENTITY_TOO_LARGE,
            f"the body of {length} bytes is over the limit of {MAX_BODY} bytes",
        )
    return length


def json_object(raw: bytes) -> dict[str, Any]:
    """The body as a JSON object (an empty body is ``{}``)."""
    if not raw:
        return {}
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise BadRequest(HTTPStatus.BAD_REQUEST, f"the body is not UTF-8 (byte {e.start})") from e
    try:
        value = json.loads(text, parse_constant=_no_constant)
    except json.JSONDecodeError as e:
        raise BadRequest(
            HTTPStatus.BAD_REQUEST,
            f"the body is not JSON ({e.msg} at line {e.lineno} column {e.colno})",
        ) from e
    except ValueError as e:  # NaN / Infinity, which JSON does not have
        raise BadRequest(HTTPStatus.BAD_REQUEST, f"the body is not JSON ({e})") from e
    except RecursionError as e:
        raise BadRequest(HTTPStatus.BAD_REQUEST, "the body's JSON is nested too deeply") from e
    if not isinstance(value, dict):
        raise BadRequest(
            HTTPStatus.BAD_REQUEST, f"the body must be a JSON object, not {_kind(value)}"
        )
    return value


def clicks_of(body: dict[str, Any], cameras: Collection[str], targets: Collection[str]) -> dict:
    """``body["clicks"]`` checked: ``{camera: {target: [x, y] | null}}`` ({} if absent)."""
    clicks = body.get("clicks", {})
    if clicks is None:
        return {}
    if not isinstance(clicks, dict):
        raise BadRequest(
            HTTPStatus.BAD_REQUEST,
            f"'clicks' must be an object {{camera: {{target: [x, y]}}}}, not {_kind(clicks)}",
        )
    for cam, table in clicks.items():
        if cam not in cameras:
            raise BadRequest(
                HTTPStatus.BAD_REQUEST,
                f"'clicks' names camera {cam[:40]!r}; the session's are {', '.join(cameras)}",
            )
        if not isinstance(table, dict):
            raise BadRequest(
                HTTPStatus.BAD_REQUEST,
                f"clicks[{cam!r}] must be an object {{target: [x, y]}}, not {_kind(table)}",
            )
        for target, xy in table.items():
            if target not in targets:
                raise BadRequest(
                    HTTPStatus.BAD_REQUEST,
                    f"clicks[{cam!r}] names target {target[:40]!r}, not one of the page's",
                )
            if xy is not None and not _is_point(xy):
                raise BadRequest(
                    HTTPStatus.BAD_REQUEST,
                    f"clicks[{cam!r}][{target!r}] must be [x, y], two finite numbers (or "
                    f"null), not {json.dumps(xy)[:60]}",
                )
    return clicks


def active_of(body: dict[str, Any], targets: Collection[str]) -> str | None:
    """``body["active"]`` checked: a target id, or null."""
    active = body.get("active")
    if active is None:
        return None
    if not isinstance(active, str) or active not in targets:
        raise BadRequest(
            HTTPStatus.BAD_REQUEST,
            f"'active' must be a target id or null, not {json.dumps(active)[:60]}",
        )
    return active


def _is_point(xy: Any) -> bool:
    if not isinstance(xy, list) or len(xy) != 2:
        return False
    for v in xy:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            return False
        try:
            if not math.isfinite(float(v)):
                return False
        except OverflowError:  # an integer beyond any float
            return False
    return True


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a JSON number")


def _kind(value: Any) -> str:
    names = {list: "a list", str: "a string", bool: "a boolean", type(None): "null"}
    for kind, name in names.items():
        if isinstance(value, kind):
            return name
    return "a number" if isinstance(value, (int, float)) else type(value).__name__
