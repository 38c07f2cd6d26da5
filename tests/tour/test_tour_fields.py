"""Durations and the YAML reader: the small languages of tour files."""

from __future__ import annotations

from datetime import timedelta

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scheduler.tour.fields import format_duration, ms, parse_duration
from scheduler.tour.model import Mark
from scheduler.tour.yamlsource import YamlSyntaxError, parse_yaml


@pytest.mark.parametrize(
    ("text", "expected", "why"),
    [
        ("10s", timedelta(seconds=10), "seconds"),
        ("2m", timedelta(minutes=2), "minutes"),
        ("1h30m", timedelta(hours=1, minutes=30), "hours and minutes"),
        ("1d2h3m4s", timedelta(days=1, hours=2, minutes=3, seconds=4), "every unit"),
        ("1.5s", timedelta(milliseconds=1500), "decimal seconds"),
        ("250ms", timedelta(milliseconds=250), "milliseconds"),
        ("1m500ms", timedelta(minutes=1, milliseconds=500), "minutes and milliseconds"),
        (" 2 m ", timedelta(minutes=2), "spaces are ignored"),
        ("0s", timedelta(0), "zero is a duration"),
        ("10S", timedelta(seconds=10), "units in either case"),
    ],
)
def test_durations_people_write(text: str, expected: timedelta, why: str) -> None:
    assert parse_duration(text) == expected, why


@pytest.mark.parametrize(
    ("value", "message", "why"),
    [
        (10, "duration 10 has no unit; write 10s", "a bare number"),
        ("10", "duration '10' has no unit; write 10s", "a bare number in quotes"),
        ("m10", "duration 'm10' is not a duration", "the unit first"),
        ("2s1m", "duration '2s1m' is not a duration", "units out of order"),
        ("1.2345s", "duration '1.2345s' is not a duration", "below a millisecond"),
        ("", "duration '' is not a duration", "nothing"),
        ("8d", "duration '8d' is longer than 7d", "longer than any step needs"),
        (timedelta(seconds=-1), "duration must not be negative", "negative"),
        ("-12s", "duration '-12s' must not be negative$", "a minus sign before a duration"),
        ("- 1m30s", "duration '- 1m30s' must not be negative$", "a spaced minus sign"),
        ("-0s", "duration '-0s' must not be negative$", "a signed zero is still a sign"),
        ("-x", "duration '-x' is not a duration", "a minus sign before no duration"),
        (-12, "duration -12 must not be negative, and has no unit$", "a negative number"),
    ],
)
def test_durations_refused(value: object, message: str, why: str) -> None:
    with pytest.raises(ValueError, match="^" + message.replace("(", r"\(").replace(")", r"\)")):
        parse_duration(value)


@pytest.mark.parametrize(
    ("value", "text"),
    [
        (timedelta(0), "0s"),
        (timedelta(milliseconds=5), "5ms"),
        (timedelta(seconds=90), "1m30s"),
        (timedelta(hours=1, minutes=30), "1h30m"),
        (timedelta(seconds=2, milliseconds=500), "2.5s"),
        (timedelta(days=2, milliseconds=1), "2d0.001s"),
    ],
)
def test_format_duration(value: timedelta, text: str) -> None:
    assert format_duration(value) == text


@settings(max_examples=200)
@given(st.integers(0, 7 * 86_400_000))
def test_format_then_parse_is_the_same_duration(millis: int) -> None:
    value = timedelta(milliseconds=millis)
    assert parse_duration(format_duration(value)) == value
    assert ms(value) == millis


def test_yaml_12_rules_and_marks() -> None:
    parsed = parse_yaml("a: 0x20\nb: 22:00\nc: yes\nd: 2026-12-25\ne:\n  - 1\n  - x: 2\n")
    assert parsed.data == {
        "a": 32,
        "b": "22:00",
        "c": "yes",
        "d": parsed.data["d"],
        "e": [1, {"x": 2}],
    }
    assert type(parsed.data["a"]) is int  # not ruamel's HexInt
    assert str(parsed.data["d"]) == "2026-12-25"
    assert parsed.keys[("b",)] == Mark(2, 1)
    assert parsed.values[("b",)] == Mark(2, 4)
    assert parsed.values[("e", 1)] == Mark(7, 5)
    assert parsed.values[("e", 1, "x")] == Mark(7, 8)


@pytest.mark.parametrize(
    ("text", "mark"),
    [
        ("a: [1, 2\n", Mark(2, 1)),
        ("a: b: c\n", Mark(1, 5)),
        ("a:\n\t- b\n", Mark(2, 1)),
        ("a: *nowhere\n", Mark(1, 4)),
    ],
)
def test_yaml_errors_say_where(text: str, mark: Mark) -> None:
    with pytest.raises(YamlSyntaxError) as caught:
        parse_yaml(text)
    assert caught.value.mark == mark
    assert "\n" not in caught.value.message
