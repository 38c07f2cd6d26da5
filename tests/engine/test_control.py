"""The control API over real HTTP on loopback, against a fake engine."""

from __future__ import annotations

import http.client
import json
import logging
import os
import select
import socket
import struct
import subprocess
import sys
import threading
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager, suppress
from email.message import Message
from email.parser import Parser
from pathlib import Path
from typing import Any

import pytest

from scheduler.engine.control import (
    MAX_ACTOR,
    MAX_BODY,
    MAX_HEAD,
    STATUS_MAX_AGE_S,
    CameraBusyError,
    ControlClient,
    ControlServer,
)
from scheduler.engine.controlargs import parse_hostport, parse_seconds
from scheduler.errors import ControlError, NotFoundError
from scheduler.protocol import AuxOn, Command, Move, Pan
from scheduler.testing import FakeClock


class FakeEngine:
    def __init__(self) -> None:
        self.calls: list[tuple[Any, ...]] = []
        self.actors: list[str] = []

    def status(self) -> dict[str, Any]:
        return {"cameras": [], "buses": []}

    def manual(
        self, camera: str, command: Command, duration_s: float | None, actor: str
    ) -> dict[str, Any]:
        if camera == "ghost":
            raise NotFoundError("no camera 'ghost'; did you mean 'gate'?")
        if camera == "busy":
            raise CameraBusyError("camera busy is under safety control")
        self.calls.append(("manual", camera, command, duration_s))
        self.actors.append(actor)
        return {"camera": camera}

    def hold(self, camera: str, duration_s: float | None, actor: str) -> dict[str, Any]:
        self.calls.append(("hold", camera, duration_s))
        return {"camera": camera}

    def release(self, camera: str, actor: str) -> dict[str, Any]:
        self.calls.append(("release", camera))
        return {"camera": camera}

    def reload(self) -> dict[str, Any]:
        self.calls.append(("reload",))
        return {"changed": 0}

    def pause(
        self, cameras: list[str] | None, duration_s: float | None, actor: str
    ) -> dict[str, Any]:
        self.calls.append(("pause", cameras, duration_s))
        return {"cameras": cameras or []}

    def unpause(self, cameras: list[str] | None, actor: str) -> dict[str, Any]:
        self.calls.append(("unpause", cameras))
        return {"cameras": cameras or []}

    def event(self, name: str, active: bool, actor: str) -> dict[str, Any]:
        if name == "ghost":
            raise NotFoundError("no alarm fires on event 'ghost'")
        self.calls.append(("event", name, active))
        self.actors.append(actor)
        return {"event": name}


@pytest.fixture
def served() -> Iterator[tuple[FakeEngine, ControlServer]]:
    engine = FakeEngine()
    server = ControlServer(engine, "127.0.0.1", 0)
    server.start()
    yield engine, server
    server.stop()


def client_of(server: ControlServer, token: str | None = None) -> ControlClient:
    host, port = server.address
    return ControlClient(host, port, token=token)


def test_commands_reach_the_engine_typed(served: tuple[FakeEngine, ControlServer]) -> None:
    engine, server = served
    client = client_of(server)
    client.control("gate", ["move", "left", "speed=0x10"], 5.0)
    client.control("2", ["aux", "wiper", "on"])
    client.hold("gate", 600)
    client.hold("gate")
    client.release("gate")
    client.reload()
    assert engine.calls == [
        ("manual", "gate", Move(pan=Pan.LEFT, pan_speed=0x10, tilt_speed=0x10), 5.0),
        ("manual", "2", AuxOn(2), None),
        ("hold", "gate", 600.0),
        ("hold", "gate", None),
        ("release", "gate"),
        ("reload",),
    ]
    assert client.status() == {"cameras": [], "buses": []}


@pytest.mark.parametrize(
    ("body", "code", "message"),
    [
        ({"command": "stop"}, 400, "camera is required"),
        ({"camera": "gate", "command": "fly left"}, 400, "unknown command 'fly'"),
        ({"camera": "gate", "command": 7}, 400, "command must be text"),
        ({"camera": "gate", "command": "stop", "for": "soon"}, 400, "for 'soon' is not a duration"),
        ({"camera": "gate", "command": "stop", "for": -1}, 400, "for -1 must not be negative"),
        ({"camera": "gate", "command": "stop", "for": 10}, 400, "for 10 has no unit; write 10s"),
        ({"camera": "ghost", "command": "stop"}, 404, "did you mean 'gate'"),
        ({"camera": "busy", "command": "stop"}, 409, "under safety control"),
    ],
)
def test_bad_requests_get_a_code_and_a_one_line_reason(
    served: tuple[FakeEngine, ControlServer], body: dict[str, Any], code: int, message: str
) -> None:
    _, server = served
    host, port = server.address
    conn = http.client.HTTPConnection(host, port, timeout=5)
    conn.request("POST", "/control", json.dumps(body), {"Content-Type": "application/json"})
    resp = conn.getresponse()
    reply = json.loads(resp.read())
    conn.close()
    assert resp.status == code
    assert message in reply["error"]


@pytest.mark.parametrize(
    ("method", "path", "body", "answer"),
    [
        ("GET", "/nowhere", None, (404, None)),  # unknown endpoint
        ("GET", "/control", None, (405, "POST")),  # known endpoint, wrong method
        ("POST", "/status", "{}", (405, "GET")),  # status is read-only
        ("POST", "/hold", "not json", (400, None)),  # body must be JSON
        ("POST", "/hold", "[1, 2]", (400, None)),  # body must be an object
    ],
)
def test_unknown_paths_and_bad_bodies(
    served: tuple[FakeEngine, ControlServer],
    method: str,
    path: str,
    body: str | None,
    answer: tuple[int, str | None],
) -> None:
    _, server = served
    host, port = server.address
    conn = http.client.HTTPConnection(host, port, timeout=5)
    conn.request(method, path, body)
    resp = conn.getresponse()
    assert (resp.status, resp.getheader("Allow")) == answer  # (code, Allow)
    assert "error" in json.loads(resp.read())
    conn.close()


def test_the_actor_is_audited_with_the_peer(served: tuple[FakeEngine, ControlServer]) -> None:
    engine, server = served
    host, port = server.address
    ControlClient(host, port, actor="ops@desk").control("gate", ["stop"])
    ControlClient(host, port).control("gate", ["stop"])
    assert engine.actors == ["ops@desk via 127.0.0.1", "api client 127.0.0.1"]


def test_binding_beyond_loopback_needs_a_token() -> None:
    with pytest.raises(ControlError, match="give a token"):
        ControlServer(FakeEngine(), "0.0.0.0", 0)


def test_with_a_token_requests_without_it_get_401() -> None:
    engine = FakeEngine()
    server = ControlServer(engine, "0.0.0.0", 0, token="s3cret")
    server.start()
    try:
        _, port = server.address
        with pytest.raises(ControlError, match="refused: missing or wrong API token"):
            ControlClient("127.0.0.1", port).hold("gate")
        with pytest.raises(ControlError, match="refused: missing or wrong API token"):
            ControlClient("127.0.0.1", port, token="guess").status()
        assert engine.calls == [], "nothing reached the engine"
        ControlClient("127.0.0.1", port, token="s3cret").hold("gate")
        assert engine.calls == [("hold", "gate", None)]
    finally:
        server.stop()


def test_no_engine_is_one_clear_line() -> None:
    server = ControlServer(FakeEngine(), "127.0.0.1", 0)
    server.start()
    _, port = server.address
    server.stop()  # the port is now free and nothing listens
    with pytest.raises(ControlError, match=r"no engine answers at http://127\.0\.0\.1:\d+"):
        ControlClient("127.0.0.1", port, timeout=2).status()


@pytest.mark.parametrize(
    ("text", "seconds"),
    [
        ("10s", 10.0),
        ("1m30s", 90.0),
        ("2m", 120.0),
        ("1h", 3600.0),
        ("500ms", 0.5),
        ("2.5s", 2.5),
        ("1d", 86400.0),
        ("1h30m", 5400.0),
    ],
)
def test_durations(text: object, seconds: float) -> None:
    assert parse_seconds(text) == seconds


@pytest.mark.parametrize("text", ["", "0s", "-5", "ten", "1x", True, "8d", 10**7, "7", 3, 2.5])
def test_bad_durations(text: object) -> None:
    with pytest.raises(ControlError):
        parse_seconds(text)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("127.0.0.1:8000", ("127.0.0.1", 8000)),
        (":9000", ("127.0.0.1", 9000)),
        ("9000", ("127.0.0.1", 9000)),
        ("[::1]:7457", ("::1", 7457)),
        ("0.0.0.0:0", ("0.0.0.0", 0)),
    ],
)
def test_host_port(text: str, expected: tuple[str, int]) -> None:
    assert parse_hostport(text) == expected


@pytest.mark.parametrize("text", ["host:", "host:http", "host:70000"])
def test_bad_host_port(text: str) -> None:
    with pytest.raises(ControlError):
        parse_hostport(text)


# --- under abuse: lengths, slow clients, floods, forged actors, the HTTP layer's errors ---

BOUND_S = 5.0  # how long a test waits for an answer; the servers below wait far longer


@contextmanager
def serving(engine: FakeEngine | None = None, **options: Any) -> Iterator[ControlServer]:
    server = ControlServer(engine or FakeEngine(), "127.0.0.1", 0, **options)
    server.start()
    try:
        yield server
    finally:
        server.stop()


def connect(server: ControlServer) -> socket.socket:
    return socket.create_connection(server.address, timeout=BOUND_S)


def read_to_close(sock: socket.socket, already: bytes = b"") -> tuple[int, Message, bytes]:
    """The one answer on a connection the server closes after it: status, headers, body."""
    data = already
    while chunk := sock.recv(65536):
        data += chunk
    sock.close()
    head, _, body = data.partition(b"\r\n\r\n")
    status_line, _, header_text = head.decode("latin-1").partition("\r\n")
    return int(status_line.split()[1]), Parser().parsestr(header_text), body


def refused(sock: socket.socket, already: bytes = b"") -> tuple[int, Message, str]:
    """An error answer: its status, headers and the JSON error text."""
    code, headers, body = read_to_close(sock, already)
    assert headers["Content-Type"] == "application/json"
    assert int(headers["Content-Length"]) == len(body)
    error = json.loads(body)["error"]
    assert isinstance(error, str) and error
    return code, headers, error


@pytest.mark.parametrize(
    ("headers", "code", "message"),
    [
        # -1 once made the server read the socket to its end: 64 MiB sent, 190 MiB more RSS
        ("Content-Length: -1", 400, "Content-Length must be a number of bytes, got '-1'"),
        ("Content-Length: ten", 400, "must be a number of bytes"),
        ("Content-Length: 1_0", 400, "must be a number of bytes"),  # int() takes it
        ("Content-Length: +5", 400, "must be a number of bytes"),  # and this
        ("Content-Length: 99999999999999999999", 400, "must be a number of bytes"),
        ("Content-Length: 5\r\nContent-Length: 6", 400, "conflicting Content-Length"),
        ("", 411, "a Content-Length is required"),  # /hold needs a body
        ("Transfer-Encoding: chunked", 411, "no Transfer-Encoding"),
        (f"Content-Length: {MAX_BODY + 1}", 413, f"above {MAX_BODY}"),
        ("Content-Length: 10485760", 413, "request body of 10485760 bytes"),
    ],
)
def test_a_bad_length_is_refused_before_a_byte_of_the_body(
    headers: str, code: int, message: str
) -> None:
    engine = FakeEngine()
    with serving(engine, request_timeout=60) as server:
        sock = connect(server)
        head = "POST /hold HTTP/1.1\r\nHost: bbv\r\n" + (headers + "\r\n" if headers else "")
        sock.sendall(head.encode() + b"\r\n")  # and no body: the answer may not wait for one
        got, reply_headers, error = refused(sock)
    assert (got, message in error) == (code, True), error
    assert reply_headers["Connection"] == "close"
    assert engine.calls == []


def test_reload_needs_no_body_and_a_short_body_is_refused() -> None:
    engine = FakeEngine()
    with serving(engine, request_timeout=60) as server:
        sock = connect(server)
        sock.sendall(b"POST /reload HTTP/1.1\r\nHost: bbv\r\nConnection: close\r\n\r\n")
        assert read_to_close(sock)[0] == 200
        sock = connect(server)
        sock.sendall(b'POST /hold HTTP/1.1\r\nHost: bbv\r\nContent-Length: 40\r\n\r\n{"ca')
        sock.shutdown(socket.SHUT_WR)
        assert refused(sock)[::2] == (400, "the body ended after 4 of 40 bytes")
    assert engine.calls == [("reload",)]


def test_a_request_must_arrive_whole_within_the_timeout() -> None:
    # A byte every 50 ms never trips a per-read timeout of 0.5 s; the request's deadline
    # cuts it off after about ten bytes. The pauses are reads that would end at once on
    # the server's answer.
    head = b"GET /status HTTP/1.1\r\nHost: bbv\r\nX-Pad: " + b"a" * 200 + b"\r\n\r\n"
    with serving(request_timeout=0.5) as server:
        sock = connect(server)
        sock.settimeout(0.05)
        answer, sent = b"", 0
        while sent < len(head) and not answer:
            sock.sendall(head[sent : sent + 1])
            sent += 1
            with suppress(TimeoutError):
                answer = sock.recv(65536)
        sock.settimeout(BOUND_S)
        code, _, error = refused(sock, answer)
    assert (code, error) == (408, "the request did not arrive within 0.5 s")
    assert sent < len(head), "the head was never finished"


def test_connections_beyond_the_limit_get_503_at_once_and_slots_come_back() -> None:
    with serving(max_connections=2, request_timeout=60) as server:
        first, second = connect(server), connect(server)
        for sock in (first, second):
            sock.sendall(b"GET /status HTTP/1.1\r\n")  # headers never finished
        third = connect(server)
        third.sendall(b"GET /status HTTP/1.1\r\nHost: bbv\r\n\r\n")
        code, headers, error = refused(third)  # within BOUND_S, not the 60 s timeout
        assert (code, headers["Retry-After"]) == (503, "1")
        assert error == "the control API serves 2 connections at once; retry"
        first.shutdown(socket.SHUT_WR)  # the head ends; it is answered, then closed
        assert read_to_close(first)[0] == 200
        fourth = connect(server)  # first's slot was free before its socket closed
        fourth.sendall(b"GET /status HTTP/1.1\r\nHost: bbv\r\nConnection: close\r\n\r\n")
        assert read_to_close(fourth)[0] == 200
        second.close()


def test_silent_and_unfinished_connections_are_closed_at_the_timeout() -> None:
    with serving(max_connections=2, request_timeout=0.3) as server:
        silent, unfinished = connect(server), connect(server)
        unfinished.sendall(b"POST /hold HTTP/1.1\r\nHost: bbv\r\nContent-Length: 30\r\n\r\n{")
        assert silent.recv(1) == b"", "closed without an answer: it asked nothing"
        assert refused(unfinished)[0] == 408
        sock = connect(server)
        sock.sendall(b"GET /status HTTP/1.1\r\nHost: bbv\r\nConnection: close\r\n\r\n")
        assert read_to_close(sock)[0] == 200


def test_the_token_is_checked_before_the_route_and_the_body() -> None:
    engine = FakeEngine()
    with serving(engine, token="s3cret", request_timeout=60) as server:
        sock = connect(server)
        sock.sendall(
            b"POST /control HTTP/1.1\r\nHost: bbv\r\nAuthorization: Bearer guess\r\n"
            b"Content-Length: 1000\r\n\r\n"  # and no body
        )
        code, headers, _ = refused(sock)
        assert (code, headers["WWW-Authenticate"]) == (401, 'Bearer realm="bbv"')
        sock = connect(server)
        sock.sendall(b"PUT /nowhere HTTP/1.1\r\nHost: bbv\r\n\r\n")
        assert refused(sock)[0] == 401, "no token: not even which paths exist"
        sock = connect(server)
        sock.sendall(
            b"POST /hold HTTP/1.1\r\nHost: bbv\r\nContent-Length: 20\r\n"
            b"Expect: 100-continue\r\n\r\n"
        )
        assert refused(sock)[0] == 401, "refused without a 100 Continue first"
        body = b'{"camera": "gate"}  '
        sock = connect(server)
        sock.sendall(
            b"POST /hold HTTP/1.1\r\nHost: bbv\r\nAuthorization: Bearer s3cret\r\n"
            b"Content-Length: 20\r\nExpect: 100-continue\r\nConnection: close\r\n\r\n"
        )
        assert sock.recv(65536) == b"HTTP/1.1 100 Continue\r\n\r\n"
        sock.sendall(body)
        assert read_to_close(sock)[0] == 200
    assert engine.calls == [("hold", "gate", None)]


def test_200_concurrent_status_requests_are_all_answered() -> None:
    count = 200
    with serving() as server:
        host, port = server.address
        start = threading.Barrier(count)

        def ask(_: int) -> int:
            conn = http.client.HTTPConnection(host, port, timeout=BOUND_S)
            start.wait(BOUND_S)
            try:
                conn.request("GET", "/status")
                return conn.getresponse().status
            finally:
                conn.close()

        with ThreadPoolExecutor(max_workers=count) as pool:
            statuses = list(pool.map(ask, range(count)))
    assert statuses == [200] * count


@pytest.mark.parametrize(
    "actor",
    [
        "ops@desk\n2026-06-15 10:00:00 BST  gate  release  by root",  # a forged audit line
        "ops\r@desk",
        "\x1b[2J\x1b[31mops",  # would clear and colour the terminal of `bbv log`
        "ops\x07",
        "ops\u202e@desk",  # right-to-left override: the line reads otherwise
        "x" * (MAX_ACTOR + 1),
        7,
        ["ops"],
    ],
)
def test_an_actor_that_could_forge_or_drive_a_terminal_is_refused(actor: object) -> None:
    engine = FakeEngine()
    with serving(engine) as server:
        host, port = server.address
        conn = http.client.HTTPConnection(host, port, timeout=BOUND_S)
        body = {"camera": "gate", "command": "stop", "actor": actor}
        conn.request("POST", "/control", json.dumps(body))
        resp = conn.getresponse()
        reply = json.loads(resp.read())
        conn.close()
    assert resp.status == 400
    assert reply["error"].startswith(f"actor must be printable text of at most {MAX_ACTOR}")
    assert engine.calls == []


def test_the_client_cuts_its_own_actor_to_what_the_server_takes() -> None:
    engine = FakeEngine()
    long_name = "ops@" + "yard-pc." * 12 + "example.org"
    with serving(engine) as server:
        host, port = server.address
        ControlClient(host, port, actor=long_name).control("gate", ["stop"])
        ControlClient(host, port, actor="  ").control("gate", ["stop"])
        ControlClient(host, port, actor="José@quay").control("gate", ["stop"])
    assert engine.actors == [
        f"{long_name[:MAX_ACTOR]} via 127.0.0.1",
        "api client 127.0.0.1",
        "José@quay via 127.0.0.1",
    ]


@pytest.mark.parametrize(
    ("request_bytes", "code", "allow", "message"),
    [
        (b"PUT /status HTTP/1.1\r\n\r\n", 405, "GET", "no PUT /status"),
        (b"DELETE /control HTTP/1.1\r\n\r\n", 405, "POST", "no DELETE /control"),
        (b"BREW /hold HTTP/1.1\r\n\r\n", 405, "POST", "no BREW /hold"),  # once an HTML 501
        (b"PATCH /nowhere HTTP/1.1\r\n\r\n", 404, None, "no PATCH /nowhere"),
        (b"GET /" + b"a" * 9000 + b" HTTP/1.1\r\n\r\n", 414, None, "request line above 8192"),
        (  # once an HTML 431
            b"GET /status HTTP/1.1\r\n" + b"".join(b"X-%d: 1\r\n" % i for i in range(101)),
            431,
            None,
            "Too many headers",
        ),
        (
            b"GET /status HTTP/1.1\r\nX-Big: " + b"a" * 70000 + b"\r\n\r\n",
            431,
            None,
            f"request line and headers above {MAX_HEAD} bytes",
        ),
        (b"GARBAGE\r\n\r\n", 400, None, "Bad request"),
        (b"GET /status HTTP/2.0\r\n\r\n", 505, None, "Invalid HTTP version"),
        (b"GET /status HTTP/1.1\r\nContent-Length: 3\r\n\r\n{}", 200, None, ""),
    ],
)
def test_every_answer_is_json_even_from_the_http_layer(
    request_bytes: bytes, code: int, allow: str | None, message: str
) -> None:
    with serving(request_timeout=60) as server:
        sock = connect(server)
        sock.sendall(request_bytes)
        got, headers, body = read_to_close(sock)
    assert (got, headers["Content-Type"], headers["Allow"]) == (code, "application/json", allow)
    reply = json.loads(body)
    assert message in reply.get("error", "")


def test_head_gets_its_headers_and_no_body() -> None:
    with serving() as server:
        sock = connect(server)
        sock.sendall(b"HEAD /status HTTP/1.1\r\nHost: bbv\r\nConnection: close\r\n\r\n")
        code, headers, body = read_to_close(sock)
    assert (code, headers["Allow"], body) == (405, "GET", b"")


class _Seen(logging.Handler):
    """Keeps every record; sets ``event`` on the first whose message has ``text``."""

    def __init__(self, text: str) -> None:
        super().__init__(logging.DEBUG)
        self.text, self.event, self.records = text, threading.Event(), list[logging.LogRecord]()

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)
        if self.text in record.getMessage():
            self.event.set()


class _SlowStatus(FakeEngine):
    def __init__(self) -> None:
        super().__init__()
        self.entered, self.proceed = threading.Event(), threading.Event()

    def status(self) -> dict[str, Any]:
        self.entered.set()
        self.proceed.wait(BOUND_S)
        return super().status()


def test_a_client_that_goes_away_is_one_debug_line() -> None:
    engine = _SlowStatus()
    seen = _Seen("went away")
    logger = logging.getLogger("scheduler.engine.control")
    level = logger.level
    logger.addHandler(seen)
    logger.setLevel(logging.DEBUG)
    try:
        with serving(engine) as server:
            sock = connect(server)
            sock.sendall(b"GET /status HTTP/1.1\r\nHost: bbv\r\n\r\n")
            assert engine.entered.wait(BOUND_S)
            # Closing with SO_LINGER 0 resets the connection: the answer meets a dead socket.
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            sock.close()
            engine.proceed.set()
            assert seen.event.wait(BOUND_S)
    finally:
        logger.removeHandler(seen)
        logger.setLevel(level)
    gone = [r for r in seen.records if "went away" in r.getMessage()]
    assert [(r.levelno, r.exc_info) for r in gone] == [(logging.DEBUG, None)]
    assert [r for r in seen.records if r.levelno >= logging.WARNING] == []


class _CountingStatus(FakeEngine):
    def __init__(self) -> None:
        super().__init__()
        self.builds = 0

    def status(self) -> dict[str, Any]:
        self.builds += 1
        return {"build": self.builds}


def test_status_answers_share_a_build_until_it_ages_or_a_command_comes(
    clock: FakeClock,
) -> None:
    engine = _CountingStatus()
    with serving(engine, clock=clock) as server:
        client = client_of(server)
        assert [client.status(), client.status()] == [{"build": 1}, {"build": 1}]
        clock.advance(STATUS_MAX_AGE_S / 2)
        assert client.status() == {"build": 1}
        clock.advance(STATUS_MAX_AGE_S)
        assert client.status() == {"build": 2}, "aged out"
        client.hold("gate")
        assert client.status() == {"build": 3}, "a client sees its own command's effect"
        with pytest.raises(ControlError, match="did you mean"):
            client.control("ghost", ["stop"])
        assert client.status() == {"build": 4}, "refused commands count too"


def test_pause_and_resume_reach_the_target_with_their_cameras_and_duration(
    served: tuple[FakeEngine, ControlServer],
) -> None:
    target, server = served
    host, port = server.address
    client = ControlClient(host, port)
    assert client.pause(["gate", "7"], 1800.0) == {"cameras": ["gate", "7"]}
    assert client.pause() == {"cameras": []}
    assert client.resume(["gate"]) == {"cameras": ["gate"]}
    with pytest.raises(ControlError, match="cameras must be a list"):
        client.request("POST", "/pause", {"cameras": "gate"})
    assert target.calls == [
        ("pause", ["gate", "7"], 1800.0),
        ("pause", None, None),
        ("unpause", ["gate"]),
    ]


def test_events_reach_the_target_with_their_name_and_state(
    served: tuple[FakeEngine, ControlServer],
) -> None:
    target, server = served
    host, port = server.address
    client = ControlClient(host, port, actor="ops@yard")
    assert client.event("gate-pir") == {"event": "gate-pir"}
    assert client.event("gate-pir", active=False) == {"event": "gate-pir"}
    assert client.event("door contact") == {"event": "door contact"}, "quoted in the path"
    conn = http.client.HTTPConnection(host, port, timeout=5)
    conn.request("POST", "/events/door")  # no body: the state is on
    resp = conn.getresponse()
    assert (resp.status, json.loads(resp.read())) == (200, {"event": "door"})
    conn.close()
    assert target.calls == [
        ("event", "gate-pir", True),
        ("event", "gate-pir", False),
        ("event", "door contact", True),
        ("event", "door", True),
    ]
    assert target.actors[0] == "ops@yard via 127.0.0.1"


@pytest.mark.parametrize(
    ("asked", "code", "message"),
    [
        (("POST", "/events/ghost", {}), 404, "no alarm fires on event 'ghost'"),
        (("POST", "/events/door", {"state": "maybe"}), 400, 'state must be "on" or "off"'),
        (("POST", "/events/", {}), 404, "no POST /events; see docs/api.md"),
        (("POST", "/events/a/b", {}), 404, "no POST /events/a/b; see docs/api.md"),
        (("GET", "/events/door", None), 405, "no GET /events/door"),
    ],
)
def test_bad_events_get_a_code_and_a_reason(
    served: tuple[FakeEngine, ControlServer],
    asked: tuple[str, str, dict[str, Any] | None],
    code: int,
    message: str,
) -> None:
    _, server = served
    host, port = server.address
    method, path, body = asked
    conn = http.client.HTTPConnection(host, port, timeout=5)
    conn.request(method, path, None if body is None else json.dumps(body))
    resp = conn.getresponse()
    reply = json.loads(resp.read())
    conn.close()
    assert resp.status == code
    assert message in reply["error"]


def test_an_event_needs_the_token_as_the_rest_of_the_api() -> None:
    target = FakeEngine()
    server = ControlServer(target, "127.0.0.1", 0, token="s3cret")
    server.start()
    try:
        host, port = server.address
        with pytest.raises(ControlError, match="missing or wrong API token"):
            ControlClient(host, port).event("door")
        assert ControlClient(host, port, token="s3cret").event("door") == {"event": "door"}
        assert target.calls == [("event", "door", True)]
    finally:
        server.stop()


# --- the server's own process ---------------------------------------------------------------

_ENGINE_THAT_DIES = """
import sys
sys.path.insert(0, sys.argv[1])
from api.fakes import FullEngine
from scheduler.engine.control import ControlServer

server = ControlServer(FullEngine(), "127.0.0.1", 0)
server.start()
print(server.address[1], server.pid, flush=True)
sys.stdin.read()  # until killed
"""


def _wait_gone(pid: int, within: float) -> bool:
    """Whether process ``pid`` (not ours to reap) ends within ``within`` seconds."""
    try:
        fd = os.pidfd_open(pid)
    except ProcessLookupError:
        return True
    try:
        return bool(select.select([fd], [], [], within)[0])
    finally:
        os.close(fd)


def test_the_server_runs_in_its_own_process_and_ends_with_the_engine() -> None:
    tests = str(Path(__file__).resolve().parents[1])
    engine = subprocess.Popen(
        [sys.executable, "-c", _ENGINE_THAT_DIES, tests],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert engine.stdout is not None
        port, pid = (int(word) for word in engine.stdout.readline().split())
        assert pid not in (engine.pid, os.getpid())
        assert ControlClient("127.0.0.1", port).status()["n"] == 0
        engine.kill()  # no stop: the server's process must see the engine go
        engine.wait(BOUND_S)
        assert _wait_gone(pid, BOUND_S), "the server's process outlived its engine"
    finally:
        engine.kill()
        engine.wait(BOUND_S)


def test_stop_ends_the_servers_process() -> None:
    server = ControlServer(FakeEngine(), "127.0.0.1", 0)
    server.start()
    pid = server.pid
    assert pid is not None
    server.stop()
    assert server.pid is None
    assert _wait_gone(pid, 0.0), "stop returned before the server's process ended"
