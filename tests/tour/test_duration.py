"""The one duration grammar: what it reads, what it refuses and the words it uses."""

from __future__ import annotations

from datetime import timedelta

import pytest
from hypothesis import given
from hypothesis import strategies as st

from scheduler.errors import DurationError, UsageError
from scheduler.tour.duration import (
    DURATION_HELP,
    format_duration,
    is_negative,
    parse_duration,
)

# (written, read as, why the row is here)
READ = [
    ("500ms", timedelta(milliseconds=500), "milliseconds"),
    ("10s", timedelta(seconds=10), "seconds"),
    ("2m", timedelta(minutes=2), "minutes"),
    ("1h30m", timedelta(hours=1, minutes=30), "two units, largest first"),
    ("1d", timedelta(days=1), "days"),
    ("1.5s", timedelta(milliseconds=1500), "seconds take decimals"),
    ("0.001s", timedelta(milliseconds=1), "down to a millisecond"),
    ("1d2h3m4.5s6ms", timedelta(days=1, hours=2, minutes=3, milliseconds=4506), "every unit"),
    ("1m500ms", timedelta(minutes=1, milliseconds=500), "m then ms is not read as m, s"),
    ("1H 30M", timedelta(hours=1, minutes=30), "case and spaces do not matter"),
    (" 10s ", timedelta(seconds=10), "padding"),
    ("0s", timedelta(0), "zero is a duration; fields that need more say so"),
    ("90s", timedelta(seconds=90), "a unit need not carry over"),
    (timedelta(seconds=1, microseconds=2500), timedelta(milliseconds=1002), "to ms"),
]


@pytest.mark.parametrize(("written", "expected", "why"), READ)
def test_the_grammar_reads(written: object, expected: timedelta, why: str) -> None:
    assert parse_duration(written) == expected, why


# (written, the whole message, why it is refused)
REFUSED = [
    (10, f"duration 10 has no unit; write 10s, or {DURATION_HELP}", "a bare number"),
    ("10", f"duration '10' has no unit; write 10s, or {DURATION_HELP}", "in quotes, too"),
    (1.5, f"duration 1.5 has no unit; write 1.5s, or {DURATION_HELP}", "a bare decimal"),
    ("+3", f"duration '+3' has no unit; write 3s, or {DURATION_HELP}", "a signed number"),
    (-12, "duration -12 must not be negative, and has no unit", "a negative number"),
    ("-4", "duration '-4' must not be negative, and has no unit", "the same, as text"),
    ("-12s", "duration '-12s' must not be negative", "a minus sign before a duration"),
    ("- 1m", "duration '- 1m' must not be negative", "a spaced minus sign"),
    ("-0s", "duration '-0s' must not be negative", "a signed zero is still a sign"),
    (timedelta(seconds=-1), "duration must not be negative", "a negative timedelta"),
    ("m10", f"duration 'm10' is not a duration; {DURATION_HELP}", "the unit first"),
    ("2s1m", f"duration '2s1m' is not a duration; {DURATION_HELP}", "units out of order"),
    ("1m1m", f"duration '1m1m' is not a duration; {DURATION_HELP}", "a unit twice"),
    ("1.5m", f"duration '1.5m' is not a duration; {DURATION_HELP}", "only seconds have decimals"),
    ("1.2345s", f"duration '1.2345s' is not a duration; {DURATION_HELP}", "below a millisecond"),
    ("10 sec", f"duration '10 sec' is not a duration; {DURATION_HELP}", "units are letters"),
    ("", f"duration '' is not a duration; {DURATION_HELP}", "nothing"),
    ("-x", f"duration '-x' is not a duration; {DURATION_HELP}", "a minus sign before nothing"),
    (True, f"duration True is not a duration; {DURATION_HELP}", "a YAML boolean"),
    (None, f"duration None is not a duration; {DURATION_HELP}", "nothing at all"),
    (float("nan"), f"duration nan is not a duration; {DURATION_HELP}", "not a number"),
]


@pytest.mark.parametrize(("written", "message", "why"), REFUSED)
def test_the_grammar_refuses_with_one_message(written: object, message: str, why: str) -> None:
    with pytest.raises(DurationError) as info:
        parse_duration(written)
    assert str(info.value) == message, why


# (bounds, written, the whole message, why)
LIMITS = [
    ({"positive": True}, "0s", "duration '0s' must be longer than 0s", "a zero wait"),
    ({"positive": True}, "0ms", "duration '0ms' must be longer than 0s", "zero in any unit"),
    (
        {"least": timedelta(seconds=1)},
        "500ms",
        "duration '500ms' is shorter than 1s",
        "every needs a second",
    ),
    ({"most": timedelta(days=7)}, "8d", "duration '8d' is longer than 7d", "the files' limit"),
    (
        {"most": timedelta(days=7)},
        timedelta(days=8),
        "duration '8d' is longer than 7d",
        "a timedelta is shown as written",
    ),
]


@pytest.mark.parametrize(("bounds", "written", "message", "why"), LIMITS)
def test_limits_are_worded_one_way(
    bounds: dict[str, object], written: object, message: str, why: str
) -> None:
    with pytest.raises(DurationError) as info:
        parse_duration(written, **bounds)  # type: ignore[arg-type]
    assert str(info.value) == message, why


def test_limits_include_their_ends() -> None:
    assert parse_duration("7d", most=timedelta(days=7)) == timedelta(days=7)
    assert parse_duration("1s", least=timedelta(seconds=1)) == timedelta(seconds=1)


def test_what_names_the_flag_or_field() -> None:
    with pytest.raises(DurationError, match=r"^--for '12' has no unit; write 12s, or write"):
        parse_duration("12", "--for")


def test_the_error_is_a_usage_error_and_a_value_error() -> None:
    """The CLI prints it as one line; a pydantic validator may raise it as it is."""
    assert issubclass(DurationError, UsageError)
    assert issubclass(DurationError, ValueError)


@pytest.mark.parametrize(
    ("text", "negative"),
    [("-5s", True), ("- 1h30m", True), ("-5", False), ("5s", False), ("-x", False)],
)
def test_is_negative(text: str, negative: bool) -> None:
    assert is_negative(text) is negative


@given(st.integers(min_value=0, max_value=10 * 86_400_000))
def test_format_reads_back(total_ms: int) -> None:
    value = timedelta(milliseconds=total_ms)
    assert parse_duration(format_duration(value)) == value
