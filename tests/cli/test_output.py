"""The one way the CLI writes a time: table-driven, around both of London's changes."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta, timezone
from typing import NamedTuple
from zoneinfo import ZoneInfo

import pytest

from scheduler.cli.output import Precision, display_zone, format_time

LONDON = ZoneInfo("Europe/London")
SAO_PAULO = ZoneInfo("America/Sao_Paulo")
UTC_ZONE = ZoneInfo("UTC")
NOON = datetime(2026, 1, 6, 12, 0, tzinfo=UTC)


class Case(NamedTuple):
    instant: datetime
    zone: ZoneInfo
    now: datetime
    precision: Precision
    text: str
    why: str


CASES = [
    Case(
        datetime(2026, 1, 6, 22, 10, tzinfo=UTC),
        LONDON,
        NOON,
        "auto",
        "22:10 GMT",
        "winter, today",
    ),
    Case(
        datetime(2026, 1, 7, 0, 5, tzinfo=UTC),
        LONDON,
        NOON,
        "auto",
        "2026-01-07 00:05 GMT",
        "after midnight is another day: the date says so",
    ),
    Case(
        datetime(2026, 1, 5, 23, 59, tzinfo=UTC),
        LONDON,
        NOON,
        "auto",
        "2026-01-05 23:59 GMT",
        "yesterday too",
    ),
    Case(
        datetime(2026, 7, 1, 21, 10, tzinfo=UTC),
        LONDON,
        datetime(2026, 7, 1, 8, 0, tzinfo=UTC),
        "auto",
        "22:10 BST",
        "summer: the wall clock is an hour ahead and says BST",
    ),
    Case(
        datetime(2026, 3, 29, 0, 59, 59, tzinfo=UTC),
        LONDON,
        datetime(2026, 3, 29, 12, tzinfo=UTC),
        "seconds",
        "00:59:59 GMT",
        "spring change: the last second of GMT",
    ),
    Case(
        datetime(2026, 3, 29, 1, 0, tzinfo=UTC),
        LONDON,
        datetime(2026, 3, 29, 12, tzinfo=UTC),
        "seconds",
        "02:00:00 BST",
        "spring change: 01:00 GMT never shows, the clock jumps to 02:00 BST",
    ),
    Case(
        datetime(2026, 10, 25, 0, 30, tzinfo=UTC),
        LONDON,
        datetime(2026, 10, 25, 12, tzinfo=UTC),
        "auto",
        "01:30 BST",
        "autumn change: the first 01:30 ...",
    ),
    Case(
        datetime(2026, 10, 25, 1, 30, tzinfo=UTC),
        LONDON,
        datetime(2026, 10, 25, 12, tzinfo=UTC),
        "auto",
        "01:30 GMT",
        "... and the second, told apart by the abbreviation",
    ),
    Case(
        datetime(2026, 1, 6, 22, 10, tzinfo=UTC),
        UTC_ZONE,
        NOON,
        "auto",
        "22:10 UTC",
        "--utc prints UTC",
    ),
    Case(
        datetime(2026, 1, 6, 23, 30, tzinfo=UTC),
        LONDON,
        datetime(2026, 1, 7, 0, 30, tzinfo=timezone(timedelta(hours=2))),
        "auto",
        "23:30 GMT",
        "today is now's date in the zone shown, whatever offset now carries",
    ),
    Case(
        datetime(2026, 1, 6, 23, 30, tzinfo=UTC),
        UTC_ZONE,
        datetime(2026, 1, 7, 0, 30, tzinfo=LONDON),
        "auto",
        "2026-01-06 23:30 UTC",
        "in UTC it is still yesterday",
    ),
    Case(
        datetime(2026, 1, 6, 3, 20, 12, 80_000, tzinfo=UTC),
        LONDON,
        NOON,
        "ms",
        "03:20:12.080 GMT",
        "a preview's milliseconds",
    ),
    Case(
        datetime(2026, 1, 6, 16, 3, 27, tzinfo=UTC),
        LONDON,
        NOON,
        "auto",
        "16:03:27 GMT",
        "auto shows seconds when there are some (a sun time)",
    ),
    Case(
        datetime(2026, 1, 6, 16, 3, 27, tzinfo=UTC),
        LONDON,
        NOON,
        "minutes",
        "16:03 GMT",
        "minutes drops them",
    ),
    Case(
        datetime(2026, 1, 6, 15, 0, tzinfo=UTC),
        SAO_PAULO,
        NOON,
        "auto",
        "12:00 UTC-03",
        "a zone with no abbreviation reads as its offset from UTC",
    ),
    Case(datetime(2026, 1, 6, 22, 10), LONDON, NOON, "auto", "22:10 GMT", "naive means UTC"),
]


@pytest.mark.parametrize("case", CASES, ids=[c.why for c in CASES])
def test_format_time(case: Case) -> None:
    text = format_time(case.instant, case.zone, now=case.now, precision=case.precision)
    assert text == case.text, case.why


def test_display_zone_is_the_sites_unless_utc_is_asked_for() -> None:
    assert display_zone(LONDON) is LONDON
    assert display_zone(LONDON, utc=True) == UTC_ZONE
    assert display_zone(None) == UTC_ZONE, "no site stored: UTC"
