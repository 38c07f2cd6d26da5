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
slot is made up by the frames after it (see :mod:`scheduler.bus.pacing`), so the
sleep aims at the slot minus the learned median oversleep of timer wake-ups. Measured
on a 2-vCPU Linux VM with the thread's timer slack at 1 us, a sleep of 8 ms woke 55 us
late at the median, 80 us at p90 and 100-130 us at p99: with the tolerance (83 us at
9600 8N1) nearly all land in time, and a spin is needed only for a wake-up that comes
before the frame may start (the median aim lands half of them early when the line is
catching up at its spacing floor, and on fast lines). That spin is bounded
(``SPIN_MAX``); anything earlier sleeps again. The busy poll this replaces cost about
0.7 ms of CPU a frame and held the interpreter lock meanwhile.

A fake clock's waits are exact, so on one the thread sleeps straight to the slot.
"""

from __future__ import annotations

import enum

#: a wake-up this close before the soonest instant a frame may start spins the rest
SPIN_MAX = 0.0002
#: how far one sample moves the learned oversleep. It tracks the median, not the mean:
#: a wake-up 1.7 ms late once in a few hundred pulled a mean to 87 us while the median
#: was 50 us, and the aim then woke most frames early.
MEDIAN_STEP = 0.000002
MAX_OVERSLEEP = 0.002


class Pacing(enum.Enum):
    """Who keeps the frames a slot apart on the wire."""

    UART = "uart"  # the port's transmit buffer; the thread keeps it topped up
    SOFTWARE = "software"  # the thread's timed wake-ups on absolute deadlines


class WakeTuner:
    """Learned oversleep of timer wake-ups, and where to aim a sleep before a slot."""

    def __init__(self, *, learn: bool) -> None:
        self.learn = learn
        self.oversleep = 0.0

    def aim(self, slot: float) -> float:
        """The instant to sleep until for a frame due to start at ``slot``: the learned
        median oversleep before it. Exact waits (a fake clock's) go to the slot."""
        return slot - self.oversleep if self.learn else slot

    def spin(self, remaining: float) -> bool:
        """Whether ``remaining`` seconds before a frame may start are spun, not slept."""
        return self.learn and 0.0 < remaining <= SPIN_MAX

    def overslept(self, late: float) -> None:
        """A timed wait ended ``late`` seconds after it was asked to."""
        if self.learn:
            if late > self.oversleep:
                self.oversleep = min(MAX_OVERSLEEP, self.oversleep + MEDIAN_STEP)
            elif late < self.oversleep:
                self.oversleep = max(0.0, self.oversleep - MEDIAN_STEP)


def uart_handover(wire_free: float, frame_time: float) -> float:
    """When to hand the next frame to a UART whose wire frees at ``wire_free``: half a
    frame before, so that it waits queued behind the one draining."""
    return wire_free - 0.5 * frame_time


def uart_wire_free(now: float, backlog_bytes: int, byte_time: float) -> float:
    """When a UART holding ``backlog_bytes`` unsent bytes at ``now`` has sent them all."""
    return now + max(0, backlog_bytes) * byte_time
