"""The engine's status as one JSON-able dict (``GET /status``, ``bbv status``, live view).

::

    {"engine":  {"id", "site", "timezone", "state", "started_at", "now", "source",
                 "generation", "runners", "paused": {camera: until or null}},
     "cameras": [{"camera", "bus", "address", "owner", "holder", "run", "step",
                  "step_text", "next_step_at", "next_step_text", "relays", "moving",
                  "last_frame": {"at", "command", "tag"}, "manual_until", "waiting",
                  "description", "home", "wash_preset", "presets",
                  "outputs": [{"name", "aux", "limit", "limit_s"}]}],
     "buses":   [{"bus", "port", "port_state", "frames_per_s", "line_limit",
                  "utilisation", "queue", "scheduled_lateness_p50_ms",
                  "scheduled_lateness_p99_ms", "scheduled_lateness_max_ms",
                  "scheduled_lateness_n", "lateness_p50_ms", "lateness_p99_ms",
                  "lateness_max_ms", "drops", "drops_by_reason", "late_sent",
                  "port_losses", "pacing", "lease"}],
     "faults":  ["..."],
     "links":   {"mqtt": {"state", "broker", "prefix", "since", "error"}}}

``links`` has an entry per link at the engine's edge (the MQTT bridge, when the site
has one), ``state`` ``connected`` or ``disconnected``.

Instants are ISO 8601 in UTC; ``owner`` is ``tour``, ``maintenance``, ``pause``, ``alarm``,
``manual``, ``safety`` or null (idle). ``scheduled_lateness_*`` is how late the tours' and jobs'
frames left against their due times (recent frames, not those held behind the
start-up burst); ``lateness_*`` is the arbiter's figure over every lane, stops and
manual frames queued behind one another included. ``pacing`` says who keeps the
frames a slot apart: ``uart`` (a serial port's transmit buffer) or ``software`` (the
arbiter's timed wake-ups, on ptys and network ports). ``home``, ``wash_preset`` (null
when the site declares none) and ``outputs`` (each output the site declares on the
camera, by aux number, with the longest time it may stay on: ``limit`` in the duration
grammar, ``limit_s`` in seconds) are the camera's declaration, for a client that offers
its presets and relays; ``presets`` are the preset numbers its tours, jobs and alarms go
to (:mod:`scheduler.tour.presets`), in order.
"""

from __future__ import annotations

import math
from datetime import datetime, timedelta
from typing import TYPE_CHECKING, Any, Protocol

from scheduler.engine.runner import RunnerState
from scheduler.protocol import describe
from scheduler.tour.duration import format_duration

if TYPE_CHECKING:
    from collections.abc import Callable, Mapping

    from scheduler.clock import Clock
    from scheduler.engine.buses import BusUnit
    from scheduler.engine.ownership import Ownership
    from scheduler.engine.runner import Runner
    from scheduler.engine.runtime import EngineOptions
    from scheduler.engine.sources import DefinitionSource, Loaded
    from scheduler.tour.model import Bundle, Camera, Site


class StatusSource(Protocol):
    """What the status reads of the engine (the runtime's Engine is one); read with
    the engine's lock held, so the answer is one instant's."""

    clock: Clock
    options: EngineOptions
    ownership: Ownership
    source: DefinitionSource
    state: str
    started_wall: datetime | None
    fault: str | None

    @property
    def site(self) -> Site: ...

    @property
    def buses(self) -> Mapping[str, BusUnit]: ...

    @property
    def loaded(self) -> Loaded | None: ...

    def runners(self) -> list[Runner]: ...

    def owning_runner(self, camera: str) -> Runner | None: ...

    def paused(self) -> dict[str, str | None]: ...

    def extra_faults(self) -> list[str]: ...

    @property
    def links(self) -> Mapping[str, Callable[[], dict[str, Any]]]: ...


def _iso(value: datetime | None) -> str | None:
    return None if value is None else value.isoformat(timespec="milliseconds")


def _ms(seconds: float) -> float | None:
    return None if math.isnan(seconds) else round(seconds * 1000, 3)


def _outputs(site: Site, cam: Camera) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    for name, aux in sorted(cam.aux.items(), key=lambda item: item[1]):
        limit = site.relay_limit(name)
        out.append(
            {
                "name": name,
                "aux": aux,
                "limit": format_duration(limit),
                "limit_s": limit.total_seconds(),
            }
        )
    return out


class _KeptPresets:
    """Each camera's routines' presets (:func:`scheduler.tour.presets.camera_presets`),
    worked out once per definitions: the status is built often, definitions change seldom."""

    def __init__(self) -> None:
        self._kept: tuple[Bundle, dict[str, list[int]]] | None = None

    def of(self, bundle: Bundle) -> dict[str, list[int]]:
        kept = self._kept
        if kept is None or kept[0] is not bundle:
            from scheduler.tour.presets import camera_presets

            kept = (bundle, camera_presets(bundle))
            self._kept = kept
        return kept[1]


_presets = _KeptPresets()


def build_status(engine: StatusSource) -> dict[str, Any]:
    """Status of ``engine``; call with the engine's lock held."""
    clock = engine.clock
    now, wall = clock.monotonic(), clock.now()

    def wall_of(mono: float) -> datetime:
        return wall + timedelta(seconds=mono - now)

    site = engine.site
    loaded = engine.loaded
    presets = {} if loaded is None else _presets.of(loaded.bundle)
    cameras: list[dict[str, Any]] = []
    for name, cam in site.cameras.items():
        unit = engine.buses.get(cam.bus or "")
        owner = engine.ownership.owner(name)
        runner = engine.owning_runner(name)
        span = runner.span_at(now) if runner is not None else None
        upcoming = None
        if runner is not None and runner.state is RunnerState.PLAYING:
            upcoming = runner.next_span(now)
        wire = unit.guard.wire(cam.address) if unit is not None else None
        last = None
        if wire is not None and wire.last_command is not None:
            last = {
                "at": _iso(wire.last_sent_wall),
                "command": describe(wire.last_command),
                "tag": wire.last_tag,
            }
        run = None
        if runner is not None:
            run = runner.routine.name
        elif owner is not None:
            run = owner.holder
        manual_until = None
        if owner is not None and owner.holder == "manual" and owner.expires_at is not None:
            manual_until = _iso(wall_of(owner.expires_at))
        cameras.append(
            {
                "camera": name,
                "bus": cam.bus,
                "address": cam.address,
                "owner": None if owner is None else owner.rank.word,
                "holder": None if owner is None else owner.holder,
                "run": run,
                "step": None if span is None or span.step < 0 else span.step + 1,
                "step_text": (
                    span.label
                    if span is not None
                    else ("waiting for its next step" if runner is not None else None)
                ),
                "next_step_at": (
                    None
                    if upcoming is None or runner is None
                    else _iso(wall_of(runner.base + upcoming.start_s))
                ),
                "next_step_text": None if upcoming is None else upcoming.label,
                "relays": (
                    [cam.aux_name(a) or f"aux {a}" for a in sorted(wire.relays_on)] if wire else []
                ),
                "moving": bool(wire and wire.moving),
                "last_frame": last,
                "manual_until": manual_until,
                "waiting": [c.holder for c in engine.ownership.claims(name)[1:]],
                "description": cam.description,
                "home": cam.home,
                "wash_preset": cam.wash_preset,
                "presets": presets.get(name, []),
                "outputs": _outputs(site, cam),
            }
        )
    buses: list[dict[str, Any]] = []
    faults: list[str] = []
    for unit in engine.buses.values():
        stats = unit.arbiter.stats()
        lease = unit.lease_text(now)
        measured, sched50, sched99, sched_max = unit.lateness.snapshot()
        buses.append(
            {
                "bus": unit.name,
                "port": unit.port,
                "port_state": stats.state.value,
                "frames_sent": stats.frames_sent,
                "frames_per_s": round(stats.frames_per_second, 3),
                "line_limit": round(stats.line_limit, 3),
                "utilisation": round(stats.utilisation, 4),
                "queue": stats.queued,
                "scheduled_lateness_p50_ms": _ms(sched50),
                "scheduled_lateness_p99_ms": _ms(sched99),
                "scheduled_lateness_max_ms": _ms(sched_max),
                "scheduled_lateness_n": measured,
                "lateness_p50_ms": _ms(stats.lateness_p50),
                "lateness_p99_ms": _ms(stats.lateness_p99),
                "lateness_max_ms": _ms(stats.lateness_max),
                "drops": sum(stats.drops.values()),
                "drops_by_reason": {r.value: n for r, n in stats.drops.items() if n},
                "late_sent": stats.late_sent,
                "port_losses": stats.port_losses,
                "pacing": stats.pacing.value,
                "lease": lease,
                "fault": unit.fault,
            }
        )
        if unit.fault:
            faults.append(f"bus {unit.name}: {unit.fault}")
        if lease != "held":
            faults.append(f"bus {unit.name}: lease {lease}")
    if engine.fault:
        faults.append(engine.fault)
    faults.extend(engine.extra_faults())
    loaded = engine.loaded
    return {
        "engine": {
            "id": engine.options.engine_id,
            "site": site.name,
            "timezone": site.timezone,
            "state": engine.state,
            "started_at": _iso(engine.started_wall),
            "now": _iso(wall),
            "source": engine.source.description,
            "generation": None if loaded is None else loaded.generation,
            "runners": len(engine.runners()),
            # camera -> when its pause ends (None: until resumed); {} when none is paused
            "paused": engine.paused(),
        },
        "cameras": cameras,
        "buses": buses,
        "faults": faults,
        "links": {name: read() for name, read in engine.links.items()},
    }
