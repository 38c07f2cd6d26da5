"""Who drives a camera: ranks, preemption, resumption of the lower owner, manual lapse."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scheduler.engine.ownership import Ownership, Rank
from scheduler.testing import FakeClock

Op = Callable[[Ownership, float], object]


@dataclass(frozen=True)
class Row:
    reason: str
    ops: list[tuple[float, Op]]  # (seconds after start, operation)
    at: float  # seconds after start when the owner is read (after expire)
    owner: str | None


def claim(holder: str, rank: Rank, **kw: float | int | None) -> Op:
    def op(table: Ownership, now: float) -> object:
        return table.claim("cam", rank, holder, now, **kw)  # type: ignore[arg-type]

    return op


def release(holder: str) -> Op:
    return lambda table, now: table.release("cam", holder)


def touch(holder: str, extra: float = 0.0) -> Op:
    return lambda table, now: table.touch("cam", holder, now + extra)


ROWS = [
    Row("nobody has claimed the camera", [], 0, None),
    Row("a lone tour drives", [(0, claim("tour:a", Rank.TOUR))], 1, "tour:a"),
    Row(
        "maintenance preempts a tour",
        [(0, claim("tour:a", Rank.TOUR)), (5, claim("job:wash", Rank.MAINTENANCE))],
        6,
        "job:wash",
    ),
    Row(
        "a tour claiming later does not preempt maintenance",
        [(0, claim("job:wash", Rank.MAINTENANCE)), (5, claim("tour:a", Rank.TOUR))],
        6,
        "job:wash",
    ),
    Row(
        "manual preempts maintenance",
        [(0, claim("job:wash", Rank.MAINTENANCE)), (1, claim("manual", Rank.MANUAL))],
        2,
        "manual",
    ),
    Row(
        "safety preempts manual",
        [(0, claim("manual", Rank.MANUAL)), (1, claim("safety", Rank.SAFETY))],
        2,
        "safety",
    ),
    Row(
        "the tour resumes when maintenance releases",
        [
            (0, claim("tour:a", Rank.TOUR)),
            (1, claim("job:wash", Rank.MAINTENANCE)),
            (9, release("job:wash")),
        ],
        10,
        "tour:a",
    ),
    Row(
        "manual lapses after its resume-after timeout with no commands",
        [(0, claim("tour:a", Rank.TOUR)), (1, claim("manual", Rank.MANUAL, lapse_after=30))],
        31,
        "tour:a",
    ),
    Row(
        "manual has not lapsed one moment before the timeout",
        [(0, claim("tour:a", Rank.TOUR)), (1, claim("manual", Rank.MANUAL, lapse_after=30))],
        30.999,
        "manual",
    ),
    Row(
        "a command renews the manual session",
        [
            (0, claim("tour:a", Rank.TOUR)),
            (1, claim("manual", Rank.MANUAL, lapse_after=30)),
            (20, touch("manual")),
        ],
        49,
        "manual",
    ),
    Row(
        "a timed action counts as activity until it ends",
        [
            (0, claim("tour:a", Rank.TOUR)),
            (0, claim("manual", Rank.MANUAL, lapse_after=30)),
            (0, touch("manual", extra=60)),
        ],
        89,
        "manual",
    ),
    Row(
        "hold for a duration ends at its end",
        [(0, claim("tour:a", Rank.TOUR)), (0, claim("manual", Rank.MANUAL, until=1000 + 120))],
        120,
        "tour:a",
    ),
    Row(
        "hold without a duration never lapses",
        [(0, claim("tour:a", Rank.TOUR)), (0, claim("manual", Rank.MANUAL))],
        10**6,
        "manual",
    ),
    Row(
        "a higher tour priority wins at the same rank",
        [
            (0, claim("tour:hi", Rank.TOUR, priority=5)),
            (1, claim("tour:lo", Rank.TOUR, priority=1)),
        ],
        2,
        "tour:hi",
    ),
    Row(
        "at equal rank and priority the newer claim wins",
        [(0, claim("tour:a", Rank.TOUR)), (1, claim("tour:b", Rank.TOUR))],
        2,
        "tour:b",
    ),
    Row(
        "renewing keeps its place: the claim that came in between still wins",
        [
            (0, claim("tour:a", Rank.TOUR)),
            (1, claim("tour:b", Rank.TOUR)),
            (2, claim("tour:a", Rank.TOUR)),
        ],
        3,
        "tour:b",
    ),
    Row(
        "releasing a claim nobody holds changes nothing",
        [(0, claim("tour:a", Rank.TOUR)), (1, release("manual"))],
        2,
        "tour:a",
    ),
    Row(
        "after manual and maintenance both end, the tour drives again",
        [
            (0, claim("tour:a", Rank.TOUR)),
            (1, claim("job:wash", Rank.MAINTENANCE, until=1000 + 50)),
            (2, claim("manual", Rank.MANUAL, lapse_after=10)),
        ],
        60,
        "tour:a",
    ),
    Row(
        "after manual lapses, maintenance still running takes over again",
        [
            (0, claim("tour:a", Rank.TOUR)),
            (1, claim("job:wash", Rank.MAINTENANCE, until=1000 + 50)),
            (2, claim("manual", Rank.MANUAL, lapse_after=10)),
        ],
        13,
        "job:wash",
    ),
    Row(
        "an alarm preempts a tour",
        [(0, claim("tour:a", Rank.TOUR)), (1, claim("alarm:pir", Rank.ALARM, until=1000 + 60))],
        2,
        "alarm:pir",
    ),
    Row(
        "an alarm preempts maintenance",
        [(0, claim("job:wash", Rank.MAINTENANCE)), (1, claim("alarm:pir", Rank.ALARM))],
        2,
        "alarm:pir",
    ),
    Row(
        "an alarm runs during a pause",
        [(0, claim("pause", Rank.PAUSE)), (1, claim("alarm:pir", Rank.ALARM))],
        2,
        "alarm:pir",
    ),
    Row(
        "the pause takes the camera back when the alarm's hold runs out",
        [
            (0, claim("tour:a", Rank.TOUR)),
            (0, claim("pause", Rank.PAUSE)),
            (1, claim("alarm:pir", Rank.ALARM, until=1000 + 60)),
        ],
        61,
        "pause",
    ),
    Row(
        "the tour drives again when the alarm's hold runs out",
        [(0, claim("tour:a", Rank.TOUR)), (1, claim("alarm:pir", Rank.ALARM, until=1000 + 60))],
        60,
        "tour:a",
    ),
    Row(
        "manual wins over an alarm by default",
        [(0, claim("alarm:pir", Rank.ALARM)), (1, claim("manual", Rank.MANUAL, lapse_after=30))],
        2,
        "manual",
    ),
    Row(
        "an alarm claimed under manual waits, and drives once manual lapses",
        [(0, claim("manual", Rank.MANUAL, lapse_after=30)), (1, claim("alarm:pir", Rank.ALARM))],
        31,
        "alarm:pir",
    ),
    Row(
        "an alarm ranked above manual wins over an operator",
        [
            (0, claim("manual", Rank.MANUAL, lapse_after=30)),
            (1, claim("alarm:door", Rank.ALARM_OVER_MANUAL)),
        ],
        2,
        "alarm:door",
    ),
    Row(
        "safety wins over an alarm ranked above manual",
        [(0, claim("alarm:door", Rank.ALARM_OVER_MANUAL)), (1, claim("safety", Rank.SAFETY))],
        2,
        "safety",
    ),
    Row(
        "two alarms on a camera: the newer drives",
        [(0, claim("alarm:a", Rank.ALARM)), (1, claim("alarm:b", Rank.ALARM))],
        2,
        "alarm:b",
    ),
]


@pytest.mark.parametrize("row", ROWS, ids=[r.reason for r in ROWS])
def test_owner_table(row: Row) -> None:
    clock = FakeClock(monotonic_start=1000.0)
    table = Ownership()
    t0 = clock.monotonic()
    for offset, op in row.ops:
        clock.advance_to(t0 + offset)
        op(table, clock.monotonic())
    clock.advance_to(t0 + row.at)
    table.expire(clock.monotonic())
    owner = table.owner("cam")
    assert (owner.holder if owner else None) == row.owner


def test_preemption_reports_the_handover() -> None:
    table = Ownership()
    assert table.claim("cam", Rank.TOUR, "tour:a", 0.0) is not None
    change = table.claim("cam", Rank.MANUAL, "manual", 1.0, lapse_after=30)
    assert change is not None
    assert change.before is not None and change.before.holder == "tour:a"
    assert change.after is not None and change.after.holder == "manual"
    assert change.reason == "claimed"


def test_an_outranked_claim_changes_no_owner() -> None:
    table = Ownership()
    table.claim("cam", Rank.MANUAL, "manual", 0.0)
    assert table.claim("cam", Rank.TOUR, "tour:a", 1.0) is None
    assert table.claims("cam")[1].holder == "tour:a", "the tour waits underneath"


def test_lapse_reports_the_owner_that_resumes() -> None:
    table = Ownership()
    table.claim("cam", Rank.TOUR, "tour:a", 0.0)
    table.claim("cam", Rank.MANUAL, "manual", 1.0, lapse_after=30)
    assert table.expire(30.9) == []
    (change,) = table.expire(31.0)
    assert change.reason == "lapsed"
    assert change.after is not None and change.after.holder == "tour:a"


def test_next_expiry_is_the_earliest_end() -> None:
    table = Ownership()
    assert table.next_expiry() is None
    table.claim("a", Rank.MANUAL, "manual", 0.0, lapse_after=30)
    table.claim("b", Rank.MANUAL, "manual", 5.0, until=20.0)
    assert table.next_expiry() == 20.0
    table.touch("a", "manual", 10.0)
    table.release("b", "manual")
    assert table.next_expiry() == 40.0


def test_cameras_are_independent() -> None:
    table = Ownership()
    table.claim("a", Rank.TOUR, "tour:x", 0.0)
    table.claim("b", Rank.MANUAL, "manual", 0.0)
    assert table.drives("a", "tour:x")
    assert not table.drives("b", "tour:x")
    assert table.release_holder("manual")[0].camera == "b"
    assert table.owner("b") is None


def test_touch_without_a_claim_is_refused() -> None:
    assert Ownership().touch("cam", "manual", 1.0) is False


_HOLDERS = {
    "tour:a": Rank.TOUR,
    "tour:b": Rank.TOUR,
    "job": Rank.MAINTENANCE,
    "pause": Rank.PAUSE,
    "alarm:a": Rank.ALARM,
    "manual": Rank.MANUAL,
    "alarm:b": Rank.ALARM_OVER_MANUAL,
    "safety": Rank.SAFETY,
}


@settings(max_examples=200)
@given(
    st.lists(
        st.tuples(st.sampled_from(sorted(_HOLDERS)), st.booleans()),
        max_size=30,
    )
)
def test_owner_is_always_a_claim_of_top_rank(events: list[tuple[str, bool]]) -> None:
    """Whatever the sequence, the owner is present and no claim outranks it."""
    table = Ownership()
    for now, (holder, add) in enumerate(events):
        if add:
            table.claim("cam", _HOLDERS[holder], holder, float(now))
        else:
            table.release("cam", holder)
        owner = table.owner("cam")
        claims = table.claims("cam")
        if not claims:
            assert owner is None
            continue
        assert owner is not None
        assert all(c.rank <= owner.rank for c in claims)


def test_the_ranks_go_tour_maintenance_pause_alarm_manual_alarm_safety() -> None:
    assert sorted(Rank) == [
        Rank.TOUR,
        Rank.MAINTENANCE,
        Rank.PAUSE,
        Rank.ALARM,
        Rank.MANUAL,
        Rank.ALARM_OVER_MANUAL,
        Rank.SAFETY,
    ]
    assert {Rank.ALARM.word, Rank.ALARM_OVER_MANUAL.word} == {"alarm"}
    assert [r.word for r in (Rank.TOUR, Rank.PAUSE, Rank.MANUAL)] == ["tour", "pause", "manual"]
