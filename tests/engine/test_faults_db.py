"""A database that stops answering: the bus goes on, relay ONs do not.

``bbv run`` on PostgreSQL through a :class:`~tcpproxy.TcpProxy` the test freezes: the
server's connections stay open and answer nothing, as a hung server's do. Camera
``gate`` runs a tour with a wash every few seconds, camera ``quay`` walks two presets
at a 1 s dwell. Everything is read from the simulator's own stamps (its
``monotonic``), never from when a line came down the pipe.

The set-up (:class:`FrozenDbRig`) and the figures (:func:`gaps`, :func:`ons_between`)
are shared with ``bench/frozen_db.py``.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import signal
import socket
import subprocess
import textwrap
import threading
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import pytest

from .tcpproxy import TcpProxy
from .test_processes import BBV, Child, Sim, free_port, spawn

#: the tour on ``gate``: goto 2 (1 s dwell), wash 2 s, goto 3 (1 s dwell): a wash ON
#: every 4 s
WASH_PERIOD_S = 4.0
#: ``quay``'s dwell between its go-tos
DWELL_S = 1.0
#: how long the database is frozen: long enough for the stall fault (2 s without an
#: answer to the write in hand) and for a wash due while it is frozen
FREEZE_S = 6.5
#: how far a receiver's stamp may be from the plan (frames to another address share
#: the line: a slot of a few ms each)
TOLERANCE_S = 0.05
#: ``bbv status`` must answer within this, database frozen or not
STATUS_WITHIN_S = 2.0

SITE = """\
site:
  name: {name}
  timezone: UTC
  location: {{latitude: 51.5, longitude: 0.0}}
  defaults: {{resume_after: 20s, transit: 0s, relay_limits: {{wash: 10s}}}}
  buses:
    main: {{port: "{port}"}}
  cameras:
    gate: {{address: 1, home: 1, wash_preset: 20}}
    quay: {{address: 2, home: 1}}
"""


def routines() -> str:
    # The window opened a minute ago and closes a minute before it opens again
    # tomorrow, as in test_processes.walk_routines: open whenever the test runs.
    start = (datetime.now(UTC) - timedelta(minutes=1)).strftime("%H:%M")
    end = (datetime.now(UTC) - timedelta(minutes=2)).strftime("%H:%M")
    window = f'{{window: {{from: "{start}", to: "{end}"}}}}'
    return textwrap.dedent(
        f"""\
        tours:
          rinse:
            cameras: [gate]
            schedule: {window}
            dwell: 1s
            steps: [{{goto: 2}}, {{wash: 2s}}, {{goto: 3}}]
          walk:
            cameras: [quay]
            schedule: {window}
            dwell: {DWELL_S:g}s
            steps: [{{goto: 2}}, {{goto: 3}}]
        """
    )


@contextlib.contextmanager
def own_database(base: str) -> Iterator[str]:
    """A database of its own on ``base``'s server, dropped afterwards: the figures are
    read from the engine's own records, with no other test's in the way."""
    import psycopg
    from sqlalchemy.engine import make_url

    from scheduler.bus.lease import libpq_conninfo

    name = f"bbv_fdb_{os.getpid()}_{uuid.uuid4().hex[:8]}"
    with psycopg.connect(libpq_conninfo(base), autocommit=True, connect_timeout=3) as admin:
        admin.execute(f'CREATE DATABASE "{name}"')
    try:
        yield make_url(base).set(database=name).render_as_string(hide_password=False)
    finally:
        with psycopg.connect(libpq_conninfo(base), autocommit=True, connect_timeout=3) as admin:
            admin.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@dataclass
class Status:
    """One ``bbv status --json`` as a script sees it."""

    asked: float  # monotonic
    took_s: float
    status: dict[str, Any]

    @property
    def faults(self) -> list[str]:
        return list(self.status.get("faults", []))

    @property
    def leases(self) -> list[str]:
        return [str(bus.get("lease")) for bus in self.status.get("buses", [])]


@dataclass
class FrozenDbRig:
    """A simulator on TCP, a proxy in front of PostgreSQL, and ``bbv run`` through it."""

    folder: Path
    db_url: str  # the engine's own database, on the real server
    sim: Sim = field(init=False)
    proxy: TcpProxy = field(init=False)
    engine: Child = field(init=False)
    api: int = field(init=False)

    def __post_init__(self) -> None:
        from sqlalchemy.engine import make_url

        self.sim = Sim("tcp://127.0.0.1:0")
        real = make_url(self.db_url)
        self.proxy = TcpProxy((real.host or "127.0.0.1", real.port or 5432))
        try:
            via = real.set(host=self.proxy.host, port=self.proxy.port)
            name = f"fdb-{uuid.uuid4().hex[:8]}"
            self.folder.mkdir(parents=True, exist_ok=True)
            (self.folder / "site.yaml").write_text(SITE.format(name=name, port=self.sim.url))
            (self.folder / "routines.yaml").write_text(routines())
            self.api = free_port()
            args = ["run", "--tours", str(self.folder), "--no-live", "--poll", "1s"]
            args += ["--db", via.render_as_string(hide_password=False)]
            args += ["--api", f"127.0.0.1:{self.api}"]
            self.engine = spawn(args, env={"XDG_DATA_HOME": str(self.folder / "data")})
        except BaseException:
            self.sim.child.stop()
            self.proxy.close()
            raise
        try:
            self.engine.wait_line(lambda line: "control API on" in line, 30)
        except BaseException:
            self.stop()
            raise

    def status(self) -> Status:
        asked = time.monotonic()
        done = subprocess.run(
            [*BBV, "status", "--json", "--api", f"127.0.0.1:{self.api}"],
            check=False,
            capture_output=True,
            text=True,
            timeout=15,
        )
        took = time.monotonic() - asked
        assert done.returncode == 0, f"bbv status: {done.stderr.strip()}"
        return Status(asked, took, json.loads(done.stdout))

    def stop(self) -> None:
        """Thaw, stop the engine (SIGTERM: its relays OFF), then the rest."""
        self.proxy.thaw()
        if self.engine.proc.poll() is None:
            self.engine.proc.send_signal(signal.SIGTERM)
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.engine.proc.wait(timeout=15)
        self.engine.stop()
        self.sim.child.stop()
        self.proxy.close()


@dataclass
class Freeze:
    """What one freeze looked like from outside."""

    on_before: float  # the wash ON the freeze followed
    frozen: float
    thawed: float
    statuses: list[Status]


def freeze_after_a_wash(
    rig: FrozenDbRig, freeze_s: float = FREEZE_S, *, freeze: bool = True
) -> Freeze:
    """Freeze the database just after a wash ON reached ``gate``, for ``freeze_s``.

    The wash's OFF (2 s later) is then the write the database does not answer, and the
    next ON is due 4 s after the last, while frozen. ``bbv status`` is asked every
    half second meanwhile. ``freeze=False``: the same, the database left alone.
    """
    on = rig.sim.wait_command(1, "aux wash on", 3 * WASH_PERIOD_S, after=time.monotonic())
    frozen = rig.proxy.freeze() if freeze else time.monotonic()
    statuses: list[Status] = []
    hold = threading.Event()  # never set: its waits only hold the freeze
    while time.monotonic() < frozen + freeze_s - 0.5:
        statuses.append(rig.status())
        hold.wait(0.5)
    hold.wait(max(0.0, frozen + freeze_s - time.monotonic()))
    thawed = rig.proxy.thaw() if freeze else time.monotonic()
    return Freeze(on, frozen, thawed, statuses)


def gotos(sim: Sim, address: int) -> list[float]:
    return [at for at, e in sim.events() if e.get("address") == address and "goto" in e["command"]]


def gaps(stamps: list[float], start: float, end: float) -> list[float]:
    """Intervals between consecutive stamps, of those that end in ``[start, end]`` or
    span it (the gap over the freeze's edges counts)."""
    out = []
    for before, after in itertools.pairwise(stamps):
        if after >= start and before <= end:
            out.append(after - before)
    return out


def ons_between(sim: Sim, start: float, end: float) -> list[float]:
    return [at for at, e in sim.events() if e["command"] == "aux wash on" and start < at < end]


# --- the proxy itself -----------------------------------------------------------------


@pytest.fixture
def echo() -> Iterator[tuple[str, int]]:
    """An upstream that sends back whatever it gets."""
    server = socket.create_server(("127.0.0.1", 0))

    def serve(conn: socket.socket) -> None:
        with conn:
            while data := conn.recv(4096):
                conn.sendall(data)

    def accept() -> None:
        while True:
            try:
                conn, _ = server.accept()
            except OSError:
                return
            threading.Thread(target=serve, args=(conn,), daemon=True).start()

    threading.Thread(target=accept, daemon=True).start()
    yield server.getsockname()[:2]
    server.close()


def _connect(proxy: TcpProxy) -> socket.socket:
    sock = socket.create_connection((proxy.host, proxy.port), timeout=2.0)
    return sock


def test_the_proxy_forwards_both_ways(echo: tuple[str, int]) -> None:
    with TcpProxy(echo) as proxy, _connect(proxy) as sock:
        sock.sendall(b"ping")
        assert sock.recv(16) == b"ping"


def test_a_frozen_proxy_holds_the_bytes_and_the_connection_then_lets_them_through(
    echo: tuple[str, int],
) -> None:
    with TcpProxy(echo) as proxy, _connect(proxy) as sock:
        sock.sendall(b"one")
        assert sock.recv(16) == b"one"
        proxy.freeze()
        sock.sendall(b"two")
        sock.settimeout(0.3)  # a hung server answers nothing, and does not hang up
        with pytest.raises(TimeoutError):
            sock.recv(16)
        sock.settimeout(2.0)
        proxy.thaw()
        assert sock.recv(16) == b"two", "held, not lost"


def test_a_connection_made_while_frozen_hangs_until_the_thaw(echo: tuple[str, int]) -> None:
    with TcpProxy(echo) as proxy:
        proxy.freeze()
        with _connect(proxy) as sock:  # accepted: a hung server's kernel accepts too
            sock.sendall(b"hello")
            sock.settimeout(0.3)
            with pytest.raises(TimeoutError):
                sock.recv(16)
            sock.settimeout(2.0)
            proxy.thaw()
            assert sock.recv(16) == b"hello"


def test_closing_the_proxy_ends_its_connections(echo: tuple[str, int]) -> None:
    proxy = TcpProxy(echo)
    with _connect(proxy) as sock:
        sock.sendall(b"x")
        assert sock.recv(16) == b"x"
        proxy.freeze()
        proxy.close()
        assert sock.recv(16) == b"", "the client sees the connection closed"
    with pytest.raises(OSError):
        socket.create_connection((proxy.host, proxy.port), timeout=1.0).close()


# --- the engine with its database frozen ----------------------------------------------


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[FrozenDbRig]:
    base = os.environ.get("BBV_TEST_PG_URL")
    if not base:
        pytest.skip("BBV_TEST_PG_URL is not set: the frozen-database test is skipped")
    import psycopg

    with contextlib.ExitStack() as stack:
        try:
            url = stack.enter_context(own_database(base))
        except psycopg.Error as err:
            pytest.skip(f"no PostgreSQL server answers at BBV_TEST_PG_URL: {err}")
        made = FrozenDbRig(tmp_path / "site", url)
        stack.callback(made.stop)
        yield made


@pytest.mark.slow
@pytest.mark.pg
def test_a_frozen_database_holds_no_frame_and_lets_no_wash_on_through(
    rig: FrozenDbRig,
) -> None:
    sim, engine = rig.sim, rig.engine
    seen = freeze_after_a_wash(rig)
    frozen, thawed = seen.frozen, seen.thawed
    resumed = sim.wait_command(1, "aux wash on", 3 * WASH_PERIOD_S, after=thawed)
    # The ON due while frozen is refused at its bound, while the database is still
    # frozen (the wording of the refusal made at the deadline, not at the answer).
    _, refused = engine.wait_line(
        lambda line: "aux 3 ON of camera gate not sent:" in line, WASH_PERIOD_S
    )
    assert "has not recorded it 0.25 s after its time" in refused, refused
    end = time.monotonic() + 10
    cleared = rig.status()
    while cleared.faults and time.monotonic() < end:
        time.sleep(0.2)  # a bounded poll of the API, as in test_processes
        cleared = rig.status()

    # quay's walk kept its 1 s dwell right through the freeze.
    walk = gaps(gotos(sim, 2), frozen - DWELL_S, thawed + DWELL_S)
    assert len(walk) >= FREEZE_S, f"quay's go-tos through the freeze: {walk}"
    off = [round(g, 3) for g in walk if abs(g - DWELL_S) > TOLERANCE_S]
    assert off == [], f"quay's dwell of {DWELL_S:g} s came out as {off} through the freeze"

    # No wash ON while frozen, and none late after the thaw: every ON after the freeze
    # began is at one of its planned times, and the one due while frozen never came.
    assert ons_between(sim, frozen, thawed) == [], "a wash ON went out while frozen"
    due_while_frozen = [
        seen.on_before + k * WASH_PERIOD_S
        for k in range(1, 4)
        if frozen < seen.on_before + k * WASH_PERIOD_S < thawed
    ]
    assert due_while_frozen, "the freeze spans a wash's time"
    for at in ons_between(sim, frozen, resumed + 0.001):
        late = (at - seen.on_before) % WASH_PERIOD_S
        assert min(late, WASH_PERIOD_S - late) < TOLERANCE_S, f"a wash ON {late:.3f} s off plan"
        assert at > thawed, "sent only after the thaw"
    assert "the relay journal" in refused

    # bbv status answered throughout, and said what was wrong while it was.
    slow = [round(s.took_s, 2) for s in seen.statuses if s.took_s > STATUS_WITHIN_S]
    assert slow == [], f"bbv status took {slow} s with the database frozen"
    said = [f for s in seen.statuses for f in s.faults]
    assert any(f.startswith("database: not answering for ") for f in said), said
    assert cleared.faults == [], f"faults after the thaw: {cleared.faults}"
    leases = sorted({lease for s in seen.statuses for lease in s.leases})
    assert any(lease.startswith("uncertain") for lease in leases), leases
    assert engine.proc.poll() is None, "the engine ran on"
    assert "Traceback" not in engine.text()
