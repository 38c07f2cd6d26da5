"""How the arbiter's thread times its wake-ups so that a write starts on its slot.

Pure arithmetic on measured numbers: the thread measures, this decides. Between
"sleep until T" and bytes handed to the port stand two delays that, measured on a
2-vCPU Linux VM, are far larger than the slack pacing allows (1% of a frame time,
83 us at 9600 8N1): a timer wakes 0.1-0.2 ms late (p99 over 2 ms), and the first
steps after an 8 ms sleep run cold (a decision that takes 8 us warm took ~110 us).
Jitter on both is too large to learn away. So the thread sleeps until a short while
before the slot (the learned oversleep plus a margin), and spends that last stretch
polling the clock: bounded to well under a millisecond per frame, and only when a
frame is due then, so an idle line costs no CPU. A fake clock's waits are exact and it
never needs (nor could survive) the polling, so it is used only with the system clock.

Even warm, a decision takes tens of microseconds to reach the write; the polling stops
that much (``lead``, learned, at most the pacing tolerance) before the slot, so the
write begins on it. A frame never starts before the instant its decision allowed.
"""

from __future__ import annotations

MAX_OVERSLEEP = 0.002
SPIN_MARGIN = 0.0005


class WakeTuner:
    """Learned oversleep of timer wake-ups, and the split of a wait into sleep and poll."""

    def __init__(self, *, poll: bool, max_lead: float) -> None:
        self.poll = poll
        self.max_lead = max_lead
        self.oversleep = 0.0
        self.lead = 0.0

    @property
    def poll_window(self) -> float:
        """How long before a deadline the thread stops sleeping and polls instead."""
        return self.oversleep + SPIN_MARGIN if self.poll else 0.0

    def timeout(self, remaining: float) -> float | None:
        """Seconds to sleep when ``remaining`` are left; None: poll the rest."""
        window = self.poll_window
        if not self.poll:
            return remaining
        if remaining <= window:
            return None
        return remaining - window

    def decided(self, latency: float) -> None:
        """A write began ``latency`` seconds after the polling that preceded it stopped."""
        if self.poll:
            latency = min(self.max_lead, max(0.0, latency))
            self.lead = 0.8 * self.lead + 0.2 * latency

    def overslept(self, late: float) -> None:
        """A timed wait ended ``late`` seconds after it was asked to."""
        late = min(MAX_OVERSLEEP, max(0.0, late))
        self.oversleep = 0.8 * self.oversleep + 0.2 * late
