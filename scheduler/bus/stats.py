"""Live statistics of one line: what went out, how late, what was dropped, the port.

Pure: the arbiter feeds times in and asks for a :class:`BusStats` snapshot, a plain
dataclass whose ``as_dict()`` is ready for JSON.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

from scheduler.bus.events import DropReason, PortState
from scheduler.bus.lanes import Lane
from scheduler.bus.waker import Pacing
from scheduler.protocol import Command, Frame, describe

LATENESS_SAMPLES = 1024


def percentile(values: list[float], q: float) -> float:
    """Nearest-rank percentile ``q`` (0-100) of ``values``; NaN when there are none."""
    if not values:
        return math.nan
    ordered = sorted(values)
    rank = max(1, math.ceil(q / 100.0 * len(ordered)))
    return ordered[min(rank, len(ordered)) - 1]


@dataclass(frozen=True, slots=True)
class LastFrame:
    """The last frame sent to one address."""

    wall: datetime
    command: str
    hex: str

    def as_dict(self) -> dict[str, str]:
        return {"at": self.wall.isoformat(), "command": self.command, "hex": self.hex}


@dataclass(frozen=True, slots=True)
class BusStats:
    """A snapshot of a line's arbiter."""

    url: str
    state: PortState
    frames_sent: int
    bytes_sent: int
    window: float  # seconds the rates below are measured over
    frames_per_second: float
    line_limit: float  # frames/s the line can carry (frame time plus extra gap)
    utilisation: float  # share of the window the wire was carrying frame bits
    queue_depth: dict[Lane, int]
    lateness_p50: float  # seconds, start minus not-before, over recent frames
    lateness_p99: float
    lateness_max: float
    late_sent: int  # sent after their latest deadline (LatePolicy.SEND_LATE)
    drops: dict[DropReason, int]
    port_losses: int
    reopen_attempts: int
    last_frames: dict[int, LastFrame] = field(default_factory=dict)
    pacing: Pacing = Pacing.SOFTWARE  # who keeps frames apart: the UART or the thread

    @property
    def queued(self) -> int:
        return sum(self.queue_depth.values())

    def as_dict(self) -> dict[str, Any]:
        def num(value: float) -> float | None:
            return None if math.isnan(value) else round(value, 6)

        return {
            "url": self.url,
            "state": self.state.value,
            "frames_sent": self.frames_sent,
            "bytes_sent": self.bytes_sent,
            "window_s": self.window,
            "frames_per_second": round(self.frames_per_second, 3),
            "line_limit": round(self.line_limit, 3),
            "utilisation": round(self.utilisation, 4),
            "queue_depth": {lane.name.lower(): n for lane, n in self.queue_depth.items()},
            "lateness_s": {
                "p50": num(self.lateness_p50),
                "p99": num(self.lateness_p99),
                "max": num(self.lateness_max),
            },
            "late_sent": self.late_sent,
            "drops": {reason.value: self.drops.get(reason, 0) for reason in DropReason},
            "port_losses": self.port_losses,
            "reopen_attempts": self.reopen_attempts,
            "pacing": self.pacing.value,
            "last_frames": {
                str(address): {
                    "at": last.wall.isoformat(),
                    "command": last.command,
                    "hex": last.hex,
                }
                for address, last in sorted(self.last_frames.items())
            },
        }


class StatsRecorder:
    """Counts and windows behind :class:`BusStats`."""

    def __init__(self, frame_time: float, slot: float, window: float = 10.0) -> None:
        self.frame_time, self.slot, self.window = frame_time, slot, window
        self.frames_sent = 0
        self.bytes_sent = 0
        self.late_sent = 0
        self.port_losses = 0
        self.reopen_attempts = 0
        self.drops: Counter[DropReason] = Counter()
        self._starts: deque[float] = deque()
        self._lateness: deque[float] = deque(maxlen=LATENESS_SAMPLES)
        self._since: float | None = None
        # Per address, what was last sent; its text is built only when a snapshot asks
        # (describe() and hex() on every frame were ~6% of a saturated bus's samples).
        self._last: dict[int, tuple[datetime, Command, Frame]] = {}
        self._last_text: dict[int, tuple[tuple[datetime, Command, Frame], LastFrame]] = {}

    def started(self, now: float) -> None:
        if self._since is None:
            self._since = now

    def sent(
        self,
        start: float,
        *,
        nbytes: int,
        lateness: float,
        address: int,
        wall: datetime,
        command: Command,
        frame: Frame,
        late: bool,
    ) -> None:
        self.frames_sent += 1
        self.bytes_sent += nbytes
        if late:
            self.late_sent += 1
        starts = self._starts
        starts.append(start)
        self._lateness.append(lateness)
        self._last[address] = (wall, command, frame)
        horizon = start - self.window
        while starts[0] < horizon:
            starts.popleft()

    @property
    def last_frames(self) -> dict[int, LastFrame]:
        """The last frame sent to each address, as text."""
        out: dict[int, LastFrame] = {}
        for address, raw in self._last.items():
            cached = self._last_text.get(address)
            if cached is None or cached[0] is not raw:
                cached = (raw, LastFrame(raw[0], describe(raw[1]), raw[2].hex()))
                self._last_text[address] = cached
            out[address] = cached[1]
        return out

    def dropped(self, reason: DropReason) -> None:
        self.drops[reason] += 1

    def _trim(self, now: float) -> None:
        while self._starts and self._starts[0] < now - self.window:
            self._starts.popleft()

    def snapshot(
        self,
        now: float,
        url: str,
        state: PortState,
        depths: dict[Lane, int],
        pacing: Pacing = Pacing.SOFTWARE,
    ) -> BusStats:
        self._trim(now)
        span = min(self.window, now - self._since) if self._since is not None else 0.0
        count = len(self._starts)
        rate = count / span if span > 0 else 0.0
        samples = list(self._lateness)
        return BusStats(
            url=url,
            state=state,
            frames_sent=self.frames_sent,
            bytes_sent=self.bytes_sent,
            window=self.window,
            frames_per_second=rate,
            line_limit=1.0 / self.slot,
            utilisation=min(1.0, rate * self.frame_time),
            queue_depth=dict(depths),
            lateness_p50=percentile(samples, 50),
            lateness_p99=percentile(samples, 99),
            lateness_max=max(samples) if samples else math.nan,
            late_sent=self.late_sent,
            drops=dict(self.drops),
            port_losses=self.port_losses,
            reopen_attempts=self.reopen_attempts,
            last_frames=self.last_frames,
            pacing=pacing,
        )
