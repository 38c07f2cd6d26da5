"""One master per line: leases keyed by the line, in one place per host.

Two engines whose databases live in different folders (or different databases
altogether) still exclude each other when they name one line, however they spell it.
"""

from __future__ import annotations

import os
import re
import select
import shutil
import socket
import stat
import subprocess
import sys
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from scheduler.bus import lease as lease_module
from scheduler.bus.lease import (
    FileLease,
    HostAndAdvisoryLease,
    LeaseState,
    PgLease,
    advisory_key,
    advisory_scope,
    host_lock_dir,
    line_key,
    open_lease,
    wait_for,
)
from scheduler.errors import LeaseHeldError
from scheduler.testing import FakeClock

PG_URL = os.environ.get("BBV_TEST_PG_URL") or ""
HOST = "cctv1"  # this host's name, as the table's rows see it


@pytest.mark.parametrize(
    ("port", "line", "why"),
    [
        ("/dev/ttyUSB0", "/dev/ttyUSB0", "a device path is its own line"),
        ("  /dev/ttyUSB0 \n", "/dev/ttyUSB0", "whitespace around it goes"),
        ("/dev/../dev/ttyUSB0", "/dev/ttyUSB0", "resolved like the kernel would"),
        ("/dev/ttyUSB0/", "/dev/ttyUSB0", "a trailing slash goes"),
        ("spy:///dev/ttyUSB0?file=log.txt", "/dev/ttyUSB0", "pyserial's spy wraps the device"),
        ("socket://10.0.0.5:4001", "tcp://10.0.0.5:4001", "a device server's port"),
        ("SOCKET://10.0.0.5:4001", "tcp://10.0.0.5:4001", "the scheme lower-cased"),
        ("socket://10.0.0.5:4001/", "tcp://10.0.0.5:4001", "a trailing slash goes"),
        ("socket://10.0.0.5:04001", "tcp://10.0.0.5:4001", "the port is a number"),
        ("socket://10.0.0.5:4001?logging=debug", "tcp://10.0.0.5:4001", "options go"),
        ("rfc2217://10.0.0.5:4001", "tcp://10.0.0.5:4001", "RFC 2217 to one port: one line"),
        (
            "rfc2217://10.0.0.5:4001?ign_set_control&timeout=3",
            "tcp://10.0.0.5:4001",
            "RFC 2217 options go",
        ),
        ("socket://Cam-Server.Example.:4001", "tcp://cam-server.example:4001", "DNS spelling"),
        ("socket://[::ffff:10.0.0.5]:4001", "tcp://10.0.0.5:4001", "IPv4-mapped IPv6"),
        ("socket://[2001:DB8:0::1]:4001", "tcp://[2001:db8::1]:4001", "IPv6 in short form"),
        ("socket://localhost:5000", f"tcp://{HOST}:5000", "loopback is this host"),
        ("socket://127.0.0.1:5000", f"tcp://{HOST}:5000", "the same line as localhost"),
        ("socket://127.0.1.1:5000", f"tcp://{HOST}:5000", "all of 127/8 is this host"),
        ("socket://[::1]:5000", f"tcp://{HOST}:5000", "so is IPv6 loopback"),
        ("socket://CCTV1:5000", f"tcp://{HOST}:5000", "and this host's own name"),
        ("socket://cctv1.:5000", f"tcp://{HOST}:5000", "with the root's dot too"),
        ("socket://cctv2:5000", "tcp://cctv2:5000", "another host stays itself"),
        ("socket://10.0.0.5:4002", "tcp://10.0.0.5:4002", "another port, another line"),
        ("socket://10.0.0.5", "tcp://10.0.0.5", "no port: will not open; kept as text"),
        ("sim://yard", "sim://yard", "a simulated line is its name"),
        ("SIM://yard?addresses=1-8", "sim://yard", "whatever receivers it is given"),
        ("sim://", "sim://default", "no name: the default line"),
        ("loop://?logging=debug", "loop://", "pyserial's loopback"),
        ("hwgrep://0403:6001/", "hwgrep://0403:6001", "other URLs: scheme and slashes only"),
    ],
)
def test_line_key(port: str, line: str, why: str) -> None:
    assert line_key(port, host=HOST) == line, why


def test_a_device_is_one_line_whichever_symlink_names_it(tmp_path: Path) -> None:
    device = tmp_path / "ttyUSB0"
    device.touch()
    by_id = tmp_path / "serial" / "by-id" / "usb-FTDI_FT232R-if00-port0"
    by_id.parent.mkdir(parents=True)
    by_id.symlink_to(device)
    assert line_key(str(by_id)) == line_key(str(device)) == str(device.resolve())
    # The relay journal keeps the name the site gives: after a reboot ttyUSB0 may be
    # another adapter, while the by-id name still names this one.
    assert line_key(str(by_id), resolve=False) == str(by_id)
    assert line_key(f"{by_id.parent}/../by-id/{by_id.name}/", resolve=False) == str(by_id)
    assert line_key(f"spy://{by_id}?file=x", resolve=False) == str(by_id)


def test_loopback_is_this_hosts_name_by_default() -> None:
    me = socket.gethostname().lower()
    assert line_key("socket://localhost:5000") == f"tcp://{me}:5000"


@pytest.fixture
def lock_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The host's lock directory, in the test's own folder."""
    path = tmp_path / "host-locks"
    monkeypatch.setenv("BBV_LOCK_DIR", str(path))
    return path


def test_two_engines_with_databases_in_two_folders_exclude_each_other(
    tmp_path: Path, lock_dir: Path
) -> None:
    first = open_lease(
        f"sqlite:///{tmp_path / 'a' / 'site.db'}",
        site="north",
        bus="main",
        port="socket://localhost:5000",
        data_dir=tmp_path / "data-a",
    )
    second = open_lease(
        f"sqlite:///{tmp_path / 'b' / 'other.db'}",
        site="south",
        bus="yard",
        port=" SOCKET://127.0.0.1:5000/?logging=debug",
        data_dir=tmp_path / "data-b",
    )
    assert isinstance(first, FileLease) and isinstance(second, FileLease)
    assert first.path == second.path and first.path.parent == lock_dir
    first.acquire()
    try:
        with pytest.raises(LeaseHeldError) as err:
            second.acquire()
        assert str(err.value) == (
            "bus yard ( SOCKET://127.0.0.1:5000/?logging=debug) is driven by another "
            f"engine (pid {os.getpid()} on host {socket.gethostname()})"
        )
    finally:
        first.release()
    second.acquire()
    assert second.check() is LeaseState.HELD
    second.release()


def test_two_lines_of_one_device_server_do_not_conflict(tmp_path: Path, lock_dir: Path) -> None:
    a, b = (
        open_lease(None, site="s", bus="main", port=f"socket://10.0.0.5:{p}", data_dir=tmp_path)
        for p in (4001, 4002)
    )
    a.acquire()
    b.acquire()
    a.release()
    b.release()


def test_sim_lines_are_one_per_database_not_per_host(tmp_path: Path, lock_dir: Path) -> None:
    # A sim:// wire lives inside its process: two engines with two databases have two
    # wires, and a test run never blocks another on one host. One database, one wire.
    def sim_lease(folder: str) -> FileLease | PgLease | HostAndAdvisoryLease:
        url = f"sqlite:///{tmp_path / folder / 'site.db'}"
        return open_lease(url, site="s", bus="main", port="sim://main", data_dir=tmp_path)

    a, b, again = sim_lease("a"), sim_lease("b"), sim_lease("a")
    assert isinstance(a, FileLease) and a.path.parent == tmp_path / "a"
    a.acquire()
    b.acquire()
    with pytest.raises(LeaseHeldError):
        again.acquire()
    a.release()
    b.release()
    assert not lock_dir.exists(), "nothing in the host's directory"


def test_the_lock_directory_is_searched_and_made_open_to_every_user(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("BBV_LOCK_DIR", raising=False)
    (tmp_path / "a-file").touch()
    unusable = tmp_path / "a-file" / "bbv"  # its parent is not a directory
    fallback = tmp_path / "tmp" / "bbv-lines"
    fallback.parent.mkdir()
    monkeypatch.setattr(lease_module, "HOST_LOCK_DIRS", (unusable, fallback))
    old_umask = os.umask(0o077)  # a strict umask must not make the files private
    try:
        assert host_lock_dir() == fallback
        lease = FileLease(fallback, bus="main", port="/dev/ttyUSB0", shared=True)
        lease.acquire()
        lease.release()
    finally:
        os.umask(old_umask)
    assert stat.S_IMODE(fallback.stat().st_mode) == 0o1777, "sticky and world-writable"
    assert stat.S_IMODE(lease.path.stat().st_mode) == 0o666, "another user's engine opens it"


def test_no_usable_lock_directory_says_which_were_tried(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("BBV_LOCK_DIR", raising=False)
    (tmp_path / "a-file").touch()
    monkeypatch.setattr(lease_module, "HOST_LOCK_DIRS", (tmp_path / "a-file" / "bbv",))
    with pytest.raises(LeaseHeldError, match=r"no directory for the line locks .* BBV_LOCK_DIR"):
        host_lock_dir()


def test_the_environment_names_the_lock_directory() -> None:
    assert host_lock_dir({"BBV_LOCK_DIR": " /srv/locks "}) == Path("/srv/locks")


@pytest.mark.slow
def test_an_engine_in_another_process_with_another_database_holds_the_line(
    tmp_path: Path, lock_dir: Path
) -> None:
    code = (
        "import sys, pathlib\n"
        "from scheduler.bus.lease import open_lease\n"
        "lease = open_lease(sys.argv[1], site='north', bus='main',"
        " port='socket://localhost:5000', data_dir=pathlib.Path(sys.argv[2]))\n"
        "lease.acquire()\n"
        "print('held', flush=True)\n"
        "sys.stdin.read()\n"  # holds the line until the test closes its stdin
    )
    child = subprocess.Popen(
        [sys.executable, "-c", code, f"sqlite:///{tmp_path / 'a' / 'site.db'}", str(tmp_path)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert child.stdout is not None and child.stdout.readline().strip() == "held"
        mine = open_lease(
            f"sqlite:///{tmp_path / 'b' / 'site.db'}",
            site="south",
            bus="main",
            port="socket://127.0.0.1:5000",
            data_dir=tmp_path,
        )
        with pytest.raises(LeaseHeldError, match=f"pid {child.pid} on host"):
            mine.acquire()
        assert child.stdin is not None
        child.stdin.close()
        assert child.wait(timeout=10) == 0
        mine.acquire()
        mine.release()
    finally:
        child.kill()
        child.wait(timeout=5)


@pytest.fixture
def shared_base() -> Iterator[Path]:
    """A folder another user can reach (pytest's tmp_path is private to its user)."""
    base = Path(tempfile.mkdtemp(prefix="bbv-lease-test-"))
    base.chmod(0o755)
    yield base
    shutil.rmtree(base)


@pytest.mark.skipif(
    not hasattr(os, "fork") or os.geteuid() != 0, reason="needs root to be a second user"
)
def test_an_engine_of_another_user_holds_the_line(
    shared_base: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("BBV_LOCK_DIR", raising=False)
    monkeypatch.setattr(lease_module, "HOST_LOCK_DIRS", (shared_base / "bbv-lines",))
    port = "socket://10.0.0.5:4001"
    mine = open_lease(None, site="s", bus="main", port=port, data_dir=shared_base)
    mine.acquire()  # made by root: the lock file is root's from now on
    mine.release()
    held_r, held_w = os.pipe()
    done_r, done_w = os.pipe()
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child: another user's engine
        try:
            os.setgid(65534)
            os.setuid(65534)
            theirs = open_lease(None, site="t", bus="yard", port=port, data_dir=shared_base)
            theirs.acquire()
            os.write(held_w, b"held")
            os.read(done_r, 1)
        finally:
            os._exit(0)
    try:
        ready, _, _ = select.select([held_r], [], [], 10)
        assert ready and os.read(held_r, 4) == b"held", "the other user took the line"
        with pytest.raises(LeaseHeldError, match=f"pid {pid} on host"):
            mine.acquire()
    finally:
        os.write(done_w, b"x")
        os.waitpid(pid, 0)
        for fd in (held_r, held_w, done_r, done_w):
            os.close(fd)
    mine.acquire()
    mine.release()


# --- PostgreSQL: the advisory lock is the line's too ----------------------------------------


def test_advisory_keys_name_the_line_not_the_site() -> None:
    def key(port: str, site: str) -> int:
        return advisory_key(advisory_scope(port, site=site))

    assert key("socket://10.0.0.5:4001", "north") == key("rfc2217://10.0.0.5:4001/", "south")
    assert key("socket://10.0.0.5:4001", "north") != key("socket://10.0.0.5:4002", "north")
    # A simulated line is inside each engine's process: one per site, as before.
    assert key("sim://main", "north") != key("sim://main", "south")
    assert key("sim://main", "north") == key("sim://main?addresses=1-4", "north")
    assert all(-(2**63) <= key(p, "s") < 2**63 for p in ("sim://a", "/dev/ttyS0"))


def test_postgres_gets_the_hosts_lock_and_the_advisory_lock(tmp_path: Path, lock_dir: Path) -> None:
    url = "postgresql+psycopg://u@h/db"
    real = open_lease(url, site="s", bus="b", port="socket://h:1", data_dir=tmp_path)
    assert isinstance(real, HostAndAdvisoryLease)
    assert real.host.path.parent == lock_dir
    assert real.advisory.key == advisory_key("tcp://h:1")
    sim = open_lease(url, site="s", bus="b", port="sim://b", data_dir=tmp_path)
    assert isinstance(sim, PgLease), "a sim line needs no host lock"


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


def _line(request: pytest.FixtureRequest) -> str:
    # A line per test so parallel runs and reruns never share a key.
    name = re.sub(r"[^a-z0-9]+", "-", request.node.name.lower()).strip("-")[:40]
    return f"socket://{name}-{os.getpid()}.test:4001"


@pytest.mark.pg
def test_two_sites_in_one_database_naming_one_line_exclude_each_other(
    pg_url: str, request: pytest.FixtureRequest
) -> None:
    line = _line(request)
    north = PgLease(pg_url, site="north", bus="main", port=line)
    south = PgLease(pg_url, site="south", bus="yard", port=line.upper() + "/")
    north.acquire()
    try:
        with pytest.raises(LeaseHeldError, match=f"pid {os.getpid()} on host"):
            south.acquire()
        assert north.check() is LeaseState.HELD
    finally:
        north.release()
    south.acquire()
    south.release()


@pytest.mark.pg
def test_engines_with_postgres_and_sqlite_on_one_host_exclude_each_other(
    pg_url: str, request: pytest.FixtureRequest, tmp_path: Path, lock_dir: Path
) -> None:
    line = _line(request)
    pg = open_lease(pg_url, site="north", bus="main", port=line, data_dir=tmp_path)
    lite = open_lease(
        f"sqlite:///{tmp_path / 'site.db'}", site="south", bus="main", port=line, data_dir=tmp_path
    )
    pg.acquire()
    try:
        with pytest.raises(LeaseHeldError, match=f"pid {os.getpid()} on host"):
            lite.acquire()
    finally:
        pg.release()
    lite.acquire()
    try:
        with pytest.raises(LeaseHeldError):
            pg.acquire()
        other_host = PgLease(pg_url, site="north", bus="main", port=line)
        other_host.acquire()  # the advisory lock was let go with the host's
        other_host.release()
    finally:
        lite.release()


@pytest.mark.pg
def test_a_standby_on_the_same_host_takes_over_when_the_holders_session_ends(
    pg_url: str, request: pytest.FixtureRequest, tmp_path: Path, lock_dir: Path
) -> None:
    import psycopg

    from scheduler.bus.lease import libpq_conninfo

    line = _line(request)
    active = open_lease(pg_url, site="north", bus="main", port=line, data_dir=tmp_path)
    standby = open_lease(
        pg_url, site="south", bus="main", port=line, data_dir=tmp_path, standby=True
    )
    assert isinstance(active, HostAndAdvisoryLease)
    active.acquire()
    try:
        with pytest.raises(LeaseHeldError):
            standby.acquire()  # refused by the host lock, and seen waiting all the same
        assert active.check() is LeaseState.HELD and active.standby_seen
        backend = active.advisory._conn.info.backend_pid
        with psycopg.connect(libpq_conninfo(pg_url), autocommit=True) as admin:
            admin.execute("SELECT pg_terminate_backend(%s)", (backend,))
        assert active.check() is LeaseState.CONTESTED, "it fences, and lets the host lock go"
        assert wait_for(standby, threading.Event(), FakeClock(autojump=True), poll_s=0.1)
        assert active.check() is LeaseState.LOST, "the old holder learns it lost the bus"
    finally:
        standby.release()
        active.release()


@pytest.mark.pg
def test_a_holder_whose_line_was_taken_on_its_host_meanwhile_has_lost_it(
    pg_url: str, request: pytest.FixtureRequest, tmp_path: Path, lock_dir: Path
) -> None:
    from .test_lease import Link

    line = _line(request)
    link = Link(pg_url)
    active = open_lease(link.url, site="north", bus="main", port=line, data_dir=tmp_path)
    standby = open_lease(
        pg_url, site="north", bus="main", port=line, data_dir=tmp_path, standby=True
    )
    lite = open_lease(
        f"sqlite:///{tmp_path / 'site.db'}", site="south", bus="main", port=line, data_dir=tmp_path
    )
    assert isinstance(active, HostAndAdvisoryLease)
    active.acquire()
    try:
        with pytest.raises(LeaseHeldError):
            standby.acquire()
        assert active.check() is LeaseState.HELD and active.standby_seen
        link.cut()
        assert active.check() is LeaseState.CONTESTED
        lite.acquire()  # an engine of this host took the line while the holder was fenced
        link.restore()
        assert active.check() is LeaseState.LOST
        other = PgLease(pg_url, site="north", bus="main", port=line)
        other.acquire()  # the holder let its advisory lock go too
        other.release()
    finally:
        lite.release()
        standby.release()
        active.release()
