"""The annotation page's HTTP handler: the page's files, its state, and its three posts.

Every request gets an answer: the page's files and state (GET), the solve, save and quit posts
(with the page's token), 404 for no such path, 405 for the wrong method, and the statuses of
:mod:`jaxpose.annotate.request_body` for a malformed request. A client that stops sending is
answered (408) or dropped after the server's read timeout; a failure prints one line, never a
traceback.
"""

from __future__ import annotations

import json
import secrets
import sys
import time
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler
from importlib import resources
from typing import TYPE_CHECKING, Any
from urllib.parse import urlparse

from jaxpose.annotate.request_body import (
    BadRequest,
    active_of,
    clicks_of,
    content_length,
    json_object,
)
from jaxpose.errors import JaxposeError

if TYPE_CHECKING:
    from jaxpose.annotate.server import AnnotationServer


def _static(name: str) -> bytes:
    return resources.files("jaxpose.annotate").joinpath("static", name).read_bytes()


_GET_PATHS = ("/", "/index.html", "/annotate.js", "/favicon.ico", "/api/state")
_POST_PATHS = ("/api/solve", "/api/save", "/api/quit")


class PageHandler(BaseHTTPRequestHandler):
    """One request of the page: every one gets an HTTP answer, JSON where it is an error."""

    server: AnnotationServer

    def setup(self) -> None:
        # a client that stops sending (short body, no headers) frees its handler after this
        self.timeout = self.server.read_timeout
        super().setup()

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 - stdlib signature
        pass  # quiet: the terminal shows only what the user needs

    def _host_ok(self) -> bool:
        host = (self.headers.get("Host") or "").rsplit(":", 1)[0]
        return host in ("127.0.0.1", "localhost")

    def _send(
        self, status: int, body: bytes, content_type: str, headers: dict[str, str] | None = None
    ) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        for key, value in (headers or {}).items():
            self.send_header(key, value)
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, status: int, data: Any, headers: dict[str, str] | None = None) -> None:
        self._send(status, json.dumps(data).encode(), "application/json", headers)

    def send_error(self, code: int, message: str | None = None, explain: str | None = None) -> None:
        """The stdlib's answer to a request it cannot parse, as JSON like every other."""
        self.close_connection = True
        reason = message or self.responses.get(code, ("error",))[0]
        self._json(code, {"error": reason}, {"Connection": "close"})

    def _answer(self, respond: Any) -> None:
        """Run ``respond()``; whatever fails gets an HTTP answer, and the terminal one line."""
        try:
            respond()
        except BadRequest as e:
            self.close_connection = True
            self._json(e.status, {"error": e.reason}, {"Connection": "close"})
        except (ConnectionError, TimeoutError):
            self.close_connection = True  # the client went away: nothing to answer
        except Exception as e:  # noqa: BLE001 - the page keeps running; the user sees one line
            self.close_connection = True
            what = f"{type(e).__name__}: {' '.join(str(e).split())[:200]}"
            print(
                f"annotation page: {self.command} {self.path[:80]} failed ({what})", file=sys.stderr
            )
            self._json(HTTPStatus.INTERNAL_SERVER_ERROR, {"error": f"internal error ({what})"})

    def _not_allowed(self, path: str) -> None:
        if path in _POST_PATHS:
            allow = "POST"
        elif path in _GET_PATHS or path.startswith("/frame/"):
            allow = "GET"
        else:
            return self._json(HTTPStatus.NOT_FOUND, {"error": f"no page {path[:80]}"})
        self._json(
            HTTPStatus.METHOD_NOT_ALLOWED,
            {"error": f"{self.command} is not allowed on {path}; use {allow}"},
            {"Allow": allow},
        )

    def do_GET(self) -> None:  # noqa: N802 - stdlib name
        self._answer(self._get)

    def do_POST(self) -> None:  # noqa: N802 - stdlib name
        self._answer(self._post)

    def do_other(self) -> None:
        self._answer(lambda: self._not_allowed(urlparse(self.path).path))

    do_PUT = do_DELETE = do_PATCH = do_other  # noqa: N815 - stdlib names

    def _get(self) -> None:
        if not self._host_ok():
            return self._json(HTTPStatus.FORBIDDEN, {"error": "wrong host"})
        url = urlparse(self.path)
        try:
            if url.path in ("/", "/index.html"):
                return self._send(HTTPStatus.OK, _static("index.html"), "text/html; charset=utf-8")
            if url.path == "/annotate.js":
                return self._send(HTTPStatus.OK, _static("annotate.js"), "text/javascript")
            if url.path == "/favicon.ico":
                return self._send(HTTPStatus.NO_CONTENT, b"", "image/x-icon")
            if url.path == "/api/state":
                return self._json(HTTPStatus.OK, self.server.annotation.state())
            if url.path.startswith("/frame/"):
                cam = url.path[len("/frame/") :].removesuffix(".png")
                if cam not in self.server.annotation.session.cameras:
                    return self._json(HTTPStatus.NOT_FOUND, {"error": f"no camera {cam[:40]}"})
                return self._send(HTTPStatus.OK, self.server.annotation.frame_png(cam), "image/png")
        except JaxposeError as e:
            return self._json(HTTPStatus.INTERNAL_SERVER_ERROR, {"error": e.message})
        self._not_allowed(url.path)

    def _post(self) -> None:
        if not self._host_ok():
            return self._json(HTTPStatus.FORBIDDEN, {"error": "wrong host"})
        if not secrets.compare_digest(self.headers.get("X-Token", ""), self.server.token):
            return self._json(HTTPStatus.FORBIDDEN, {"error": "missing or wrong token"})
        url = urlparse(self.path)
        if url.path not in _POST_PATHS:
            return self._not_allowed(url.path)
        body = json_object(self._read_body(content_length(self.headers)))
        annotation = self.server.annotation
        cameras, targets = annotation.session.cameras, [t.id for t in annotation.targets]
        try:
            if url.path == "/api/solve":
                clicks = clicks_of(body, cameras, targets)
                result = annotation.solve(clicks, active_of(body, targets))
                result["seq"] = body.get("seq")
                return self._json(HTTPStatus.OK, result)
            if url.path == "/api/save":
                path = annotation.save(clicks_of(body, cameras, targets))
                self.server.saved.set()
                return self._json(HTTPStatus.OK, {"ok": True, "path": str(path)})
            self._json(HTTPStatus.OK, {"ok": True})  # /api/quit
            self.server.quit.set()
        except JaxposeError as e:
            return self._json(HTTPStatus.BAD_REQUEST, {"error": e.message})

    def _read_body(self, length: int) -> bytes:
        """Read ``length`` bytes within the read timeout in all (408 if they do not come)."""
        deadline = time.monotonic() + self.server.read_timeout
        chunks: list[bytes] = []
        got = 0
        while got < length:
            left = deadline - time.monotonic()
            try:
                if left <= 0:
                    raise TimeoutError
                self.connection.settimeout(left)
                chunk = self.rfile.read1(length - got)
            except TimeoutError:
                raise BadRequest(
                    HTTPStatus.REQUEST_TIMEOUT,
                    f"the body stopped after {got} of {length} bytes (Content-Length); waited "
                    f"{self.server.read_timeout:g} s",
                ) from None
            if not chunk:
                raise BadRequest(
                    HTTPStatus.BAD_REQUEST,
                    f"the body ended after {got} of {length} bytes (Content-Length)",
                )
            chunks.append(chunk)
            got += len(chunk)
        return b"".join(chunks)
