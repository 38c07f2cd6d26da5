"""The bus lines on both backends: what the engine notes is what a new process reads
with the bare driver before it loads anything (``scheduler.engine.earlyoff``)."""

from __future__ import annotations

import pytest

from scheduler.engine.earlyoff import Line, left_on
from scheduler.store import Database, Journal
from scheduler.testing import FakeClock


@pytest.fixture
def journal(db: Database, store_clock: FakeClock) -> Journal:
    return Journal(db, clock=store_clock)


def note(journal: Journal, bus: str, port: str, **timing: float) -> None:
    journal.record_line(
        bus,
        port=port,
        baud=int(timing.get("baud", 9600)),
        format="8E1",
        gap_s=timing.get("gap_s", 0.0),
        address_gap_s=timing.get("address_gap_s", 0.0),
        engine="host:42",
    )


def test_open_relays_are_read_with_the_line_their_bus_was_driven_on(
    db_url: str, journal: Journal, store_clock: FakeClock
) -> None:
    now = store_clock.now()
    note(journal, "main", "/dev/ttyUSB0", gap_s=0.002, address_gap_s=0.05)
    note(journal, "yard", "socket://10.0.0.5:4001", baud=19200)
    journal.record_on("main", 1, 3, since=now, tag="wash")
    journal.record_on("main", 1, 2, since=now, tag="wipe")
    journal.record_on("yard", 7, 1, since=now, tag="lights")
    journal.record_on("yard", 8, 1, since=now, tag="lights")
    journal.record_off("yard", 8, 1, at=now)  # switched off: not read
    journal.record_on("gone", 1, 3, since=now, tag="wash")  # no line noted: not read
    assert left_on(db_url) == {
        Line("main", "/dev/ttyUSB0", 9600, "8E1", 0.002, 0.05): [(1, 2), (1, 3)],
        Line("yard", "socket://10.0.0.5:4001", 19200, "8E1", 0.0, 0.0): [(7, 1)],
    }


def test_a_bus_s_line_noted_again_replaces_the_last(db_url: str, journal: Journal) -> None:
    note(journal, "main", "/dev/ttyUSB0")
    note(journal, "main", "/dev/ttyUSB1")
    journal.record_on("main", 1, 3, since=FakeClock().now(), tag="wash")
    assert [line.port for line in left_on(db_url)] == ["/dev/ttyUSB1"]


def test_no_open_relays_read_nothing(db_url: str, journal: Journal) -> None:
    note(journal, "main", "/dev/ttyUSB0")
    assert left_on(db_url) == {}
