"""The relay OFFs a new process sends first: what it reads, where it sends, under which lease.

The line is a real pty (what ``bbv simulate --port pty`` serves), read from its master
side; the database is a SQLite file written through the store, as the engine writes it.
"""

from __future__ import annotations

import contextlib
import logging
import os
import subprocess
import sys
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path

import pytest
from sqlalchemy.engine import make_url

from scheduler.bus.lease import FileLease, host_lock_dir, line_key
from scheduler.bus.place import BusPlace
from scheduler.engine import earlyoff
from scheduler.engine.earlyoff import Line, left_on, sqlite_path, switch_off
from scheduler.errors import LeaseHeldError
from scheduler.protocol import AuxOff, Frame, FrameReader, decode
from scheduler.store import Journal, open_database
from scheduler.store import db as store_db

AT = datetime(2026, 3, 1, 12, 0, tzinfo=UTC)


@pytest.fixture
def pty() -> Iterator[tuple[int, str]]:
    master, slave = os.openpty()
    os.set_blocking(master, False)
    yield master, os.ttyname(slave)
    for fd in (slave, master):
        with contextlib.suppress(OSError):
            os.close(fd)


@pytest.fixture(autouse=True)
def lock_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    where = tmp_path / "locks"
    where.mkdir()
    monkeypatch.setenv("BBV_LOCK_DIR", str(where))
    return where


def received(master: int) -> list[tuple[int, object]]:
    """(address, command) of every frame on the line so far."""
    data = b""
    with contextlib.suppress(BlockingIOError):
        while chunk := os.read(master, 4096):
            data += chunk
    reader = FrameReader()
    frames = [item for item in reader.feed(data) if isinstance(item, Frame)]
    assert reader.skipped == 0, "garbage on the line"
    return [(frame.address, decode(frame)) for frame in frames]


def journal_with(
    url: str, port: str, relays: list[tuple[str, int, int]], site: str = "harbour"
) -> None:
    """The database as an engine of ``site`` on ``port`` leaves it when killed with those
    relays ON."""
    with open_database(url) as db:
        journal = Journal(db)
        for bus in sorted({bus for bus, _, _ in relays}):
            journal.record_line(
                BusPlace.of(site, bus, port),
                port=port,
                baud=9600,
                format="8N1",
                gap_s=0.0,
                address_gap_s=0.05,
                engine="host:1",
                at=AT,
            )
        for bus, address, aux in relays:
            journal.record_on(BusPlace.of(site, bus, port), address, aux, since=AT, tag="wash")


def test_the_journal_s_relays_go_off_on_their_line_under_its_lease(
    tmp_path: Path, pty: tuple[int, str]
) -> None:
    master, port = pty
    url = f"sqlite:///{tmp_path / 'bbv.sqlite'}"
    journal_with(url, port, [("main", 1, 3), ("main", 1, 2), ("main", 4, 3)])
    early = switch_off(url, data_dir=tmp_path)
    try:
        # In the arbiter's order: camera 4's OFF goes while camera 1's address gap runs.
        assert received(master) == [(1, AuxOff(2)), (4, AuxOff(3)), (1, AuxOff(3))]
        assert early.sent == {line_key(port): [(1, 2), (1, 3), (4, 3)]}
        # Still held: no other engine can take the line before this one starts.
        with pytest.raises(LeaseHeldError, match="driven by another engine"):
            FileLease(host_lock_dir(), bus="main", port=port).acquire()
        lease = early.take(port)
        assert lease is not None and early.leases == {}
    finally:
        early.release()
    assert lease is not None
    lease.release()
    FileLease(host_lock_dir(), bus="main", port=port).acquire()


def test_a_line_driven_by_another_engine_is_left_to_it_and_nothing_is_sent(
    tmp_path: Path, pty: tuple[int, str], caplog: pytest.LogCaptureFixture
) -> None:
    # One database may keep several sites: another engine's line is not this one's to
    # touch, nor a reason to fail here (the engine's own lease says if it is its own).
    master, port = pty
    url = f"sqlite:///{tmp_path / 'bbv.sqlite'}"
    journal_with(url, port, [("main", 1, 3)])
    other = FileLease(host_lock_dir(), bus="main", port=port)
    other.acquire()
    try:
        with caplog.at_level(logging.DEBUG, logger="scheduler.engine.earlyoff"):
            early = switch_off(url, data_dir=tmp_path)
        assert early.leases == {} and early.sent == {}, "nothing held, nothing sent"
        assert received(master) == []
        assert "is driven by another engine" in caplog.text
        with pytest.raises(LeaseHeldError):
            FileLease(host_lock_dir(), bus="main", port=port).acquire()  # still the other's
    finally:
        other.release()


def test_a_port_that_does_not_open_is_left_to_the_engine(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    url = f"sqlite:///{tmp_path / 'bbv.sqlite'}"
    port = str(tmp_path / "no-such-tty")
    journal_with(url, port, [("main", 1, 3)])
    with caplog.at_level(logging.WARNING, logger="scheduler.engine.earlyoff"):
        early = switch_off(url, data_dir=tmp_path)
    try:
        assert early.sent == {}
        assert "bus main: port" in caplog.text and "did not open" in caplog.text
        assert set(early.leases) == {line_key(port)}, "the line stays this engine's"
    finally:
        early.release()


def test_leases_of_buses_gone_or_moved_are_let_go(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'bbv.sqlite'}"
    ports = {name: str(tmp_path / f"tty-{name}") for name in ("a", "b", "c")}
    with open_database(url) as db:
        journal = Journal(db)
        for name, port in ports.items():
            place = BusPlace.of("harbour", name, port)
            journal.record_line(
                place, port=port, baud=9600, format="8N1", gap_s=0, address_gap_s=0, engine="e"
            )
            journal.record_on(place, 1, 3, since=AT, tag="wash")
    early = switch_off(url, data_dir=tmp_path)
    try:
        assert set(early.leases) == {line_key(port) for port in ports.values()}
        # a: kept; b: now on another port; c: no longer in the site.
        early.keep([ports["a"], str(tmp_path / "tty-new")])
        assert set(early.leases) == {line_key(ports["a"])}
        FileLease(host_lock_dir(), bus="b", port=ports["b"]).acquire()
        FileLease(host_lock_dir(), bus="c", port=ports["c"]).acquire()
        assert early.take(str(tmp_path / "elsewhere")) is None, "another line"
        taken = early.take(ports["a"])
        assert taken is not None
        taken.release()
    finally:
        early.release()


def test_in_process_lines_and_entries_without_a_line_are_left_to_the_engine(
    tmp_path: Path,
) -> None:
    url = f"sqlite:///{tmp_path / 'bbv.sqlite'}"
    journal_with(url, "sim://main", [("main", 1, 3)])
    with open_database(url) as db:
        Journal(db).record_on(BusPlace.of("harbour", "unnoted", "sim://x"), 1, 3, since=AT, tag="w")
    assert set(left_on(url)) == {
        Line("sim://main", "harbour", "main", "sim://main", 9600, "8N1", 0.0, 0.05)
    }
    early = switch_off(url, data_dir=tmp_path)
    assert (early.leases, early.sent) == ({}, {})


@pytest.mark.parametrize(
    "url",
    [
        "sqlite:///bbv.sqlite",  # relative to the working directory
        "sqlite:////srv/bbv/bbv.sqlite",  # absolute
        "sqlite:////srv/bbv/b%20v.sqlite",  # escaped: SQLAlchemy unquotes the path
        "sqlite:////srv/bbv/bbv.sqlite?timeout=3",  # options are not part of the path
        "sqlite+pysqlite:////srv/bbv.sqlite",  # the driver named
    ],
)
def test_a_sqlite_url_names_the_file_sqlalchemy_opens(url: str) -> None:
    assert sqlite_path(url) == make_url(url).database


@pytest.mark.parametrize(
    "url",
    [
        "sqlite://",  # in memory: nothing survives a process
        "sqlite:///:memory:",
        "postgresql+psycopg://bbv@db/site",  # not a file at all
    ],
)
def test_urls_with_no_file_name_none(url: str) -> None:
    assert sqlite_path(url) is None


def test_the_url_is_the_one_the_engine_opens(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    assert (earlyoff.ENV_VAR, earlyoff.APP_NAME, earlyoff.DEFAULT_FILE) == (
        store_db.ENV_VAR,
        store_db.APP_NAME,
        store_db.DEFAULT_FILE,
    )
    assert earlyoff.resolve_url("sqlite:///x.sqlite") == store_db.resolve_url("sqlite:///x.sqlite")
    monkeypatch.setenv("BBV_DB", "sqlite:///from-env.sqlite")
    assert earlyoff.resolve_url(None) == store_db.resolve_url(None)
    monkeypatch.delenv("BBV_DB")
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path))
    assert earlyoff.resolve_url(None) is None, "no default file yet: nothing to read"
    default = store_db.resolve_url(None)  # creates the directory, as the engine does
    Path(str(sqlite_path(default))).touch()
    assert earlyoff.resolve_url(None) == default


def test_a_database_that_cannot_tell_yields_nothing_and_is_left_alone(tmp_path: Path) -> None:
    missing = tmp_path / "none.sqlite"
    assert left_on(f"sqlite:///{missing}") == {}
    assert not missing.exists(), "reading must not create the file"
    from scheduler.store import schema

    url = f"sqlite:///{tmp_path / 'old.sqlite'}"
    with open_database(url) as db:
        schema.downgrade(db, "0001")  # before bus_lines existed
    assert left_on(url) == {}


def test_the_early_path_imports_none_of_the_engine_s_heavy_modules() -> None:
    # What `bbv run` imports before its OFFs: the CLI and its run command, the daemon
    # module, and what switch_off imports to read, lease and send.
    probe = (
        "import sys\n"
        "from scheduler.cli import build_parser\n"
        "build_parser('run')\n"
        "import scheduler.engine.daemon, scheduler.engine.earlyoff, sqlite3, platformdirs\n"
        "import scheduler.bus.lease, scheduler.bus.arbiter, scheduler.protocol\n"
        "heavy = {'sqlalchemy', 'pydantic', 'apscheduler', 'rich', 'yaml', 'alembic',\n"
        "         'http.server', 'urllib.request', 'scheduler.tour', 'scheduler.store',\n"
        "         'scheduler.engine.control', 'scheduler.engine.runtime'}\n"
        # The duration grammar (for the command line's flags) is pure and imports
        # nothing: the one module of the tour package allowed here.
        "light = {'scheduler.tour', 'scheduler.tour.duration'}\n"
        "print(sorted(m for m in sys.modules if m not in light and any(\n"
        "    m == h or m.startswith(h + '.') for h in heavy)))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", probe], check=False, capture_output=True, text=True
    )
    assert (done.returncode, done.stdout) == (0, "[]\n"), done.stderr


def test_two_sites_buses_of_one_name_get_their_offs_on_their_own_lines(tmp_path: Path) -> None:
    # One database, two sites, a bus "main" each on a line of its own; the one noted last
    # must not take the other's relays onto its line.
    url = f"sqlite:///{tmp_path / 'bbv.sqlite'}"
    ptys = []
    for _ in range(2):
        master, slave = os.openpty()
        os.set_blocking(master, False)
        ptys.append((master, slave, os.ttyname(slave)))
    try:
        (north, _, north_port), (south, _, south_port) = ptys
        journal_with(url, north_port, [("main", 1, 3)], site="north")
        journal_with(url, south_port, [("main", 2, 1)], site="south")
        early = switch_off(url, data_dir=tmp_path)
        try:
            assert received(north) == [(1, AuxOff(3))]
            assert received(south) == [(2, AuxOff(1))]
            assert set(early.leases) == {line_key(north_port), line_key(south_port)}
        finally:
            early.release()
    finally:
        for master, slave, _ in ptys:
            os.close(slave)
            os.close(master)


def test_lines_another_host_noted_are_left_to_it(tmp_path: Path, pty: tuple[int, str]) -> None:
    # Two hosts may spell two wires alike (a device path, one private address on two
    # site networks): what another host's engine left on is for it, or its standby.
    master, port = pty
    url = f"sqlite:///{tmp_path / 'bbv.sqlite'}"
    place = BusPlace.of("north", "main", port)
    with open_database(url) as db:
        journal = Journal(db)
        journal.record_line(
            place,
            port=port,
            baud=9600,
            format="8N1",
            gap_s=0,
            address_gap_s=0,
            engine="elsewhere:1",
            host="elsewhere",
        )
        journal.record_on(place, 1, 3, since=AT, tag="wash")
    early = switch_off(url, data_dir=tmp_path)
    assert (early.leases, early.sent) == ({}, {})
    assert received(master) == []
