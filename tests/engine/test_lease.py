"""One engine per bus: file lock (SQLite) and advisory lock (PostgreSQL)."""

from __future__ import annotations

import contextlib
import os
import re
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path

import pytest

from scheduler.bus.lease import (
    FileLease,
    LeaseState,
    PgLease,
    advisory_key,
    advisory_scope,
    open_lease,
    wait_for,
)
from scheduler.engine.control import CameraBusyError
from scheduler.engine.testing import SITE, Rig, ScriptedLease
from scheduler.errors import LeaseHeldError
from scheduler.protocol import AuxOff, GotoPreset, Move, Pan, Stop
from scheduler.testing import FakeClock

PG_URL = os.environ.get("BBV_TEST_PG_URL") or ""


def test_a_second_file_lease_is_refused_naming_the_holder(tmp_path: Path) -> None:
    first = FileLease(tmp_path, bus="main", port="sim://main")
    first.acquire()
    second = FileLease(tmp_path, bus="main", port="sim://main")
    with pytest.raises(LeaseHeldError) as err:
        second.acquire()
    assert str(err.value) == (
        f"bus main (sim://main) is driven by another engine "
        f"(pid {os.getpid()} on host {socket.gethostname()})"
    )
    first.release()
    second.acquire()
    assert second.check() is LeaseState.HELD
    second.release()


def test_leases_of_different_ports_do_not_conflict(tmp_path: Path) -> None:
    a = FileLease(tmp_path, bus="main", port="/dev/ttyUSB0")
    b = FileLease(tmp_path, bus="main", port="/dev/ttyUSB1")
    assert a.path != b.path, "a lock file per line, whatever the buses are called"
    a.acquire()
    b.acquire()  # would raise LeaseHeldError if the two shared a lock
    assert (a.check(), b.check()) == (LeaseState.HELD, LeaseState.HELD)
    a.release()
    assert b.check() is LeaseState.HELD, "releasing one leaves the other held"
    # The same port under the same name is refused while b holds it: the locks are real.
    with pytest.raises(LeaseHeldError):
        FileLease(tmp_path, bus="main", port="/dev/ttyUSB1").acquire()
    b.release()


@pytest.fixture
def host_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("BBV_LOCK_DIR", str(tmp_path / "host"))
    return tmp_path / "host"


@pytest.mark.parametrize(
    ("url", "port", "where"),
    [
        pytest.param("sqlite:///{tmp}/db/site.db", "sim://main", "db", id="sim-next-to-the-db"),
        pytest.param("sqlite://", "sim://main", "data", id="sim-in-memory-db-data-dir"),
        pytest.param(None, "sim://main", "data", id="sim-no-database-data-dir"),
        pytest.param("sqlite:///{tmp}/db/site.db", "/dev/ttyUSB0", "host", id="device-host-dir"),
        pytest.param(None, "socket://10.0.0.5:4001", "host", id="device-server-host-dir"),
    ],
)
def test_where_the_lock_file_lives(
    tmp_path: Path, host_dir: Path, url: str | None, port: str, where: str
) -> None:
    """A sim line's lock sits by its database (the wire is in the process); any other
    line's in the host's one directory."""
    lease = open_lease(
        url.format(tmp=tmp_path) if url else None,
        site="s",
        bus="main",
        port=port,
        data_dir=tmp_path / "data",
    )
    assert isinstance(lease, FileLease)
    assert lease.path.parent == tmp_path / where


def test_postgres_urls_get_an_advisory_lease(tmp_path: Path) -> None:
    lease = open_lease(
        "postgresql+psycopg://u@h/db", site="s", bus="b", port="sim://b", data_dir=tmp_path
    )
    assert isinstance(lease, PgLease)
    assert lease.key == advisory_key(advisory_scope("sim://b", site="s"))


def test_advisory_keys_are_stable_signed_64_bit_and_distinct() -> None:
    scopes = ["tcp://10.0.0.5:4001", "tcp://10.0.0.5:4002", "/dev/ttyUSB0", "site s sim://a"]
    keys = {advisory_key(scope) for scope in scopes}
    assert len(keys) == 4
    assert all(-(2**63) <= k < 2**63 for k in keys)
    assert advisory_key("/dev/ttyUSB0") == advisory_key("/dev/ttyUSB0")


class FlakyLease:
    """Held by someone else for the first ``busy`` attempts."""

    bus, port = "main", "sim://main"

    def __init__(self, busy: int) -> None:
        self.busy, self.attempts = busy, 0

    def acquire(self) -> None:
        self.attempts += 1
        if self.attempts <= self.busy:
            raise LeaseHeldError("bus main (sim://main) is driven by another engine")

    def check(self) -> LeaseState:
        return LeaseState.HELD

    def release(self) -> None:
        pass


def test_standby_waits_until_the_lease_frees() -> None:
    clock = FakeClock(autojump=True)
    lease = FlakyLease(busy=3)
    t0 = clock.monotonic()
    assert wait_for(lease, threading.Event(), clock, poll_s=1.0) is True
    assert lease.attempts == 4
    assert clock.monotonic() - t0 == pytest.approx(3.0)


def test_standby_gives_up_when_told_to_stop() -> None:
    stop = threading.Event()
    stop.set()
    assert wait_for(FlakyLease(busy=10**6), stop, FakeClock(autojump=True)) is False


@pytest.mark.slow
def test_a_dead_holder_frees_the_file_lease(tmp_path: Path) -> None:
    code = (
        "import sys, time, pathlib\n"
        "from scheduler.bus.lease import FileLease\n"
        "FileLease(pathlib.Path(sys.argv[1]), bus='main', port='sim://main').acquire()\n"
        "print('held', flush=True)\n"
        "time.sleep(30)\n"
    )
    child = subprocess.Popen(
        [sys.executable, "-c", code, str(tmp_path)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert child.stdout is not None and child.stdout.readline().strip() == "held"
        lease = FileLease(tmp_path, bus="main", port="sim://main")
        with pytest.raises(LeaseHeldError, match=f"pid {child.pid}"):
            lease.acquire()
        child.kill()
        child.wait(timeout=5)
        lease.acquire()
        lease.release()
    finally:
        child.kill()
        child.wait(timeout=5)


# --- PostgreSQL ---------------------------------------------------------------------------


@pytest.fixture
def pg_url() -> Iterator[str]:
    if not PG_URL:
        pytest.skip("BBV_TEST_PG_URL is not set: PostgreSQL lease tests skipped")
    import psycopg

    from scheduler.bus.lease import libpq_conninfo

    try:
        psycopg.connect(libpq_conninfo(PG_URL), connect_timeout=2).close()
    except psycopg.Error as err:
        pytest.skip(f"no PostgreSQL server answers at BBV_TEST_PG_URL: {err}")
    yield PG_URL


def _site(request: pytest.FixtureRequest) -> str:
    # A site name per test, and the line named after it (the line is the key), so
    # parallel runs and reruns never share a key.
    return f"test-{request.node.name}-{os.getpid()}"


def _port(site: str) -> str:
    return f"socket://{re.sub(r'[^a-z0-9]+', '-', site.lower()).strip('-')}.test:4001"


@pytest.mark.pg
def test_a_second_advisory_lease_is_refused_naming_the_holder(
    pg_url: str, request: pytest.FixtureRequest
) -> None:
    site = _site(request)
    first = PgLease(pg_url, site=site, bus="main", port=_port(site))
    second = PgLease(pg_url, site=site, bus="main", port=_port(site))
    first.acquire()
    try:
        with pytest.raises(LeaseHeldError) as err:
            second.acquire()
        assert str(err.value) == (
            f"bus main ({_port(site)}) is driven by another engine "
            f"(pid {os.getpid()} on host {socket.gethostname()})"
        )
        assert first.check() is LeaseState.HELD
    finally:
        first.release()
    second.acquire()
    second.release()


@pytest.mark.pg
def test_a_standby_takes_over_when_the_holders_session_ends(
    pg_url: str, request: pytest.FixtureRequest
) -> None:
    import psycopg

    from scheduler.bus.lease import libpq_conninfo

    site = _site(request)
    active = PgLease(pg_url, site=site, bus="main", port=_port(site))
    standby = PgLease(pg_url, site=site, bus="main", port=_port(site))
    active.acquire()
    try:
        with pytest.raises(LeaseHeldError):
            standby.acquire()
        backend = active._conn.info.backend_pid
        with psycopg.connect(libpq_conninfo(pg_url), autocommit=True) as admin:
            admin.execute("SELECT pg_terminate_backend(%s)", (backend,))
        assert wait_for(standby, threading.Event(), FakeClock(autojump=True), poll_s=0.1)
        assert active.check() is LeaseState.LOST, "the old holder learns it lost the bus"
    finally:
        standby.release()
        active.release()


@pytest.mark.pg
def test_a_holder_whose_session_dropped_takes_its_lease_back(
    pg_url: str, request: pytest.FixtureRequest
) -> None:
    import psycopg

    from scheduler.bus.lease import libpq_conninfo

    site = _site(request)
    lease = PgLease(pg_url, site=site, bus="main", port=_port(site))
    lease.acquire()
    try:
        with psycopg.connect(libpq_conninfo(pg_url), autocommit=True) as admin:
            admin.execute("SELECT pg_terminate_backend(%s)", (lease._conn.info.backend_pid,))
        assert lease.check() is LeaseState.HELD
    finally:
        lease.release()


class Link:
    """A TCP relay to the database server that a test can cut, as a network link lost.

    Cutting closes every relayed socket (the server sees its sessions end, as on a
    reset link) and refuses new connections; ``restore`` listens again on the same port.
    """

    def __init__(self, url: str) -> None:
        from sqlalchemy.engine import make_url

        parsed = make_url(url)
        self._to = (parsed.host or "127.0.0.1", parsed.port or 5432)
        self._server = socket.create_server(("127.0.0.1", 0))
        self._port = self._server.getsockname()[1]
        self.url = parsed.set(host="127.0.0.1", port=self._port).render_as_string(
            hide_password=False
        )
        self._sockets: list[socket.socket] = []
        threading.Thread(target=self._accept, args=(self._server,), daemon=True).start()

    def restore(self) -> None:
        self._server = socket.create_server(("127.0.0.1", self._port))
        threading.Thread(target=self._accept, args=(self._server,), daemon=True).start()

    def _accept(self, server: socket.socket) -> None:
        while True:
            try:
                client, _ = server.accept()
            except OSError:
                return
            upstream = socket.create_connection(self._to)
            self._sockets += [client, upstream]
            for a, b in ((client, upstream), (upstream, client)):
                threading.Thread(target=self._pipe, args=(a, b), daemon=True).start()

    @staticmethod
    def _pipe(src: socket.socket, dst: socket.socket) -> None:
        try:
            while data := src.recv(65536):
                dst.sendall(data)
        except OSError:
            pass

    def cut(self) -> None:
        with contextlib.suppress(OSError):
            self._server.shutdown(socket.SHUT_RDWR)  # wakes the accepting thread
        self._server.close()
        for sock in self._sockets:
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)
            sock.close()


@pytest.mark.pg
def test_a_holder_cut_off_while_a_standby_waits_is_contested_at_once(
    pg_url: str, request: pytest.FixtureRequest
) -> None:
    site = _site(request)
    link = Link(pg_url)
    active = PgLease(link.url, site=site, bus="main", port=_port(site))
    standby = PgLease(pg_url, site=site, bus="main", port=_port(site), standby=True)
    active.acquire()
    try:
        assert active.check() is LeaseState.HELD and not active.standby_seen
        with pytest.raises(LeaseHeldError):
            standby.acquire()  # waiting now, and named so in pg_stat_activity
        assert active.check() is LeaseState.HELD and active.standby_seen
        link.cut()
        assert wait_for(standby, threading.Event(), FakeClock(autojump=True), poll_s=0.1)
        t0 = time.monotonic()
        assert active.check() is LeaseState.CONTESTED, "it may have lost the bus: fence"
        assert time.monotonic() - t0 < 1.0, "said at once, without waiting on a reconnect"
        assert active.check() is LeaseState.CONTESTED, "and so while the link is down"
        # The standby holds the bus now, and is named as its holder, not as a standby.
        other = PgLease(pg_url, site=site, bus="main", port=_port(site))
        with pytest.raises(LeaseHeldError, match=f"pid {os.getpid()} on host"):
            other.acquire()
        assert standby.check() is LeaseState.HELD and not standby.standby_seen
        other.release()
    finally:
        standby.release()
        active.release()


@pytest.mark.pg
def test_a_holder_cut_off_with_no_standby_is_only_uncertain(
    pg_url: str, request: pytest.FixtureRequest
) -> None:
    site = _site(request)
    link = Link(pg_url)
    active = PgLease(link.url, site=site, bus="main", port=_port(site))
    active.acquire()
    try:
        assert active.check() is LeaseState.HELD and not active.standby_seen
        link.cut()
        assert active.check() is LeaseState.UNCERTAIN, "nobody can take it: drive on"
    finally:
        active.release()


def test_an_unreachable_database_leaves_the_lease_uncertain() -> None:
    lease = PgLease(
        "postgresql+psycopg://nobody@127.0.0.1:1/none", site="s", bus="b", port="sim://b"
    )
    assert lease.check() is LeaseState.UNCERTAIN


# --- fencing: a holder cut off from the database while a standby waits ---------------------


# Monday 2 March 2026, UTC: the walk's steps from 10:00 on gate (transit 2 s, dwell 10 s):
# goto 2 at 0, goto 3 at 12, wash 24-29, goto 4 at 29, goto 2 again at 41, ...
T0 = datetime(2026, 3, 2, 9, 59, 50, tzinfo=UTC)
WALK = """\
tours:
  walk:
    cameras: [gate]
    schedule: {window: {from: "10:00", to: "11:00"}}
    dwell: 10s
    steps: [{goto: 2}, {goto: 3}, {wash: 5s}, {goto: 4}]
"""
LAMPS = """\
relays:
  lamps:
    cameras: [quay]
    aux: lights
    schedule: {window: {from: "09:00", to: "12:00"}}
"""
WASH, LIGHTS = 3, 1  # the aux numbers of those outputs in the rig's site


def fenced_rig(lease: ScriptedLease) -> Rig:
    files = {"site.yaml": SITE, "walk.yaml": WALK, "lamps.yaml": LAMPS}
    r = Rig(files, T0, presets={1: [1, 2, 3, 4, 20], 2: [1, 2, 3, 20]}, start_engine=False)
    r.engine._leases = {"main": lease}
    r.engine.start(threads=False)
    r.run_until(T0.replace(hour=10, minute=0, second=26))  # mid-wash, lamps on
    assert r.line.state(1).relay_on(WASH) and r.line.state(2).relay_on(LIGHTS)
    return r


def test_a_contested_lease_fences_the_bus_at_once(caplog: pytest.LogCaptureFixture) -> None:
    lease = ScriptedLease()
    r = fenced_rig(lease)
    r.engine.manual("quay", Move(pan=Pan.LEFT), None)  # moving until told to stop
    r.run(0.5)
    before = len(r.received())
    lease.state = LeaseState.CONTESTED
    with caplog.at_level("INFO", logger="scheduler.engine"):
        r.engine.check_leases()
        fenced_at = r.clock.monotonic()
        r.run(20)
        r.engine.check_leases()
        lease.state = LeaseState.UNCERTAIN  # still cut off: it stays fenced
        r.engine.check_leases()
        r.run(20)
    after = r.received()[before:]
    sent = [(x.at - fenced_at, x.address, x.command) for x in after]
    assert {(a, c) for _, a, c in sent} == {(1, AuxOff(WASH)), (2, Stop()), (2, AuxOff(LIGHTS))}
    assert all(t < 0.5 for t, _, _ in sent), f"only its safety frames, at once: {sent}"
    assert not r.line.state(1).relay_on(WASH) and not r.line.state(2).relay_on(LIGHTS)
    assert not r.line.state(2).moving
    (bus,) = r.status()["buses"]
    assert (bus["lease"], bus["port_state"]) == ("fenced", "closed"), "the port is let go"
    assert "bus main: lease fenced" in r.status()["faults"]
    assert [c["owner"] for c in r.status()["cameras"]] == ["safety", "safety"]
    with pytest.raises(CameraBusyError, match="camera gate is under safety control"):
        r.engine.manual("gate", GotoPreset(3), None)
    fence_lines = [rec.getMessage() for rec in caplog.records if "fenced" in rec.getMessage()]
    assert len(fence_lines) == 2, f"fenced once, port closed once: {fence_lines}"
    assert fence_lines[0].startswith("bus main: cannot check its lease and a standby was waiting")


def test_a_fenced_bus_resumes_where_the_calendar_stands_once_the_lease_is_held() -> None:
    lease = ScriptedLease()
    r = fenced_rig(lease)
    lease.state = LeaseState.CONTESTED
    r.engine.check_leases()
    r.run_until(T0.replace(hour=10, minute=0, second=50))
    lease.state = LeaseState.HELD
    r.engine.check_leases()
    back = r.clock.monotonic() - r.mono0
    r.run_until(T0.replace(hour=10, minute=1, second=10))
    (bus,) = r.status()["buses"]
    assert (bus["lease"], bus["port_state"]) == ("held", "open")
    assert r.status()["faults"] == []
    assert [c["owner"] for c in r.status()["cameras"]] == ["tour", None]
    gate = [(t, c) for t, c in r.commands(1) if t >= back]
    # Made safe as at a start, then the walk at its next step: round two's goto 3, at
    # 10:00:53 (round two starts at 10:00:41).
    assert gate[0][1] == Stop()
    gotos = [(round(t - back, 1), c) for t, c in gate if isinstance(c, GotoPreset)]
    assert gotos[0] == (round(at_s(10, 0, 53) - back, 1), GotoPreset(3))
    assert r.line.state(2).relay_on(LIGHTS), "the lamps' hold is put back"


def test_an_uncertain_lease_without_a_standby_drives_on() -> None:
    lease = ScriptedLease()
    r = fenced_rig(lease)
    lease.state = LeaseState.UNCERTAIN
    r.engine.check_leases()
    r.run_until(T0.replace(hour=10, minute=0, second=45))
    later = [(t, c) for t, c in r.commands(1) if t > 36]  # the check came at 36 s
    assert later == [(39.0, AuxOff(WASH)), (39.009, GotoPreset(4)), (51.0, GotoPreset(2))]
    assert r.line.state(2).relay_on(LIGHTS)
    (bus,) = r.status()["buses"]
    assert (bus["lease"], bus["port_state"]) == ("uncertain", "open")


def at_s(hh: int, mm: int, ss: float) -> float:
    """Seconds since the rig started of a wall time on T0's date."""
    return (T0.replace(hour=hh, minute=mm, second=0) - T0).total_seconds() + ss
