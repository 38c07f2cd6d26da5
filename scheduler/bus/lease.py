"""One engine per line: the lease an engine holds while it drives a bus.

Two masters on one RS422 line garble each other's frames, so an engine takes the
lease of each bus's *line* before it opens the port and keeps it until it has stopped.
A line is its port URL in one spelling (:func:`line_key`): a device path resolved
through its symlinks, a ``socket://`` or ``rfc2217://`` URL reduced to the TCP endpoint
of the device server (loopback names are this host), options dropped.

* On every host, an exclusive ``flock`` on ``bbv-line-...lock`` in the host's one lock
  directory (:func:`host_lock_dir`: ``$BBV_LOCK_DIR``, else ``/run/lock/bbv``, else
  ``/tmp/bbv-lines``, world-writable and sticky, its lock files open to every user), so
  two engines on one host exclude each other whatever their databases and users. The
  kernel drops it when the process dies, however it dies.
* With PostgreSQL (several hosts sharing a serial device server), also a session
  advisory lock, ``pg_try_advisory_lock(key)`` with ``key`` hashed from the line,
  held on a dedicated connection; the server drops it when that session ends. Two
  sites in one database naming one line exclude each other.
* A ``sim://`` line is a wire inside one process (``loop://`` too): engines in two
  processes never share one, so its lease is not the host's. It is keyed by the line
  next to the SQLite database (or in the data directory), or with PostgreSQL by site
  and line, so that two engines of one site and journal still exclude each other.

What no lease sees: engines on two hosts with two different databases driving one line
through a device server. Nothing they share holds a lock.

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
replaces to notice and fence. The host lock follows the advisory lock
(:class:`HostAndAdvisoryLease`): let go once the advisory lock may be lost, so that a
standby on the same host can take over a fenced engine too, and taken again with it.

Neither side hangs on a dead link: the lease sessions have server-side keepalives and
a client-side ``tcp_user_timeout``, so a check on a link that went silent fails within
seconds instead of waiting for TCP's retransmissions to give up.
"""

from __future__ import annotations

import enum
import fcntl
import hashlib
import ipaddress
import json
import logging
import os
import re
import socket
import threading
import urllib.parse
from collections.abc import Iterable, Mapping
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


# --- the line: one spelling per port ------------------------------------------------------

#: pyserial schemes whose line lives inside one process (a ``sim://`` wire, a loopback)
IN_PROCESS_SCHEMES = frozenset({"sim", "loop"})
# Raw TCP and RFC 2217 to one host:port reach one device-server port, so one line.
_TCP_SCHEMES = frozenset({"socket", "rfc2217"})
_LOOPBACK_NAMES = frozenset({"localhost", "localhost.localdomain", "ip6-localhost", "ip6-loopback"})


def line_key(port: str, *, host: str | None = None, resolve: bool = True) -> str:
    """The line a port URL names, in one spelling.

    * a device path is resolved through its symlinks (``/dev/serial/by-id/...`` and
      the ``/dev/ttyUSB0`` it points at are one line), as is ``spy://PATH``; with
      ``resolve`` False it is only normalised (``..``, a trailing slash): the spelling
      that names one line from one start to the next, which the relay journal keeps
      (``/dev/ttyUSB0`` may be another adapter after a reboot, its ``by-id`` name not);
    * ``socket://`` and ``rfc2217://`` become ``tcp://HOST:PORT``: host lower-cased,
      an IP address in its short form (an IPv4-mapped IPv6 address as IPv4), every
      loopback name and address (``localhost``, ``127.0.0.0/8``, ``::1``) and this
      host's own name as ``host`` (this host's name unless given), path and options
      (``?logging=debug``, ``?timeout=3``) dropped;
    * ``sim://NAME?addresses=...`` is ``sim://NAME``;
    * any other URL has its scheme lower-cased and trailing slashes dropped;

    and surrounding whitespace goes. Host names are not looked up: ``socket://cctv1``
    and ``socket://10.0.0.5`` stay two spellings even when one is the other.
    """
    text = port.strip()
    scheme, sep, rest = text.partition("://")
    if not sep:
        if not text:
            return text
        return os.path.realpath(text) if resolve else os.path.normpath(text)
    scheme = scheme.lower()
    if scheme == "spy":
        return line_key(rest.partition("?")[0], host=host, resolve=resolve)
    if scheme in _TCP_SCHEMES:
        return _tcp_key(rest, host)
    if scheme in IN_PROCESS_SCHEMES:
        name = urllib.parse.urlsplit(f"x://{rest}").netloc
        return f"{scheme}://{name}" if name or scheme == "loop" else f"{scheme}://default"
    return f"{scheme}://{rest.rstrip('/')}"


def in_process(line: str) -> bool:
    """Whether ``line`` (a :func:`line_key`) is a wire inside one process."""
    return line.partition("://")[0] in IN_PROCESS_SCHEMES


def _tcp_key(rest: str, host: str | None) -> str:
    parts = urllib.parse.urlsplit(f"//{rest}")
    try:
        port = parts.port
    except ValueError:
        port = None
    name = (parts.hostname or "").rstrip(".")
    if not name or port is None:
        # Not HOST:PORT: the port will not open either; keep the text as its key.
        return f"tcp://{rest.partition('?')[0].rstrip('/').lower()}"
    return f"tcp://{_host_key(name, host)}:{port}"


def _host_key(name: str, host: str | None) -> str:
    me = (host or socket.gethostname()).lower().rstrip(".")
    try:
        addr = ipaddress.ip_address(name)
    except ValueError:
        if name in _LOOPBACK_NAMES or name in (me, me.partition(".")[0]):
            return me
        return name
    if isinstance(addr, ipaddress.IPv6Address) and addr.ipv4_mapped is not None:
        addr = addr.ipv4_mapped
    if addr.is_loopback:
        # 127.0.0.1 on another host is another line: this host's name keeps their
        # advisory keys apart (and names the line as other hosts reach it).
        return me
    return f"[{addr}]" if addr.version == 6 else str(addr)


# --- file lock (one host) -----------------------------------------------------------------

#: names the host's lock directory, overriding the search (tests, unusual hosts)
LOCK_DIR_ENV = "BBV_LOCK_DIR"
# Searched in order. /run/lock is the FHS place for lock files and is world-writable on
# Linux; /tmp, not tempfile.gettempdir(), because $TMPDIR differs per user (macOS) and
# the directory must be one for every user of the host.
HOST_LOCK_DIRS = (Path("/run/lock/bbv"), Path("/tmp/bbv-lines"))
_SHARED_DIR_MODE = 0o1777  # every user creates lock files, none removes another's
_SHARED_FILE_MODE = 0o666  # every user's engine opens (and so locks) every lock file


def host_lock_dir(environ: Mapping[str, str] | None = None) -> Path:
    """The directory of this host's line locks, created sticky and world-writable.

    ``$BBV_LOCK_DIR`` if set, else the first of :data:`HOST_LOCK_DIRS` this user can
    write to. Raises :class:`LeaseHeldError` if there is none.
    """
    override = (os.environ if environ is None else environ).get(LOCK_DIR_ENV, "").strip()
    if override:
        return Path(override).expanduser()
    tried = []
    for candidate in HOST_LOCK_DIRS:
        reason = _make_shared_dir(candidate)
        if reason is None:
            return candidate
        tried.append(f"{candidate} ({reason})")
    raise LeaseHeldError(
        f"no directory for the line locks of this host: {'; '.join(tried)}; "
        f"set {LOCK_DIR_ENV} to one every engine of this host can write to"
    )


def _make_shared_dir(path: Path) -> str | None:
    """Why ``path`` cannot be the host's lock directory, or None once it can."""
    try:
        path.mkdir(mode=_SHARED_DIR_MODE)
    except FileExistsError:
        pass
    except OSError as err:
        return err.strerror or str(err)
    else:
        os.chmod(path, _SHARED_DIR_MODE)  # mkdir's mode went through the umask
    try:
        info = path.lstat()
    except OSError as err:
        return err.strerror or str(err)
    if not path.is_dir() or path.is_symlink():
        # A symlink in /tmp could lead the locks to a directory someone else empties.
        return "not a directory"
    if not os.access(path, os.W_OK | os.X_OK):
        return "not writable by this user"
    if info.st_uid == os.geteuid() and info.st_mode & 0o7777 != _SHARED_DIR_MODE:
        os.chmod(path, _SHARED_DIR_MODE)
    elif info.st_mode & 0o7777 != _SHARED_DIR_MODE:
        log.warning(
            "lock directory %s is not world-writable: engines of other users may not "
            "see this one's line locks",
            path,
        )
    return None


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_")[:40] or "line"


class FileLease:
    """An exclusive ``flock`` on ``<directory>/bbv-line-<line>-<hash of line>.lock``.

    The file names the line (:func:`line_key`), not the bus: two buses of two sites on
    one line share it. ``shared`` makes the file open to every user (the host's
    directory); otherwise it is the user's own, as a SQLite database's neighbour.
    """

    def __init__(
        self,
        directory: Path,
        *,
        bus: str,
        port: str,
        clock: Clock | None = None,
        shared: bool = False,
    ) -> None:
        self.bus, self.port = bus, port
        self.line = line_key(port)
        self._clock: Clock = clock or SystemClock()
        self._shared = shared
        digest = hashlib.blake2b(self.line.encode(), digest_size=6).hexdigest()
        self.path = directory / f"bbv-line-{_slug(self.line)}-{digest}.lock"
        self._fd: int | None = None
        self._writable = False

    @property
    def held(self) -> bool:
        return self._fd is not None

    def _open(self) -> tuple[int, bool]:
        """The lock file's descriptor, and whether it is open for writing."""
        flags = os.O_CLOEXEC | os.O_NOFOLLOW
        while True:
            # Open an existing file without O_CREAT: in a sticky world-writable
            # directory, Linux's fs.protected_regular refuses O_CREAT on another user's
            # file even when its mode lets us write it.
            try:
                return os.open(self.path, flags | os.O_RDWR), True
            except FileNotFoundError:
                pass
            except PermissionError:
                # Another user's file we may not write: flock works on a read-only
                # descriptor, only the holder's line cannot be written.
                return os.open(self.path, flags | os.O_RDONLY), False
            try:
                fd = os.open(self.path, flags | os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:
                continue  # another engine created it meanwhile: open that one
            if self._shared:
                os.fchmod(fd, _SHARED_FILE_MODE)  # past the umask
            return fd, True

    def acquire(self) -> None:
        if self._fd is not None:
            return
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd, writable = self._open()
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
        if writable:
            me = _me()
            info = {
                "pid": me.pid,
                "host": me.host,
                "bus": self.bus,
                "port": self.port,
                "line": self.line,
                "since": self._clock.now().isoformat(timespec="seconds"),
            }
            # Written under the lock so a refused engine can name who holds it.
            os.ftruncate(fd, 0)
            os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
        self._fd, self._writable = fd, writable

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
            if self._writable:
                os.ftruncate(self._fd, 0)
        finally:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None


# --- advisory lock (PostgreSQL, several hosts) --------------------------------------------


def advisory_scope(port: str, *, site: str) -> str:
    """What the advisory lock of ``port`` is keyed by: its line, whatever the site; a
    line inside one process (``sim://``) is one per site and line."""
    line = line_key(port)
    return f"site {site} {line}" if in_process(line) else line


def advisory_key(scope: str) -> int:
    """The signed 64-bit advisory-lock key of ``scope`` (see :func:`advisory_scope`)."""
    digest = hashlib.blake2b(f"bbv-line\0{scope}".encode(), digest_size=8).digest()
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
    """``pg_try_advisory_lock`` held on a dedicated connection to the site database,
    keyed by the line (:func:`advisory_scope`).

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
        self.scope = advisory_scope(port, site=site)
        self.key = advisory_key(self.scope)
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

    def show_waiting(self) -> None:
        """Connect, so that a waiting standby is seen by the holder before it tries the
        lock itself (:class:`HostAndAdvisoryLease` tries the host lock first)."""
        if self._waiting and (self._conn is None or self._conn.closed):
            try:
                self._conn = self._connect()
            except DatabaseUnavailableError as err:
                log.debug("standby: %s", err)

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


# --- both: a line on PostgreSQL ------------------------------------------------------------


class HostAndAdvisoryLease:
    """The host's file lock and the database's advisory lock of one line, both.

    The file lock is taken first and kept while the advisory lock is ours; it is let
    go when a check answers CONTESTED or LOST (the engine fences or stops then, and a
    standby on this host may take over like one elsewhere, after the same grace) and
    taken again when the advisory lock is: if another engine of this host took the
    line meanwhile, the check answers LOST.
    """

    def __init__(self, host: FileLease, advisory: PgLease) -> None:
        self.host, self.advisory = host, advisory
        self.bus, self.port = advisory.bus, advisory.port

    @property
    def standby_seen(self) -> bool:
        return self.advisory.standby_seen

    def acquire(self) -> None:
        try:
            self.host.acquire()
        except LeaseHeldError:
            self.advisory.show_waiting()
            raise
        try:
            self.advisory.acquire()
        except BaseException:
            self.host.release()
            raise

    def check(self) -> LeaseState:
        state = self.advisory.check()
        if state is LeaseState.HELD and not self.host.held:
            try:
                self.host.acquire()
            except LeaseHeldError as err:
                log.warning("bus %s: the advisory lock is ours again, but %s", self.bus, err)
                self.advisory.release()
                return LeaseState.LOST
        elif state in (LeaseState.CONTESTED, LeaseState.LOST):
            self.host.release()
        return state

    def release(self) -> None:
        try:
            self.advisory.release()
        finally:
            self.host.release()


def open_lease(
    db_url: str | None,
    *,
    site: str,
    bus: str,
    port: str,
    data_dir: Path,
    standby: bool = False,
    clock: Clock | None = None,
) -> FileLease | PgLease | HostAndAdvisoryLease:
    """The lease of ``port``'s line that fits the database.

    A line outside the process gets the host's file lock (:func:`host_lock_dir`), and
    with PostgreSQL the advisory lock too. A ``sim://`` line gets the advisory lock
    alone with PostgreSQL, else a file lock next to a SQLite database file, or in
    ``data_dir``. ``standby`` marks a PostgreSQL session as a waiting standby until it
    takes the lock.
    """
    pg_url = db_url if db_url and db_url.startswith("postgresql") else None
    advisory = (
        PgLease(pg_url, site=site, bus=bus, port=port, standby=standby, clock=clock)
        if pg_url
        else None
    )
    if not in_process(line_key(port)):
        host = FileLease(host_lock_dir(), bus=bus, port=port, clock=clock, shared=True)
        return HostAndAdvisoryLease(host, advisory) if advisory else host
    if advisory:
        return advisory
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
    link to the database); a file lock alone is freed when its holder has died.
    """
    advisory = (PgLease, HostAndAdvisoryLease)
    return TAKEOVER_GRACE_S if any(isinstance(lease, advisory) for lease in leases) else 0.0
