"""The control API over real HTTP on loopback, against a fake engine."""

from __future__ import annotations

import http.client
import json
from collections.abc import Iterator
from typing import Any

import pytest

from scheduler.engine.control import (
    CameraBusyError,
    ControlClient,
    ControlServer,
    parse_hostport,
    parse_seconds,
)
from scheduler.errors import ControlError, NotFoundError
from scheduler.protocol import AuxOn, Command, Move, Pan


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
        ({"camera": "gate", "command": "stop", "for": "soon"}, 400, "for must be a duration"),
        ({"camera": "gate", "command": "stop", "for": -1}, 400, "for must be a duration"),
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
    ("method", "path", "body", "code"),
    [
        ("GET", "/nowhere", None, 404),  # unknown endpoint
        ("GET", "/control", None, 405),  # known endpoint, wrong method
        ("POST", "/status", "{}", 405),  # status is read-only
        ("POST", "/hold", "not json", 400),  # body must be JSON
        ("POST", "/hold", "[1, 2]", 400),  # body must be an object
    ],
)
def test_unknown_paths_and_bad_bodies(
    served: tuple[FakeEngine, ControlServer],
    method: str,
    path: str,
    body: str | None,
    code: int,
) -> None:
    _, server = served
    host, port = server.address
    conn = http.client.HTTPConnection(host, port, timeout=5)
    conn.request(method, path, body)
    resp = conn.getresponse()
    assert resp.status == code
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
        ("7", 7.0),  # bare number: seconds
        (3, 3.0),
    ],
)
def test_durations(text: object, seconds: float) -> None:
    assert parse_seconds(text) == seconds


@pytest.mark.parametrize("text", ["", "0s", "-5", "ten", "1x", True, "8d", 10**7])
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
