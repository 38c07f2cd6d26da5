"""Crontab expressions read by :mod:`scheduler.tour.cron` as APScheduler 3.11 reads them.

The module works the usual expressions out itself and leaves the rest to APScheduler's
trigger; here both readings are compared: which expressions are refused (and with what
message), whether one ever fires, and every fire time over random stretches.
"""

from __future__ import annotations

import sys
from datetime import UTC, datetime, timedelta
from itertools import islice

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from scheduler.tour import cron
from scheduler.tour.cron import check_cron, cron_fields, cron_walls, trigger_walls

PROPERTY = settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def trigger_check(expr: str) -> str:
    """What check_cron said when APScheduler read every expression: the text, or the error."""
    if len(expr.split()) != 5:
        return our_check(expr)  # counted before anything reads the fields
    text = " ".join(expr.split())
    try:
        trigger = cron._trigger(text)
    except ValueError as err:
        return f"error: {err}"
    if trigger.get_next_fire_time(None, datetime(2000, 1, 1, tzinfo=UTC)) is None:
        return f"error: cron {expr!r} never fires (no such date)"
    return text


def our_check(expr: str) -> str:
    try:
        return check_cron(expr)
    except ValueError as err:
        return f"error: {err}"


@pytest.mark.parametrize(
    ("expr", "first", "expected", "why"),
    [
        ("0 3 * * *", "2026-03-02 00:00", ["2026-03-02 03:00", "2026-03-03 03:00"], "daily"),
        ("30 * * * *", "2026-03-02 22:31", ["2026-03-02 23:30", "2026-03-03 00:30"], "hourly"),
        ("*/20 1 * * *", "2026-03-02 01:00", ["2026-03-02 01:00", "2026-03-02 01:20"], "steps"),
        ("0 12 * * 0", "2026-03-02 00:00", ["2026-03-08 12:00", "2026-03-15 12:00"], "0 is Sunday"),
        ("0 12 * * 5-1", "2026-03-03 00:00", ["2026-03-06 12:00", "2026-03-07 12:00"], "wraps"),
        ("0 0 13 * 5", "2026-01-01 00:00", ["2026-02-13 00:00", "2026-03-13 00:00"], "day AND dow"),
        ("0 0 31 * *", "2026-04-01 00:00", ["2026-05-31 00:00", "2026-07-31 00:00"], "no 31 June"),
        ("0 0 29 2 *", "2026-01-01 00:00", ["2028-02-29 00:00", "2032-02-29 00:00"], "leap days"),
        ("5/20 0 * * *", "2026-03-02 00:00", ["2026-03-02 00:05", "2026-03-02 00:25"], "a/step"),
        ("0-0/5 0 * * *", "2026-03-02 00:00", ["2026-03-02 00:00", "2026-03-03 00:00"], "0-0/5"),
    ],
)
def test_fire_times(expr: str, first: str, expected: list[str], why: str) -> None:
    start = datetime.fromisoformat(first)
    fires = cron_walls(expr, start, start + timedelta(days=366 * 8))
    got = [next(fires).isoformat(" ", "minutes") for _ in expected]
    assert got == expected, why
    assert cron_fields(expr) is not None, "worked out without APScheduler"


@pytest.mark.parametrize(
    ("expr", "fragment", "why"),
    [
        ("0 3 * *", "has 4 field(s); write 5", "a field missing"),
        ("61 * * * *", "minute field '61'", "out of range, named by its field"),
        ("0 25 * * *", "hour field '25'", "the hour"),
        ("0 0 0 * *", "day-of-month field '0'", "days start at 1"),
        ("0 0 * 13 *", "month field '13'", "the month"),
        ("*/0 * * * *", "minute field '*/0'", "a zero step"),
        ("0 0 * * 8", "use 0-7 (0 and 7 are Sunday)", "a weekday number"),
        ("0 0 30 2 *", "never fires", "no such date"),
        ("0 0 31 4,6,9,11 *", "never fires", "none of those months has a 31st"),
    ],
)
def test_refused(expr: str, fragment: str, why: str) -> None:
    with pytest.raises(ValueError) as info:
        check_cron(expr)
    assert fragment in str(info.value), why
    assert our_check(expr) == trigger_check(expr), "the message APScheduler's reading gave"


@pytest.mark.parametrize(
    ("expr", "why"),
    [("0 0 last * *", "the last day of the month"), ("0 0 * jan-mar *", "month names")],
)
def test_what_only_apscheduler_reads(expr: str, why: str) -> None:
    assert cron_fields(expr) is None, why
    start = datetime(2026, 1, 1)
    end = start + timedelta(days=120)
    assert list(cron_walls(expr, start, end)) == list(trigger_walls(expr, start, end))


def test_plain_expressions_do_not_import_apscheduler() -> None:
    cron._trigger.cache_clear()
    before = {name for name in sys.modules if name.startswith("apscheduler")}
    check_cron("*/15 6-18 1,15 * mon-fri")
    list(cron_walls("0 3 * * *", datetime(2026, 1, 1), datetime(2026, 2, 1)))
    assert {name for name in sys.modules if name.startswith("apscheduler")} == before


def _part(lo: int, hi: int, *, wild: bool) -> st.SearchStrategy[str]:
    """One part of a field's list: what a file would hold, and with ``wild`` sometimes
    what APScheduler refuses or reads alone."""
    number = st.integers(lo, hi).map(str)
    step = st.integers(1, hi - lo).map(str)
    span = st.lists(st.integers(lo, hi), min_size=2, max_size=2).map(sorted)
    usual = st.one_of(
        st.just("*"),
        number,
        st.builds(lambda s: f"*/{s}", step),
        st.builds(lambda ab: f"{ab[0]}-{ab[1]}", span),
        span.filter(lambda ab: ab[1] > ab[0]).flatmap(
            lambda ab: st.integers(1, ab[1] - ab[0]).map(lambda s: f"{ab[0]}-{ab[1]}/{s}")
        ),
        st.integers(lo, hi - 1).flatmap(lambda a: st.integers(1, hi - a).map(lambda s: f"{a}/{s}")),
    )
    if not wild:
        return usual
    odd = st.one_of(
        st.integers(lo - 1, hi + 1).map(str),
        st.builds(lambda a, b: f"{a}-{b}", st.integers(lo - 1, hi + 1), st.integers(lo, hi + 1)),
        st.builds(lambda s: f"*/{s}", st.integers(0, hi - lo + 2)),
        st.builds(lambda a, s: f"{a}/{s}", st.integers(lo, hi + 1), st.integers(0, hi - lo + 2)),
        st.sampled_from(["", "x", "1-", "-1", "1--2", "01", "last", "jan", "mar-may", "0-0/5"]),
    )
    return st.one_of(usual, usual, usual, usual, usual, usual, usual, usual, odd)


def _field(lo: int, hi: int, *, wild: bool) -> st.SearchStrategy[str]:
    return st.lists(_part(lo, hi, wild=wild), min_size=1, max_size=3).map(",".join)


def _expressions(*, wild: bool) -> st.SearchStrategy[str]:
    weekdays = ["*", "*", "*", "0", "7", "1-5", "5-1", "*/2", "mon-fri", "sat,sun"]
    return st.builds(
        lambda *fields: " ".join(fields),
        _field(0, 59, wild=wild),
        _field(0, 23, wild=wild),
        _field(1, 31, wild=wild),
        _field(1, 12, wild=wild),
        st.sampled_from([*weekdays, "8", "*/0"] if wild else weekdays),
    )


@PROPERTY
@given(_expressions(wild=True))
def test_checked_as_apscheduler_checks(expr: str) -> None:
    assert our_check(expr) == trigger_check(expr)


@PROPERTY
@given(
    _expressions(wild=False),
    st.datetimes(min_value=datetime(2024, 1, 1), max_value=datetime(2030, 12, 31)),
    st.sampled_from([timedelta(hours=3), timedelta(days=2), timedelta(days=40)]),
)
def test_fires_as_apscheduler_fires(expr: str, first: datetime, span: timedelta) -> None:
    if our_check(expr).startswith("error"):
        return
    last = first + span
    # The first few hundred: an every-minute expression fires 57,600 times in 40 days.
    ours = list(islice(cron_walls(expr, first, last), 300))
    assert ours == list(islice(trigger_walls(expr, first, last), 300))
