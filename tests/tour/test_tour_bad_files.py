"""Bad files and the exact messages they give (written by hand, file:line:column first).

Each ``fixtures/bad/NAME.yaml`` is loaded with the shared test site (shown as
``site.yaml``) and must give exactly the lines of ``NAME.expected``, in order.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from tourkit import NOW, SITE

from scheduler.errors import ValidationError
from scheduler.tour.loader import load_texts

BAD = Path(__file__).parent / "fixtures" / "bad"
CASES = sorted(p.stem for p in BAD.glob("*.yaml"))
# These need the calendar: they are checked from NOW.
CALENDAR = {"overlap", "busload"}


def test_every_fixture_has_its_expected_messages() -> None:
    assert CASES, "no fixtures found"
    for name in CASES:
        assert (BAD / f"{name}.expected").is_file(), name


@pytest.mark.parametrize("name", CASES)
def test_bad_file(name: str) -> None:
    text = (BAD / f"{name}.yaml").read_text(encoding="utf-8")
    expected = (BAD / f"{name}.expected").read_text(encoding="utf-8").splitlines()
    now = NOW if name in CALENDAR else None
    with pytest.raises(ValidationError) as caught:
        load_texts({"site.yaml": SITE, f"bad/{name}.yaml": text}, now=now)
    assert caught.value.problems == expected
    # The error itself is one line: the first problem and how many more.
    first = str(caught.value)
    assert first.startswith(expected[0])
    if len(expected) > 1:
        assert first.endswith(f"(and {len(expected) - 1} more)")
