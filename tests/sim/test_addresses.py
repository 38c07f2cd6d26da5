"""Address sets as people type them: ``1-8,12,20-24``."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from scheduler.errors import ProtocolError, RangeError
from scheduler.sim.addresses import format_addresses, parse_addresses


@pytest.mark.parametrize(
    ("text", "expected", "why"),
    [
        ("1-96", tuple(range(1, 97)), "the whole line"),
        ("5", (5,), "a single address"),
        ("1-3,12,20-22", (1, 2, 3, 12, 20, 21, 22), "the documented example shape"),
        (" 4 , 2 ", (2, 4), "spaces around items are fine; result is sorted"),
        ("1-4,3-6", (1, 2, 3, 4, 5, 6), "overlaps merge"),
        ("7-7", (7,), "a one-address range"),
        ("96", (96,), "top of the range"),
    ],
)
def test_parse_addresses(text: str, expected: tuple[int, ...], why: str) -> None:
    assert parse_addresses(text) == expected, why


@pytest.mark.parametrize(
    ("text", "error", "fragment", "why"),
    [
        ("0", RangeError, "address must be 1-96, got 0", "addresses start at 1"),
        ("90-97", RangeError, "got 97", "the end of a range is checked too"),
        ("", ProtocolError, "nothing given", "empty text"),
        ("1,,2", ProtocolError, "empty item", "double comma"),
        ("8-1", ProtocolError, "runs backwards", "reversed range"),
        ("a-3", ProtocolError, "'a' is not a number", "a word"),
        ("1-", ProtocolError, "'' is not a number", "open range"),
        ("-5", ProtocolError, "'' is not a number", "negative-looking"),
        ("0x10", ProtocolError, "not a number", "hex is not an address"),
    ],
)
def test_parse_addresses_refuses(
    text: str, error: type[Exception], fragment: str, why: str
) -> None:
    with pytest.raises(error) as caught:
        parse_addresses(text)
    assert fragment in str(caught.value), why


@pytest.mark.parametrize(
    ("addresses", "text", "why"),
    [
        ((1, 2, 3, 5), "1-3,5", "runs of three become ranges"),
        ((1, 2, 4), "1,2,4", "a run of two stays as a list"),
        ((), "", "nothing"),
        (tuple(range(1, 97)), "1-96", "the whole line"),
        ((3, 1, 2, 2), "1-3", "unsorted with duplicates"),
    ],
)
def test_format_addresses(addresses: tuple[int, ...], text: str, why: str) -> None:
    assert format_addresses(addresses) == text, why


@given(st.sets(st.integers(1, 96), min_size=1))
def test_format_then_parse_round_trips(addresses: set[int]) -> None:
    assert parse_addresses(format_addresses(addresses)) == tuple(sorted(addresses))
