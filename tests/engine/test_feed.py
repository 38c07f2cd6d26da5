"""The log feed: numbered, bounded, read after a number; and the relay journal feeding it."""

from __future__ import annotations

from collections.abc import Callable
from datetime import UTC, datetime, timedelta

from scheduler.bus.place import BusPlace
from scheduler.engine.fedjournal import FedDeferredJournal, FedJournal, fed
from scheduler.engine.feed import LogFeed, first_seq, missed
from scheduler.engine.recorder import Recorder, Records
from scheduler.engine.safety import MemoryJournal, OnEntry
from scheduler.testing import FakeClock

T0 = datetime(2026, 3, 1, 12, 0, tzinfo=UTC)
PLACE = BusPlace("site", "/dev/ttyS0", "north")


def test_entries_are_numbered_and_read_after_a_number() -> None:
    feed = LogFeed(start=10)
    assert feed.since(None) == ([], 10)
    assert feed.add({"kind": "audit", "n": 1}) == 11
    assert feed.add({"kind": "audit", "n": 2}) == 12
    entries, last = feed.since(10)
    assert last == 12
    assert [(e["n"], e["seq"]) for e in entries] == [(1, 11), (2, 12)]
    assert feed.since(11) == ([{"kind": "audit", "n": 2, "seq": 12}], 12)
    assert feed.since(12) == ([], 12)
    assert feed.since(None) == ([], 12), "a new reader starts from now"


def test_the_feed_keeps_the_last_entries_only_and_a_reader_behind_learns_it() -> None:
    feed = LogFeed(start=0, keep=3)
    for n in range(5):
        feed.add({"n": n})
    entries, last = feed.since(0)
    assert [e["seq"] for e in entries] == [3, 4, 5]
    assert missed(0, entries, last), "1 and 2 are gone"
    entries, last = feed.since(2)
    assert not missed(2, entries, last), "3 is the next"
    assert not missed(5, *feed.since(5))
    assert not missed(None, *feed.since(None))


def test_a_number_of_another_feed_reads_everything_kept_and_says_so() -> None:
    feed = LogFeed(start=first_seq(1_000.0))
    feed.add({"n": 1})
    assert feed.last == 1_000_000_001
    older = first_seq(999.0) + 7  # a page that saw an engine before this one
    entries, last = feed.since(older)
    assert [e["n"] for e in entries] == [1]
    assert missed(older, entries, last), "what the old engine did after it left"
    newer = last + 50  # a number this feed never gave
    entries, last = feed.since(newer)
    assert [e["n"] for e in entries] == [1]
    assert missed(newer, entries, last)


def test_an_added_entry_is_a_copy() -> None:
    feed = LogFeed()
    entry = {"n": 1}
    feed.add(entry)
    entry["n"] = 2
    assert feed.since(0)[0][0]["n"] == 1
    assert "seq" not in entry


def aux_name(camera: str | None, aux: int) -> str | None:
    return "wash" if (camera, aux) == ("cam1", 1) else None


def test_the_journal_feeds_an_on_and_its_off_as_log_entries() -> None:
    inner = MemoryJournal()
    feed = LogFeed()
    journal = fed(inner, feed, aux_name)
    until = T0 + timedelta(seconds=30)
    journal.record_on(PLACE, 1, 1, since=T0, tag="wash", camera="cam1", expected_off_by=until)
    journal.record_on(PLACE, 1, 1, since=T0 + timedelta(seconds=1), tag="wash", camera="cam1")
    journal.record_off(PLACE, 1, 1, at=T0 + timedelta(seconds=20), reason="watchdog")
    journal.record_off(PLACE, 1, 1, at=T0 + timedelta(seconds=21))  # already OFF: nothing
    assert [h[0] for h in inner.history] == ["on", "on", "off", "off"], "all reach the journal"
    entries, _ = feed.since(0)
    on = {
        "kind": "relay",
        "id": None,
        "at": "2026-03-01T12:00:00.000+00:00",
        "camera": "cam1",
        "bus": "north",
        "address": 1,
        "aux": 1,
        "output": "wash",
        "tag": "wash",
        "expected_off_by": "2026-03-01T12:00:30.000+00:00",
        "off_at": None,
        "off_reason": None,
    }
    off = {**on, "off_at": "2026-03-01T12:00:20.000+00:00", "off_reason": "watchdog"}
    assert entries == [{**on, "seq": 1}, {**off, "seq": 2}], "one ON (kept open), one OFF"


def test_an_off_of_a_relay_left_on_before_is_fed_once_the_journal_was_read() -> None:
    inner = MemoryJournal()
    inner.record_on(PLACE, 2, 2, since=T0, tag="lights", camera="cam2")
    feed = LogFeed()
    journal = fed(inner, feed, aux_name)
    assert len(journal.open_entries(PLACE)) == 1
    journal.record_off(PLACE, 2, 2, at=T0 + timedelta(hours=1), reason="startup")
    [entry], _ = feed.since(0)
    assert (entry["camera"], entry["aux"], entry["tag"], entry["off_reason"]) == (
        "cam2",
        2,
        "lights",
        "startup",
    )
    assert entry["at"] == "2026-03-01T12:00:00.000+00:00"


class Deferred(MemoryJournal):
    """A deferred journal whose writes are done when the test says."""

    def __init__(self) -> None:
        super().__init__()
        self.pending: list[tuple[OnEntry, Callable[[BaseException | None], None]]] = []

    def record_on_then(
        self, entry: OnEntry, *, deadline: float, then: Callable[[BaseException | None], None]
    ) -> None:
        self.pending.append((entry, then))

    def record_on_later(self, entry: OnEntry) -> None:
        entry.write_to(self)


def test_a_deferred_on_is_fed_once_written_and_not_if_it_failed() -> None:
    inner = Deferred()
    feed = LogFeed()
    journal = fed(inner, feed, aux_name)
    assert isinstance(journal, FedDeferredJournal)
    assert type(fed(MemoryJournal(), feed, aux_name)) is FedJournal
    called: list[BaseException | None] = []
    good = OnEntry(PLACE, 1, 1, T0, "wash", "cam1")
    bad = OnEntry(PLACE, 3, 1, T0, "wash", "cam3")
    for entry in (good, bad):
        journal.record_on_then(entry, deadline=1.0, then=called.append)
    assert feed.since(0)[0] == [], "nothing is fed before it is written"
    (_, write_good), (_, write_bad) = inner.pending
    write_good(None)
    write_bad(OSError("the database is down"))
    assert [type(c) for c in called] == [type(None), OSError], "the guard is still told"
    assert [e["camera"] for e in feed.since(0)[0]] == ["cam1"]
    journal.record_on_later(OnEntry(PLACE, 4, 3, T0, "lights", "cam4"))
    assert [e["camera"] for e in feed.since(0)[0]] == ["cam1", "cam4"]


def test_records_feed_a_run_at_its_start_and_again_at_its_end() -> None:
    records = Records(None, Recorder(FakeClock(T0), inline=True), engine="e1")
    start = records.feed.last
    handle = records.run_started(
        site="site",
        kind="job",
        name="rinse",
        camera="cam1",
        bus="north",
        address=1,
        revision=3,
        at=T0,
    )
    records.run_ended(handle, outcome="completed", at=T0 + timedelta(seconds=40))
    records.audit(actor="ops", action="hold", camera="cam1", detail=None, at=T0)
    began, ended, audit = records.feed.since(start)[0]
    assert (began["kind"], began["run"], began["name"], began["ended_at"]) == (
        "run",
        "job",
        "rinse",
        None,
    )
    assert {**began, "seq": 0} == {
        **ended,
        "seq": 0,
        "ended_at": None,
        "outcome": None,
    }, "the end is the start's entry, closed"
    assert (ended["ended_at"], ended["outcome"]) == ("2026-03-01T12:00:40.000+00:00", "completed")
    assert (audit["kind"], audit["action"], audit["id"]) == ("audit", "hold", None)
    assert start > first_seq(T0.timestamp()), "numbered from the engine's start"


def test_a_failure_to_feed_never_stands_in_the_way_of_the_relay() -> None:
    def broken(camera: str | None, aux: int) -> str | None:
        raise RuntimeError("no site loaded")

    inner = Deferred()
    inner.record_on(PLACE, 5, 1, since=T0, tag="old")  # left ON before
    journal = fed(inner, LogFeed(), broken)
    assert isinstance(journal, FedDeferredJournal)
    assert len(journal.open_entries()) == 1
    called: list[BaseException | None] = []
    journal.record_on_then(
        OnEntry(PLACE, 1, 1, T0, "wash", "cam1"), deadline=1.0, then=called.append
    )
    (_, write), *_ = inner.pending
    write(None)
    assert called == [None], "the frame is sent all the same"
    journal.record_off(PLACE, 5, 1, at=T0)
    assert [h[0] for h in inner.history] == ["on", "off"]
