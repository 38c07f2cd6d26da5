"""A bus's ``format`` as people write it in YAML, and the trap of an unquoted ``8E1``."""

from __future__ import annotations

import pytest

from scheduler.errors import ValidationError
from scheduler.tour.loader import load_texts

SITE = """\
site:
  name: harbour-yard
  timezone: UTC
  location: {{latitude: 51.5, longitude: 0.0}}
  buses:
    main: {{port: sim://bus-format, format: {format}}}
  cameras:
    gate: {{address: 1, home: 1}}
"""


def refusal(written: str) -> str:
    with pytest.raises(ValidationError) as caught:
        load_texts({"site.yaml": SITE.format(format=written)})
    return str(caught.value)


@pytest.mark.parametrize(
    ("written", "said", "why"),
    [
        ("8E1", "got 80.0: YAML reads an unquoted 8E1 as a number, quote it", "8E1"),
        ("7E2", "got 700.0: YAML reads an unquoted 7E2 as a number, quote it", "7E2"),
        ("8e1", "got 80.0: YAML reads an unquoted 8E1 as a number", "lower case"),
    ],
)
def test_an_unquoted_format_with_parity_e_says_what_yaml_made_of_it(
    written: str, said: str, why: str
) -> None:
    assert f"site.yaml:6:44: site.buses.main.format: format must look like 8N1, {said}" in (
        refusal(written)
    ), why


@pytest.mark.parametrize(
    ("written", "why"),
    [("80", "a whole number"), ("80.5", "another float"), ("9E1", "9 data bits: 90.0")],
)
def test_other_numbers_get_no_hint(written: str, why: str) -> None:
    text = refusal(written)
    assert "site.buses.main.format: format must look like 8N1, got" in text, why
    assert "quote it" not in text, why


def test_quoted_it_is_the_format() -> None:
    bus = load_texts({"site.yaml": SITE.format(format='"8E1"')}).site.buses["main"]
    assert (bus.format, bus.line_format.parity) == ("8E1", "E")
