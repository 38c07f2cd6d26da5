"""One bus as the engine holds it: arbiter, guard, listener, and making it safe at start.

:func:`open_bus` opens a line's arbiter (its own thread, or none for fake-clock tests),
puts a :class:`~scheduler.engine.safety.BusGuard` in front of it and listens to what it
reports: sent frames keep the guard's wire state and relay journal true, a lost or
returning port is noted as the bus's fault (shown in status) so the engine can put
relay holds back once the port returns. :func:`make_safe` is the first thing done on a
bus: relays the journal shows ON switched OFF, then a stop to every camera.

:class:`ScheduledLateness` is the bus's timing figure for ``bbv status``: how late the
tours' and jobs' frames left against their due times. The arbiter's own lateness
covers every lane, so the burst of stops and OFFs at start (all due at once, sent one
frame time apart) and a stop or manual frame queued behind another would dominate it;
the scheduled lane's figure is the one a tour's timing depends on (``bench/soak.py``
reports the same).
"""

from __future__ import annotations

import logging
import math
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from scheduler.bus.arbiter import BusArbiter
from scheduler.bus.events import (
    BusEvent,
    DroppedFrame,
    DropReason,
    PortEvent,
    PortState,
    SentFrame,
)
from scheduler.bus.lanes import Lane
from scheduler.bus.lease import Lease
from scheduler.bus.place import BusPlace
from scheduler.bus.stats import LATENESS_SAMPLES, percentile
from scheduler.bus.transport import TransportFactory
from scheduler.clock import Clock
from scheduler.engine.metrics import BusCounts
from scheduler.engine.safety import BusGuard, RelayJournal, WatchdogThread
from scheduler.errors import BbvError
from scheduler.protocol import AuxOff, Stop, describe
from scheduler.tour.compiler import line_timing
from scheduler.tour.model import Bus, Camera, Site

log = logging.getLogger(__name__)

#: the tag of the frames :func:`make_safe` sends (the guard's start-up frames use it too)
STARTUP_TAG = "startup"

ArbiterFactory = Callable[[str, Bus, Clock], BusArbiter]


def default_arbiter(name: str, bus: Bus, clock: Clock) -> BusArbiter:
    return arbiter_for(bus, clock)


def arbiter_for(
    bus: Bus, clock: Clock, *, port: str | TransportFactory | None = None, name: str | None = None
) -> BusArbiter:
    """The arbiter the engine drives ``bus`` with (``port``: another transport, for tests),
    paced by the very timing the compiler spaces plans by
    (:func:`scheduler.tour.compiler.line_timing`)."""
    timing = line_timing(bus)
    return BusArbiter(
        bus.port if port is None else port,
        timing.fmt,
        clock,
        name=name,
        extra_gap=timing.extra_gap,
        address_gap=timing.address_gap,
        repeat_gap=timing.repeat_gap,
        redundancy=timing.redundancy,
    )


class ScheduledLateness:
    """Lateness of the scheduled lane's frames (first copies), over the recent ones.

    Frames due while the start-up burst was still going out are left out: they wait
    behind it by design, and would show as a lateness of the whole burst for the
    first thousand frames of every run.
    """

    def __init__(self, samples: int = LATENESS_SAMPLES) -> None:
        self._lock = threading.Lock()
        self._values: deque[float] = deque(maxlen=samples)
        self.startup_pending = 0
        self._settled_at = -math.inf

    def startup_submitted(self, count: int) -> None:
        """``count`` start-up frames were queued (told after the arbiter may have sent some)."""
        with self._lock:
            self.startup_pending += count

    def startup_done(self, at: float) -> None:
        """One start-up frame left (or was dropped) at monotonic ``at``."""
        with self._lock:
            self.startup_pending -= 1  # below 0 until startup_submitted catches up
            self._settled_at = max(self._settled_at, at)

    def sent(self, at: float, lateness: float) -> bool:
        """A scheduled frame left at ``at``; False if it is left out (see above)."""
        with self._lock:
            if self.startup_pending or at - lateness < self._settled_at:
                return False
            self._values.append(lateness)
            return True

    def snapshot(self) -> tuple[int, float, float, float]:
        """Samples, p50, p99 and max in seconds (NaN with no samples)."""
        with self._lock:
            values = list(self._values)
        if not values:
            return 0, math.nan, math.nan, math.nan
        return len(values), percentile(values, 50), percentile(values, 99), max(values)


#: a lease check unanswered this long makes the lease "uncertain" in status
LEASE_CHECK_STALL_S = 2.0


@dataclass
class BusUnit:
    """One line: its arbiter, its guard, its cameras, its health."""

    name: str
    port: str
    arbiter: BusArbiter
    guard: BusGuard
    addresses: list[int]
    fault: str | None = None
    port_back: bool = False
    lease: Lease | None = None
    lease_state: str = "held"
    lateness: ScheduledLateness = field(default_factory=ScheduledLateness)
    #: the guard's watchdog on a thread of its own (None: the engine's tick runs it)
    watchdog: WatchdogThread | None = None
    #: set while the bus is fenced: the watchdog sends nothing to a closed port
    fenced: bool = False
    #: what the Prometheus metrics count of this unit's events (scheduler.engine.metrics);
    #: read at each event, so a unit that replaces another can carry its counts on
    counts: BusCounts = field(default_factory=BusCounts)
    #: when the lease check in progress began (monotonic; None: none in progress)
    lease_check_since: float | None = None

    def lease_text(self, now: float) -> str:
        """The lease's state as status says it: a check the database has not answered
        for :data:`LEASE_CHECK_STALL_S` is not "held" (a frozen server raises nothing)."""
        since = self.lease_check_since
        if self.lease_state == "held" and since is not None and now - since >= LEASE_CHECK_STALL_S:
            return f"uncertain (its check has had no answer for {now - since:.0f} s)"
        return self.lease_state


SiteFn = Callable[[], Site]


def _camera_at(site: Site, bus: str, address: int) -> tuple[str, Camera] | None:
    for name, cam in site.cameras.items():
        if cam.bus == bus and cam.address == address:
            return name, cam
    return None


def open_bus(
    name: str,
    bus: Bus,
    site: SiteFn,
    *,
    factory: ArbiterFactory,
    clock: Clock,
    journal: RelayJournal,
    home_on_stop: bool,
    wake: Callable[[], None],
    threads: bool,
) -> BusUnit:
    """Open one line; ``site`` gives the current site (limits and homes follow reloads)."""

    def limit(address: int, aux: int) -> float:
        found = _camera_at(site(), name, address)
        output = found[1].aux_name(aux) if found else None
        return site().relay_limit(output).total_seconds()

    def unjournaled(address: int, aux: int) -> bool:
        found = _camera_at(site(), name, address)
        output = found[1].aux_name(aux) if found else None
        return output is not None and output in site().defaults.relays_without_journal

    def home(address: int) -> int | None:
        found = _camera_at(site(), name, address)
        return found[1].home if found and home_on_stop else None

    def camera_of(address: int) -> str:
        found = _camera_at(site(), name, address)
        return found[0] if found else f"{name}:{address}"

    arbiter = factory(name, bus, clock)
    timing = line_timing(bus)
    addresses = sorted(c.address for c in site().cameras.values() if c.bus == name)
    guard = BusGuard(
        BusPlace.of(site().name, name, bus.port),
        arbiter,
        journal,
        clock,
        max_on_s=limit,
        home_preset=home,
        camera_of=camera_of,
        addresses=addresses,
        stop_settle_s=timing.spacing(timing.copies("stop")),
        slot_s=timing.slot,
        unjournaled=unjournaled,
    )
    unit = BusUnit(name, bus.port, arbiter, guard, addresses)
    arbiter.add_listener(listener(unit, wake))
    try:
        if threads:
            arbiter.start()
        else:
            arbiter.open()
    except BaseException:
        arbiter.close(drain=False)
        raise
    if threads:
        unit.watchdog = WatchdogThread(
            guard, clock, alive=lambda: not arbiter.closed, active=lambda: not unit.fenced
        ).start()
    return unit


def listener(unit: BusUnit, wake: Callable[[], None]) -> Callable[[BusEvent], None]:
    """What the engine does with its arbiter's events (runs on the arbiter's thread).

    With DEBUG on for this module's logger (``bbv run -v``) when the bus opens, every
    frame sent is logged, one line each (:func:`frame_line`)."""
    # Asked once, not per frame: the arbiter's thread pays nothing for the log when quiet.
    log_frames = log.isEnabledFor(logging.DEBUG)

    def listen(event: BusEvent) -> None:
        if isinstance(event, SentFrame):
            unit.guard.on_sent(event.address, event.command, event.tag or "")
            unit.counts.sent(event)
            if log_frames:
                log.debug("bus %s: %s", unit.name, frame_line(event))
            if event.copy != 1:
                pass  # a stop's redundant repeat: its original was counted
            elif event.tag == STARTUP_TAG:
                unit.lateness.startup_done(event.at_monotonic)
            elif event.lane is Lane.SCHEDULED and unit.lateness.sent(
                event.at_monotonic, event.lateness
            ):
                unit.counts.scheduled(event.lateness)
        elif isinstance(event, DroppedFrame) and event.tag == STARTUP_TAG and event.copy == 1:
            unit.counts.dropped(event.reason)
            unit.lateness.startup_done(event.at_monotonic)
        elif isinstance(event, PortEvent):
            unit.counts.port(event)
            if event.state is PortState.LOST:
                unit.fault = f"port {event.url} lost: {event.error or 'gone'}; reopening"
            elif event.state is PortState.OPEN:
                if unit.fault is not None:
                    unit.port_back = True
                    log.info("bus %s: port back", unit.name)
                unit.fault = None
            wake()
        elif isinstance(event, DroppedFrame):
            unit.counts.dropped(event.reason)
            if isinstance(event.command, AuxOff | Stop) and event.reason in (
                DropReason.LATE,
                DropReason.CLOSED,
            ):
                log.warning(
                    "bus %s: %s to camera %d dropped (%s)",
                    unit.name,
                    describe(event.command),
                    event.address,
                    event.reason.value,
                )

    return listen


def frame_line(event: SentFrame) -> str:
    """``B0 00 00 07 00 03 BF 0B  address 1: goto 3 (scheduled, tag walk, +0.4 ms)``."""
    notes = [event.lane.name.lower()]
    if event.tag:
        notes.append(f"tag {event.tag}")
    if event.copy != 1:
        notes.append(f"copy {event.copy}")
    notes.append(f"{event.lateness * 1000:+.1f} ms" + (", past its deadline" if event.late else ""))
    text = f"{event.frame.hex()}  address {event.address}: {describe(event.command)}"
    return f"{text} ({', '.join(notes)})"


def make_safe(unit: BusUnit, site: Site) -> None:
    """Journaled relays OFF first, then a stop to every camera of the bus."""
    try:
        entries = unit.guard.startup_off()
        count = len(entries)
    except BbvError as err:
        # Without the journal we cannot know what was left on: switch off every output
        # the site knows of on this bus instead.
        log.error("bus %s: cannot read the relay journal (%s): all outputs OFF", unit.name, err)
        entries, count = [], 0
        for cam in site.cameras.values():
            if cam.bus == unit.name:
                for aux in sorted(set(cam.aux.values())):
                    unit.arbiter.submit(cam.address, AuxOff(aux), lane=Lane.SAFETY, tag=STARTUP_TAG)
                    count += 1
    if entries:
        log.warning("bus %s: %d relay(s) were left ON: switched OFF", unit.name, len(entries))
    unit.guard.startup_stop(unit.addresses)
    unit.lateness.startup_submitted(count + len(unit.addresses))
