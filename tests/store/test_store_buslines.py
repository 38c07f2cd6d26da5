"""The bus lines on both backends: what the engine notes is what a new process reads
with the bare driver before it loads anything (``scheduler.engine.earlyoff``)."""

from __future__ import annotations

import socket

import pytest

from scheduler.bus.place import BusPlace
from scheduler.engine.earlyoff import Line, left_on
from scheduler.store import Database, Journal
from scheduler.testing import FakeClock

ME = socket.gethostname()


@pytest.fixture
def journal(db: Database, store_clock: FakeClock) -> Journal:
    return Journal(db, clock=store_clock)


def at(bus: str, port: str, site: str = "north") -> BusPlace:
    return BusPlace.of(site, bus, port)


def note(
    journal: Journal, place: BusPlace, port: str, host: str | None = None, **timing: float
) -> None:
    journal.record_line(
        place,
        port=port,
        baud=int(timing.get("baud", 9600)),
        format="8E1",
        gap_s=timing.get("gap_s", 0.0),
        address_gap_s=timing.get("address_gap_s", 0.0),
        engine="host:42",
        host=host,
    )


def test_open_relays_are_read_with_the_line_their_bus_was_driven_on(
    db_url: str, journal: Journal, store_clock: FakeClock
) -> None:
    now = store_clock.now()
    main, yard = at("main", "/dev/ttyUSB0"), at("yard", "socket://10.0.0.5:4001")
    note(journal, main, "/dev/ttyUSB0", gap_s=0.002, address_gap_s=0.05)
    note(journal, yard, "socket://10.0.0.5:4001", baud=19200)
    journal.record_on(main, 1, 3, since=now, tag="wash")
    journal.record_on(main, 1, 2, since=now, tag="wipe")
    journal.record_on(yard, 7, 1, since=now, tag="lights")
    journal.record_on(yard, 8, 1, since=now, tag="lights")
    journal.record_off(yard, 8, 1, at=now)  # switched off: not read
    journal.record_on(at("gone", "/dev/ttyUSB9"), 1, 3, since=now, tag="wash")  # no line noted
    assert left_on(db_url) == {
        Line("/dev/ttyUSB0", "north", "main", "/dev/ttyUSB0", 9600, "8E1", 0.002, 0.05): [
            (1, 2),
            (1, 3),
        ],
        Line(
            "tcp://10.0.0.5:4001", "north", "yard", "socket://10.0.0.5:4001", 19200, "8E1", 0, 0
        ): [(7, 1)],
    }


def test_two_sites_buses_of_one_name_are_read_on_their_own_lines(
    db_url: str, journal: Journal, store_clock: FakeClock
) -> None:
    north, south = at("main", "/dev/ttyUSB0"), at("main", "/dev/ttyUSB1", site="south")
    note(journal, north, "/dev/ttyUSB0")
    note(journal, south, "/dev/ttyUSB1")  # noted last: it replaced north's when keyed by bus
    journal.record_on(north, 1, 3, since=store_clock.now(), tag="wash")
    assert {line.port: relays for line, relays in left_on(db_url).items()} == {
        "/dev/ttyUSB0": [(1, 3)]
    }


def test_a_line_another_host_noted_is_not_read(
    db_url: str, journal: Journal, store_clock: FakeClock
) -> None:
    # Two hosts may spell two wires alike: one private address on two site networks.
    here, there = (
        at("main", "socket://192.168.1.50:4001"),
        at("main", "socket://192.168.1.50:4001", site="south"),
    )
    note(journal, here, "socket://192.168.1.50:4001")
    note(journal, there, "socket://192.168.1.50:4001", host=f"not-{ME}")
    journal.record_on(here, 1, 3, since=store_clock.now(), tag="here")
    journal.record_on(there, 2, 3, since=store_clock.now(), tag="there")
    assert list(left_on(db_url).values()) == [[(1, 3)]]
    assert list(left_on(db_url, host=f"not-{ME}").values()) == [[(2, 3)]]


def test_a_bus_s_line_noted_again_replaces_the_last(db_url: str, journal: Journal) -> None:
    main = at("main", "/dev/serial/by-id/usb-FTDI-if00")
    note(journal, main, "/dev/serial/by-id/usb-FTDI-if00", baud=9600)
    note(journal, main, "/dev/serial/by-id/usb-FTDI-if00", baud=19200)
    journal.record_on(main, 1, 3, since=FakeClock().now(), tag="wash")
    assert [line.baud for line in left_on(db_url)] == [19200]


def test_no_open_relays_read_nothing(db_url: str, journal: Journal) -> None:
    note(journal, at("main", "/dev/ttyUSB0"), "/dev/ttyUSB0")
    assert left_on(db_url) == {}
