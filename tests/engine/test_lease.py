"""One engine per bus: file lock (SQLite) and advisory lock (PostgreSQL)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from scheduler.bus.lease import (
    FileLease,
    LeaseState,
    PgLease,
    advisory_key,
    open_lease,
    wait_for,
)
from scheduler.errors import LeaseHeldError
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
    a.acquire()
    b.acquire()
    a.release()
    b.release()


@pytest.mark.parametrize(
    ("url", "where"),
    [
        ("sqlite:///{tmp}/db/site.db", "db"),  # next to the database file
        ("sqlite://", "data"),  # in-memory database: the data directory
        (None, "data"),  # no database at all
    ],
)
def test_the_lock_file_lives_next_to_the_sqlite_database(
    tmp_path: Path, url: str | None, where: str
) -> None:
    lease = open_lease(
        url.format(tmp=tmp_path) if url else None,
        site="s",
        bus="main",
        port="sim://main",
        data_dir=tmp_path / "data",
    )
    assert isinstance(lease, FileLease)
    assert lease.path.parent == tmp_path / where


def test_postgres_urls_get_an_advisory_lease(tmp_path: Path) -> None:
    lease = open_lease(
        "postgresql+psycopg://u@h/db", site="s", bus="b", port="socket://h:1", data_dir=tmp_path
    )
    assert isinstance(lease, PgLease)
    assert lease.key == advisory_key("s", "b")


def test_advisory_keys_are_stable_signed_64_bit_and_distinct() -> None:
    keys = {advisory_key(site, bus) for site in ("a", "b") for bus in ("main", "north")}
    assert len(keys) == 4
    assert all(-(2**63) <= k < 2**63 for k in keys)
    assert advisory_key("a", "main") == advisory_key("a", "main")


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
    # A site name per test so parallel runs and reruns never share a key.
    return f"test-{request.node.name}-{os.getpid()}"


@pytest.mark.pg
def test_a_second_advisory_lease_is_refused_naming_the_holder(
    pg_url: str, request: pytest.FixtureRequest
) -> None:
    site = _site(request)
    first = PgLease(pg_url, site=site, bus="main", port="socket://dev:4001")
    second = PgLease(pg_url, site=site, bus="main", port="socket://dev:4001")
    first.acquire()
    try:
        with pytest.raises(LeaseHeldError) as err:
            second.acquire()
        assert str(err.value) == (
            "bus main (socket://dev:4001) is driven by another engine "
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
    active = PgLease(pg_url, site=site, bus="main", port="socket://dev:4001")
    standby = PgLease(pg_url, site=site, bus="main", port="socket://dev:4001")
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

    lease = PgLease(pg_url, site=_site(request), bus="main", port="socket://dev:4001")
    lease.acquire()
    try:
        with psycopg.connect(libpq_conninfo(pg_url), autocommit=True) as admin:
            admin.execute("SELECT pg_terminate_backend(%s)", (lease._conn.info.backend_pid,))
        assert lease.check() is LeaseState.HELD
    finally:
        lease.release()


def test_an_unreachable_database_leaves_the_lease_uncertain() -> None:
    lease = PgLease(
        "postgresql+psycopg://nobody@127.0.0.1:1/none", site="s", bus="b", port="sim://b"
    )
    assert lease.check() is LeaseState.UNCERTAIN
