"""One engine per bus: the lease an engine holds while it drives a line.

Two masters on one RS422 line garble each other's frames, so an engine takes the
bus's lease before it opens the port and keeps it until it has stopped:

* with SQLite (one host) the lease is an exclusive ``flock`` on a lock file next to
  the database, named after the bus's port URL; the kernel drops it when the process
  dies, however it dies;
* with PostgreSQL (several hosts sharing a serial device server) it is a session
  advisory lock, ``pg_try_advisory_lock(key)`` with ``key`` hashed from site and bus,
  held on a dedicated connection; the server drops it when that session ends.

A second engine gets :class:`~scheduler.errors.LeaseHeldError` naming the holder.
``wait`` is the standby mode: it polls until the lease is free and takes it.

With PostgreSQL the holder also checks its lease (:meth:`PgLease.check`), and a
waiting standby shows itself: its session is named ``bbv-standby <key> ...`` in
``pg_stat_activity``, which the holder reads on every check. When the holder cannot
reach the database, what that means depends on who else is there:

* no standby was waiting (``UNCERTAIN``): the database itself is most likely away,
  nobody can take the lease meanwhile, and the engine keeps running;
* a standby was waiting (``CONTESTED``): the holder may have lost only its own link,
  the server then ends its session and the standby takes the lease, so the engine
  must stop driving the line at once (it fences, see the engine);

when the database answers again the engine re-takes its lease, and if a standby got
there first the engine learns it has ``LOST`` the bus. A standby that takes the lease
waits :data:`TAKEOVER_GRACE_S` before it opens the port, time for the engine it
replaces to notice and fence.

Neither side hangs on a dead link: the lease sessions have server-side keepalives and
a client-side ``tcp_user_timeout``, so a check on a link that went silent fails within
seconds instead of waiting for TCP's retransmissions to give up.
"""

from __future__ import annotations

import enum
import fcntl
import hashlib
import json
import logging
import os
import re
import socket
import threading
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from scheduler.clock import Clock, SystemClock
from scheduler.errors import DatabaseUnavailableError, LeaseHeldError

log = logging.getLogger(__name__)

#: how often a standby asks for the lease
STANDBY_POLL_S = 1.0
#: how long a standby that took the lease waits before it opens the port. The server
#: frees the lease when the holder's session ends: at once on a reset link, and then
#: the holder's next check (within its 1 s period) fails at once too and it fences,
#: sending its safety frames and closing the port within about a second more; on a
#: silent link, the server's keepalives end the session after about 11 s, long after
#: the holder's check failed (1 s period + the 2 s ``tcp_user_timeout``).
TAKEOVER_GRACE_S = 3.0
#: a standby seen this long before the last good check still counts as waiting
STANDBY_MEMORY_S = 30.0


class LeaseState(enum.Enum):
    HELD = "held"
    #: the lease store cannot be reached, and no standby was waiting to take the lease
    UNCERTAIN = "uncertain"
    #: the lease store cannot be reached, and a standby was waiting: it may hold it now
    CONTESTED = "contested"
    LOST = "lost"  # another engine holds it now


@dataclass(frozen=True, slots=True)
class Holder:
    """Who holds a lease, as far as the lease store can tell."""

    pid: int | None
    host: str | None

    def describe(self) -> str:
        pid = f"pid {self.pid}" if self.pid is not None else "pid unknown"
        return f"{pid} on host {self.host or 'unknown'}"


class Lease(Protocol):
    bus: str
    port: str

    def acquire(self) -> None:
        """Take the lease now, or raise LeaseHeldError naming the holder."""
        ...

    def check(self) -> LeaseState: ...

    def release(self) -> None: ...


def _held_error(bus: str, port: str, holder: Holder | None) -> LeaseHeldError:
    who = holder.describe() if holder else "holder unknown"
    return LeaseHeldError(f"bus {bus} ({port}) is driven by another engine ({who})")


def _me() -> Holder:
    return Holder(os.getpid(), socket.gethostname())


def wait_for(
    lease: Lease, stop: threading.Event, clock: Clock, poll_s: float = STANDBY_POLL_S
) -> bool:
    """Standby: block until ``lease`` is taken (True) or ``stop`` is set (False)."""
    said = ""
    while not stop.is_set():
        try:
            lease.acquire()
            return True
        except (LeaseHeldError, DatabaseUnavailableError) as err:
            if str(err) != said:
                log.info("standby: %s; waiting for the lease", err)
                said = str(err)
        clock.wait(stop, poll_s)
    return False


# --- file lock (SQLite, one host) -------------------------------------------------------


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_")[:40] or "bus"


class FileLease:
    """An exclusive ``flock`` on ``<directory>/bbv-bus-<bus>-<hash of port>.lock``."""

    def __init__(self, directory: Path, *, bus: str, port: str, clock: Clock | None = None) -> None:
        self.bus, self.port = bus, port
        self._clock: Clock = clock or SystemClock()
        digest = hashlib.blake2b(port.encode(), digest_size=6).hexdigest()
        self.path = directory / f"bbv-bus-{_slug(bus)}-{digest}.lock"
        self._fd: int | None = None

    def acquire(self) -> None:
        if self._fd is not None:
            return
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as err:
            raise LeaseHeldError(
                f"bus {self.bus} ({self.port}): cannot open lock file {self.path}: {err}"
            ) from err
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = self._read_holder(fd)
            os.close(fd)
            raise _held_error(self.bus, self.port, holder) from None
        me = _me()
        info = {
            "pid": me.pid,
            "host": me.host,
            "bus": self.bus,
            "port": self.port,
            "since": self._clock.now().isoformat(timespec="seconds"),
        }
        # Written under the lock so a refused engine can name who holds it.
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
        self._fd = fd

    @staticmethod
    def _read_holder(fd: int) -> Holder | None:
        try:
            info = json.loads(os.pread(fd, 4096, 0) or b"{}")
        except (OSError, ValueError):
            return None
        pid = info.get("pid")
        return Holder(pid if isinstance(pid, int) else None, info.get("host"))

    def holder(self) -> Holder | None:
        try:
            fd = os.open(self.path, os.O_RDONLY)
        except OSError:
            return None
        try:
            return self._read_holder(fd)
        finally:
            os.close(fd)

    def check(self) -> LeaseState:
        return LeaseState.HELD if self._fd is not None else LeaseState.LOST

    def release(self) -> None:
        if self._fd is None:
            return
        # The file stays: removing a lock file races with the next engine opening it.
        try:
            os.ftruncate(self._fd, 0)
        finally:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None


# --- advisory lock (PostgreSQL, several hosts) --------------------------------------------


def advisory_key(site: str, bus: str) -> int:
    """The signed 64-bit advisory-lock key of ``bus`` at ``site``."""
    digest = hashlib.blake2b(f"bbv-bus\0{site}\0{bus}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big", signed=True)


_APP_NAME = re.compile(r"pid=(\d+) host=(\S+)")

# Server-side keepalives on the lease session, so that if the holder's host dies
# without closing its socket the server ends the session (and frees the lease) in
# about 5 + 2 * 3 = 11 s instead of the kernel's two-hour default.
_KEEPALIVE = (
    "SET tcp_keepalives_idle = 5",
    "SET tcp_keepalives_interval = 2",
    "SET tcp_keepalives_count = 3",
)
# Client side: a query on a link that went silent fails once its bytes stay unacked
# this long (Linux), instead of after TCP's ~15 minutes of retransmissions; a check
# that hung would leave the engine driving while a standby took the lease.
_TCP_USER_TIMEOUT_MS = 2000
_CONNECT_TIMEOUT_S = 3
_STANDBY_PREFIX = "bbv-standby"


def libpq_conninfo(url: str) -> str:
    """A libpq connection string from a SQLAlchemy ``postgresql+psycopg://`` URL."""
    from sqlalchemy.engine import make_url

    parsed = make_url(url).set(drivername="postgresql")
    return parsed.render_as_string(hide_password=False)


class PgLease:
    """``pg_try_advisory_lock`` held on a dedicated connection to the site database.

    A ``standby`` lease names its session ``bbv-standby <key> ...`` until it takes the
    lock, so that the holder sees it waiting (:meth:`check`).
    """

    def __init__(
        self,
        url: str,
        *,
        site: str,
        bus: str,
        port: str,
        standby: bool = False,
        clock: Clock | None = None,
    ) -> None:
        self.bus, self.port = bus, port
        self._clock: Clock = clock or SystemClock()
        self.key = advisory_key(site, bus)
        self._conninfo = libpq_conninfo(url)
        self._conn: Any = None
        self._held = False
        me = _me()
        self._app_name = f"bbv-engine pid={me.pid} host={me.host}"[:63]
        #: how a waiting standby of this bus names its session (unsigned hex key)
        self.standby_name = f"{_STANDBY_PREFIX} {self.key & 0xFFFFFFFFFFFFFFFF:016x}"
        self._waiting = standby  # named as a standby until it first takes the lock
        self._standby_app_name = f"{self.standby_name} pid={me.pid} host={me.host}"[:63]
        self._last_ok: float | None = None
        self._standby_seen: float | None = None

    @property
    def standby_seen(self) -> bool:
        """A standby was waiting at (or shortly before) the last good check."""
        seen, ok = self._standby_seen, self._last_ok
        return seen is not None and ok is not None and ok - seen <= STANDBY_MEMORY_S

    def _connect(self) -> Any:
        import psycopg

        try:
            conn = psycopg.connect(
                self._conninfo,
                autocommit=True,
                connect_timeout=_CONNECT_TIMEOUT_S,
                tcp_user_timeout=_TCP_USER_TIMEOUT_MS,
                application_name=self._standby_app_name if self._waiting else self._app_name,
            )
            for statement in _KEEPALIVE:
                conn.execute(statement)
        except psycopg.Error as err:
            raise DatabaseUnavailableError(
                f"bus {self.bus}: cannot reach the database for the bus lease: {err}".strip()
            ) from err
        return conn

    def _try_lock(self) -> bool:
        import psycopg

        if self._conn is None or self._conn.closed:
            self._conn = self._connect()
        try:
            row = self._conn.execute("SELECT pg_try_advisory_lock(%s)", (self.key,)).fetchone()
        except psycopg.Error as err:
            self._drop()
            raise DatabaseUnavailableError(
                f"bus {self.bus}: bus lease query failed: {err}"
            ) from err
        return bool(row and row[0])

    def acquire(self) -> None:
        import psycopg

        if self._held:
            return
        if not self._try_lock():
            raise _held_error(self.bus, self.port, self.holder())
        if self._waiting:
            # The holder now: no longer counted as a standby, and named as the holder.
            try:
                self._conn.execute(
                    "SELECT set_config('application_name', %s, false)", (self._app_name,)
                )
            except psycopg.Error as err:
                self._drop()  # the lock went with the session
                raise DatabaseUnavailableError(
                    f"bus {self.bus}: bus lease query failed: {err}"
                ) from err
            self._waiting = False
        self._held = True

    def holder(self) -> Holder | None:
        """The session holding the lock, from ``pg_locks`` and ``pg_stat_activity``."""
        import psycopg

        hi, lo = (self.key >> 32) & 0xFFFFFFFF, self.key & 0xFFFFFFFF
        try:
            if self._conn is None or self._conn.closed:
                self._conn = self._connect()
            row = self._conn.execute(
                "SELECT a.pid, a.application_name, host(a.client_addr)"
                " FROM pg_locks l JOIN pg_stat_activity a ON a.pid = l.pid"
                " WHERE l.locktype = 'advisory' AND l.granted AND l.objsubid = 1"
                " AND l.classid::bigint = %s AND l.objid::bigint = %s",
                (hi, lo),
            ).fetchone()
        except (psycopg.Error, DatabaseUnavailableError):
            return None
        if row is None:
            return None
        match = _APP_NAME.search(row[1] or "")
        if match:
            return Holder(int(match.group(1)), match.group(2))
        return Holder(None, row[2] or f"database session {row[0]}")

    def check(self) -> LeaseState:
        """HELD; UNCERTAIN or CONTESTED while the database cannot be reached (CONTESTED
        if a standby was waiting, see the module docstring); LOST if another took it."""
        import psycopg

        if self._held and self._conn is not None and not self._conn.closed:
            try:
                row = self._conn.execute(
                    "SELECT count(*) FROM pg_stat_activity"
                    " WHERE pid <> pg_backend_pid() AND application_name LIKE %s",
                    (self.standby_name + " %",),
                ).fetchone()
            except psycopg.Error:
                self._drop()
                if self.standby_seen:
                    # Our session is gone, and with it the lock, which the standby may
                    # take now: say so at once rather than after a reconnect that may
                    # hang for the connect timeout on a dead link.
                    self._held = False
                    return LeaseState.CONTESTED
            else:
                self._last_ok = self._clock.monotonic()
                if row and row[0]:
                    self._standby_seen = self._last_ok
                return LeaseState.HELD
        # Our session ended, and with it the lock: take it again if it is still free.
        self._held = False
        try:
            self._held = self._try_lock()
        except DatabaseUnavailableError:
            return LeaseState.CONTESTED if self.standby_seen else LeaseState.UNCERTAIN
        if self._held:
            self._last_ok = self._clock.monotonic()
        return LeaseState.HELD if self._held else LeaseState.LOST

    def _drop(self) -> None:
        conn, self._conn = self._conn, None
        if conn is not None:
            try:
                conn.close()
            except Exception:
                log.debug("closing a dead lease connection failed", exc_info=True)

    def release(self) -> None:
        if self._held and self._conn is not None and not self._conn.closed:
            try:
                self._conn.execute("SELECT pg_advisory_unlock(%s)", (self.key,))
            except Exception:
                log.debug("advisory unlock failed; closing the session frees it", exc_info=True)
        self._held = False
        self._drop()


def open_lease(
    db_url: str | None,
    *,
    site: str,
    bus: str,
    port: str,
    data_dir: Path,
    standby: bool = False,
    clock: Clock | None = None,
) -> FileLease | PgLease:
    """The lease kind that fits the database: advisory lock on PostgreSQL, else a file lock.

    The lock file lives next to a SQLite database file, otherwise in ``data_dir``.
    ``standby`` marks a PostgreSQL session as a waiting standby until it takes the lock.
    """
    if db_url and db_url.startswith("postgresql"):
        return PgLease(db_url, site=site, bus=bus, port=port, standby=standby, clock=clock)
    directory = data_dir
    if db_url and db_url.startswith("sqlite"):
        from sqlalchemy.engine import make_url

        database = make_url(db_url).database
        if database and database != ":memory:" and not database.startswith("file::memory"):
            directory = Path(database).expanduser().resolve().parent
    return FileLease(directory, bus=bus, port=port, clock=clock)


def takeover_grace(leases: Iterable[Lease]) -> float:
    """How long a standby that took ``leases`` waits before it opens the ports.

    Only an advisory lease can be taken while its holder still runs (it lost only its
    link to the database); a file lock is freed when its holder has died.
    """
    return TAKEOVER_GRACE_S if any(isinstance(lease, PgLease) for lease in leases) else 0.0
