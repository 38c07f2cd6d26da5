"""Wire-time arithmetic: line formats, frame times, and the slot schedule.

Expected times are worked out by hand: bits per byte = 1 start + data + parity + stop,
frame = 8 bytes, time = bits / baud.
"""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scheduler.bus import pacing
from scheduler.bus.pacing import LineFormat
from scheduler.errors import LineFormatError

# (format, bits per byte, frame time in ms, frames per second, why)
FORMATS = [
    (LineFormat(), 10, 8.333333, 120.0, "the BBV default, 9600 8N1 (NOTES.md: 8.333 ms)"),
    (LineFormat(baud=4800), 10, 16.666667, 60.0, "half the baud, twice the time"),
    (LineFormat(baud=19200), 10, 4.166667, 240.0, "double the baud"),
    (LineFormat(data_bits=7, parity="E"), 10, 8.333333, 120.0, "7E1: the parity bit replaces one"),
    (LineFormat(stop_bits=2), 11, 9.166667, 109.090909, "8N2: one more stop bit"),
    (LineFormat(parity="O"), 11, 9.166667, 109.090909, "8O1: parity adds a bit"),
    (LineFormat(data_bits=7), 9, 7.5, 133.333333, "7N1: one data bit fewer"),
    (LineFormat(stop_bits=1.5), 10.5, 8.75, 114.285714, "1.5 stop bits"),
    (LineFormat(baud=1200, data_bits=5), 7, 46.666667, 21.428571, "5N1 at 1200"),
]


@pytest.mark.parametrize(("fmt", "bits", "frame_ms", "fps", "why"), FORMATS)
def test_frame_time_table(
    fmt: LineFormat, bits: float, frame_ms: float, fps: float, why: str
) -> None:
    assert fmt.bits_per_byte == bits, why
    assert fmt.byte_time == pytest.approx(bits / fmt.baud), why
    assert fmt.frame_time() * 1e3 == pytest.approx(frame_ms, abs=1e-6), why
    assert fmt.frames_per_second() == pytest.approx(fps, abs=1e-6), why


# (text, baud, expected, why)
PARSED = [
    ("8N1", 9600, LineFormat(), "the usual spelling"),
    ("8n1", 9600, LineFormat(), "lower case"),
    (" 7E1 ", 4800, LineFormat(4800, 7, "E", 1), "spaces around"),
    ("8N2", 19200, LineFormat(19200, 8, "N", 2), "two stop bits"),
    ("8O1.5", 9600, LineFormat(9600, 8, "O", 1.5), "one and a half stop bits"),
]


@pytest.mark.parametrize(("text", "baud", "expected", "why"), PARSED)
def test_parse(text: str, baud: int, expected: LineFormat, why: str) -> None:
    assert LineFormat.parse(text, baud) == expected, why


def test_label_round_trips() -> None:
    for fmt in (LineFormat(), LineFormat(4800, 7, "E", 2), LineFormat(stop_bits=1.5)):
        assert LineFormat.parse(fmt.label, fmt.baud) == fmt
    assert str(LineFormat()) == "9600 8N1"


# (build, message fragment, why)
REFUSED = [
    (lambda: LineFormat.parse("9N1"), "format must look like 8N1", "9 data bits"),
    (lambda: LineFormat.parse("8X1"), "format must look like 8N1", "no parity X"),
    (lambda: LineFormat.parse("8N3"), "format must look like 8N1", "3 stop bits"),
    (lambda: LineFormat.parse(""), "format must look like 8N1", "empty"),
    (lambda: LineFormat(baud=0), "baud must be 50-4000000, got 0", "zero baud"),
    (lambda: LineFormat(baud=10_000_000), "baud must be 50-4000000", "beyond any UART"),
    (lambda: LineFormat(baud=9600.5), "baud must be a whole number", "fractional baud"),
    (lambda: LineFormat(data_bits=9), "data bits must be 5-8, got 9", "9 data bits"),
    (lambda: LineFormat(parity="X"), "parity must be one of N E O M S", "unknown parity"),
    (lambda: LineFormat(stop_bits=3), "stop bits must be 1, 1.5 or 2, got 3", "3 stop bits"),
    (lambda: pacing.slot_time(LineFormat(), -0.001), "extra inter-frame gap", "negative gap"),
]


@pytest.mark.parametrize(("build", "fragment", "why"), REFUSED)
def test_refused(build: object, fragment: str, why: str) -> None:
    with pytest.raises(LineFormatError, match=fragment.replace(".", r"\.")):
        build()


def test_slot_adds_the_extra_gap() -> None:
    assert pacing.slot_time(LineFormat(), 0.002) == pytest.approx(0.008333333 + 0.002)


FT = LineFormat().frame_time()
SLACK = 0.01
TOL = SLACK * FT

# (due, last start, expected target, expected earliest, why)
SLOTS = [
    (None, None, -math.inf, -math.inf, "a line that has sent nothing is free"),
    (10.0, 10.0 - FT, 10.0, 10.0 - SLACK * FT, "on schedule: the slot, a tolerance early"),
    (
        10.0,
        10.0 - FT + 0.0005,
        10.0 - FT + 0.0005 + (1 - SLACK) * FT,
        10.0 - FT + 0.0005 + (1 - SLACK) * FT,
        "the last frame started late: never closer than (1 - slack) frame times",
    ),
    (12.0, 10.0, 12.0, 12.0 - SLACK * FT, "an idle stretch: the due time rules"),
]


@pytest.mark.parametrize(("due", "last", "target", "earliest", "why"), SLOTS)
def test_next_slot(
    due: float | None, last: float | None, target: float, earliest: float, why: str
) -> None:
    slot = pacing.next_slot(due, last, FT, SLACK)
    assert slot.target == pytest.approx(target), why
    assert slot.earliest == pytest.approx(earliest), why


# (planned, start, expected next due, why)
DUES = [
    (10.0, 10.0, 10.0 + FT, "on time: the absolute schedule goes on"),
    (10.0, 10.003, 10.0 + FT, "late within a slot: the schedule keeps its phase"),
    (10.0, 10.0 + 2 * FT, 10.0 + 3 * FT, "a stall: the schedule restarts from the real start"),
]


@pytest.mark.parametrize(("planned", "start", "expected", "why"), DUES)
def test_next_due(planned: float, start: float, expected: float, why: str) -> None:
    assert pacing.next_due(planned, start, FT) == pytest.approx(expected), why


# (due, ready, now, expected booking, why)
PLANS = [
    (None, 5.0, 5.0, 5.0, "the first frame on a line: its ready time"),
    (10.0, 9.0, 10.0, 10.0, "busy line, on time: the slot"),
    (10.0, 9.0, 10.0 + TOL / 2, 10.0, "busy line, late within the tolerance: the slot"),
    (10.0, 9.0, 10.0 + 3 * TOL, 10.0 + 2 * TOL, "busy line, later: one tolerance made up"),
    (4.0, 5.0, 5.0 + TOL / 2, 5.0, "idle line, a prompt wake-up: the ready time"),
    (4.0, 5.0, 9.0, 9.0, "waited long on an idle line (a port loss): a fresh start"),
]


@pytest.mark.parametrize(("due", "ready", "now", "expected", "why"), PLANS)
def test_planned_start(
    due: float | None, ready: float, now: float, expected: float, why: str
) -> None:
    assert pacing.planned_start(due, ready, now, TOL) == pytest.approx(expected), why


def test_effective_start_of_a_blocking_write() -> None:
    assert pacing.effective_start(1.0, 1.00001, 0.0001) == 1.0
    assert pacing.effective_start(1.0, 2.0, 0.0001) == 2.0
    assert pacing.address_free(None, 0.08) == -math.inf
    assert pacing.address_free(1.0, 0.08) == pytest.approx(1.08)
    assert pacing.ready_time(1.0, 2.0) == 2.0


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(min_value=0.0, max_value=0.02), min_size=2, max_size=60))
def test_schedule_never_crowds(lateness: list[float]) -> None:
    """Whatever the wake-up lateness, starts stay at least (1 - slack) slots apart."""
    tol = SLACK * FT
    due: float | None = None
    last: float | None = None
    starts: list[float] = []
    now = 0.0
    for late in lateness:
        slot = pacing.next_slot(due, last, FT, SLACK)
        at = max(now, slot.target) + late  # the thread wakes late by `late`
        assert at >= slot.earliest
        planned = pacing.planned_start(due, 0.0, at, tol)
        due = pacing.next_due(planned, at, FT)
        last = at
        starts.append(at)
        now = at
    gaps = [b - a for a, b in itertools.pairwise(starts)]
    assert min(gaps) >= (1 - SLACK) * FT - 1e-12


# (due, ready, now, carry, expected booking, why)
CARRIED = [
    (10.0, 9.0, 10.0 + 3 * TOL, FT, 10.0, "late within a slot: booked at the slot"),
    (10.0, 9.0, 10.0 + FT, FT, 10.0, "a whole slot late: still carried"),
    (10.0, 9.0, 10.0 + 2 * FT, FT, 10.0 + 2 * FT - TOL, "later: a stall, forgotten"),
    (4.0, 5.0, 9.0, FT, 9.0, "an idle line carries nothing"),
]


@pytest.mark.parametrize(("due", "ready", "now", "carry", "expected", "why"), CARRIED)
def test_planned_start_carries_up_to_a_slot_of_lateness(
    *, due: float, ready: float, now: float, carry: float, expected: float, why: str
) -> None:
    assert pacing.planned_start(due, ready, now, TOL, carry) == pytest.approx(expected), why


@pytest.mark.parametrize(
    ("timing", "copies", "expected", "why"),
    [
        (pacing.LineTiming(), 1, 1 / 120, "9600 8N1: a frame time"),
        (pacing.LineTiming(), 2, 0.1 + 1 / 120, "a stop's copy a repeat gap later, then a slot"),
        (pacing.LineTiming(address_gap=0.08), 1, 0.08, "the address gap, over a slot"),
        (pacing.LineTiming(address_gap=0.15), 2, 0.3, "the copy after the address gap too"),
        (pacing.LineTiming(extra_gap=0.01), 1, 1 / 120 + 0.01, "a line gap lengthens the slot"),
    ],
)
def test_line_timing_spacing(
    timing: pacing.LineTiming, copies: int, expected: float, why: str
) -> None:
    assert timing.spacing(copies) == pytest.approx(expected), why
