"""Fakes for driving the bus arbiter step by step on a fake clock.

``FakeLine`` is a transport factory: each open gives a ``FakeTransport`` that records
every write with the fake clock's time, and can be told to fail, to stall (a write
that advances the clock) or to refuse to open. ``drive`` runs ``pump()`` and advances
the clock to each step's time, as the arbiter's thread would, but deterministically.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from scheduler.bus.arbiter import BusArbiter
from scheduler.bus.events import BusEvent
from scheduler.errors import PortLostError, TransportError
from scheduler.protocol import Command, Frame, decode
from scheduler.testing import FakeClock

_names = itertools.count()


class FakeTransport:
    """A port that accepts bytes at once (like a pty) and remembers when."""

    def __init__(self, clock: FakeClock, line: FakeLine) -> None:
        self._clock, self._line = clock, line
        self.url = "fake://line"
        self.is_open = True

    def write(self, data: bytes) -> None:
        if not self.is_open:
            raise PortLostError("port fake://line lost: closed")
        if self._line.fail_writes:
            self._line.fail_writes -= 1
            self.is_open = False
            raise PortLostError("port fake://line lost: input/output error (unplugged?)")
        self._line.writes.append((self._clock.monotonic(), bytes(data)))
        if self._line.on_write is not None:
            self._line.on_write()
        if self._line.stall:
            stall, self._line.stall = self._line.stall, 0.0
            self._clock.advance(stall)

    def read(self, size: int, timeout: float | None) -> bytes:
        return b""

    def close(self) -> None:
        self.is_open = False


class FakeLine:
    """A transport factory over one fake line."""

    def __init__(self, clock: FakeClock) -> None:
        self.clock = clock
        self.writes: list[tuple[float, bytes]] = []
        self.opens: list[float] = []
        self.refuse = 0  # refuse this many opens
        self.fail_writes = 0  # fail this many writes (the port vanishes)
        self.stall = 0.0  # the next write blocks this long
        self.on_write: Callable[[], None] | None = None  # called after each write

    def __call__(self) -> FakeTransport:
        self.opens.append(self.clock.monotonic())
        if self.refuse:
            self.refuse -= 1
            raise TransportError("cannot open port fake://line: no such device")
        return FakeTransport(self.clock, self)

    def frames(self) -> list[tuple[float, Frame]]:
        return [(at, Frame.from_bytes(data)) for at, data in self.writes]

    def commands(self) -> list[tuple[int, Command]]:
        return [(frame.address, decode(frame)) for _, frame in self.frames()]

    def starts(self) -> list[float]:
        return [at for at, _ in self.writes]


def drive(bus: BusArbiter, clock: FakeClock, until: float) -> None:
    """Run the arbiter's steps until the fake clock reads ``until``."""
    for _ in range(1_000_000):
        step = bus.pump()
        if step is None or step > until:
            clock.advance_to(until)
            return
        clock.advance_to(step)
    raise AssertionError("the arbiter made no progress")


@pytest.fixture
def line(clock: FakeClock) -> FakeLine:
    return FakeLine(clock)


@pytest.fixture
def make_bus(line: FakeLine, clock: FakeClock) -> Iterator[Callable[..., BusArbiter]]:
    """Open (not start) an arbiter on the fake line; closed after the test."""
    made: list[BusArbiter] = []

    def make(*, require_port: bool = True, **options: Any) -> BusArbiter:
        options.setdefault("name", f"fake://line-{next(_names)}")
        bus = BusArbiter(line, clock=clock, **options)
        bus.open(require_port=require_port)
        made.append(bus)
        return bus

    yield make
    for bus in made:
        bus.close(drain=False)


@pytest.fixture
def events() -> list[BusEvent]:
    return []
