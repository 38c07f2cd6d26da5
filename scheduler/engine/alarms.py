"""Alarms on events: which alarms an event fires, and how long each holds (pure).

An event is a name and a state (on or off). It fires every alarm whose ``on.event``
is that name, and every alarm is also fired by its own name (``bbv event gate-pir``,
and the MQTT bridge, which subscribes to :func:`mqtt_triggers` and sends each
message on as the alarm's own event). :class:`AlarmBook` keeps the alarms that are on
and answers each event with a :class:`Change` the engine acts on (claim the cameras
until ``until`` and send the gotos, or release them)::

    off ──ON──▶ on (until = now + hold) ──hold runs out / OFF (while: active)──▶ off
                 │  ▲
                 └──┘ ON again: extend (until = now + hold), restart (goto again,
                                until = now + hold) or ignore, as ``retrigger`` says

An alarm held ``while: active`` ends at its OFF, or at ``hold`` after its (latest)
ON, or, without a ``hold``, at the site's ``alarm_hold_limit``: a lost OFF never
keeps the tours off for good. An OFF to an alarm that is off, or to an alarm with a
plain ``hold``, changes nothing (the hold says when it ends).

Every start, extension and end belongs in the audit log, but a flood of repeats (a
chattering contact, 1,000 messages a second) must not become a flood of rows: a
repeat within :data:`LOG_EVERY_S` of the alarm's last logged entry is counted
(:attr:`Active.unlogged`) and the count goes with the next entry; a restart that soon
after the last sends no goto again either (the cameras are on their way, and a
chattering contact must not fill the line with gotos). Times are the
caller's monotonic seconds, so tests drive the book with a fake clock.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Literal

from scheduler.tour.model import Alarm

__all__ = ["LOG_EVERY_S", "Active", "AlarmBook", "Change", "MqttTrigger", "fired_by"]

#: repeats of an alarm closer than this to its last audit entry are counted, not logged
LOG_EVERY_S = 1.0

What = Literal["start", "extend", "restart", "end"]


@dataclass(frozen=True)
class MqttTrigger:
    """An MQTT subscription that fires an alarm: ``on_payload`` on ``topic`` is
    ``event(event, True, ...)``, ``off_payload`` (if any) is ``event(event, False, ...)``."""

    topic: str
    on_payload: str
    off_payload: str | None
    event: str


def mqtt_triggers(alarms: Iterable[Alarm]) -> list[MqttTrigger]:
    """One trigger per alarm fired from MQTT, its event the alarm's own name."""
    return [
        MqttTrigger(
            topic=alarm.on.mqtt,
            on_payload=alarm.on.on_payload,
            off_payload=alarm.on.off,
            event=alarm.name,
        )
        for alarm in alarms
        if alarm.on.mqtt is not None
    ]


def fired_by(alarms: Mapping[str, Alarm], event: str) -> list[Alarm]:
    """The alarms event ``event`` fires: the one of that name, and those ``on: {event:}``."""
    return [a for name, a in alarms.items() if event in (name, a.on.event)]


@dataclass
class Active:
    """An alarm that is on."""

    name: str
    started: float
    until: float
    #: ONs since the start (the first not counted)
    repeats: int = 0
    #: repeats not yet in the audit log
    unlogged: int = 0
    logged_at: float = 0.0


@dataclass(frozen=True)
class Change:
    """What an event did to one alarm; ``log`` says whether it is audited now."""

    alarm: str
    what: What
    until: float | None
    reason: str
    #: repeats this entry stands for (those coalesced since the last entry, and itself)
    repeats: int = 0
    log: bool = True

    @property
    def sends_goto(self) -> bool:
        """A start sends the gotos; so does a restart, at most once per LOG_EVERY_S."""
        return self.what == "start" or (self.what == "restart" and self.log)


@dataclass
class AlarmBook:
    """The alarms that are on, and what each event does to them."""

    active: dict[str, Active] = field(default_factory=dict)

    def next_end(self) -> float | None:
        return min((a.until for a in self.active.values()), default=None)

    def is_on(self, name: str) -> bool:
        return name in self.active

    def on(self, alarm: Alarm, now: float, *, limit_s: float) -> Change | None:
        """An ON for ``alarm`` at ``now``; None if it changes nothing (ignored)."""
        until = now + _hold_s(alarm, limit_s)
        current = self.active.get(alarm.name)
        if current is None:
            self.active[alarm.name] = Active(alarm.name, now, until, logged_at=now)
            return Change(alarm.name, "start", until, "event")
        if alarm.retrigger == "ignore":
            return None
        current.repeats += 1
        current.until = until
        what: What = "restart" if alarm.retrigger == "restart" else "extend"
        if now - current.logged_at < LOG_EVERY_S:
            current.unlogged += 1
            return Change(alarm.name, what, until, "event", log=False)
        repeats, current.unlogged, current.logged_at = current.unlogged + 1, 0, now
        return Change(alarm.name, what, until, "event", repeats=repeats)

    def off(self, alarm: Alarm, now: float) -> Change | None:
        """An OFF for ``alarm``: the end of an alarm held ``while: active``, else None."""
        if alarm.while_ is None or alarm.name not in self.active:
            return None
        return self._end(alarm.name, "off")

    def drop(self, name: str, reason: str) -> Change | None:
        """End ``name`` whatever it holds by (disabled, deleted, the engine stopping)."""
        return self._end(name, reason) if name in self.active else None

    def expire(self, now: float) -> list[Change]:
        """End every alarm whose hold has run out by ``now``."""
        ended = sorted(name for name, a in self.active.items() if a.until <= now)
        return [self._end(name, "hold ran out") for name in ended]

    def _end(self, name: str, reason: str) -> Change:
        gone = self.active.pop(name)
        return Change(name, "end", None, reason, repeats=gone.unlogged)


def _hold_s(alarm: Alarm, limit_s: float) -> float:
    return limit_s if alarm.hold is None else alarm.hold.total_seconds()
