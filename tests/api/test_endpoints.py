"""The endpoints beyond the first API, over real HTTP on loopback: events, the login
cookie, the live stream, the console's files, the optional timeline and log, the docs
page; and that the server never makes the command line import it."""

from __future__ import annotations

import http.client
import json
import re
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, date, datetime
from pathlib import Path
from typing import Any

import pytest

from scheduler.api import settings as api_settings
from scheduler.engine.control import STOP_WITHIN_S, ControlClient, ControlServer
from scheduler.engine.testing import SITE, Rig
from scheduler.errors import ControlError

from .fakes import FullEngine

BOUND_S = 5.0
TOKEN = "s3cret"


@contextmanager
def serving(engine: Any, **options: Any) -> Iterator[ControlServer]:
    server = ControlServer(engine, "127.0.0.1", 0, **options)
    server.start()
    try:
        yield server
    finally:
        server.stop()


def ask(
    server: ControlServer,
    method: str,
    path: str,
    body: Any = None,
    headers: dict[str, str] | None = None,
) -> tuple[int, http.client.HTTPResponse, bytes]:
    conn = http.client.HTTPConnection(*server.address, timeout=BOUND_S)
    data = None if body is None else json.dumps(body)
    conn.request(method, path, data, headers or {})
    resp = conn.getresponse()
    raw = resp.read()
    conn.close()
    return resp.status, resp, raw


# --- events ---------------------------------------------------------------------------------


def test_an_event_reaches_the_target_on_or_off() -> None:
    engine = FullEngine()
    with serving(engine) as server:
        client = ControlClient(*server.address, actor="ops@desk")
        assert client.event("gate-open")["message"] == "gate-open on"
        client.event("gate-open", active=False)
        code, _, raw = ask(server, "POST", "/events/gate-open")  # no body: "on"
        assert code == 200, raw
        code, _, raw = ask(server, "POST", "/events/gate-open", {"state": "maybe"})
        assert (code, "state" in json.loads(raw)["error"]) == (400, True)
        with pytest.raises(ControlError, match="no alarm listens for event 'smoke'"):
            client.event("smoke")
        code, _, raw = ask(server, "POST", "/events/a%0Ab", {})  # a newline in the name
        assert (code, "printable" in json.loads(raw)["error"]) == (400, True)
    assert engine.calls == [
        ("event", "gate-open", True, "ops@desk via 127.0.0.1"),
        ("event", "gate-open", False, "ops@desk via 127.0.0.1"),
        ("event", "gate-open", True, "api client 127.0.0.1"),
    ]


def test_the_engine_answers_an_event_no_alarm_listens_for_with_404() -> None:
    rig = Rig({"site.yaml": SITE}, datetime(2026, 3, 2, 10, tzinfo=UTC))
    with serving(rig.engine) as server:
        code, _, raw = ask(server, "POST", "/events/smoke", {"state": "on"})
    assert (code, json.loads(raw)) == (
        404,
        {"error": "no alarm fires on event 'smoke': the site has no enabled alarms"},
    )


# --- the login cookie -------------------------------------------------------------------------


def test_login_sets_a_cookie_that_stands_for_the_token() -> None:
    engine = FullEngine()
    with serving(engine, token=TOKEN) as server:
        code, _, raw = ask(server, "POST", "/login", {"token": "guess"})
        assert (code, json.loads(raw)) == (401, {"error": "wrong API token"})
        code, resp, raw = ask(server, "POST", "/login", {"token": TOKEN})
        assert (code, json.loads(raw)) == (200, {"ok": True})
        assert resp.getheader("Set-Cookie") == (
            f"bbv_token={TOKEN}; HttpOnly; SameSite=Strict; Path=/"
        )
        cookie = {"Cookie": f"theme=dark; bbv_token={TOKEN}"}
        assert ask(server, "GET", "/status", headers=cookie)[0] == 200
        assert ask(server, "POST", "/hold", {"camera": "gate"}, cookie)[0] == 200
        assert ask(server, "GET", "/status", headers={"Cookie": "bbv_token=guess"})[0] == 401
        assert ask(server, "GET", "/status")[0] == 401
        code, resp, _ = ask(server, "POST", "/logout")
        assert code == 200
        assert resp.getheader("Set-Cookie") == (
            "bbv_token=; Max-Age=0; HttpOnly; SameSite=Strict; Path=/"
        )
    assert [c[0] for c in engine.calls] == ["hold"]


def test_without_a_token_login_takes_any() -> None:
    with serving(FullEngine()) as server:
        code, _, raw = ask(server, "POST", "/login", {"token": "anything"})
        assert (code, json.loads(raw)) == (200, {"ok": True})
        code, _, raw = ask(server, "POST", "/login", {})
        assert (code, json.loads(raw)["error"]) == (
            400,
            "token is required: the API token the engine was started with",
        )


# --- /live ------------------------------------------------------------------------------------


def open_live(server: ControlServer, headers: str = "") -> socket.socket:
    sock = socket.create_connection(server.address, timeout=BOUND_S)
    sock.sendall(f"GET /live HTTP/1.1\r\nHost: bbv\r\n{headers}\r\n".encode())
    return sock


_EVENT = re.compile(rb"event: status\ndata: ([^\n]*)\n\n")


def next_event(sock: socket.socket, seen: bytearray, after: int) -> tuple[dict[str, Any], int]:
    """The first status event past offset ``after`` of what the stream sent."""
    while True:
        found = _EVENT.search(seen, after)
        if found:
            return json.loads(found.group(1)), found.end()
        chunk = sock.recv(65536)
        assert chunk, "the stream ended"
        seen += chunk


def test_live_sends_the_status_at_once_and_when_it_changes() -> None:
    engine = FullEngine()
    with serving(engine, token=TOKEN) as server:
        refused = open_live(server)
        assert refused.recv(65536).startswith(b"HTTP/1.1 401 ")
        sock = open_live(server, f"Cookie: bbv_token={TOKEN}\r\n")
        seen = bytearray()
        first, at = next_event(sock, seen, 0)
        head = bytes(seen[: seen.index(b"\r\n\r\n")]).lower()
        assert b"content-type: text/event-stream" in head
        assert first == ControlClient(*server.address, token=TOKEN).status()
        engine.state = {**engine.state, "n": 1}
        second, _ = next_event(sock, seen, at)
        assert second["n"] == 1
        sock.close()


def test_live_beats_while_nothing_changes(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(api_settings, "LIVE_HEARTBEAT_S", 0.05)
    with serving(FullEngine()) as server:
        sock = open_live(server)
        seen = bytearray()
        while b": heartbeat\n\n" not in seen:
            chunk = sock.recv(65536)
            assert chunk, "the stream ended"
            seen += chunk
        assert len(_EVENT.findall(seen)) == 1, "the status did not change: sent once"
        sock.close()


_LOG = re.compile(rb"id: (\d+)\nevent: log\ndata: ([^\n]*)\n\n")


def read_until(sock: socket.socket, seen: bytearray, pattern: bytes, logs: int = 0) -> None:
    """Until ``pattern`` is in what the stream sent, and ``logs`` whole log events."""
    while pattern not in seen or len(_LOG.findall(seen)) < logs:
        chunk = sock.recv(65536)
        assert chunk, "the stream ended"
        seen += chunk


def test_live_sends_log_entries_as_recorded_and_resumes_after_the_last_seen() -> None:
    engine = FullEngine()
    engine.feed.add({"kind": "audit", "action": "before"})  # 101: older than the page
    with serving(engine) as server:
        sock = open_live(server)
        seen = bytearray()
        read_until(sock, seen, b"event: status")
        assert b"id: 101\n\n" in seen, "where the feed stands, for a reconnect"
        assert b"event: log" not in seen, "a new page is sent what is recorded from now"
        engine.feed.add({"kind": "audit", "action": "goto 3"})
        engine.feed.add({"kind": "relay", "aux": 1})
        read_until(sock, seen, b"id: 103\n", logs=2)
        sent = [(int(n), json.loads(d)) for n, d in _LOG.findall(seen)]
        assert [(n, e["seq"], e["kind"]) for n, e in sent] == [
            (102, 102, "audit"),
            (103, 103, "relay"),
        ]
        assert sent[0][1]["action"] == "goto 3"
        sock.close()
        # The browser reconnects with the last id it saw: nothing lost, nothing twice.
        engine.feed.add({"kind": "audit", "action": "hold"})
        again = open_live(server, "Last-Event-ID: 102\r\n")
        seen = bytearray()
        read_until(again, seen, b"event: status", logs=2)
        assert [int(n) for n, _ in _LOG.findall(seen)] == [103, 104]
        assert b"event: missed" not in seen
        again.close()


def test_live_says_when_a_page_missed_entries_no_longer_kept() -> None:
    engine = FullEngine()  # keeps 5
    for n in range(8):
        engine.feed.add({"kind": "audit", "n": n})  # 101..108; 101-103 are gone
    with serving(engine) as server:
        for how in ("Last-Event-ID: 101\r\n", ""):
            sock = socket.create_connection(server.address, timeout=BOUND_S)
            path = "/live" if how else "/live?after=101"
            sock.sendall(f"GET {path} HTTP/1.1\r\nHost: bbv\r\n{how}\r\n".encode())
            seen = bytearray()
            read_until(sock, seen, b"event: status", logs=5)
            assert b'event: missed\ndata: {"after": 101, "first": 104}\n\n' in seen
            assert [int(n) for n, _ in _LOG.findall(seen)] == [104, 105, 106, 107, 108]
            assert seen.index(b"event: missed") < seen.index(b"event: log")
            sock.close()


def test_stop_ends_live_streams_and_idle_connections_within_a_second() -> None:
    server = ControlServer(FullEngine(), "127.0.0.1", 0)
    server.start()
    stream = open_live(server)
    next_event(stream, bytearray(), 0)
    idle = socket.create_connection(server.address, timeout=BOUND_S)
    began = time.monotonic()
    server.stop()
    took = time.monotonic() - began
    assert took < STOP_WITHIN_S, f"stop took {took:.2f} s"
    for sock in (stream, idle):
        while sock.recv(65536):
            pass  # to the end: the server closed it
        sock.close()


# --- the console's files ------------------------------------------------------------------------


def test_the_console_is_served_without_the_token_and_the_root_leads_to_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "index.html").write_text("<h1>console</h1>")
    (tmp_path / "app.js").write_text("// app")
    monkeypatch.setattr(api_settings, "console_dir", lambda: tmp_path)
    with serving(FullEngine(), token=TOKEN) as server:
        code, resp, raw = ask(server, "GET", "/console/")
        assert (code, raw) == (200, b"<h1>console</h1>")
        assert resp.getheader("Content-Type", "").startswith("text/html")
        code, _, raw = ask(server, "GET", "/console/app.js")
        assert (code, raw) == (200, b"// app")
        code, resp, _ = ask(server, "GET", "/")
        assert (code, resp.getheader("Location")) == (307, "/console/")
        code, _, raw = ask(server, "GET", "/console/nothing.js")
        assert (code, "error" in json.loads(raw)) == (404, True)
        assert ask(server, "GET", "/status")[0] == 401, "the API still needs the token"


def test_without_the_console_the_root_is_not_found(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(api_settings, "console_dir", lambda: None)
    with serving(FullEngine()) as server:
        code, _, raw = ask(server, "GET", "/")
    assert (code, json.loads(raw)) == (404, {"error": "no GET /; see docs/api.md"})


# --- optional target methods --------------------------------------------------------------------


def test_timeline_and_log_reach_a_target_that_has_them() -> None:
    engine = FullEngine()
    with serving(engine) as server:
        code, resp, raw = ask(server, "GET", "/timeline.svg?day=2026-06-15")
        assert (code, resp.getheader("Content-Type")) == (200, "image/svg+xml")
        assert raw.startswith(b"<svg")
        assert ask(server, "GET", "/timeline.svg")[0] == 200
        for bad in ("2026-02-30", "15/06/2026", "0"):
            code, _, raw = ask(server, "GET", f"/timeline.svg?day={bad}")
            assert (code, "day" in json.loads(raw)["error"]) == (400, True), bad
        code, _, raw = ask(server, "GET", "/log?limit=2&camera=gate&kind=relay")
        assert (code, json.loads(raw)) == (
            200,
            {"entries": [{"camera": "gate", "kind": "relay", "n": n} for n in (0, 1)]},
        )
        assert ask(server, "GET", "/log")[0] == 200
        for bad in ("limit=0", "limit=x", "kind=job"):
            code, _, raw = ask(server, "GET", f"/log?{bad}")
            assert (code, "error" in json.loads(raw)) == (400, True), bad
    assert engine.calls == [
        ("timeline", date(2026, 6, 15)),
        ("timeline", None),
        ("log", 2, "gate", "relay"),
        ("log", 100, None, None),
    ]


class _Plain:
    """The target protocol alone: no metrics, timeline or log."""

    def __getattr__(self, name: str) -> Any:
        if name in ("metrics", "timeline_svg", "log_entries"):
            raise AttributeError(name)
        return getattr(FullEngine(), name)


def test_a_target_without_them_answers_404() -> None:
    with serving(_Plain()) as server:
        for path, what in [("/timeline.svg", "timeline"), ("/log", "log"), ("/metrics", "metrics")]:
            code, _, raw = ask(server, "GET", path)
            assert (code, json.loads(raw)) == (404, {"error": f"this engine serves no {what}"})


# --- OpenAPI and the docs page -----------------------------------------------------------------


def test_the_document_and_the_docs_page_work_offline() -> None:
    auth = {"Authorization": f"Bearer {TOKEN}"}
    with serving(FullEngine(), token=TOKEN) as server:
        assert ask(server, "GET", "/openapi.json")[0] == 401
        code, _, raw = ask(server, "GET", "/openapi.json", headers=auth)
        document = json.loads(raw)
        assert code == 200
        assert {"/status", "/control", "/events/{name}", "/login", "/live"} <= set(
            document["paths"]
        )
        assert "422" not in json.dumps(document["paths"]), "the API answers 400, never 422"
        code, _, page = ask(server, "GET", "/docs", headers=auth)
        assert code == 200
        scripts = re.findall(rb'src="([^"]+)"', page)
        assert scripts and all(s.startswith(b"/docs/assets/") for s in scripts), scripts
        code, _, raw = ask(server, "GET", scripts[0].decode(), headers=auth)
        assert code == 200 and len(raw) > 100_000  # Swagger UI itself, from the package


# --- the event loop is never the engine's -------------------------------------------------------


class _SlowHold(FullEngine):
    def __init__(self) -> None:
        super().__init__()
        self.entered, self.proceed = threading.Event(), threading.Event()

    def hold(self, camera: str, duration_s: float | None, actor: str) -> dict[str, Any]:
        self.entered.set()
        self.proceed.wait(BOUND_S)
        return super().hold(camera, duration_s, actor)


def test_a_command_waiting_on_the_engine_holds_no_other_request() -> None:
    engine = _SlowHold()
    with serving(engine) as server:
        client = ControlClient(*server.address)
        held = threading.Thread(target=client.hold, args=("gate",))
        held.start()
        assert engine.entered.wait(BOUND_S)
        assert client.status()["cameras"] == [], "answered while the hold waits"
        engine.proceed.set()
        held.join(BOUND_S)
    assert [c[0] for c in engine.calls] == ["hold"]


# --- what the command line imports --------------------------------------------------------------


def test_the_client_side_imports_no_web_framework() -> None:
    probe = (
        "import sys\n"
        "import scheduler.cli.engine, scheduler.engine.control\n"
        "from scheduler.engine.control import ControlClient, ControlServer\n"
        "heavy = ('fastapi', 'uvicorn', 'starlette', 'pydantic', 'scheduler.api', 'anyio')\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in heavy\n"
        "             or m.startswith('scheduler.api')))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", probe], check=False, capture_output=True, text=True
    )
    assert (done.returncode, done.stdout) == (0, "[]\n"), done.stderr
