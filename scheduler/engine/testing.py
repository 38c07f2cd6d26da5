"""A test rig for the engine: engine, arbiters and a simulated line on one fake clock.

Everything runs on the caller's thread: :meth:`Rig.run` advances the clock from one
due time to the next, calling the engine's ``tick`` and each arbiter's ``pump`` in
turn, so what the simulated receivers saw, and when, is exact and repeatable. It
ships with the package (like :mod:`scheduler.testing`) so that any test, ours or a
site's own, can play tours against simulated receivers without a wall clock::

    rig = Rig({"site.yaml": SITE, "tours.yaml": TOURS}, datetime(2026, 3, 2, 10, tzinfo=UTC))
    rig.run(60)
    rig.commands(1)     # [(seconds since start, command), ...] delivered to address 1

``PORT`` in the texts is replaced by the rig's own ``sim://`` line.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Mapping
from datetime import datetime, timedelta
from typing import Any

from scheduler.bus.lease import LeaseState
from scheduler.bus.place import BusPlace
from scheduler.engine.recorder import Recorder, Records
from scheduler.engine.runtime import Engine, EngineOptions
from scheduler.engine.safety import MemoryJournal, OnEntry
from scheduler.engine.sources import Loaded, example_dir
from scheduler.engine.triggers import ClockTriggers
from scheduler.errors import DatabaseUnavailableError
from scheduler.protocol import Command, SavePreset
from scheduler.sim.line import Reception, SimLine
from scheduler.testing import FakeClock
from scheduler.tour.loader import load_texts

_names = itertools.count(1)

SITE = """\
site:
  name: test-site
  timezone: UTC
  location: {latitude: 51.5, longitude: 0.0}
  defaults:
    resume_after: 30s
    transit: 2s
    relay_limits: {wash: 10s, wiper: 1m, lights: 18h}
  buses:
    main: {port: PORT}
  cameras:
    gate: {address: 1, home: 1, wash_preset: 20}
    quay: {address: 2, home: 1, wash_preset: 20}
"""


class TextSource:
    """Definitions from YAML texts in memory; ``change()`` edits them like an apply."""

    description = "test texts"

    def __init__(self, texts: Mapping[str, str]) -> None:
        self.texts = dict(texts)
        self.gen = 1

    def change(self, name: str, text: str | None) -> None:
        if text is None:
            self.texts.pop(name, None)
        else:
            self.texts[name] = text
        self.gen += 1

    def generation(self) -> str:
        return f"t{self.gen}"

    def load(self) -> Loaded:
        return Loaded(load_texts(self.texts), self.generation())


def example_texts() -> dict[str, str]:
    """The example site's files, with its bus on ``PORT`` (the rig's line)."""
    return {
        p.name: p.read_text(encoding="utf-8").replace("sim://main", "PORT")
        for p in sorted(example_dir().glob("*.yaml"))
    }


class Rig:
    def __init__(
        self,
        texts: Mapping[str, str],
        start: datetime,
        *,
        options: EngineOptions | None = None,
        journal: MemoryJournal | None = None,
        presets: Mapping[int, list[int]] | None = None,
        start_engine: bool = True,
    ) -> None:
        self.name = f"rig{next(_names)}"
        port = f"sim://{self.name}"
        self.clock = FakeClock(start)
        self.mono0 = self.clock.monotonic()
        self.wall0 = start
        self.line = SimLine.named(self.name, clock=self.clock)
        for address, numbers in (presets or {}).items():
            # Saved before the engine starts, at distinct times so poses differ.
            for i, number in enumerate(numbers):
                self.line.receivers[address].handle(SavePreset(number), float(i))
        self.source = TextSource({k: v.replace("PORT", port) for k, v in texts.items()})
        self.journal = journal or MemoryJournal()
        self.records = Records(None, Recorder(self.clock, inline=True), engine="rig")
        self.engine = Engine(
            self.source,
            clock=self.clock,
            journal=self.journal,
            records=self.records,
            options=options or EngineOptions(engine_id="rig"),
            triggers=ClockTriggers(),
        )
        if start_engine:
            self.engine.start(threads=False)

    def place(self, bus: str = "main") -> BusPlace:
        """Where the rig's bus ``bus`` journals its relays (its site's, on its line)."""
        site = self.source.load().bundle.site
        return BusPlace.of(site.name, bus, site.buses[bus].port)

    # time ---------------------------------------------------------------------------

    def wall(self, at: float) -> datetime:
        return self.wall0 + timedelta(seconds=at - self.mono0)

    def mono(self, wall: datetime) -> float:
        return self.mono0 + (wall - self.wall0).total_seconds()

    def step(self) -> float | None:
        times = [self.engine.tick()]
        for unit in self.engine.buses.values():
            if not unit.arbiter.closed:
                times.append(unit.arbiter.pump())
        finite = [t for t in times if t is not None]
        return min(finite) if finite else None

    def run(self, seconds: float) -> None:
        self.run_until(self.clock.now() + timedelta(seconds=seconds))

    def run_until(self, wall: datetime) -> None:
        end = self.mono(wall)
        for _ in range(10_000_000):
            nxt = self.step()
            now = self.clock.monotonic()
            if nxt is not None and nxt <= now:
                continue
            if now >= end:
                return
            self.clock.advance_to(end if nxt is None else min(nxt, end))
        raise AssertionError("the rig did not settle")

    def stop(self, settle: float = 10.0) -> None:
        """Stop the engine and let its shutdown frames reach the line."""
        self.engine.begin_stop("test over")
        end = self.clock.monotonic() + settle
        while self.clock.monotonic() < end:
            times = [u.arbiter.pump() for u in self.engine.buses.values()]
            finite = [t for t in times if t is not None]
            if not finite:
                break
            nxt = min(finite)
            if nxt > self.clock.monotonic():
                self.clock.advance_to(min(nxt, end))
        self.engine.finish_stop()

    # what the line saw --------------------------------------------------------------

    def received(self, address: int | None = None) -> list[Reception]:
        return [r for r in self.line.received if address is None or r.address == address]

    def commands(self, address: int) -> list[tuple[float, Command]]:
        """(seconds since the rig started, command) delivered to ``address``."""
        return [
            (round(r.at - self.mono0, 3), r.command)
            for r in self.received(address)
            if r.command is not None
        ]

    def status(self) -> dict[str, Any]:
        return self.engine.status()


class HeldJournal(MemoryJournal):
    """A :class:`DeferredJournal` whose writes land when the test says (a slow database)."""

    def __init__(self) -> None:
        super().__init__()
        self.waiting: list[tuple[Callable[[], None], Callable[[BaseException | None], None]]] = []
        self.down = False

    def record_on_then(
        self,
        entry: OnEntry,
        *,
        deadline: float,
        then: Callable[[BaseException | None], None],
    ) -> None:
        if self.down:
            raise DatabaseUnavailableError("the database is unavailable (test)")
        self.waiting.append((lambda: entry.write_to(self), then))

    def record_on_later(self, entry: OnEntry) -> None:
        self.waiting.append((lambda: entry.write_to(self), lambda _error: None))

    def land(self, error: BaseException | None = None) -> None:
        """The database answers the oldest write (or fails it with ``error``)."""
        write, then = self.waiting.pop(0)
        if error is None:
            write()
        then(error)


class ScriptedLease:
    """A bus lease whose check answers what the test sets in ``state``."""

    bus, port = "main", "sim://x"

    def __init__(self) -> None:
        self.state = LeaseState.HELD

    def acquire(self) -> None:
        pass

    def check(self) -> LeaseState:
        return self.state

    def release(self) -> None:
        pass
