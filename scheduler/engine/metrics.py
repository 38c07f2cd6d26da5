"""The engine's Prometheus metrics: what each bus counts, and the collector that reads it.

Two halves, so the wire's thread pays as little as possible:

* :class:`BusCounts` (a bus's ``BusUnit.counts``) is fed by the bus's listener
  (:func:`scheduler.engine.buses.listener`) on the thread that writes the line: a list
  or dict increment per frame, no formatting, no lock but for relay frames (rare).
  It holds what only the event stream can tell: frames per lane, drops per reason,
  the scheduled lane's lateness as histogram buckets, relay on-time, watchdog cuts,
  port losses.
* :class:`EngineCollector` turns those, and the engine's live state (each arbiter's
  stats, the port and lease states, the engine's state), into metric families at
  each scrape. Names, labels and camera names are made there, never per frame.

:class:`EngineMetrics` is one engine's registry (not prometheus_client's global one,
so several engines in one process, and tests, do not meet) and renders it in the text
exposition format for ``GET /metrics``. Every metric is described in
``docs/metrics.md``.

A bus's unit is replaced when its fence lifts or its line changes (a new arbiter, new
counts); the collector folds the old unit's counts into the bus's totals when it sees
the new one, so counters do not fall back to zero within a process.
"""

from __future__ import annotations

import math
import threading
from bisect import bisect_left
from collections.abc import Iterator
from typing import TYPE_CHECKING

from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, generate_latest
from prometheus_client.core import (
    CounterMetricFamily,
    GaugeMetricFamily,
    HistogramMetricFamily,
    InfoMetricFamily,
    Metric,
)
from prometheus_client.registry import Collector

from scheduler import __version__
from scheduler.bus.events import DropReason, PortEvent, PortState, SentFrame
from scheduler.bus.lanes import Lane
from scheduler.bus.lease import LeaseState
from scheduler.protocol import AuxOff, AuxOn

if TYPE_CHECKING:
    from scheduler.engine.buses import BusUnit
    from scheduler.engine.runtime import Engine
    from scheduler.tour.model import Site

#: Upper bounds (seconds) of the scheduled-lateness buckets. On an idle line a frame
#: leaves on time to the microsecond; one frame time at 9600 baud 8N1 is 8.3 ms, so a
#: frame queued behind one or two others lands in 10-25 ms, a burst of stops in
#: 50-250 ms, and past a second a tour's timing is visibly off.
LATENESS_BUCKETS: tuple[float, ...] = (
    0.0005,
    0.001,
    0.0025,
    0.005,
    0.01,
    0.025,
    0.05,
    0.1,
    0.25,
    0.5,
    1.0,
    2.5,
    5.0,
)

#: the tag :meth:`scheduler.engine.safety.BusGuard.check_watchdog` gives its OFFs
WATCHDOG_TAG = "watchdog"

#: states of ``Engine.state``, each a sample of ``bbv_engine_state``
ENGINE_STATES = ("starting", "running", "stopping", "stopped")
#: states of ``BusUnit.lease_state``: the lease's, and the engine's own "fenced"
LEASE_STATES = (*(s.value for s in LeaseState), "fenced")

_RelayKey = tuple[int, int]  # (address, aux)


class BusCounts:
    """One bus unit's counts, kept from its arbiter's events (see the module docstring)."""

    __slots__ = (
        "_relay_lock",
        "drops",
        "frames",
        "lateness",
        "lateness_sum",
        "port_losses",
        "relay_seconds",
        "relays_on",
        "watchdog_cuts",
    )

    def __init__(self) -> None:
        #: frames sent, every copy, indexed by lane
        self.frames = [0] * len(Lane)
        self.drops: dict[DropReason, int] = dict.fromkeys(DropReason, 0)
        #: scheduled-lane lateness, per bucket of :data:`LATENESS_BUCKETS` (not cumulative;
        #: the last is above the highest bound)
        self.lateness = [0] * (len(LATENESS_BUCKETS) + 1)
        self.lateness_sum = 0.0
        self.watchdog_cuts = 0
        self.port_losses = 0
        #: on-seconds of relays switched OFF again, and the ON time of those on now
        self.relay_seconds: dict[_RelayKey, float] = {}
        self.relays_on: dict[_RelayKey, float] = {}
        # A scrape reads both relay dicts: an OFF landing between the two reads would
        # count its on-time twice (or not at all), and a counter must never go back.
        self._relay_lock = threading.Lock()

    def sent(self, event: SentFrame) -> None:
        """A frame left (any lane, any copy)."""
        self.frames[event.lane] += 1
        if event.copy == 1 and isinstance(event.command, (AuxOn, AuxOff)):
            self._relay(event)

    def _relay(self, event: SentFrame) -> None:
        command = event.command
        assert isinstance(command, AuxOn | AuxOff)
        key = (event.address, int(command.aux))
        with self._relay_lock:
            if isinstance(command, AuxOn):
                # An ON to a relay already on changes nothing: it has been on since the first.
                self.relays_on.setdefault(key, event.at_monotonic)
                return
            since = self.relays_on.pop(key, None)
            if since is not None:
                spent = max(0.0, event.at_monotonic - since)
                self.relay_seconds[key] = self.relay_seconds.get(key, 0.0) + spent
        if event.tag == WATCHDOG_TAG:
            self.watchdog_cuts += 1

    def scheduled(self, lateness: float) -> None:
        """A scheduled-lane frame's lateness (the frames ``ScheduledLateness`` takes)."""
        # bisect_left: a value equal to a bound belongs to that bucket (le, "<=").
        self.lateness[bisect_left(LATENESS_BUCKETS, lateness)] += 1
        self.lateness_sum += lateness

    def dropped(self, reason: DropReason) -> None:
        self.drops[reason] += 1

    def port(self, event: PortEvent) -> None:
        # A loss is told once with attempt 0; each failed reopen after it is another LOST.
        if event.state is PortState.LOST and event.attempt == 0:
            self.port_losses += 1

    def relay_totals(self, now: float) -> dict[_RelayKey, float]:
        """On-seconds per relay, those on now counted up to ``now``."""
        with self._relay_lock:
            totals = dict(self.relay_seconds)
            on = dict(self.relays_on)
        for key, since in on.items():
            totals[key] = totals.get(key, 0.0) + max(0.0, now - since)
        return totals

    def add_to(self, total: BusCounts, now: float) -> None:
        """Add these counts to ``total`` (relays on now counted up to ``now``, as OFF)."""
        for lane, count in enumerate(list(self.frames)):
            total.frames[lane] += count
        for reason, count in dict(self.drops).items():
            total.drops[reason] += count
        for i, count in enumerate(list(self.lateness)):
            total.lateness[i] += count
        total.lateness_sum += self.lateness_sum
        total.watchdog_cuts += self.watchdog_cuts
        total.port_losses += self.port_losses
        for key, seconds in self.relay_totals(now).items():
            total.relay_seconds[key] = total.relay_seconds.get(key, 0.0) + seconds


def _camera_names(site: Site) -> dict[tuple[str, int], tuple[str, dict[int, str]]]:
    """(bus, address) -> (camera, {aux: output name})."""
    return {
        (cam.bus or "", cam.address): (name, {aux: output for output, aux in cam.aux.items()})
        for name, cam in site.cameras.items()
    }


class EngineCollector(Collector):
    """Metric families from one engine's live state, built at each scrape.

    It reads the engine without its lock: a scrape must not hold up the tours (the
    status build does, and is shared for that reason, see ``scheduler.api.share.StatusShare``),
    and every value read is one attribute or a copy made in one step.
    """

    def __init__(self, engine: Engine) -> None:
        self._engine = engine
        self._lock = threading.Lock()  # two scrapes at once fold units one at a time
        self._units: dict[str, BusCounts] = {}  # per bus, the counts of the unit last seen
        self._retired: dict[str, BusCounts] = {}  # per bus, the counts of units replaced
        self._relay_high: dict[tuple[str, _RelayKey], float] = {}

    def _totals(self, units: list[BusUnit], now: float) -> dict[str, BusCounts]:
        with self._lock:
            for unit in units:
                seen = self._units.get(unit.name)
                if seen is not None and seen is not unit.counts:
                    seen.add_to(self._retired.setdefault(unit.name, BusCounts()), now)
                self._units[unit.name] = unit.counts
            totals: dict[str, BusCounts] = {}
            for unit in units:
                total = BusCounts()
                retired = self._retired.get(unit.name)
                if retired is not None:
                    retired.add_to(total, now)
                unit.counts.add_to(total, now)
                for key, seconds in total.relay_seconds.items():
                    # A scrape between an OFF's start and its listener counts the relay on
                    # up to now, a few microseconds past the OFF: never report less later.
                    high = max(seconds, self._relay_high.get((unit.name, key), 0.0))
                    self._relay_high[unit.name, key] = total.relay_seconds[key] = high
                totals[unit.name] = total
            return totals

    def collect(self) -> Iterator[Metric]:
        engine = self._engine
        yield InfoMetricFamily(
            "bbv_build", "The bbv-scheduler version serving.", value={"version": __version__}
        )
        state = GaugeMetricFamily(
            "bbv_engine_state",
            "1 for the engine's current state, 0 for the others.",
            labels=["state"],
        )
        for name in dict.fromkeys((*ENGINE_STATES, engine.state)):
            state.add_metric([name], 1.0 if name == engine.state else 0.0)
        yield state
        if engine.started_wall is not None:
            yield GaugeMetricFamily(
                "bbv_engine_start_time_seconds",
                "When the engine started, in seconds since the Unix epoch.",
                value=engine.started_wall.timestamp(),
            )
        loaded = engine.loaded
        if loaded is None:
            return
        site = loaded.bundle.site
        yield InfoMetricFamily(
            "bbv_engine",
            "The engine's id and the site it runs.",
            value={"engine": engine.options.engine_id, "site": site.name},
        )
        now = engine.clock.monotonic()
        units = list(engine.buses.values())
        totals = self._totals(units, now)
        yield from self._bus_families(units, totals)
        yield self._relay_family(site, totals)
        yield from self._alarm_families(engine, list(loaded.bundle.alarms))

    @staticmethod
    def _alarm_families(engine: Engine, alarms: list[str]) -> Iterator[Metric]:
        # Copies made in one step each: an event may land meanwhile, on its own thread.
        counts = dict(engine.alarms.activations)
        active = set(engine.alarms.book.active)
        activations = CounterMetricFamily(
            "bbv_alarm_activations",
            "Times each alarm started (and restarted, sending its gotos again).",
            labels=["alarm"],
        )
        on = GaugeMetricFamily(
            "bbv_alarm_active", "1 while the alarm holds its cameras, else 0.", labels=["alarm"]
        )
        for name in sorted({*alarms, *counts}):
            activations.add_metric([name], counts.get(name, 0))
            on.add_metric([name], 1.0 if name in active else 0.0)
        yield activations
        yield on

    def _bus_families(self, units: list[BusUnit], totals: dict[str, BusCounts]) -> Iterator[Metric]:
        frames = CounterMetricFamily(
            "bbv_bus_frames_sent",
            "Frames sent on the line, redundant copies included.",
            labels=["bus", "lane"],
        )
        dropped = CounterMetricFamily(
            "bbv_bus_frames_dropped",
            "Queued frames that never went out, by why.",
            labels=["bus", "reason"],
        )
        lateness = HistogramMetricFamily(
            "bbv_bus_scheduled_lateness_seconds",
            "How late tour and job frames left against their due times (first copies; "
            "not those due while the start-up burst went out).",
            labels=["bus"],
        )
        cuts = CounterMetricFamily(
            "bbv_bus_watchdog_cuts",
            "Relay OFFs the watchdog sent (a relay past its limit).",
            labels=["bus"],
        )
        losses = CounterMetricFamily(
            "bbv_bus_port_losses", "Times the bus's port was lost.", labels=["bus"]
        )
        utilisation = GaugeMetricFamily(
            "bbv_bus_utilisation_ratio",
            "Share of the last 10 s the wire carried frame bits (0-1).",
            labels=["bus"],
        )
        queued = GaugeMetricFamily(
            "bbv_bus_queued_frames", "Frames waiting for the line.", labels=["bus", "lane"]
        )
        port = GaugeMetricFamily(
            "bbv_bus_port_state",
            "1 for the port's current state, 0 for the others.",
            labels=["bus", "state"],
        )
        lease = GaugeMetricFamily(
            "bbv_bus_lease_state",
            "1 for the bus lease's current state, 0 for the others.",
            labels=["bus", "state"],
        )
        for unit in units:
            bus, total, stats = unit.name, totals[unit.name], unit.arbiter.stats()
            for lane in Lane:
                frames.add_metric([bus, lane.name.lower()], total.frames[lane])
                queued.add_metric([bus, lane.name.lower()], stats.queue_depth.get(lane, 0))
            for reason, count in total.drops.items():
                dropped.add_metric([bus, reason.value], count)
            buckets, running = [], 0
            for bound, count in zip((*LATENESS_BUCKETS, math.inf), total.lateness, strict=True):
                running += count
                buckets.append(("+Inf" if bound == math.inf else repr(bound), float(running)))
            lateness.add_metric([bus], buckets, total.lateness_sum)
            cuts.add_metric([bus], total.watchdog_cuts)
            losses.add_metric([bus], total.port_losses)
            utilisation.add_metric([bus], stats.utilisation)
            for value in PortState:
                port.add_metric([bus, value.value], 1.0 if stats.state is value else 0.0)
            for name in dict.fromkeys((*LEASE_STATES, unit.lease_state)):
                lease.add_metric([bus, name], 1.0 if name == unit.lease_state else 0.0)
        yield from (frames, dropped, lateness, cuts, losses, utilisation, queued, port, lease)

    def _relay_family(self, site: Site, totals: dict[str, BusCounts]) -> Metric:
        family = CounterMetricFamily(
            "bbv_relay_on_seconds",
            "Seconds each camera's output was on, from its ON and OFF seen sent.",
            labels=["camera", "output"],
        )
        names = _camera_names(site)
        for bus, total in totals.items():
            for (address, aux), seconds in sorted(total.relay_seconds.items()):
                camera, outputs = names.get((bus, address), (f"{bus}:{address}", {}))
                family.add_metric([camera, outputs.get(aux, f"aux{aux}")], seconds)
        return family


class MqttCounts:
    """What the MQTT bridge counts (:mod:`scheduler.integrations.mqtt`), for its collector.

    Plain ints and a bool, written by the bridge's threads and read at each scrape.
    """

    __slots__ = ("commands_refused", "connected", "connects", "received", "sent")

    def __init__(self) -> None:
        self.connected = False
        self.connects = 0
        self.received = 0
        self.sent = 0
        self.commands_refused = 0


class MqttCollector(Collector):
    """The MQTT bridge's metrics (see docs/metrics.md)."""

    def __init__(self, counts: MqttCounts, broker: str) -> None:
        self._counts, self._broker = counts, broker

    def collect(self) -> Iterator[Metric]:
        counts, broker = self._counts, [self._broker]
        up = GaugeMetricFamily(
            "bbv_mqtt_connected",
            "1 while the MQTT bridge is connected to its broker, else 0.",
            labels=["broker"],
        )
        up.add_metric(broker, 1.0 if counts.connected else 0.0)
        yield up
        counters = (
            ("connects", "Connections the MQTT bridge made to its broker.", counts.connects),
            (
                "messages_received",
                "MQTT messages the bridge received (commands, alarm triggers, discovery sweeps).",
                counts.received,
            ),
            (
                "messages_published",
                "MQTT messages the bridge published (state, availability, discovery, errors).",
                counts.sent,
            ),
            (
                "commands_refused",
                "MQTT commands refused (bad payload, or refused by the engine as the API would).",
                counts.commands_refused,
            ),
        )
        for name, text, value in counters:
            family = CounterMetricFamily(f"bbv_mqtt_{name}", text, labels=["broker"])
            family.add_metric(broker, value)
            yield family


class EngineMetrics:
    """One engine's metrics registry, rendered for ``GET /metrics``."""

    def __init__(self, engine: Engine) -> None:
        self.registry = CollectorRegistry()
        self.registry.register(EngineCollector(engine))
        self._extra: list[Collector] = []

    def add(self, collector: Collector) -> None:
        """Serve ``collector``'s metrics too (an integration's, such as MQTT's)."""
        if collector not in self._extra:
            self._extra.append(collector)
            self.registry.register(collector)

    def render(self) -> tuple[bytes, str]:
        """The text exposition of every metric, and its content type."""
        return generate_latest(self.registry), CONTENT_TYPE_LATEST
