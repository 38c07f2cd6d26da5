"""A receiver's answer to REPORT POSITION, read off a line's return pair.

The answer is the 12-byte report of :mod:`scheduler.protocol.position`; the spec marks
the command as proposed, so a receiver may not answer at all, and bytes of other
addresses' answers (or noise) may come first. :func:`await_report` hunts the answer of
one address through whatever arrives, for a bounded time, and says what else it heard.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from scheduler.clock import Clock
from scheduler.protocol import Garbage
from scheduler.protocol.position import REPORT_LEN, PositionReport
from scheduler.protocol.stream import PositionReader

#: reads wait this fixed length: a port's read timeout is set only when it changes (a
#: reconfiguration on some ports), and the deadline is never missed by more than this
_POLL_S = 0.05


@dataclass
class Answer:
    """What the return pair carried after a REPORT POSITION went out."""

    report: PositionReport | None = None
    at: float | None = None  # monotonic, when the answer was read
    skipped: int = 0  # bytes that were no report
    others: int = 0  # reports from other addresses

    def heard(self) -> str:
        """What came instead of the answer, in words ("" if nothing)."""
        parts = []
        if self.others:
            parts.append(f"{self.others} report(s) from other addresses")
        if self.skipped:
            parts.append(f"{self.skipped} byte(s) that were no report")
        return ", ".join(parts)


def await_report(
    receive: Callable[[int, float], bytes], address: int, timeout: float, clock: Clock
) -> Answer:
    """Read with ``receive(size, timeout)`` until ``address``'s answer or ``timeout`` passes."""
    reader = PositionReader()
    answer = Answer()
    end = clock.monotonic() + timeout
    while (left := end - clock.monotonic()) > 0:
        for item in reader.feed(receive(REPORT_LEN, min(left, _POLL_S))):
            if isinstance(item, Garbage):
                answer.skipped += len(item.data)
            elif item.address != address:
                answer.others += 1
            else:
                answer.report, answer.at = item, clock.monotonic()
                return answer
    answer.skipped += reader.pending
    return answer
