"""The daemon: one arbiter per bus, triggers from the calendar, runners, owners, safety.

:class:`Engine` ties the layers together::

    DefinitionSource ─load─▶ Bundle ─upcoming()─▶ Triggers (APScheduler DateTriggers)
                                                      │ fire(occurrence)
                                                      ▼
        control API ─manual/hold─▶ Ownership ◀─claim── Runner (per camera)
                                      │ handovers         │ feed (look-ahead)
                                      ▼                   ▼
                                 pause / resume ──▶ BusGuard ──▶ BusArbiter ──▶ line

Everything that changes state happens under one lock, on the engine's own thread
(:meth:`Engine.tick`, woken when something is due) or on the thread of a control
request or a trigger; nothing of it blocks on the wire. At start the engine switches
off what the relay journal shows on, stops every camera, then works out from the
calendar what should be running now and joins it at the right step (a tour at its
next step, a relay hold for the rest of its window, a missed maintenance job once if
it is within the misfire grace). The definitions are polled every ``poll_s`` seconds
(and on ``reload``): a change stops the runners of changed or disabled routines,
re-plans the triggers, and joins the new definitions where they stand. A bus whose
lease is contested (the database out of reach while a standby waits) is fenced until
the lease is known to be this engine's again (:meth:`Engine.check_leases`).

Alarms (:meth:`Engine.event`) live in :mod:`scheduler.engine.alarmdesk` (what an
event does to an alarm is :mod:`scheduler.engine.alarms`' to say), the pause in
:mod:`scheduler.engine.pausing`, manual control in :mod:`scheduler.engine.manual`, the
bus plumbing in :mod:`scheduler.engine.buses`; what a reload changes is worked out by
:mod:`scheduler.engine.changes` and :mod:`scheduler.engine.topology` (pure). Tests
drive the same engine single-threaded on a fake clock (:mod:`scheduler.engine.testing`):
``start(threads=False)``, then :meth:`Engine.tick` and the arbiters' ``pump()`` in turn.
"""

from __future__ import annotations

import logging
import math
import os
import socket
import threading
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, replace
from datetime import date, datetime, timedelta
from functools import partial
from typing import TYPE_CHECKING, Any

from scheduler.bus.lease import Lease
from scheduler.bus.report import Answer, await_report
from scheduler.bus.ticket import TicketState
from scheduler.clock import Clock
from scheduler.engine import startpolicy
from scheduler.engine.agenda import Agenda
from scheduler.engine.alarmdesk import AlarmDesk, alarm_of
from scheduler.engine.alarms import MqttTrigger, mqtt_triggers
from scheduler.engine.buses import ArbiterFactory, BusUnit, default_arbiter, open_bus
from scheduler.engine.changes import definition_changes, routine_in
from scheduler.engine.control import EngineStoppingError, ReadOnlySourceError
from scheduler.engine.fedjournal import fed
from scheduler.engine.lines import Lines
from scheduler.engine.manual import MANUAL, ManualDesk
from scheduler.engine.ownership import Claim, Handover, Ownership, Rank
from scheduler.engine.pausing import PAUSE, Pauses
from scheduler.engine.recorder import Records
from scheduler.engine.runner import Runner, RunnerState, holder_of
from scheduler.engine.safety import RelayJournal
from scheduler.engine.sources import DefinitionSource, Loaded, switchable
from scheduler.engine.startpolicy import Join, Skip
from scheduler.engine.topology import BusChanges, bus_changes
from scheduler.engine.triggers import DEFAULT_HORIZON, ClockTriggers, Firing, Triggers, upcoming
from scheduler.errors import BbvError, EngineError, NotFoundError
from scheduler.protocol import Command, ReportPosition
from scheduler.protocol.frame import ADDRESS_MAX, ADDRESS_MIN
from scheduler.tour.calendar import Occurrence
from scheduler.tour.compiler import FrameSchedule, compile_occurrence
from scheduler.tour.fields import suggest
from scheduler.tour.model import (
    Bundle,
    Bus,
    MaintenanceJob,
    Routine,
    Site,
    definition_kind,
)
from scheduler.tour.stream import stream_occurrence, streams
from scheduler.tour.track import Track, split, stream_tracks

if TYPE_CHECKING:
    from scheduler.engine.metrics import EngineMetrics

log = logging.getLogger(__name__)

SAFETY = "safety"
_RANKS = {"tour": Rank.TOUR, "maintenance": Rank.MAINTENANCE}
#: the engine's thread wakes at least this often (it is woken early whenever needed)
_MAX_SLEEP_S = 5.0
#: how long a REPORT POSITION sent from the control API waits for the receiver's answer
REPORT_WAIT_S = 1.0
#: a window joined in the middle keeps the rows of the last minute before the join
_JOIN_MARGIN_S = 60.0


@dataclass(frozen=True)
class EngineOptions:
    """How the engine plays; the defaults suit a 9600-baud line."""

    #: how early a frame is handed to the arbiter (it is paced from its due time)
    lookahead_s: float = 0.5
    #: runners due for feeding within this are fed on the same wake-up: fewer wake-ups
    #: (engine CPU per frame 40 us instead of 250 us with a staggered 96-camera walk),
    #: but the bursts of submissions cost lateness p99 (0.7-4 ms instead of 0.2-0.6 ms
    #: in bench/soak.py on a 2-core VM), so it is off by default
    batch_s: float = 0.0
    #: a scheduled frame more than this late is dropped, never sent as a stale burst
    stale_s: float = 2.0
    #: a maintenance job missed by less than this runs once; later, it is skipped
    misfire_grace_s: float = 300.0
    #: how often the definitions are polled for changes
    poll_s: float = 5.0
    horizon: timedelta = DEFAULT_HORIZON
    #: send cameras with a home preset there when the engine stops
    home_on_stop: bool = True
    #: how long a stop waits for the shutdown frames to leave
    shutdown_timeout_s: float = 5.0
    engine_id: str = field(default_factory=lambda: f"{socket.gethostname()}:{os.getpid()}")


@dataclass(frozen=True)
class _Prepared:
    """An occurrence compiled and split by camera, off the engine lock, to be installed
    under it. ``now``: play from the install instant (a missed job run once), not from
    the plan's own start."""

    routine: Routine
    occurrence: Occurrence
    plan: FrameSchedule
    tracks: dict[str, Track]
    now: bool = False


def _prepare(
    site: Site,
    routine: Routine,
    occ: Occurrence,
    *,
    plan: FrameSchedule | None = None,
    at: datetime | None = None,
) -> _Prepared:
    """An occurrence ready to install: a window streamed (its cameras' tracks moved on
    to about ``at``, so a join in the middle of a night holds no more than a start),
    anything else compiled whole."""
    if plan is None and occ.end is not None and streams(site, routine):
        # A minute short of ``at``: a camera that starts within it starts from the top,
        # and only rows over long before are passed by (and forgotten).
        offset = None if at is None else (at - occ.start).total_seconds() - _JOIN_MARGIN_S
        stream = stream_occurrence(site, routine, occ, skip_to_s=offset)
        tracks = stream_tracks(stream)
        if offset is not None:
            for track in tracks.values():
                track.cover(round(offset * 1000))
        return _Prepared(routine, occ, stream.plan, tracks)
    plan = plan if plan is not None else compile_occurrence(site, routine, occ)
    return _Prepared(routine, occ, plan, split(plan))


class Engine:
    """The automation engine of one site (see the module docstring)."""

    def __init__(
        self,
        source: DefinitionSource,
        *,
        clock: Clock,
        journal: RelayJournal,
        records: Records,
        options: EngineOptions | None = None,
        triggers: Triggers | None = None,
        arbiter_factory: ArbiterFactory = default_arbiter,
        leases: Mapping[str, Lease] | None = None,
        lease_for: Callable[[str, Bus], Lease] | None = None,
        faults: Callable[[], list[str]] = list,
    ) -> None:
        self.source = source
        self.clock = clock
        self.options = options or EngineOptions()
        self.records = records
        self._journal = fed(journal, records.feed, self._aux_name)
        self._triggers = triggers
        self._arbiter_factory = arbiter_factory
        self._leases = dict(leases or {})
        self._extra_faults = faults
        self._lock = threading.RLock()
        self._wake = threading.Event()
        self._halt = threading.Event()
        self._thread: threading.Thread | None = None
        self.ownership = Ownership()
        self.lines = Lines(
            site=lambda: self.site,
            open_unit=self._open_bus,
            clock=clock,
            lock=self._lock,
            driver=self,
            lease_for=lease_for,
        )
        self._runners: dict[tuple[str, str], Runner] = {}
        self._agenda: Agenda[Runner] = Agenda()
        self._next_id = 1
        self.desk = ManualDesk(self)
        self.alarms = AlarmDesk(self)
        self.pauses = Pauses(self)
        self._loaded: Loaded | None = None
        self.state = "starting"
        self.started_wall: datetime | None = None
        self.fault: str | None = None
        #: the generation of definitions a reload refused (not tried again until it moves)
        self._refused: str | None = None
        self._metrics: EngineMetrics | None = None
        self._threads = True
        #: when the engine's thread sleeps until (monotonic; -inf while it ticks)
        self._sleep_until = -math.inf
        self.on_halt: Callable[[str], None] = lambda _why: None
        #: what each link at the engine's edge (``mqtt``) says of itself, for the status;
        #: read under the engine's lock, so each must answer from its own state at once
        self.links: dict[str, Callable[[], dict[str, Any]]] = {}

    @property
    def buses(self) -> dict[str, BusUnit]:
        """The units of the site's buses, by name (kept by :attr:`lines`)."""
        return self.lines.units

    @property
    def lost_lease(self) -> str | None:
        return self.lines.lost

    # --- definitions -------------------------------------------------------------------

    @property
    def bundle(self) -> Bundle:
        if self._loaded is None:
            raise EngineError("the engine has not loaded its definitions yet")
        return self._loaded.bundle

    @property
    def site(self) -> Site:
        return self.bundle.site

    # --- life cycle --------------------------------------------------------------------

    def start(self, *, threads: bool = True, loaded: Loaded | None = None) -> None:
        """Load, open the buses, make everything safe, join what runs now, and go.

        ``loaded`` saves a second read when the caller has just loaded the source.
        """
        loaded = loaded or self.source.load()
        with self._lock:
            self._threads = threads
            self._loaded = loaded
            self.started_wall = self.clock.now()
            self.lines.open_all(self._leases)
            self.lines.make_safe()
        # Outside the lock: the watchdog threads and the bus run meanwhile, and neither
        # the database nor APScheduler's set-up has any business holding them up.
        self.records.close_open_runs(self.site.name, list(self.buses), self.clock.now())
        if self._triggers is None:
            self._triggers = self._default_triggers() if threads else ClockTriggers()
        with self._lock:
            self._replan()
        # Compiling what runs now takes as long as the windows are long: off the lock,
        # so status answers and the relay watchdog is not held up meanwhile.
        joins = self._plan_joins(loaded.bundle, self.clock.now())
        with self._lock:
            for prepared in joins:
                self._install(prepared)
            self.state = "running"
        log.info(
            "engine %s running site %s from %s: %d tour(s), %d job(s), %d alarm(s), %d bus(es)",
            self.options.engine_id,
            self.site.name,
            self.source.description,
            len(self.bundle.tours),
            len(self.bundle.jobs),
            len(self.bundle.alarms),
            len(self.buses),
        )
        if threads:
            self._thread = threading.Thread(target=self._loop, name="bbv-engine", daemon=True)
            self._thread.start()
            assert self._triggers is not None
            self._triggers.start()

    def _default_triggers(self) -> Triggers:
        from scheduler.engine.triggers import APSchedulerTriggers

        return APSchedulerTriggers(
            self.fire,
            misfire_grace_s=self.options.misfire_grace_s,
            poll=self.poll,
            poll_s=self.options.poll_s,
            replan=self.replan,
            check_leases=self.check_leases if self._leases else None,
        )

    def _open_bus(self, name: str, site: Site | None) -> BusUnit:
        """An arbiter on bus ``name``'s port, as at start (also when a fence lifts)."""
        return open_bus(
            name,
            (site or self.site).buses[name],
            lambda: self.site,
            factory=self._arbiter_factory,
            clock=self.clock,
            journal=self._journal,
            home_on_stop=self.options.home_on_stop,
            wake=self._wake.set,
            threads=self._threads,
        )

    def stop(self, reason: str = "stopped") -> None:
        """Stop cleanly: runs ended, every movement stopped, relays OFF, cameras home."""
        self.begin_stop(reason)
        self.finish_stop()

    def begin_stop(self, reason: str = "stopped") -> None:
        """Everything up to handing the shutdown frames to the arbiters."""
        with self._lock:
            if self.state in ("stopping", "stopped"):
                return
            self.state = "stopping"
        if self._triggers is not None:
            self._triggers.shutdown()
        with self._lock:
            now, wall = self.clock.monotonic(), self.clock.now()
            for name in self.site.cameras:
                self.ownership.claim(name, Rank.SAFETY, SAFETY, now)
            for runner in list(self._runners.values()):
                if runner.state is not RunnerState.DONE:
                    self.unit_of(runner.camera).arbiter.cancel(runner.prefix)
                    self._end_runner(runner, "stopped", reason, wall)
            self.desk.clear()
            self.alarms.stop_all()
            for unit in self.buses.values():
                if self.lines.silent(unit.name):
                    # Another engine drives this line now, or may: send it nothing more
                    # (a fenced bus has had its stops and OFFs).
                    unit.arbiter.cancel(lambda _item: True)
                    continue
                frames = unit.guard.shutdown(unit.addresses)
                log.info("bus %s: shutdown: %d stop/OFF/home frame(s)", unit.name, len(frames))

    def finish_stop(self) -> None:
        """Stop the engine's thread and close the buses once their queues drained."""
        self._halt.set()
        self._wake.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)
        for unit in self.buses.values():
            if self.lines.silent(unit.name):
                unit.arbiter.close(drain=False)  # another engine drives it now: send nothing
            else:
                unit.arbiter.close(drain=True, timeout=self.options.shutdown_timeout_s)
            if unit.watchdog is not None:
                unit.watchdog.stop()
        with self._lock:
            self.state = "stopped"
        log.info("engine stopped")

    # --- the engine's thread -------------------------------------------------------------

    def _loop(self) -> None:
        while not self._halt.is_set():
            self._wake.clear()
            self._sleep_until = -math.inf  # a wake asked for meanwhile is not lost
            try:
                next_at = self.tick()
            except Exception:
                log.exception("engine step failed")
                next_at = self.clock.monotonic() + 1.0
            timeout = _MAX_SLEEP_S
            if next_at is not None:
                timeout = min(timeout, max(0.0, next_at - self.clock.monotonic()))
            self._sleep_until = self.clock.monotonic() + timeout
            self.clock.wait(self._wake, timeout)

    def wake_if_sooner(self) -> None:
        """Wake the engine's thread if something (an alarm's end, a held-back goto, a
        runner handed back its camera) is now due before it would wake anyway: a
        flood of events then costs no wake-up per event (under the lock)."""
        times = [self.ownership.next_expiry(), self.alarms.next_due(), self._agenda.next_at()]
        due = min((t for t in times if t is not None), default=None)
        if due is not None and due < self._sleep_until:
            self._wake.set()

    def wake(self) -> None:
        self._wake.set()

    def tick(self) -> float | None:
        """Do everything due now; the monotonic time something is next due."""
        if self.lines.moves:
            self.lines.advance_moves()
        with self._lock:
            if self.state != "running":
                return None
            assert self._triggers is not None
            firings = self._triggers.take_due(self.clock.now())
        prepared = [p for p in map(self._plan_firing, firings) if p is not None]
        with self._lock:
            if self.state != "running":
                return None
            for one in prepared:
                self._install(one)
            now, wall = self.clock.monotonic(), self.clock.now()
            expiry = self.ownership.next_expiry()
            if expiry is not None and expiry <= now:
                for change in self.ownership.expire(now):
                    self.apply(change, now)
            self.alarms.tick(now)
            self.desk.run_timers(now)
            self.lines.port_checks(now)
            self._drive_runners(now, wall)
            closing = self.lines.close_fenced(now) if self.lines.fenced else None
            for unit in self.buses.values():
                if unit.watchdog is None and unit.name not in self.lines.fenced:
                    unit.guard.check_watchdog()  # single-threaded (tests): no watchdog thread
            due = self._next_due(now, wall)
            return closing if due is None or (closing is not None and closing < due) else due

    def _next_due(self, now: float, wall: datetime) -> float | None:
        times: list[float | None] = [self.ownership.next_expiry(), self.alarms.next_due()]
        times += [
            u.guard.next_deadline()
            for u in self.buses.values()
            if u.watchdog is None and u.name not in self.lines.fenced
        ]
        times.append(self.desk.next_timer())
        times.append(self._agenda.next_at())
        assert self._triggers is not None
        due = self._triggers.next_due()
        if due is not None:
            times.append(now + (due - wall).total_seconds())
        finite = [t for t in times if t is not None]
        return min(finite) if finite else None

    # --- triggers ------------------------------------------------------------------------

    def fire(self, firing: Firing) -> None:
        """A trigger came round (APScheduler's thread): start that occurrence."""
        if self.state != "running":
            return
        prepared = self._plan_firing(firing)  # compiled off the lock
        if prepared is not None:
            with self._lock:
                if self.state == "running":
                    self._install(prepared)
        self._wake.set()

    def _plan_firing(self, firing: Firing) -> _Prepared | None:
        """What a firing starts, compiled (no lock held); None: nothing."""
        routine = self._routine(firing.routine)
        if routine is None:
            log.info("trigger of %s ignored: no longer defined or enabled", firing.routine)
            return None
        wall = self.clock.now()
        decision = startpolicy.firing(
            routine,
            firing.occurrence,
            is_window=firing.is_window,
            wall=wall,
            grace_s=self.options.misfire_grace_s,
        )
        return self._prepared(self.site, decision, wall)

    def _prepared(self, site: Site, decision: Join | Skip, wall: datetime) -> _Prepared | None:
        """A start policy's decision carried out: logged, and compiled if it runs."""
        if isinstance(decision, Skip):
            log.log(logging.WARNING if decision.loud else logging.INFO, "%s", decision.why)
            return None
        if decision.why:
            log.warning("%s", decision.why)
        at = None if decision.now else wall
        prepared = _prepare(site, decision.routine, decision.occurrence, plan=decision.plan, at=at)
        return replace(prepared, now=True) if decision.now else prepared

    def replan(self) -> None:
        """Extend the trigger plan over the horizon (hourly, and after every change)."""
        with self._lock:
            if self.state in ("running", "starting"):
                self._replan()

    def _replan(self) -> None:
        assert self._triggers is not None
        self._triggers.plan(upcoming(self.bundle, self.clock.now(), self.options.horizon))

    def _plan_joins(
        self, bundle: Bundle, wall: datetime, only: Iterable[str] | None = None
    ) -> list[_Prepared]:
        """What the calendar says runs at ``wall`` (:func:`startpolicy.joins`),
        compiled; no lock held. ``only``: just these routines."""
        decisions = startpolicy.joins(
            bundle,
            wall,
            ran_since=partial(self.records.ran_since, bundle.site.name),
            grace_s=self.options.misfire_grace_s,
            only=only,
        )
        made = (self._prepared(bundle.site, decision, wall) for decision in decisions)
        return [prepared for prepared in made if prepared is not None]

    def _install(self, prepared: _Prepared) -> list[Runner]:
        """Runners for a prepared occurrence (lock held): a pass over its cameras, no
        compiling. A routine redefined since it was compiled is left to the reload."""
        routine, occ, plan = prepared.routine, prepared.occurrence, prepared.plan
        if self._routine(routine.name) != routine:
            log.info("%s changed while it was being compiled: left to the reload", routine.name)
            return []
        site = self.site
        now, wall = self.clock.monotonic(), self.clock.now()
        base = now if prepared.now else now + (plan.start - wall).total_seconds()
        revision = None if self._loaded is None else self._loaded.revisions.get(routine.name)
        made = []
        for camera, track in prepared.tracks.items():
            if not track.events:
                continue  # staggered past the window's close: no turn this time
            holder = holder_of(routine, occ)
            existing = self._runners.get((camera, holder))
            if existing is not None and existing.state is not RunnerState.DONE:
                continue  # joined at start and fired by the trigger: one runner
            runner = Runner(
                self._next_id,
                routine,
                occ,
                track,
                bus=site.cameras[camera].bus or "",
                base=base,
                revision=revision,
            )
            self._next_id += 1
            if isinstance(routine, MaintenanceJob) and routine.end == "return":
                runner.hand_back = partial(self._lower_waits, camera, holder)
            self._runners[(camera, holder)] = runner
            self._reschedule(runner)
            made.append(runner)
        if made:
            log.info(
                "%s %s: occurrence %s on %s",
                routine.kind,
                routine.name,
                occ.start.astimezone(site.zone).isoformat(timespec="seconds"),
                ", ".join(r.camera for r in made),
            )
        self._wake.set()
        return made

    # --- runners --------------------------------------------------------------------------

    def _reschedule(self, runner: Runner) -> None:
        """Put ``runner`` on the agenda at its next action (ticks look at no other runner)."""
        self._agenda.put(runner, runner.next_action(self.options.lookahead_s))

    def _drive_runners(self, now: float, wall: datetime) -> None:
        opts = self.options
        # Runners that will want feeding within the batch time are fed now as well, so
        # one wake-up serves many cameras (a staggered 96-camera walk would otherwise
        # wake the engine once per frame); claims and ends happen on time.
        early: list[tuple[float, Runner]] = []
        for at, runner in self._agenda.due(now + opts.batch_s):
            if runner.state is RunnerState.DONE:
                continue
            if runner.bus in self.lines.fenced:
                continue  # back on the agenda when the fence lifts
            if at > now and runner.state is not RunnerState.PLAYING:
                early.append((at, runner))
                continue
            if runner.state is RunnerState.WAITING:
                self._claim(runner, now)
            if runner.state is RunnerState.PLAYING:
                unit = self.unit_of(runner.camera)
                try:
                    runner.feed(
                        unit.guard,
                        now,
                        lookahead=opts.lookahead_s + opts.batch_s,
                        stale=opts.stale_s,
                    )
                except BbvError as err:
                    # An ON the journal cannot record is not sent; the runner goes on.
                    log.error("%s on %s: %s", runner.routine.name, runner.camera, err)
                    runner.skip_one()
                if runner.finished(now):
                    self._end_runner(runner, "completed", None, wall)
            elif runner.state is RunnerState.PAUSED and now >= runner.end_at:
                self._end_runner(runner, "preempted", "its time ran out under a higher owner", wall)
            elif runner.state is RunnerState.PAUSED:
                runner.keep_up(now)
            if not runner.done:
                self._reschedule(runner)
        for at, runner in early:
            self._agenda.put_back(runner, at)

    def _claim(self, runner: Runner, now: float) -> None:
        if runner.kind == "relay":
            # Relay holds drive an output, not the head: no camera ownership.
            self._play(runner, now)
            return
        change = self.ownership.claim(
            runner.camera, _RANKS[runner.kind], runner.holder, now, priority=runner.priority
        )
        if change is not None:
            self.apply(change, now)
        if runner.state is RunnerState.WAITING:
            runner.state = RunnerState.PAUSED  # outranked: it waits underneath
            log.info(
                "%s on %s waits: %s drives it",
                runner.routine.name,
                runner.camera,
                self._owner_text(runner.camera),
            )

    def _play(self, runner: Runner, now: float) -> None:
        first = runner.first_due
        fresh = runner.resumed == 0 and runner.run is None
        if fresh and (first is None or now <= first + startpolicy.ON_TIME_S):
            runner.start()
        else:
            step = runner.resume(now, grace_s=self.options.misfire_grace_s)
            log.info(
                "%s on %s resumes at %s",
                runner.routine.name,
                runner.camera,
                f"step {step.step + 1} ({step.label})" if step and step.step >= 0 else "its end",
            )
        self._reschedule(runner)
        if runner.run is None:
            runner.run = self.records.run_started(
                site=self.site.name,
                kind=definition_kind(runner.routine),
                name=runner.routine.name,
                camera=runner.camera,
                bus=runner.bus,
                address=runner.address,
                revision=runner.revision,
                at=self.clock.now(),
            )

    def _end_runner(self, runner: Runner, outcome: str, detail: str | None, wall: datetime) -> None:
        was = runner.state
        runner.finish()
        self._runners.pop((runner.camera, runner.holder), None)
        if runner.run is not None:
            self.records.run_ended(runner.run, outcome=outcome, at=wall, detail=detail)
        if runner.kind != "relay":
            change = self.ownership.release(runner.camera, runner.holder)
            if change is not None:
                self.apply(change, self.clock.monotonic())
        log.debug("%r ended (%s, was %s)", runner, outcome, was.value)

    # --- ownership ------------------------------------------------------------------------

    def apply(self, change: Handover, now: float) -> None:
        camera = change.camera
        before, after = change.before, change.after
        if before is not None:
            still = self.ownership.claim_of(camera, before.holder) is not None
            runner = self._runners.get((camera, before.holder))
            if runner is not None and runner.state is RunnerState.PLAYING and still:
                unit = self.unit_of(camera)
                self._pause(runner, unit, now)
                self._reschedule(runner)
                log.info(
                    "%s on %s paused: %s takes over",
                    runner.routine.name,
                    camera,
                    self.holder_text(after),
                )
            if before.holder == MANUAL and not still:
                self.desk.end(camera, change.reason)
            if before.holder == PAUSE and not still and change.reason == "ran out":
                log.info("%s: the pause ran out", camera)
        if after is not None:
            runner = self._runners.get((camera, after.holder))
            if runner is not None and runner.state in (RunnerState.WAITING, RunnerState.PAUSED):
                self._play(runner, now)
            else:
                self.alarms.taken_over(camera, after.holder, now)

    def _lower_waits(self, camera: str, holder: str) -> bool:
        """Whether another runner has a claim on ``camera``: it takes the camera back
        when ``holder`` (the owner, feeding its end) lets it go."""
        return any(
            c.holder != holder and (camera, c.holder) in self._runners
            for c in self.ownership.claims(camera)
        )

    @staticmethod
    def _pause(runner: Runner, unit: BusUnit, now: float) -> None:
        # Whether a stop is needed is the wire's to say: a move whose stop went out a
        # moment ago is over, and a stop now would cut the next owner's first slew.
        runner.pause(
            unit.guard,
            unit.arbiter.cancel,
            now,
            moving=lambda: unit.guard.wire(runner.address).moving,
        )

    def holder_text(self, claim: Claim | None) -> str:
        if claim is None:
            return "nobody"
        if claim.holder in (MANUAL, SAFETY):
            return f"{claim.holder} control"
        if claim.holder == PAUSE:
            return "a pause"
        alarm = alarm_of(claim.holder)
        if alarm is not None:
            return f"alarm {alarm}"
        return claim.holder.split(":", 1)[1].split("@", 1)[0]

    def _owner_text(self, camera: str) -> str:
        return self.holder_text(self.ownership.owner(camera))

    # --- manual control (the control API) --------------------------------------------------

    def resolve_camera(self, ref: str) -> str:
        """A camera name from a name or an address 1-96."""
        cameras = self.site.cameras
        if ref in cameras:
            return ref
        text = ref.strip()
        if text.isdigit():
            number = int(text)
            if not ADDRESS_MIN <= number <= ADDRESS_MAX:
                raise NotFoundError(f"camera address must be 1-96, got {number}")
            named = [n for n, c in cameras.items() if c.address == number]
            if len(named) == 1:
                return named[0]
            if len(named) > 1:
                raise NotFoundError(
                    f"address {number} is on several buses ({', '.join(named)}): use a name"
                )
            raise NotFoundError(f"no camera at address {number} on site {self.site.name}")
        raise NotFoundError(
            f"no camera {ref!r} on site {self.site.name}{suggest(ref, list(cameras))}"
            f" (cameras: {', '.join(cameras)})"
        )

    def _check_running(self) -> None:
        if self.state != "running":
            raise EngineStoppingError(f"the engine is {self.state}; it takes no commands")

    def manual(
        self, camera: str, command: Command, duration_s: float | None, actor: str = "api"
    ) -> dict[str, Any]:
        """A manual command (see :mod:`scheduler.engine.manual`).

        With threads, the answer waits (without the lock) for the frame to leave or be
        dropped; single-threaded (tests) nobody sends until the next tick.
        """
        with self._lock:
            self._check_running()
            asked = self.desk.manual(camera, command, duration_s, actor)
        if not self._threads:
            return asked.reply
        state = self.desk.wait_for(asked)
        if state is TicketState.SENT and isinstance(command, ReportPosition):
            return self._with_position(asked.reply)
        if state is TicketState.SENT:
            return asked.reply
        with self._lock:
            if state is TicketState.PENDING and asked.must_go:
                return self.desk.still_queued(asked)
            raise self.desk.not_delivered(asked, state)

    def hold(self, camera: str, duration_s: float | None, actor: str = "api") -> dict[str, Any]:
        """Keep tours and jobs off a camera for ``duration_s`` (None: until release)."""
        with self._lock:
            self._check_running()
            return self.desk.hold(camera, duration_s, actor)

    def pause(
        self, cameras: list[str] | None, duration_s: float | None, actor: str = "api"
    ) -> dict[str, Any]:
        """Take cameras (None: all) from their tours and jobs for ``duration_s`` (None:
        until :meth:`unpause`): they stop where they are or go home, as the site says;
        manual control and safety go on above the pause."""
        with self._lock:
            self._check_running()
            names = self._cameras_named(cameras)
            now = self.clock.monotonic()
            until = None if duration_s is None else now + duration_s
            every = cameras is None
            self.pauses.pause(names, now, until, every=every, for_s=duration_s, actor=actor)
            ends = None if until is None else self.wall_of(until, now)
            self._wake.set()
        which = "every camera" if cameras is None else ", ".join(names)
        return {
            "cameras": names,
            "until": ends.isoformat() if ends else None,
            "message": f"paused {which} "
            + (f"until {self.local(ends)}" if ends else "until bbv resume"),
        }

    def unpause(self, cameras: list[str] | None, actor: str = "api") -> dict[str, Any]:
        """End a pause (of ``cameras``; None: all): tours and jobs go on at their next step."""
        with self._lock:
            self._check_running()
            names = self._cameras_named(cameras)
            resumed = self.pauses.resume(names, every=cameras is None, actor=actor)
            self._wake.set()
        text = ", ".join(resumed) if resumed else "nothing was paused"
        return {"cameras": resumed, "message": f"resumed: {text}"}

    def set_enabled(self, name: str, enabled: bool, actor: str = "api") -> dict[str, Any]:
        """Enable or disable a tour, job or alarm where the definitions are kept, then
        reload: ``POST /tours/NAME/enable|disable``, ``bbv tour enable|disable --api``
        and the MQTT ``tour/NAME/set`` all come here. Files (``--tours``, ``--demo``)
        are read only: refused, saying so."""
        with self._lock:
            self._check_running()
        source = switchable(self.source)
        if source is None:
            raise ReadOnlySourceError(
                f"the engine runs its definitions from {self.source.description}, which it "
                f"cannot change: edit the files, or run from the database (bbv tour apply, "
                f"then bbv run without --tours/--demo) to switch tours from here"
            )
        # The database write and the reload are off the lock, as a reload always is.
        switched = source.set_enabled(name, enabled, actor)
        if switched.changed:
            self.reload()
        word = "enabled" if enabled else "disabled"
        self.records.audit(
            actor=actor,
            action=f"{'enable' if enabled else 'disable'} {switched.kind} {switched.name}",
            camera=None,
            detail={"revision": switched.revision, "changed": switched.changed},
            at=self.clock.now(),
        )
        message = (
            f"{word} {switched.kind} {switched.name} (revision {switched.revision})"
            if switched.changed
            else f"{switched.kind} {switched.name} was already {word} "
            f"(revision {switched.revision})"
        )
        return {
            "kind": switched.kind,
            "name": switched.name,
            "enabled": switched.enabled,
            "revision": switched.revision,
            "changed": switched.changed,
            "message": message,
        }

    # --- alarms ---------------------------------------------------------------------------

    def event(self, name: str, active: bool, actor: str = "api") -> dict[str, Any]:
        """An event on (``active``) or off: every enabled alarm it fires starts, is
        extended, restarted or ignored (``retrigger``), or ends (an OFF, for ``while:
        active``). Cheap under the lock: no database write (the audit goes through the
        recorder, coalesced), no wait for the wire; a repeat wakes no thread."""
        with self._lock:
            self._check_running()
            done = self.alarms.event(name, active, actor)
        words = "; ".join(
            f"{d['alarm']} {d['what']}"
            + (f" until {self.local(datetime.fromisoformat(d['until']))}" if d["until"] else "")
            for d in done
        )
        state = "on" if active else "off"
        return {
            "event": name,
            "state": state,
            "alarms": done,
            "message": f"{name} {state}: {words}",
        }

    def mqtt_triggers(self) -> list[MqttTrigger]:
        """The MQTT subscriptions of the enabled alarms fired from MQTT: each message
        goes on as ``event(trigger.event, payload == trigger.on_payload, actor)``."""
        with self._lock:
            return mqtt_triggers(self.bundle.alarms.values())

    def paused(self) -> dict[str, str | None]:
        """Paused cameras and when their pause ends (ISO; None: until resumed)."""
        return self.pauses.paused()

    def _cameras_named(self, refs: list[str] | None) -> list[str]:
        if refs is None:
            return list(self.site.cameras)
        return list(dict.fromkeys(self.resolve_camera(ref) for ref in refs))

    def release(self, camera: str, actor: str = "api") -> dict[str, Any]:
        """End manual control of a camera now; its tour resumes at the next step."""
        with self._lock:
            self._check_running()
            return self.desk.release(camera, actor)

    def _with_position(self, reply: dict[str, Any]) -> dict[str, Any]:
        """The reply to a REPORT POSITION, with the receiver's answer (read off the lock)."""
        camera, address = str(reply["camera"]), int(reply["address"])
        receive = self.unit_of(camera).arbiter.receive
        try:
            answer = await_report(receive, address, REPORT_WAIT_S, self.clock)
        except BbvError as err:
            answer, heard = Answer(), f"the port could not be read: {err}"
        else:
            heard = answer.heard()
        report = answer.report
        out = dict(reply)
        if report is None:
            out["position"] = None
            out["message"] = (
                f"{reply['message']}; no answer within {REPORT_WAIT_S:g} s"
                f"{f' ({heard})' if heard else ''}: the spec marks REPORT POSITION as "
                "proposed, so receivers may not answer"
            )
            return out
        values = {name: getattr(report, name) for name in ("pan", "tilt", "zoom", "focus")}
        out["position"] = values
        words = " ".join(f"{k} {v}" for k, v in values.items())
        out["message"] = f"{camera}: position {words}"
        return out

    # --- definitions changing ---------------------------------------------------------------

    def poll(self) -> None:
        """Reload if the definitions changed (every ``poll_s``)."""
        try:
            generation = self.source.generation()
        except BbvError as err:
            self._set_fault(f"cannot poll definitions: {err}")
            return
        if self._loaded is not None and generation == self._loaded.generation:
            self._set_fault(None)
            return
        if generation == self._refused:
            return  # said once, and the fault stands until the definitions change again
        try:
            self.reload()
        except BbvError:
            self._refused = generation  # reload() logged it and set the fault
        else:
            self._refused = None

    def reload(self) -> dict[str, Any]:
        """Re-read the definitions now and apply the change."""
        with self._lock:
            self._check_running()
            old = self.bundle
            live = {r.routine.name for r in self._runners.values() if not r.done}
        try:
            loaded = self.source.load()
        except BbvError as err:
            self._set_fault(f"definitions not reloaded: {err}")
            log.error("definitions not reloaded, the engine keeps what it runs: %s", err)
            raise
        new = loaded.bundle
        lines = bus_changes(old.site, new.site)
        if lines and not self.lines.can_move():
            raise self._refuse(f"{lines.describe()}: restart the engine to drive the new lines")
        # What changed is compiled again off the lock (see scheduler.engine.changes).
        diff = definition_changes(old, new, live=live, touched=lines.touched)
        changed = list(diff.changed)
        joins = self._plan_joins(new, self.clock.now(), only=diff.again)
        try:
            added = self.lines.open_added(new.site, lines)
        except EngineError as err:
            raise self._refuse(str(err)) from err
        with self._lock:
            self._check_running()
            self._set_fault(None)
            return self._swap(loaded, changed, joins, lines, added)

    def _refuse(self, message: str) -> EngineError:
        self._set_fault(message)
        log.error("%s (the engine keeps the site it runs)", message)
        return EngineError(message)

    def _swap(
        self,
        loaded: Loaded,
        changed: list[str],
        joins: list[_Prepared],
        lines: BusChanges | None = None,
        added: Mapping[str, BusUnit] | None = None,
    ) -> dict[str, Any]:
        new = loaded.bundle
        lines = lines or BusChanges()
        wall = self.clock.now()
        stopped = 0
        for runner in list(self._runners.values()):
            fresh = routine_in(new, runner.routine.name)
            moving = runner.bus in lines.touched
            if runner.state is not RunnerState.DONE and (fresh != runner.routine or moving):
                unit = self.unit_of(runner.camera)
                if runner.state is RunnerState.PLAYING:
                    self._pause(runner, unit, self.clock.monotonic())
                why = "its bus changed" if moving else "its definition changed or was disabled"
                self._end_runner(runner, "stopped", why, wall)
                stopped += 1
        old_cameras = {
            name: {n for n, _ in self.cameras_of_bus(name)}
            for name in lines.touched & self.buses.keys()
        }
        for name in sorted(old_cameras):
            # Stops and OFFs on the old line, the port closed once they left; tick() then
            # reopens the bus on its new line (Lines.advance_moves).
            self.lines.fence(self.buses[name], why="its line or cameras changed in the site")
        old_alarms = self._loaded.bundle.alarms if self._loaded is not None else {}
        self._loaded = loaded
        now = self.clock.monotonic()
        for name in sorted(self.alarms.book.active):
            if new.alarms.get(name) != old_alarms.get(name):
                self.alarms.drop(name, "its definition changed or was disabled", now)
        for name in sorted(old_cameras):
            cameras = old_cameras[name] | {n for n, _ in self.cameras_of_bus(name)}
            for camera in cameras - old_cameras[name]:
                change = self.ownership.claim(camera, Rank.SAFETY, SAFETY, now)
                if change is not None:
                    self.apply(change, now)
            self.lines.begin_move(
                name, removed=name in lines.removed, new_line=name in lines.moved, cameras=cameras
            )
        self.lines.install(added or {})
        if lines:
            log.warning("site change: %s", lines.describe())
        self._replan()
        for prepared in joins:
            self._install(prepared)
        log.info(
            "definitions reloaded (%s): %d changed (%s), %d runner(s) restarted",
            loaded.generation,
            len(changed),
            ", ".join(changed) or "none",
            stopped,
        )
        self._wake.set()
        return {
            "generation": loaded.generation,
            "changed": changed,
            "message": f"reloaded: {len(changed)} changed"
            + (f"; {lines.describe()}: reopening on the new lines" if lines else ""),
        }

    def _routine(self, name: str) -> Routine | None:
        return routine_in(self.bundle, name)

    def _set_fault(self, message: str | None) -> None:
        self.fault = message

    # --- buses ------------------------------------------------------------------------------

    def unit_of(self, camera: str) -> BusUnit:
        bus = self.site.cameras[camera].bus
        return self.buses[bus or next(iter(self.buses))]

    def check_leases(self) -> None:
        """Every second: is each bus's lease still ours? (see :meth:`Lines.check_leases`)"""
        if self.state == "running":
            self.lines.check_leases(lambda: self.state == "running")

    # --- the cameras of a bus, for its lines (lock held) -------------------------------------

    def take_for_safety(self, bus: str, now: float) -> None:
        for camera, _address in self.cameras_of_bus(bus):
            if camera in self.desk.sessions:
                self.desk.end(camera, "fenced")
            change = self.ownership.claim(camera, Rank.SAFETY, SAFETY, now)
            if change is not None:
                self.apply(change, now)
        for runner in self._runners.values():
            if runner.bus == bus and runner.state is RunnerState.PLAYING:
                self._pause(runner, self.buses[bus], now)  # relay holds
        self._wake.set()

    def hand_back(self, bus: str, cameras: set[str], now: float) -> None:
        for camera in sorted({c for c, _ in self.cameras_of_bus(bus)} | cameras):
            change = self.ownership.release(camera, SAFETY)
            if change is not None:
                self.apply(change, now)
        for runner in list(self._runners.values()):
            if runner.bus != bus or runner.done:
                continue
            if runner.kind == "relay" and runner.state is RunnerState.PAUSED:
                self._play(runner, now)
            else:
                self._reschedule(runner)
        self._wake.set()

    def port_back(self, bus: str, now: float) -> None:
        # Relay holds whose ON was dropped while the port was away: put them back.
        for runner in self._runners.values():
            if runner.kind == "relay" and runner.bus == bus and runner.state is RunnerState.PLAYING:
                runner.resume(now)
                self._reschedule(runner)

    def halt(self, message: str) -> None:
        self.on_halt(message)

    # --- reading ----------------------------------------------------------------------------

    def wall_of(self, mono: float, now: float) -> datetime:
        return self.clock.now() + timedelta(seconds=mono - now)

    def local(self, wall: datetime | None) -> str:
        if wall is None:
            return "-"
        return wall.astimezone(self.site.zone).strftime("%H:%M:%S")

    @staticmethod
    def rank_text(claim: Claim | None) -> str | None:
        return None if claim is None else claim.rank.word

    def runners(self) -> list[Runner]:
        with self._lock:
            return [r for r in self._runners.values() if r.state is not RunnerState.DONE]

    def metrics(self) -> tuple[bytes, str]:
        """The Prometheus text of this engine's metrics, and its content type
        (``GET /metrics``; see docs/metrics.md). The bus units count as they go; the
        registry is made at the first scrape."""
        return self.metric_set().render()

    def metric_set(self) -> EngineMetrics:
        """This engine's metrics registry (made at first use); integrations add theirs."""
        if self._metrics is None:
            from scheduler.engine.metrics import EngineMetrics

            self._metrics = EngineMetrics(self)
        return self._metrics

    def status(self) -> dict[str, Any]:
        """What ``GET /status`` and ``bbv status`` show."""
        from scheduler.engine.status import build_status

        with self._lock:
            return build_status(self)

    def timeline_svg(self, day: date | None) -> str:
        """The day's timeline picture (``GET /timeline.svg``; None: today), drawn off
        the lock (see :mod:`scheduler.engine.console`)."""
        from scheduler.engine.console import timeline_svg

        with self._lock:
            bundle = self.bundle
        return timeline_svg(bundle, day, self.clock.now())

    def log_entries(self, limit: int, camera: str | None, kind: str | None) -> list[dict[str, Any]]:
        """The newest audit and relay journal entries (``GET /log``), read off the lock."""
        from scheduler.engine.console import log_entries

        with self._lock:
            site = self.site
            name = None if camera is None else self.resolve_camera(camera)
            remembered = list(self.records.audited)
        return log_entries(
            self.records.journal,
            limit=limit,
            camera=name,
            kind=kind,
            site=site,
            remembered=remembered,
        )

    def log_since(self, seq: int | None) -> tuple[list[dict[str, Any]], int]:
        """The audit entries and relay changes recorded after ``seq`` (``GET /live``;
        None: none, only the newest number), from memory (:mod:`scheduler.engine.feed`)."""
        return self.records.feed.since(seq)

    def _aux_name(self, camera: str | None, aux: int) -> str | None:
        cam = None if camera is None else self.site.cameras.get(camera)
        return None if cam is None else cam.aux_name(aux)

    def cameras_of_bus(self, bus: str) -> Iterable[tuple[str, int]]:
        return ((n, c.address) for n, c in self.site.cameras.items() if c.bus == bus)

    def owning_runner(self, camera: str) -> Runner | None:
        owner = self.ownership.owner(camera)
        if owner is None:
            return None
        return self._runners.get((camera, owner.holder))

    @property
    def loaded(self) -> Loaded | None:
        return self._loaded

    def extra_faults(self) -> list[str]:
        try:
            return list(self._extra_faults())
        except Exception as err:
            return [f"fault check failed: {err}"]
