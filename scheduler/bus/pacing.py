"""Wire-time arithmetic of a telemetry line (pure: no I/O, no clock, no threads).

A UART sends each byte as one start bit, the data bits, an optional parity bit and the
stop bits. At 9600 baud 8N1 that is 10 bits, 1.042 ms a byte, 8.333 ms an 8-byte frame:
at most 120 frames/s on one line.

The arbiter paces from this computed wire time, never from ``flush()``: a pty or a USB
adapter accepts bytes at once, and ``tcdrain`` returns early on some adapters. Slots are
absolute deadlines (``due += slot``), so time spent writing adds no drift::

    due(n+1) = planned(n) + slot       slot = frame time + extra inter-frame gap
    planned(n) = due(n)                while the line is busy and start - due <= slot
    planned(n) = start - tolerance     after a stall (later than that)
    ready = max(not before, address free)         drives an idle line instead

Wake-ups run late by tens of microseconds, and on a loaded machine now and then by a
millisecond or more (a timer, the interpreter lock, the scheduler). A frame may
therefore start up to ``slack`` of a slot (the tolerance) before its slot, and up to
one slot of lateness is carried: the frames after a late one start at the spacing
floor, ``(1 - slack)`` slots apart, until the schedule is caught up. So jitter costs
no throughput, while the start-to-start spacing never drops below ``(1 - slack)``
slots. More than a slot late (a stall, an idle line, a port loss) is forgotten rather
than paid back: frames never leave faster than that floor, and never as a burst.
Carrying only a tolerance cost 2-4% of a line's throughput with 4-16 buses in one
process on a loaded 2-vCPU VM (bench/multibus.py): every late wake-up was lost time.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import NamedTuple

from scheduler.errors import LineFormatError
from scheduler.protocol.frame import FRAME_LEN

BAUD_MIN, BAUD_MAX = 50, 4_000_000
DATA_BITS = (5, 6, 7, 8)
PARITIES = ("N", "E", "O", "M", "S")
STOP_BITS = (1.0, 1.5, 2.0)
DEFAULT_SLACK = 0.01
# How many times the arbiter sends a command of each kind (the rest once), and how long
# after one copy it sends the next: the compiler spaces a plan by the same figures.
DEFAULT_REDUNDANCY: Mapping[str, int] = MappingProxyType({"stop": 2})
DEFAULT_REPEAT_GAP = 0.1  # NOTES.md: controllers repeat a stop about 100 ms later

_FORMAT = re.compile(r"^\s*([5-8])\s*([NEOMS])\s*(1|1\.5|2)\s*$", re.IGNORECASE)


@dataclass(frozen=True, slots=True)
class LineFormat:
    """Baud rate and character format of a line; 9600 8N1 by default."""

    baud: int = 9600
    data_bits: int = 8
    parity: str = "N"
    stop_bits: float = 1

    def __post_init__(self) -> None:
        if isinstance(self.baud, bool) or not isinstance(self.baud, int):
            raise LineFormatError(f"baud must be a whole number, got {self.baud!r}")
        if not BAUD_MIN <= self.baud <= BAUD_MAX:
            raise LineFormatError(f"baud must be {BAUD_MIN}-{BAUD_MAX}, got {self.baud}")
        if self.data_bits not in DATA_BITS or isinstance(self.data_bits, bool):
            raise LineFormatError(f"data bits must be 5-8, got {self.data_bits!r}")
        if not isinstance(self.parity, str) or self.parity.upper() not in PARITIES:
            raise LineFormatError(f"parity must be one of N E O M S, got {self.parity!r}")
        if isinstance(self.stop_bits, bool) or self.stop_bits not in STOP_BITS:
            raise LineFormatError(f"stop bits must be 1, 1.5 or 2, got {self.stop_bits!r}")
        object.__setattr__(self, "parity", self.parity.upper())
        object.__setattr__(self, "stop_bits", float(self.stop_bits))

    @classmethod
    def parse(cls, text: str, baud: int = 9600) -> LineFormat:
        """A format from its usual short form, e.g. ``8N1``, ``7E1``, ``8N2``."""
        match = _FORMAT.match(text)
        if match is None:
            raise LineFormatError(
                f"format must look like 8N1 (data bits 5-8, parity N/E/O/M/S, "
                f"stop bits 1/1.5/2), got {text!r}"
            )
        data, parity, stop = match.groups()
        return cls(baud=baud, data_bits=int(data), parity=parity, stop_bits=float(stop))

    @property
    def label(self) -> str:
        """The short form: ``8N1``."""
        stop = f"{self.stop_bits:g}"
        return f"{self.data_bits}{self.parity}{stop}"

    def __str__(self) -> str:
        return f"{self.baud} {self.label}"

    @property
    def bits_per_byte(self) -> float:
        """Bits on the wire per byte: start + data + parity + stop."""
        return 1 + self.data_bits + (0 if self.parity == "N" else 1) + self.stop_bits

    @property
    def byte_time(self) -> float:
        """Seconds one byte occupies the wire."""
        return self.bits_per_byte / self.baud

    def frame_time(self, length: int = FRAME_LEN) -> float:
        """Seconds a frame of ``length`` bytes occupies the wire."""
        return length * self.byte_time

    def frames_per_second(self, length: int = FRAME_LEN) -> float:
        """The line's capacity in back-to-back frames of ``length`` bytes."""
        return 1.0 / self.frame_time(length)


def slot_time(fmt: LineFormat, extra_gap: float = 0.0, length: int = FRAME_LEN) -> float:
    """Seconds from one frame start to the next when the line is saturated."""
    if extra_gap < 0 or not math.isfinite(extra_gap):
        raise LineFormatError(f"extra inter-frame gap must be 0 or more seconds, got {extra_gap}")
    return fmt.frame_time(length) + extra_gap


@dataclass(frozen=True)
class LineTiming:
    """How one line keeps frames apart: the one policy the arbiter paces by and the
    compiler plans by, so a plan and the wire cannot disagree.

    Frames are a slot apart on the line (the frame time and ``extra_gap``); frames to
    one address ``address_gap`` apart and at least a slot; a command of a kind in
    ``redundancy`` is sent that many times, each copy ``repeat_gap`` (and at least the
    address spacing) after the last.
    """

    fmt: LineFormat = LineFormat()
    extra_gap: float = 0.0
    address_gap: float = 0.0
    repeat_gap: float = DEFAULT_REPEAT_GAP
    redundancy: Mapping[str, int] = field(default_factory=lambda: DEFAULT_REDUNDANCY)

    @property
    def slot(self) -> float:
        return slot_time(self.fmt, self.extra_gap)

    def copies(self, kind: str) -> int:
        return self.redundancy.get(kind, 1)

    def spacing(self, copies: int = 1) -> float:
        """Seconds from a command's first frame to the soonest the next frame to the
        same address may start, on an idle line, for a command sent ``copies`` times."""
        after = max(self.address_gap, self.slot)
        return (copies - 1) * max(self.repeat_gap, after) + after


class Slot(NamedTuple):
    """When the next frame should start on the line, and the soonest it may."""

    target: float
    earliest: float


def next_slot(due: float | None, last_start: float | None, slot: float, slack: float) -> Slot:
    """The next free slot of a line whose schedule says ``due`` and whose last frame
    started at ``last_start`` (both None on a line that has sent nothing)."""
    if due is None or last_start is None:
        return Slot(-math.inf, -math.inf)
    floor = last_start + (1.0 - slack) * slot
    return Slot(max(due, floor), max(due - slack * slot, floor))


def address_free(last_start: float | None, gap: float) -> float:
    """The soonest a frame may start to an address last sent to at ``last_start``."""
    return -math.inf if last_start is None else last_start + gap


def ready_time(not_before: float, address_ready: float) -> float:
    """The soonest an item may start, the line aside."""
    return max(not_before, address_ready)


def planned_start(
    due: float | None, ready: float, now: float, tolerance: float, carry: float = 0.0
) -> float:
    """The start the schedule books for an item that became ready at ``ready``, chosen at
    ``now`` (when its write begins).

    On a busy line (the slot ``due`` came after the item was ready) a wake-up up to
    ``carry`` late (the arbiter passes one slot) is booked at the slot, so later frames
    make it up at the spacing floor; a later one (a stall) is booked at most
    ``tolerance`` late and the rest forgotten. On an idle line the item's own ready
    time counts, unless it is more than a tolerance ago (it waited through a port loss,
    say): then the frame starts a fresh schedule.
    """
    if due is not None and due >= ready:
        return due if now - due <= carry else max(due, now - tolerance)
    return ready if now - ready <= tolerance else now


def next_due(planned: float, start: float, slot: float) -> float:
    """The schedule after a frame planned for ``planned`` started at ``start``.

    Lateness within one slot is carried (absorbed by the slack of later frames); more
    than a slot late means a stall or an idle line, and the schedule restarts.
    """
    if start - planned > slot:
        return start + slot
    return planned + slot


def effective_start(write_began: float, write_ended: float, tolerance: float) -> float:
    """When a frame is taken to have started: a write that blocked longer than
    ``tolerance`` may have put the bytes out only as it returned."""
    return write_ended if write_ended - write_began > tolerance else write_began
