"""The engine's records on both backends: runs, audit log, relay journal, leases."""

from __future__ import annotations

from datetime import timedelta

import pytest

from scheduler.bus.place import BusPlace
from scheduler.store import Database, Journal
from scheduler.testing import FakeClock


@pytest.fixture
def journal(db: Database, store_clock: FakeClock) -> Journal:
    return Journal(db, clock=store_clock)


def test_a_run_is_open_until_it_ends(journal: Journal, store_clock: FakeClock) -> None:
    start = store_clock.now()
    run = journal.start_run(
        site="north", kind="tour", name="night", camera="gate", bus="main", address=1
    )
    assert [r.id for r in journal.runs(open_only=True)] == [run]
    store_clock.advance(90)
    journal.end_run(run, outcome="completed")
    journal.end_run(run, outcome="failed")  # a run ends once; the second is ignored
    (record,) = journal.runs(name="night")
    assert (record.outcome, record.started_at, record.ended_at) == (
        "completed",
        start,
        start + timedelta(seconds=90),
    )
    assert journal.runs(open_only=True) == []


def test_an_unknown_outcome_is_refused(journal: Journal) -> None:
    run = journal.start_run(site="north", kind="job", name="wash", camera="gate")
    with pytest.raises(ValueError, match="outcome must be one of"):
        journal.end_run(run, outcome="exploded")


def test_runs_left_open_by_a_crash_are_closed_per_site_and_bus(journal: Journal) -> None:
    journal.start_run(site="north", kind="tour", name="night", camera="gate", bus="main")
    journal.start_run(site="north", kind="tour", name="night", camera="mast", bus="mast")
    # Another site of the database, with a bus and a tour of the same names.
    journal.start_run(site="south", kind="tour", name="night", camera="gate", bus="main")
    assert journal.close_open_runs(site="north", buses=["main"]) == 1
    assert [(r.site, r.bus, r.outcome) for r in journal.runs(name="night")] == [
        ("south", "main", None),
        ("north", "mast", None),
        ("north", "main", "interrupted"),
    ]
    assert [r.site for r in journal.runs(site="south")] == ["south"]


def test_audit_entries_come_back_newest_first(journal: Journal, store_clock: FakeClock) -> None:
    journal.audit(actor="ops@host", action="move left", camera="gate", detail={"speed": 32})
    store_clock.advance(5)
    journal.audit(actor="ops@host", action="release", camera="gate", source="api")
    store_clock.advance(5)
    journal.audit(actor="ops@host", action="hold", camera="quay")
    assert [e.action for e in journal.audit_log(camera="gate")] == ["release", "move left"]
    assert journal.audit_log(limit=1)[0].action == "hold"
    assert journal.audit_log(camera="gate")[1].detail == {"speed": 32}


MAIN = BusPlace.of("north", "main", "socket://10.0.0.5:4001")
MAST = BusPlace.of("north", "mast", "/dev/ttyUSB1")
#: another site of the same database, with a bus ``main`` on a line of its own
SOUTH_MAIN = BusPlace.of("south", "main", "socket://10.0.0.6:4001")


def test_relay_journal_keeps_one_open_entry_per_relay(
    journal: Journal, store_clock: FakeClock
) -> None:
    first = store_clock.now()
    journal.record_on(MAIN, 1, 3, since=first, tag="wash/step 2", expected_off_by=first)
    store_clock.advance(1)
    journal.record_on(MAIN, 1, 3, since=store_clock.now(), tag="again")
    journal.record_on(MAST, 5, 1, since=store_clock.now(), tag="lights", camera="mast")
    (entry,) = journal.open_entries(MAIN)
    assert (entry.address, entry.aux, entry.since, entry.tag) == (1, 3, first, "wash/step 2")
    assert (entry.site, entry.line, entry.bus) == ("north", "tcp://10.0.0.5:4001", "main")
    assert [(e.bus, e.address) for e in journal.open_entries()] == [("mast", 5), ("main", 1)]
    journal.record_off(MAIN, 1, 3, at=store_clock.now(), reason="watchdog")
    assert journal.open_entries(MAIN) == []
    (closed,) = journal.relay_history(bus="main")
    assert (closed.off_reason, closed.off_at) == ("watchdog", store_clock.now())


def test_two_sites_buses_of_one_name_keep_their_entries_apart(
    journal: Journal, store_clock: FakeClock
) -> None:
    now = store_clock.now()
    journal.record_on(MAIN, 1, 3, since=now, tag="north wash")
    journal.record_on(SOUTH_MAIN, 1, 3, since=now, tag="south wash")
    assert [e.tag for e in journal.open_entries(MAIN)] == ["north wash"]
    assert [e.tag for e in journal.open_entries(SOUTH_MAIN)] == ["south wash"]
    journal.record_off(SOUTH_MAIN, 1, 3, at=now, reason="startup")
    assert [e.tag for e in journal.open_entries()] == ["north wash"], "north's stays open"
    # The same site's bus of that name moved to another line is another place too.
    moved = BusPlace.of("north", "main", "socket://10.0.0.7:4001")
    assert journal.open_entries(moved) == []
    assert [e.tag for e in journal.relay_history(site="south")] == ["south wash"]


def test_entries_written_before_the_site_and_line_were_noted(
    db: Database, journal: Journal, store_clock: FakeClock
) -> None:
    # As migration 0004 leaves them: the site not known (several sites, or none stored);
    # the line not known either when the bus had no line noted.
    from sqlalchemy import insert

    from scheduler.store.models import RelayRow

    rows = [("", MAIN.line, "main", 1), ("", "", "main", 2), ("", "", "yard", 3)]
    with db.transaction(write=True) as session:
        for site, line, bus, address in rows:
            session.execute(
                insert(RelayRow).values(
                    site=site,
                    line=line,
                    bus=bus,
                    address=address,
                    aux=3,
                    tag="old",
                    on_since=store_clock.now(),
                )
            )
    # Of unknown site: any site's on its line; of unknown line too: the bus of its name.
    assert [e.address for e in journal.open_entries(MAIN)] == [2, 1]
    assert [e.address for e in journal.open_entries(SOUTH_MAIN)] == [2]
    journal.record_off(MAIN, 1, 3, at=store_clock.now())
    journal.record_off(MAIN, 2, 3, at=store_clock.now())
    assert [e.bus for e in journal.open_entries()] == ["yard"]


def test_a_relay_entry_survives_the_process(db_url: str, db: Database, clock: FakeClock) -> None:
    Journal(db, clock=clock).record_on(MAIN, 2, 2, since=clock.now(), tag="wiper")
    from scheduler.store import open_database

    with open_database(db_url) as fresh:
        assert [e.address for e in Journal(fresh).open_entries()] == [2]


def test_a_lease_is_held_until_it_lapses(journal: Journal, store_clock: FakeClock) -> None:
    held = journal.acquire_lease("main", "engine-a", ttl=10)
    assert held is not None and held.holder == "engine-a"
    assert journal.acquire_lease("main", "engine-b", ttl=10) is None
    store_clock.advance(5)
    assert journal.renew_lease("main", "engine-a", ttl=10)
    store_clock.advance(9)
    assert journal.acquire_lease("main", "engine-b", ttl=10) is None, "renewed: still held"
    store_clock.advance(2)
    taken = journal.acquire_lease("main", "engine-b", ttl=10)
    assert taken is not None and taken.acquired_at == store_clock.now()
    assert not journal.renew_lease("main", "engine-a", ttl=10), "a lapsed holder learns it"
    journal.release_lease("main", "engine-b")
    assert journal.leases() == []
