"""Address sets as people write them: ``1-8,12,20-24``.

``parse_addresses`` reads such text into a sorted tuple of addresses 1-96 and
``format_addresses`` writes the shortest form back (``format_addresses((1, 2, 3, 5))``
is ``"1-3,5"``). Pure.
"""

from __future__ import annotations

from collections.abc import Iterable

from scheduler.errors import ProtocolError, RangeError
from scheduler.protocol.frame import ADDRESS_MAX, ADDRESS_MIN


def _number(text: str, whole: str) -> int:
    word = text.strip()
    if not word.isdigit():
        raise ProtocolError(
            f"addresses {whole!r}: {word!r} is not a number; write e.g. 1-8,12,20-24"
        )
    value = int(word)
    if not ADDRESS_MIN <= value <= ADDRESS_MAX:
        raise RangeError("address", value, ADDRESS_MIN, ADDRESS_MAX, f"in {whole!r}")
    return value


def parse_addresses(text: str) -> tuple[int, ...]:
    """Addresses from a list of numbers and ranges, e.g. ``"1-8,12,20-24"``.

    Duplicates and overlaps are merged; the result is sorted. Raises ProtocolError
    (RangeError for numbers outside 1-96) naming the offending part.
    """
    found: set[int] = set()
    if not text.strip():
        raise ProtocolError("addresses: nothing given; write e.g. 1-96 or 1-8,12")
    for part in text.split(","):
        if not part.strip():
            raise ProtocolError(f"addresses {text!r}: empty item between commas")
        low_text, dash, high_text = part.partition("-")
        low = _number(low_text, text)
        high = _number(high_text, text) if dash else low
        if high < low:
            raise ProtocolError(f"addresses {text!r}: range {part.strip()!r} runs backwards")
        found.update(range(low, high + 1))
    return tuple(sorted(found))


def format_addresses(addresses: Iterable[int]) -> str:
    """The shortest text for ``addresses``: runs of three or more as ranges."""
    ordered = sorted(set(addresses))
    parts: list[str] = []
    i = 0
    while i < len(ordered):
        j = i
        while j + 1 < len(ordered) and ordered[j + 1] == ordered[j] + 1:
            j += 1
        if j - i >= 2:
            parts.append(f"{ordered[i]}-{ordered[j]}")
        else:
            parts.extend(str(a) for a in ordered[i : j + 1])
        i = j + 1
    return ",".join(parts)
