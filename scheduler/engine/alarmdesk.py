"""Alarms acting on the cameras: claims at the alarm rank, gotos, hand-backs, the audit.

What an event does to an alarm (start, extend, restart, end) is
:class:`~scheduler.engine.alarms.AlarmBook`'s to say; :class:`AlarmDesk` carries it
out. A start claims the alarm's cameras until its end, over tours, jobs and pauses
(and over manual control for ``rank: above-manual``), and sends each camera its preset
in the manual lane; an end releases them, and what the alarm preempted goes on at its
next step. A camera gets at most one alarm goto every :data:`ALARM_GOTO_EVERY_S`: a
contact chattering on and off (each ON a start) must not fill the line with gotos, and
the one held back goes at the end of the interval if an alarm still has the camera.

Every start, extension and end goes to the audit log through the recorder (coalesced
by the book), so an event writes nothing to the database on the caller's thread.
:class:`AlarmDesk` runs under the engine's lock and reaches ownership, the buses and
the records through :class:`AlarmEngine`, the few things it needs of the engine.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from datetime import datetime
from typing import TYPE_CHECKING, Any, Protocol

from scheduler.bus.lanes import Lane
from scheduler.engine.alarms import AlarmBook, Change, fired_by
from scheduler.engine.ownership import Rank
from scheduler.errors import BbvError, NotFoundError
from scheduler.protocol import GotoPreset
from scheduler.tour.fields import suggest

if TYPE_CHECKING:
    from scheduler.clock import Clock
    from scheduler.engine.buses import BusUnit
    from scheduler.engine.ownership import Handover, Ownership
    from scheduler.engine.recorder import Records
    from scheduler.tour.model import Alarm, Bundle, Site

log = logging.getLogger(__name__)

#: an alarm's claims are held by ``alarm:NAME``
ALARM = "alarm"
#: a camera gets at most one alarm goto this often
ALARM_GOTO_EVERY_S = 1.0


def alarm_of(holder: str) -> str | None:
    """The alarm's name if ``holder`` is an alarm's claim."""
    kind, _, name = holder.partition(":")
    return name if kind == ALARM and name else None


class AlarmEngine(Protocol):
    """What alarms need of the engine (the runtime's Engine is one)."""

    clock: Clock
    ownership: Ownership
    records: Records

    @property
    def site(self) -> Site: ...

    @property
    def bundle(self) -> Bundle: ...

    def unit_of(self, camera: str) -> BusUnit: ...

    def apply(self, change: Handover, now: float) -> None: ...

    def wake_if_sooner(self) -> None: ...

    def wall_of(self, mono: float, now: float) -> datetime: ...

    def local(self, wall: datetime | None) -> str: ...


class AlarmDesk:
    """The alarms that are on, and what they do to their cameras, for one engine."""

    def __init__(self, engine: AlarmEngine) -> None:
        self._engine = engine
        self.book = AlarmBook()
        #: alarm starts (and restarts that sent their gotos again), by alarm name
        self.activations: dict[str, int] = {}
        self._goto_at: dict[str, float] = {}  # camera -> its last alarm goto
        self._goto_due: dict[str, float] = {}  # camera -> when a held-back one goes

    # --- events ---------------------------------------------------------------------

    def event(self, name: str, active: bool, actor: str) -> list[dict[str, Any]]:
        """An event on (``active``) or off, under the engine's lock: what it did to
        each alarm it fires (``what``: start, extend, restart, end or unchanged)."""
        engine = self._engine
        alarms = engine.bundle.alarms
        found = fired_by(alarms, name)
        if not found:
            raise NotFoundError(self._no_alarm(name, alarms))
        now = engine.clock.monotonic()
        limit_s = engine.site.defaults.alarm_hold_limit.total_seconds()
        done = []
        for alarm in found:
            change = (
                self.book.on(alarm, now, limit_s=limit_s) if active else self.book.off(alarm, now)
            )
            if change is None:
                done.append({"alarm": alarm.name, "what": "unchanged", "until": None})
                continue
            if change.what == "end":
                self._end(change, actor, now)
            else:
                self._hold(alarm, change, actor, now)
            until = None if change.until is None else engine.wall_of(change.until, now)
            done.append(
                {
                    "alarm": alarm.name,
                    "what": change.what,
                    "until": None if until is None else until.isoformat(),
                }
            )
        return done

    @staticmethod
    def _no_alarm(name: str, alarms: Mapping[str, Alarm]) -> str:
        events = sorted({*alarms, *(a.on.event for a in alarms.values() if a.on.event)})
        if not events:
            return f"no alarm fires on event {name!r}: the site has no enabled alarms"
        return (
            f"no alarm fires on event {name!r}{suggest(name, events)} (events: {', '.join(events)})"
        )

    # --- the engine's thread --------------------------------------------------------

    def next_due(self) -> float | None:
        """When an alarm ends or a held-back goto goes (monotonic), if ever."""
        times = [self.book.next_end(), min(self._goto_due.values(), default=None)]
        return min((t for t in times if t is not None), default=None)

    def tick(self, now: float) -> None:
        """End the alarms whose hold ran out; send the held-back gotos that are due."""
        ends = self.book.next_end()
        if ends is not None and ends <= now:
            for ended in self.book.expire(now):
                self._end(ended, "engine", now)
        if self._goto_due:
            self._held_back_gotos(now)

    def taken_over(self, camera: str, holder: str, now: float) -> None:
        """``holder`` got ``camera``: if an alarm's, the camera goes to its preset (an
        alarm that starts, or that manual control or safety hands back to)."""
        name = alarm_of(holder)
        if name is not None:
            self._goto(camera, name, now)

    def drop(self, name: str, reason: str, now: float) -> None:
        """End alarm ``name`` if it is on (its definition changed or was disabled)."""
        ended = self.book.drop(name, reason)
        if ended is not None:
            self._end(ended, "engine", now)

    def stop_all(self) -> None:
        """The engine stops: every alarm ends in the log (safety has the cameras)."""
        for name in sorted(self.book.active):
            ended = self.book.drop(name, "the engine stopped")
            if ended is not None:
                self._audit(ended, "engine")

    # --- what an alarm does to its cameras --------------------------------------------

    def _hold(self, alarm: Alarm, change: Change, actor: str, now: float) -> None:
        """Claim (or renew) the alarm's cameras until its new end; gotos if it starts."""
        engine = self._engine
        holder = f"{ALARM}:{alarm.name}"
        rank = Rank.ALARM_OVER_MANUAL if alarm.rank == "above-manual" else Rank.ALARM
        for camera in engine.bundle.cameras_of(alarm):
            handover = engine.ownership.claim(camera, rank, holder, now, until=change.until)
            if handover is not None:
                engine.apply(handover, now)  # the alarm took the camera: apply sent its goto
            elif change.sends_goto and engine.ownership.drives(camera, holder):
                self._goto(camera, alarm.name, now)  # a restart
        if change.sends_goto:
            self.activations[alarm.name] = self.activations.get(alarm.name, 0) + 1
        engine.wake_if_sooner()  # its end, or a held-back goto, may be sooner
        if change.log:
            self._audit(change, actor)

    def _end(self, change: Change, actor: str, now: float) -> None:
        """Release an alarm's cameras: what it preempted goes on at its next step."""
        engine = self._engine
        for handover in engine.ownership.release_holder(f"{ALARM}:{change.alarm}"):
            engine.apply(handover, now)
        self._audit(change, actor)
        engine.wake_if_sooner()  # a runner handed its camera back feeds soon

    def _held_back_gotos(self, now: float) -> None:
        for camera, due in sorted(self._goto_due.items()):
            if due > now:
                continue
            del self._goto_due[camera]
            owner = self._engine.ownership.owner(camera)
            name = None if owner is None else alarm_of(owner.holder)
            if name is not None:
                self._goto(camera, name, now)

    def _goto(self, camera: str, name: str, now: float) -> None:
        engine = self._engine
        alarm = engine.bundle.alarms.get(name)
        active = self.book.active.get(name)
        if alarm is None or active is None:
            return
        last = self._goto_at.get(camera)
        if last is not None and now - last < ALARM_GOTO_EVERY_S:
            self._goto_due[camera] = last + ALARM_GOTO_EVERY_S
            return  # the caller wakes the engine's thread if that is sooner
        self._goto_at[camera] = now
        self._goto_due.pop(camera, None)
        cam = engine.site.cameras[camera]
        ref = alarm.preset_for(camera)
        preset = cam.home if ref == "home" else cam.wash_preset if ref == "wash" else ref
        if not isinstance(preset, int):
            return  # the loader refuses a preset the camera lacks; nothing to send
        try:
            # The manual lane, as an operator's goto; past the alarm's end it is moot.
            engine.unit_of(camera).guard.submit(
                cam.address,
                GotoPreset(preset),
                lane=Lane.MANUAL,
                latest=active.until,
                tag=f"{ALARM}:{name}:{camera}",
            )
        except BbvError as err:
            log.warning("alarm %s: goto %d on %s not sent: %s", name, preset, camera, err)

    def _audit(self, change: Change, actor: str) -> None:
        engine = self._engine
        alarm = engine.bundle.alarms.get(change.alarm)
        cameras = ",".join(engine.bundle.cameras_of(alarm)) if alarm is not None else ""
        now = engine.clock.monotonic()
        until = None if change.until is None else engine.wall_of(change.until, now)
        words = {"start": "started", "extend": "extended", "restart": "restarted", "end": "ended"}
        text = f"alarm {change.alarm} {words[change.what]}"
        if until is not None:
            text += f", holds until {engine.local(until)}"
        if change.what == "end":
            text += f": {change.reason}"
        if change.repeats > 1 or (change.what == "end" and change.repeats):
            text += f" ({change.repeats} repeats)"
        engine.records.audit(
            actor=actor,
            action=text,
            camera=cameras or None,
            detail={
                "alarm": change.alarm,
                "what": change.what,
                "until": None if until is None else until.isoformat(),
                "repeats": change.repeats,
                "reason": change.reason,
            },
            at=engine.clock.now(),
        )
