"""Manual control of cameras: sessions, holds, timed stops and OFFs.

A command from the control API takes the camera for manual control (a claim that
lapses after the site's ``resume_after`` with no commands) and is sent in the MANUAL
lane (a stop in the SAFETY lane). A manual frame that cannot reach the wire within
:data:`MANUAL_DELIVERY_S` (the port is gone, the bus is fenced, the relay journal
did not answer) is dropped, never sent late: an operator who pressed "goto 7" seconds
ago does not want it to happen now. The engine waits for that outcome, off its lock,
and the answer says "sent" or why not (:class:`NotDeliveredError`); a camera taken
for a command that did not go out is handed straight back.

``for`` turns into a timer: the Stop of a movement, the OFF of a relay. A hold is a
manual claim with no lapse (until released, or until its end). When a session ends,
whatever manual control left moving is stopped and whatever relay it switched on is
switched off, before the camera goes back to its tour.

:class:`ManualDesk` runs under the engine's lock and reaches ownership, the buses and
the records through :class:`DeskEngine`, the few things it needs of the engine.
"""

from __future__ import annotations

import heapq
import logging
from dataclasses import dataclass, field
from datetime import timedelta
from typing import TYPE_CHECKING, Any, Protocol

from scheduler.bus.lanes import Lane
from scheduler.bus.ticket import Ticket, TicketState
from scheduler.engine.control import CameraBusyError, NotDeliveredError
from scheduler.engine.ownership import Rank
from scheduler.engine.safety import JournaledOn
from scheduler.errors import BbvError, ControlError
from scheduler.protocol import Aux, AuxOff, AuxOn, Command, Stop, describe
from scheduler.tour.fields import format_duration

if TYPE_CHECKING:
    from datetime import datetime

    from scheduler.clock import Clock
    from scheduler.engine.buses import BusUnit
    from scheduler.engine.ownership import Claim, Handover, Ownership
    from scheduler.engine.recorder import Records
    from scheduler.tour.model import Camera, Site

log = logging.getLogger(__name__)

MANUAL = "manual"

#: a manual command not on the wire this long after it was asked for is dropped
MANUAL_DELIVERY_S = 1.0


def _by_number(item: tuple[str, int]) -> int:
    return item[1]


@dataclass
class Asked:
    """A manual command handed to the bus, whose fate the caller waits for off the lock."""

    reply: dict[str, Any]
    delivery: object
    camera: str
    command: Command
    was_manual: bool

    @property
    def must_go(self) -> bool:
        """A stop has no deadline: late is better than never for it."""
        return isinstance(self.command, Stop)


@dataclass
class ManualSession:
    """What manual control has running on a camera, to stop it when the session ends."""

    relays_on: set[int] = field(default_factory=set)
    moving: bool = False


class DeskEngine(Protocol):
    """What manual control needs of the engine (the runtime's Engine is one)."""

    clock: Clock
    ownership: Ownership
    records: Records

    @property
    def site(self) -> Site: ...

    def resolve_camera(self, ref: str) -> str: ...

    def unit_of(self, camera: str) -> BusUnit: ...

    def apply(self, change: Handover, now: float) -> None: ...

    def wake(self) -> None: ...

    def wall_of(self, mono: float, now: float) -> datetime: ...

    def local(self, wall: datetime | None) -> str: ...

    def holder_text(self, claim: Claim | None) -> str: ...

    def rank_text(self, claim: Claim | None) -> str | None: ...


class ManualDesk:
    """Manual sessions and their timers, for one engine."""

    def __init__(self, engine: DeskEngine) -> None:
        self._engine = engine
        self.sessions: dict[str, ManualSession] = {}
        self._timers: list[tuple[float, int, str, Command]] = []
        self._seq = 0

    def next_timer(self) -> float | None:
        return self._timers[0][0] if self._timers else None

    def clear(self) -> None:
        """Forget every session and timer (shutdown: the safety frames follow)."""
        for name in list(self.sessions):
            self._engine.unit_of(name).arbiter.cancel(f"{MANUAL}:{name}:")
        self.sessions.clear()
        self._timers.clear()

    def _check_allowed(self, camera: str) -> None:
        owner = self._engine.ownership.owner(camera)
        if owner is not None and owner.rank is Rank.SAFETY:
            raise CameraBusyError(f"camera {camera} is under safety control")
        if owner is not None and owner.rank is Rank.ALARM_OVER_MANUAL:
            raise CameraBusyError(
                f"camera {camera} is held by {self._engine.holder_text(owner)}, which the "
                "site ranks above manual control; it is free when the alarm ends"
            )

    def manual(self, camera: str, command: Command, duration_s: float | None, actor: str) -> Asked:
        """A manual command: take the camera, send it, stop or switch off after ``duration_s``.

        Returns at once; :meth:`delivered` (called without the engine's lock) waits
        for the frame and gives the answer.
        """
        name = self._engine.resolve_camera(camera)
        self._check_allowed(name)
        on = isinstance(command, AuxOn)
        if duration_s is not None and not (command.latches_motion or on):
            raise ControlError(
                f"--for applies to move, autopan, patrol and aux on, not {command.kind}"
            )
        now = self._engine.clock.monotonic()
        cam = self._engine.site.cameras[name]
        if isinstance(command, AuxOn):
            self._check_output(name, cam, int(command.aux), duration_s)
        unit = self._engine.unit_of(name)
        was_manual = self._engine.ownership.claim_of(name, MANUAL) is not None
        self._take(name, now, lapse=True)
        busy_until = now + (duration_s or 0.0)
        self._engine.ownership.touch(name, MANUAL, busy_until)
        # A stop goes whenever it can; the rest goes within the bound or not at all.
        safe = isinstance(command, Stop)
        try:
            delivery = unit.guard.submit(
                cam.address,
                command,
                lane=Lane.SAFETY if safe else Lane.MANUAL,
                latest=None if safe else now + MANUAL_DELIVERY_S,
                tag=f"{MANUAL}:{name}:",
            )
        except BbvError as err:
            self._hand_back(name, was_manual, now)
            raise NotDeliveredError(f"{name}: {describe(command)} not sent: {err}") from err
        self._cancel_superseded_timers(name, command)
        session = self.sessions.setdefault(name, ManualSession())
        if isinstance(command, AuxOn):
            session.relays_on.add(int(command.aux))
        elif isinstance(command, AuxOff):
            session.relays_on.discard(int(command.aux))
        elif isinstance(command, Stop):
            session.moving = False
        elif command.latches_motion:
            session.moving = True
        if duration_s is not None:
            after: Command = AuxOff(command.aux) if isinstance(command, AuxOn) else Stop()
            self._add_timer(now + duration_s, name, after)
        text = describe(command)
        self._engine.records.audit(
            actor=actor,
            action=text,
            camera=name,
            detail={"for_s": duration_s} if duration_s is not None else None,
            at=self._engine.clock.now(),
        )
        claim = self._engine.ownership.claim_of(name, MANUAL)
        ends = self._engine.wall_of(claim.expires_at, now) if claim and claim.expires_at else None
        until = (
            f"; manual control lapses at {self._engine.local(ends)} without commands"
            if ends
            else ""
        )
        timed = f" for {duration_s:g} s" if duration_s is not None else ""
        if isinstance(command, AuxOn) and duration_s is None:
            output = cam.aux_name(int(command.aux))
            limit = self._engine.site.relay_limit(output)
            timed += f" (until OFF, or the {output} limit of {format_duration(limit)})"
        self._engine.wake()
        reply = {
            "camera": name,
            "bus": cam.bus,
            "address": cam.address,
            "command": text,
            "for_s": duration_s,
            "owner": "manual",
            "lapses_at": ends.isoformat() if ends else None,
            "message": f"{name}: {text}{timed} sent{until}",
        }
        return Asked(reply, delivery, name, command, was_manual)

    def still_queued(self, asked: Asked) -> dict[str, Any]:
        """The answer for a stop the bus has not sent yet: it goes when the line takes it."""
        fault = self._engine.unit_of(asked.camera).fault
        reply = dict(asked.reply)
        reply["message"] = (
            f"{asked.camera}: {describe(asked.command)} queued, not sent yet "
            f"({fault or 'the bus has not sent it'}): it goes as soon as the line takes it"
        )
        return reply

    def _check_output(self, name: str, cam: Camera, aux: int, duration_s: float | None) -> None:
        """An ON only for an output the site declares on the camera, within its limit."""
        output = cam.aux_name(aux)
        if output is None:
            declared = ", ".join(
                f"{n} (aux {a})" for n, a in sorted(cam.aux.items(), key=_by_number)
            )
            spec = Aux(aux).name.lower() if aux in set(Aux) else None
            what = f"{spec} output (aux {aux})" if spec else f"aux {aux}"
            raise ControlError(
                f"{name} has no {what} in the site file; its outputs: {declared or 'none'}"
            )
        limit = self._engine.site.relay_limit(output)
        if duration_s is not None and duration_s > limit.total_seconds():
            raise ControlError(
                f"{name}: {output} on for {format_duration(timedelta(seconds=duration_s))} "
                f"refused: the site's {output} limit is {format_duration(limit)} "
                f"(ask for --for {format_duration(limit)} or less)"
            )

    def _hand_back(self, name: str, was_manual: bool, now: float) -> None:
        if was_manual:
            return
        # Nothing was sent: hand the camera straight back to its tour rather than
        # leave it idle under manual control until the session lapses.
        change = self._engine.ownership.release(name, MANUAL)
        if change is not None:
            self._engine.apply(change, now)
        self.sessions.pop(name, None)
        self._timers = [t for t in self._timers if t[2] != name]
        heapq.heapify(self._timers)

    @staticmethod
    def wait_for(asked: Asked) -> TicketState:
        """Wait (without the engine's lock) until the command left or was dropped."""
        delivery = asked.delivery
        if not isinstance(delivery, Ticket | JournaledOn):
            return TicketState.SENT  # a sink without tickets (tests)
        # The arbiter drops the frame at its deadline; the margin covers its last write.
        return delivery.wait(MANUAL_DELIVERY_S + 0.5)

    def not_delivered(self, asked: Asked, state: TicketState) -> NotDeliveredError:
        """The camera handed back (if taken for this), and the error to answer with."""
        name = asked.camera
        self._hand_back(name, asked.was_manual, self._engine.clock.monotonic())
        delivery = asked.delivery
        why: str | None = None
        if isinstance(delivery, JournaledOn):
            why = delivery.why
        elif isinstance(delivery, Ticket) and delivery.reason is not None:
            why = delivery.reason.value
        fault = self._engine.unit_of(name).fault
        if state is TicketState.PENDING:
            why = "the bus did not say it left"
        elif why in (None, "late", "closed"):
            why = f"not on the wire within {MANUAL_DELIVERY_S:g} s"
        detail = f" ({fault})" if fault else ""
        self._engine.wake()
        return NotDeliveredError(
            f"{name}: {describe(asked.command)} dropped, not sent: {why}{detail}"
        )

    def _take(self, name: str, now: float, *, lapse: bool, until: float | None = None) -> None:
        existing = self._engine.ownership.claim_of(name, MANUAL)
        if existing is not None and lapse:
            return  # a hold or a session already: a command only renews it
        resume_after = self._engine.site.defaults.resume_after.total_seconds()
        change = self._engine.ownership.claim(
            name,
            Rank.MANUAL,
            MANUAL,
            now,
            lapse_after=resume_after if lapse else None,
            until=until,
        )
        if change is not None:
            self._engine.apply(change, now)

    def hold(self, camera: str, duration_s: float | None, actor: str) -> dict[str, Any]:
        """Keep tours and jobs off a camera for ``duration_s`` (None: until release)."""
        name = self._engine.resolve_camera(camera)
        self._check_allowed(name)
        now = self._engine.clock.monotonic()
        until = None if duration_s is None else now + duration_s
        self._take(name, now, lapse=False, until=until)
        self._engine.records.audit(
            actor=actor,
            action="hold",
            camera=name,
            detail={"for_s": duration_s},
            at=self._engine.clock.now(),
        )
        ends = None if until is None else self._engine.wall_of(until, now)
        text = f"until {self._engine.local(ends)}" if ends else "until released"
        self._engine.wake()
        return {
            "camera": name,
            "owner": "manual",
            "until": ends.isoformat() if ends else None,
            "message": f"{name}: held {text}",
        }

    def release(self, camera: str, actor: str) -> dict[str, Any]:
        """End manual control of a camera now; its tour resumes at the next step."""
        name = self._engine.resolve_camera(camera)
        now = self._engine.clock.monotonic()
        change = self._engine.ownership.release(name, MANUAL)
        had = change is not None or name in self.sessions
        if change is not None:
            self._engine.apply(change, now)
        elif name in self.sessions:
            self.end(name, "released")
        self._engine.records.audit(
            actor=actor, action="release", camera=name, detail=None, at=self._engine.clock.now()
        )
        owner = self._engine.ownership.owner(name)
        back = self._engine.holder_text(owner) if owner else "nobody (idle)"
        self._engine.wake()
        message = (
            f"{name}: released; {back} drives it" if had else f"{name} was not under manual control"
        )
        return {"camera": name, "owner": self._engine.rank_text(owner), "message": message}

    def end(self, name: str, reason: str) -> None:
        unit = self._engine.unit_of(name)
        address = self._engine.site.cameras[name].address
        unit.arbiter.cancel(f"{MANUAL}:{name}:")
        self._timers = [t for t in self._timers if t[2] != name]
        heapq.heapify(self._timers)
        session = self.sessions.pop(name, ManualSession())
        wire = unit.guard.wire(address)
        cleanup: list[Command] = []
        if session.moving or wire.moving:
            cleanup.append(Stop())
        cleanup.extend(AuxOff(aux) for aux in sorted(session.relays_on))
        for command in cleanup:
            unit.guard.submit(address, command, lane=Lane.SAFETY, tag=f"{MANUAL}-end:{name}")
        resume_after = format_duration(self._engine.site.defaults.resume_after)
        said = {
            "ran out": ("the manual hold ran out", "hold ran out"),
            "lapsed": (f"manual control lapsed: {resume_after} without commands", "manual lapsed"),
        }.get(reason)
        if said is not None:
            log.info("%s: %s", name, said[0])
            self._engine.records.audit(
                actor="engine",
                action=said[1],
                camera=name,
                detail=None,
                at=self._engine.clock.now(),
            )

    def _add_timer(self, at: float, camera: str, command: Command) -> None:
        self._seq += 1
        heapq.heappush(self._timers, (at, self._seq, camera, command))

    def _cancel_superseded_timers(self, camera: str, command: Command) -> None:
        def superseded(pending: Command) -> bool:
            if isinstance(command, AuxOn | AuxOff):
                return isinstance(pending, AuxOff) and pending.aux == command.aux
            return isinstance(pending, Stop) and (
                command.latches_motion or isinstance(command, Stop)
            )

        kept = [t for t in self._timers if not (t[2] == camera and superseded(t[3]))]
        if len(kept) != len(self._timers):
            self._timers = kept
            heapq.heapify(self._timers)

    def run_timers(self, now: float) -> None:
        while self._timers and self._timers[0][0] <= now:
            _, _, camera, command = heapq.heappop(self._timers)
            session = self.sessions.get(camera)
            if session is not None:
                if isinstance(command, AuxOff):
                    session.relays_on.discard(int(command.aux))
                else:
                    session.moving = False
            address = self._engine.site.cameras[camera].address
            self._engine.unit_of(camera).guard.submit(
                address, command, lane=Lane.SAFETY, tag=f"{MANUAL}:{camera}:timer"
            )
