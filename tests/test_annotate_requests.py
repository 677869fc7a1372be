"""The annotation page's server answers every request, malformed ones with a status and a JSON
reason, within its read timeout, and prints no traceback (real sockets on 127.0.0.1)."""

from __future__ import annotations

import json
import socket
import time

import pytest
from bad_inputs.build import build_valid_session

READ_TIMEOUT_S = 0.5  # the tests' server gives up on a silent client after this
CLIENT_TIMEOUT_S = 5.0  # a test's client waits no longer for an answer


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    from jaxpose.annotate.server import Annotation, AnnotationServer

    session = build_valid_session(tmp_path_factory.mktemp("requests") / "session")
    server = AnnotationServer(Annotation(session))
    server.read_timeout = READ_TIMEOUT_S
    server.start()
    yield server
    server.close()


def _until_closed(sock: socket.socket, request: bytes) -> bytes:
    chunks = []
    try:
        while chunk := sock.recv(65536):
            chunks.append(chunk)
    except TimeoutError:
        pytest.fail(f"no answer within {CLIENT_TIMEOUT_S} s to {request[:80]!r}")
    return b"".join(chunks)


def _send_raw(server, request: bytes) -> bytes:
    """Send raw bytes; what came back when the server closed."""
    port = server.server_address[1]
    with socket.create_connection(("127.0.0.1", port), timeout=CLIENT_TIMEOUT_S) as sock:
        sock.sendall(request)
        return _until_closed(sock, request)


def _exchange(server, request: bytes) -> tuple[int, dict, bytes]:
    """Send raw bytes, read the answer until the server closes: (status, headers, body)."""
    data = _send_raw(server, request)
    if not data:
        pytest.fail(f"the connection closed without an answer to {request[:80]!r}")
    head, _, body = data.partition(b"\r\n\r\n")
    lines = head.decode("latin-1").split("\r\n")
    headers = dict(line.split(": ", 1) for line in lines[1:] if ": " in line)
    return int(lines[0].split()[1]), {k.lower(): v for k, v in headers.items()}, body


def _post(server, path: str, body: bytes | None, headers: dict[str, str] | None = None):
    fields = {"Host": "127.0.0.1", "X-Token": server.token, "Content-Type": "application/json"}
    if body is not None:
        fields["Content-Length"] = str(len(body))
    fields.update(headers or {})
    head = f"POST {path} HTTP/1.1\r\n" + "".join(f"{k}: {v}\r\n" for k, v in fields.items())
    return _exchange(server, head.encode("latin-1") + b"\r\n" + (body or b""))


def _error(status: int, headers: dict, body: bytes) -> str:
    assert headers["content-type"] == "application/json", headers
    reason = json.loads(body)["error"]
    assert isinstance(reason, str) and reason
    return reason


def _names(server) -> tuple[str, str]:
    annotation = server.annotation
    return annotation.session.cameras[0], annotation.targets[0].id


def test_a_valid_solve_is_answered(server):
    cam, target = _names(server)
    body = json.dumps({"clicks": {cam: {target: [100.5, 200]}}, "active": target, "seq": 3})
    status, _, answer = _post(server, "/api/solve", body.encode())
    assert status == 200, answer
    assert json.loads(answer)["seq"] == 3


@pytest.mark.parametrize(
    ("body", "reason"),
    [
        (b"not json", "not JSON"),
        (b"[1, 2]", "JSON object, not a list"),
        (b'"clicks"', "JSON object, not a string"),
        (b"\xff\xfe{}", "not UTF-8"),
        (b'{"clicks": [1]}', "'clicks' must be an object"),
        (b'{"clicks": "x"}', "'clicks' must be an object"),
        (b'{"clicks": {"CAM": [1, 2]}}', "must be an object"),
        (b'{"clicks": {"CAM": {"TARGET": ["a", 1]}}}', "two finite numbers"),
        (b'{"clicks": {"CAM": {"TARGET": [1]}}}', "two finite numbers"),
        (b'{"clicks": {"CAM": {"TARGET": [true, 1]}}}', "two finite numbers"),
        (b'{"clicks": {"CAM": {"TARGET": [NaN, 1]}}}', "not JSON"),
        (b'{"clicks": {"CAM": {"TARGET": [1e999, 1]}}}', "two finite numbers"),
        (b'{"clicks": {"CAM": {"TARGET": {"x": 1}}}}', "two finite numbers"),
        (b'{"clicks": {"nocam": {}}}', "names camera 'nocam'"),
        (b'{"clicks": {"CAM": {"L9:9": [1, 2]}}}', "names target 'L9:9'"),
        (b"[" * 100_000, "nested too deeply"),
    ],
)
@pytest.mark.parametrize("path", ["/api/solve", "/api/save"])
def test_a_malformed_body_is_a_400_with_its_reason(server, path, body, reason):
    cam, target = _names(server)
    body = body.replace(b"CAM", cam.encode()).replace(b"TARGET", target.encode())
    status, headers, answer = _post(server, path, body)
    assert status == 400, answer
    assert reason in _error(status, headers, answer)


@pytest.mark.parametrize("active", [5, "L9:9", ["L1:0"]])
def test_the_active_target_must_be_one_of_the_page(server, active):
    status, headers, answer = _post(server, "/api/solve", json.dumps({"active": active}).encode())
    assert status == 400 and "'active' must be a target id" in _error(status, headers, answer)


@pytest.mark.parametrize(
    ("length", "status", "reason"),
    [
        (None, 411, "needs a Content-Length"),
        ("abc", 400, "not a whole number"),
        ("-5", 400, "not a whole number"),
        ("1.5", 400, "not a whole number"),
        (str(2 << 20), 413, "over the limit"),
    ],
)
def test_a_bad_content_length_is_answered(server, length, status, reason):
    headers = {} if length is None else {"Content-Length": length}
    got, got_headers, answer = _post(server, "/api/solve", None, headers)
    assert got == status, answer
    assert reason in _error(got, got_headers, answer)


def test_a_chunked_body_is_refused(server):
    # (headers only: the server answers before any chunk)
    status, headers, answer = _post(server, "/api/solve", None, {"Transfer-Encoding": "chunked"})
    assert status == 411 and "chunked" in _error(status, headers, answer)


def test_a_body_shorter_than_its_length_times_out(server):
    """A client that stops sending is answered 408 after the read timeout, and the server
    answers others meanwhile."""
    head = (
        f"POST /api/solve HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Token: {server.token}\r\n"
        "Content-Length: 100\r\n\r\n"
    ).encode()
    port = server.server_address[1]
    start = time.monotonic()
    with socket.create_connection(("127.0.0.1", port), timeout=CLIENT_TIMEOUT_S) as stuck:
        stuck.sendall(head + b'{"clicks": {')
        # meanwhile another request is served
        assert _post(server, "/api/quit", b"{}")[0] == 200
        server.quit.clear()
        answer = _until_closed(stuck, head)
    elapsed = time.monotonic() - start
    assert answer.startswith(b"HTTP/1.0 408"), answer[:200]
    assert b"stopped after 12 of 100 bytes" in answer
    assert READ_TIMEOUT_S * 0.9 <= elapsed < READ_TIMEOUT_S + 3


@pytest.mark.parametrize(
    ("method", "path", "status", "allow"),
    [
        ("GET", "/api/solve", 405, "POST"),
        ("GET", "/api/save", 405, "POST"),
        ("POST", "/api/state", 405, "GET"),
        ("POST", "/", 405, "GET"),
        ("PUT", "/api/save", 405, "POST"),
        ("DELETE", "/", 405, "GET"),
        ("GET", "/nothing", 404, None),
        ("POST", "/nothing", 404, None),
    ],
)
def test_wrong_paths_and_methods(server, method, path, status, allow):
    head = f"{method} {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Token: {server.token}\r\n"
    got, headers, answer = _exchange(server, (head + "Content-Length: 0\r\n\r\n").encode())
    assert got == status, answer
    _error(got, headers, answer)
    assert headers.get("allow") == allow


def test_no_traceback_reaches_the_terminal(server, capfd, monkeypatch):
    """Malformed requests print nothing; a failure inside the server prints one line and
    answers 500."""
    cam, target = _names(server)
    for length in ("abc", "-1"):
        _post(server, "/api/solve", None, {"Content-Length": length})
    bad = json.dumps({"clicks": {cam: {target: ["x", 1]}}}).encode()
    for body in (b"\xff", b"[]", b'{"clicks": []}', bad, b"[" * 100_000):
        assert _post(server, "/api/solve", body)[0] == 400
    _send_raw(server, b"NONSENSE\r\n\r\n")
    _send_raw(server, b"GET / HTTP/9\r\n\r\n")

    def broken(clicks, active):
        raise RuntimeError("a bug\nover two lines")

    monkeypatch.setattr(server.annotation, "solve", broken)
    status, headers, answer = _post(server, "/api/solve", b"{}")
    assert status == 500 and "RuntimeError: a bug over two lines" in _error(status, headers, answer)
    err = capfd.readouterr().err
    assert "Traceback" not in err, err
    assert err.strip().splitlines() == [
        "annotation page: POST /api/solve failed (RuntimeError: a bug over two lines)"
    ], err
