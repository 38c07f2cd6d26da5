"""How the arbiter's thread times its writes: the UART's own buffer, or a timed sleep.

Pure arithmetic on measured numbers: the thread measures, this decides.

**UART pacing** (a real serial port): the UART sends queued bytes back to back at
exactly the line's rate, so the thread need not be on time at all. It hands the next
frame to the driver while the previous one still drains (at most one frame queued
behind the one on the wire, read from pyserial's ``out_waiting``), and books it to
start when the wire frees. It wakes once a frame, half a frame time before the wire
frees: an oversleep of up to 4 ms at 9600 baud costs nothing, and a stop waits behind
at most the frame on the wire and the one queued.

**Software pacing** (a pty, ``socket://``, ``rfc2217://``, ``sim://``: ports that take
bytes at once or whose buffer says nothing about the wire): the thread sleeps to the
slot. A frame may start from ``tolerance`` before its slot, and lateness up to a
slot is made up by the frames after it (see :mod:`scheduler.bus.pacing`). What counts
is when the write begins, not when the thread wakes: after a wake-up the step still
has to choose the frame (tens of microseconds of Python, more for several lines at
once), and on a line catching up at its spacing floor every microsecond between the
soonest lawful start and the write is lost. So a step is run ``lead`` before its
frame's slot and decides ahead: it chooses the frame, spins the rest of the way (at
most ``SPIN_MAX``) and writes on the instant the frame may start. The lead is learned:
it grows when a frame was ready after its slot and shrinks when it was before, four
to one, so it settles where about one frame in five is ready late, and then by less
than the tolerance mostly; it takes in the timer's oversleep (55 us median, 100-130
us p99 for an 8 ms sleep on a 2-vCPU VM with the thread's timer slack at 1 us), the
interpreter lock and the decision. Aiming the wake-up at the slot and deciding only
once it had come put the write 90-140 us after the soonest start on average with 16
lines (bench/multibus.py): more than the 83 us a frame the floor can make up, so the
lines fell steadily behind, and every stall then cost what they carried.

A fake clock's waits are exact and the decision takes no time on it: there the step is
run at the slot itself, with no lead and no spin.
"""

from __future__ import annotations

import enum
import math

#: the learned lead's bound: time to choose the frames of every line due together
LEAD_MAX = 0.0003
#: a line whose step comes this soon after another's is stepped with it (the shared
#: pacer): its frame is chosen in the same round and written right after, instead of
#: waiting for a wake-up of its own, and the lines it joins stay in phase
JOIN = 0.0001
#: the most a step decides ahead of the soonest instant its frame may start, and so
#: the longest it spins before writing (a step run at its lead, or joined, decides)
SPIN_MAX = LEAD_MAX + JOIN + 0.0001
LEAD_INITIAL = 0.00008
#: a frame chosen ahead is written this long after the instant it may start: the
#: instant is the spacing floor to the microsecond, and a clock read a moment later
#: around the write itself (bench/bus.py stamps every write call) must see it kept
WRITE_GUARD = 0.00001
#: how far one sample moves the lead: up when the frame was ready late, down when
#: early; four to one settles where one frame in five is ready late
LEAD_UP = 0.000004
LEAD_DOWN = 0.000001


class Pacing(enum.Enum):
    """Who keeps the frames a slot apart on the wire."""

    UART = "uart"  # the port's transmit buffer; the thread keeps it topped up
    SOFTWARE = "software"  # the thread's timed wake-ups on absolute deadlines


class WakeTuner:
    """When to run a line's step, and how far ahead a step decides (learned)."""

    def __init__(self, *, learn: bool) -> None:
        self.learn = learn
        self.lead = LEAD_INITIAL if learn else 0.0

    @property
    def window(self) -> float:
        """How far ahead of the soonest start a step chooses its frame (and spins)."""
        return SPIN_MAX if self.learn else 0.0

    @property
    def join(self) -> float:
        """How soon after a due step another is taken in the same round."""
        return JOIN if self.learn else 0.0

    def step_at(self, until: float | None, target: float | None) -> float | None:
        """When to run the next step of a line that waits until ``until`` (None: until
        woken) and whose next frame should start at ``target`` (None: nothing queued):
        the lead before ``target``, and never after ``until``."""
        if until is None or target is None or not self.learn:
            return until
        return min(until, target - self.lead)

    def ready(self, slack: float | None) -> None:
        """A step run at its lead had its frame ready ``slack`` seconds before the
        frame should start (negative: after); None or not finite: nothing learned."""
        if not self.learn or slack is None or not math.isfinite(slack):
            return
        if slack < 0:
            self.lead = min(LEAD_MAX, self.lead + LEAD_UP)
        else:
            self.lead = max(0.0, self.lead - LEAD_DOWN)


def uart_handover(wire_free: float, frame_time: float) -> float:
    """When to hand the next frame to a UART whose wire frees at ``wire_free``: half a
    frame before, so that it waits queued behind the one draining."""
    return wire_free - 0.5 * frame_time


def uart_wire_free(now: float, backlog_bytes: int, byte_time: float) -> float:
    """When a UART holding ``backlog_bytes`` unsent bytes at ``now`` has sent them all."""
    return now + max(0, backlog_bytes) * byte_time
