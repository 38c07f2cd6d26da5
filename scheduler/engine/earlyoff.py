"""Relays left ON by a process that died, switched OFF before anything else loads.

A ``kill -9`` mid-wash leaves the wash relay ON until the next engine sends its OFF.
The engine's own start does (:func:`scheduler.engine.buses.make_safe`), but only once
the database is open through SQLAlchemy, its schema checked and the site with every
tour loaded, checked and compiled: 0.93-1.05 s after the process started on an idle
machine with 100 tours, 0.87-1.0 s with the other core busy (``bench/startup.py``,
10 runs each), most of it imports. :func:`switch_off` does only the OFFs, with what
they need, and they leave 0.17-0.39 s after the process started (idle), 0.17-0.68 s
with the other core busy (the same bench and site):

1. the relay journal's open entries, joined to ``bus_lines`` by site and line (the
   port and framing each site's bus was last driven on, noted by its engine once it
   held the line's lease), of the lines noted by an engine of this host only, read
   with the bare driver: ``sqlite3``, or psycopg for PostgreSQL;
2. the lease of each such line, as the engine takes it (:mod:`scheduler.bus.lease`):
   every lease before any frame; a line another engine drives is left to it (nothing is
   written there), and if it is this engine's own the engine's start refuses it with its
   usual one-line error;
3. per line, a :class:`~scheduler.bus.arbiter.BusArbiter` (the one writer: the line's
   pacing and address gaps) sends the OFFs in the safety lane; once they have left,
   and the address gap after the last has passed, the port is closed (on a thread:
   pyserial's ``socket://`` close sleeps 0.3 s) for the engine's own arbiter, which
   opens it only once that is done.

The leases are handed to the engine (:class:`EarlyLeases`), which keeps those of its
site's lines and lets the others go, so that no other engine can take a line between
the OFFs and the engine's start.

The process does not know its site yet: the OFFs are this host's. One database may
hold several sites, two of them with a bus ``main`` each on a line of its own; an entry
is sent on the line it was switched on over (the journal and ``bus_lines`` are keyed by
site and line, never by the bus's name alone), whichever site's engine starts first on
this host, since a line key is one wire on one host. A line noted by an engine of
another host is left alone: two hosts may spell two wires alike (a device path, or one
private address on two site networks), and that host, or a standby there, switches
off what was left on. Only a site's own engine closes its entries.

Not done here, and left to the engine's start as before: a standby (it must wait for
the lease and then the take-over grace), a line inside one process (``sim://``,
``loop://``: no frame sent here would reach anything the engine drives), entries of a
bus with no ``bus_lines`` row (written by an older version), the stops (which cameras
a bus has is in the site), and closing the journal entries: the engine's start sends
its site's OFFs once more and closes those entries when its OFFs have left, a repeat a
receiver ignores.

What it imports: the arbiter, the lease, the protocol codec, pyserial and the bare
database driver; not SQLAlchemy, pydantic, APScheduler, rich, the tour loader or the
control API's HTTP server (a test holds the CLI's path to the OFFs to that).
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import urllib.parse
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from scheduler.clock import Clock, SystemClock
from scheduler.errors import BbvError, LeaseHeldError

if TYPE_CHECKING:
    from scheduler.bus.arbiter import BusArbiter
    from scheduler.bus.lease import Lease
    from scheduler.bus.ticket import Ticket

log = logging.getLogger(__name__)

# As scheduler.store.db resolves a database URL (a test holds the two to one answer);
# importing that module would import SQLAlchemy, a third of a second.
ENV_VAR = "BBV_DB"
APP_NAME = "bbv-scheduler"
DEFAULT_FILE = "bbv.sqlite"
#: how long the OFFs of one line may take to leave, beyond their time on the line,
#: before the port is closed anyway (the engine's start sends what is left)
DRAIN_S = 2.0
_CONNECT_TIMEOUT_S = 3
_SQLITE_SCHEMES = frozenset({"sqlite", "sqlite+pysqlite"})
# {p}: the driver's placeholder (sqlite3's ? or psycopg's %s), for this host's name.
_QUERY = (
    "SELECT l.line, l.site, l.bus, l.port, l.baud, l.format, l.gap_s, l.address_gap_s,"
    " r.address, r.aux"
    " FROM relay_journal r JOIN bus_lines l ON l.site = r.site AND l.line = r.line"
    " WHERE r.off_at IS NULL AND l.host = {p}"
    " ORDER BY l.line, l.since DESC, l.site, r.address, r.aux"
)


@dataclass(frozen=True, slots=True)
class Line:
    """A line of this host with relays left ON, as ``bus_lines`` last noted it: its key
    in the journal (a :class:`~scheduler.bus.place.BusPlace`'s ``line``), and the port
    and framing the newest note of it gives, with the site and bus that note is of."""

    line: str
    site: str
    bus: str
    port: str
    baud: int
    format: str
    gap_s: float
    address_gap_s: float


@dataclass
class EarlyLeases:
    """The leases the OFFs were sent under, by line key, until the engine takes them."""

    leases: dict[str, Lease] = field(default_factory=dict)
    #: relays switched OFF, by line key: (address, aux)
    sent: dict[str, list[tuple[int, int]]] = field(default_factory=dict)
    #: the ports still closing (pyserial's socket:// close sleeps 0.3 s once the socket
    #: is shut: the site loads meanwhile)
    closing: list[threading.Thread] = field(default_factory=list)

    def settle(self) -> None:
        """Wait until every port these OFFs went out on is closed, free for the engine."""
        closing, self.closing = self.closing, []
        for thread in closing:
            thread.join()

    def take(self, port: str) -> Lease | None:
        """The lease held for ``port``'s line, if any; the caller owns it then."""
        from scheduler.bus.lease import line_key

        return self.leases.pop(line_key(port), None)

    def keep(self, ports: Iterable[str]) -> None:
        """Let go of the leases of every line but those of ``ports`` (the site's)."""
        from scheduler.bus.lease import line_key

        self.settle()
        wanted = {line_key(port) for port in ports}
        for line, lease in list(self.leases.items()):
            if line not in wanted:
                del self.leases[line]
                _release(lease)

    def release(self) -> None:
        """Let go of every lease not taken."""
        self.settle()
        leases, self.leases = self.leases, {}
        for lease in leases.values():
            _release(lease)


def _release(lease: Lease) -> None:
    try:
        lease.release()
    except Exception:
        log.exception("releasing the lease of bus %s failed", lease.bus)


def resolve_url(url: str | None = None) -> str | None:
    """The database URL the engine will open: ``url``, ``$BBV_DB``, or the default file
    (None when that file does not exist: nothing to read)."""
    given = url or os.environ.get(ENV_VAR)
    if given:
        return given
    import platformdirs

    path = Path(platformdirs.user_data_dir(APP_NAME)) / DEFAULT_FILE
    return f"sqlite:///{path}" if path.exists() else None


def sqlite_path(url: str) -> str | None:
    """The file of a ``sqlite:///PATH`` URL (SQLAlchemy's reading), None if not one."""
    scheme, sep, rest = url.partition("://")
    if scheme.lower() not in _SQLITE_SCHEMES or not sep or not rest.startswith("/"):
        return None
    path = urllib.parse.unquote(rest[1:].partition("?")[0])
    if not path or path == ":memory:" or path.startswith("file:"):
        return None
    return path


def left_on(url: str, *, host: str | None = None) -> dict[Line, list[tuple[int, int]]]:
    """Relays the journal shows ON, (address, aux), by the line of this host (``host``:
    this host's name unless given) they were switched on over, whatever the site.

    Empty when the database cannot tell yet: no file, no ``bus_lines`` table (a schema
    the engine upgrades or refuses), a server that does not answer. The engine's start
    then opens it and says what is wrong, and switches the relays off itself.
    """
    try:
        rows = _rows(url, socket.gethostname() if host is None else host)
    except Exception as err:  # the engine's own open reports it properly
        log.debug("relay journal not read before start: %s", err)
        return {}
    lines: dict[str, Line] = {}
    out: dict[Line, list[tuple[int, int]]] = {}
    for key, site, bus, port, baud, fmt, gap, address_gap, address, aux in rows:
        # One lease per line: the sites noted on it share it, sent as its newest note says.
        line = lines.setdefault(
            str(key),
            Line(
                str(key),
                str(site),
                str(bus),
                str(port),
                int(baud),
                str(fmt),
                float(gap),
                float(address_gap),
            ),
        )
        relays = out.setdefault(line, [])
        if (int(address), int(aux)) not in relays:
            relays.append((int(address), int(aux)))
    return {line: sorted(relays) for line, relays in out.items()}


def _rows(url: str, host: str) -> list[Any]:
    if url.startswith("postgresql"):
        import psycopg

        from scheduler.bus.lease import libpq_conninfo

        with psycopg.connect(
            libpq_conninfo(url), autocommit=True, connect_timeout=_CONNECT_TIMEOUT_S
        ) as conn:
            return list(conn.execute(_QUERY.format(p="%s"), (host,)).fetchall())
    path = sqlite_path(url)
    if path is None or not os.path.isfile(path):
        return []
    import sqlite3

    # Read-only: this must never create a file or change one the engine will open.
    uri = f"{Path(path).resolve().as_uri()}?mode=ro"
    connection = sqlite3.connect(uri, uri=True, timeout=1.0)
    try:
        return list(connection.execute(_QUERY.format(p="?"), (host,)).fetchall())
    finally:
        connection.close()


def switch_off(
    url: str | None, *, data_dir: Path, clock: Clock | None = None, drain_s: float = DRAIN_S
) -> EarlyLeases:
    """Send the OFFs of the relays the journal shows ON on this host's lines, each
    under its line's lease.

    A line another engine holds is left alone (nothing sent there, nothing held): one
    database may keep several sites, and that engine switches off what it left on; if
    the line is this engine's own, the engine's start refuses it as usual. A port that
    does not open is left to the engine (a warning says so).
    """
    early = EarlyLeases()
    found = left_on(url) if url else {}
    if not found:
        return early
    from scheduler.bus.lease import in_process, line_key, open_lease

    clock = clock or SystemClock()
    # By the lease's key: two notes of one line (two sites', two spellings of one
    # device) go out under one lease.
    lines: dict[str, tuple[Line, list[tuple[int, int]]]] = {}
    for line, relays in found.items():
        key = line_key(line.port)
        if not in_process(key):
            merged = lines.setdefault(key, (line, []))[1]
            merged.extend(relay for relay in relays if relay not in merged)
    todo: list[tuple[Line, list[tuple[int, int]]]] = []
    try:
        for key, (line, relays) in lines.items():
            # ``site`` keys only the lease of a line inside one process, skipped above.
            lease = open_lease(
                url, site="", bus=line.bus, port=line.port, data_dir=data_dir, clock=clock
            )
            try:
                lease.acquire()
            except LeaseHeldError as err:
                # Another engine drives that line: what the journal shows ON there is its
                # to switch off (one database may keep several sites). If the line is
                # this engine's own, taking its lease at the start says so.
                log.debug("%s: its relays are left to it", err)
                continue
            early.leases[key] = lease
            todo.append((line, sorted(relays)))
    except BaseException:
        early.release()
        raise
    try:
        early.sent = _send(todo, clock, drain_s, early.closing)
    except BaseException:
        early.release()
        raise
    return early


def _send(
    todo: Iterable[tuple[Line, list[tuple[int, int]]]],
    clock: Clock,
    drain_s: float,
    closing: list[threading.Thread],
) -> dict[str, list[tuple[int, int]]]:
    from scheduler.bus.arbiter import BusArbiter
    from scheduler.bus.lanes import Lane
    from scheduler.bus.pacing import LineFormat, LineTiming
    from scheduler.protocol import AuxOff

    going: list[tuple[Line, BusArbiter, float, list[tuple[int, int]], list[Ticket]]] = []
    try:
        for line, relays in todo:
            try:
                fmt = LineFormat.parse(line.format, baud=line.baud)
                timing = LineTiming(fmt, extra_gap=line.gap_s, address_gap=line.address_gap_s)
                arbiter = BusArbiter(
                    line.port,
                    fmt,
                    clock,
                    extra_gap=timing.extra_gap,
                    address_gap=timing.address_gap,
                    repeat_gap=timing.repeat_gap,
                    redundancy=timing.redundancy,
                )
            except BbvError as err:
                log.warning("bus %s: %s: its relays go OFF once the site is loaded", line.bus, err)
                continue
            try:
                arbiter.start()
            except BbvError as err:
                arbiter.close(drain=False)
                log.warning(
                    "bus %s: port %s did not open (%s): its relays go OFF once the engine "
                    "has the port",
                    line.bus,
                    line.port,
                    err,
                )
                continue
            tickets = [
                arbiter.submit(address, AuxOff(aux), lane=Lane.SAFETY, tag="startup")
                for address, aux in relays
            ]
            going.append((line, arbiter, timing.spacing(), relays, tickets))
        return _finish(going, clock, drain_s, closing)
    except BaseException:
        for _, arbiter, *_rest in going:
            arbiter.close(drain=False)
        raise


def _finish(
    going: Iterable[tuple[Line, BusArbiter, float, list[tuple[int, int]], list[Ticket]]],
    clock: Clock,
    drain_s: float,
    closing: list[threading.Thread],
) -> dict[str, list[tuple[int, int]]]:
    from scheduler.bus.lease import line_key

    sent: dict[str, list[tuple[int, int]]] = {}
    start = clock.monotonic()
    for line, arbiter, spacing, relays, tickets in going:
        end = start + drain_s + len(tickets) * spacing
        for ticket in tickets:
            ticket.wait(max(0.0, end - clock.monotonic()))
        starts = [at for ticket in tickets for at in ticket.sent_at]
        if starts:
            # The engine's arbiter knows nothing of these frames: the address gap after
            # the last one passes before it may open the port and send again.
            clock.sleep(max(0.0, max(starts) + spacing - clock.monotonic()))
        thread = threading.Thread(
            target=arbiter.close, kwargs={"drain": False}, name=f"bbv-early-close {line.bus}"
        )
        thread.start()
        closing.append(thread)
        done = [r for r, t in zip(relays, tickets, strict=True) if t.sent_at]
        sent[line_key(line.port)] = done
        log.warning(
            "bus %s: %d of %d relay(s) the journal shows ON switched OFF before the site "
            "loaded (%s)",
            line.bus,
            len(done),
            len(relays),
            ", ".join(f"camera {address} aux {aux}" for address, aux in relays),
        )
    return sent
