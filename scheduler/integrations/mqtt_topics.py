"""PURE: the MQTT bridge's topics, what a command message asks for, and what a state says.

Topics under the site's prefix (``bbv/<site>`` unless the site file says)::

    <prefix>/availability                     online | offline (retained; the last will)
    <prefix>/error                            {"topic", "payload", "error"}: a refused command
    <prefix>/pause/state                      {"paused": bool, "cameras": {camera: until|null}}
    <prefix>/pause/set                        ON | ON 30m | OFF
    <prefix>/camera/<name>/state              the camera's state (retained JSON, below)
    <prefix>/camera/<name>/goto               3 | home | wash
    <prefix>/camera/<name>/hold               (empty: until release) | 10m
    <prefix>/camera/<name>/release            (anything)
    <prefix>/camera/<name>/move               left | left up 2s | in 500ms | stop
    <prefix>/camera/<name>/aux/<output>/set   ON | ON 10s | OFF   (output: a name or 1-8)
    <prefix>/tour/<name>/set                  ON | OFF: enable or disable a tour, job or alarm

Parsing a message gives an :data:`Action` (or None: not a command topic), and
:func:`perform` hands it to the engine's control interface, which checks it as it
checks the HTTP API's commands (relay limits, undeclared outputs, safety). What this
module refuses itself is only what cannot be turned into a command at all (a bad
payload, an output name the camera lacks), with the same kind of one-line message.
Durations follow the one grammar (``10s``, ``2m``, ``1h30m``), as in the API.

Imports no paho, no socket: table-tested in ``tests/integrations/test_mqtt_topics.py``.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

from scheduler.engine.controlargs import parse_seconds
from scheduler.errors import BbvError, ControlError
from scheduler.protocol import AuxOff, AuxOn, Command, GotoPreset, Stop, parse_command
from scheduler.tour.model import Camera, Site

#: how a payload is shown in an error (a command payload is short; the rest is cut)
_SHOWN = 80


@dataclass(frozen=True)
class Topics:
    """Every topic of one site's bridge, from its prefix."""

    prefix: str

    @property
    def availability(self) -> str:
        return f"{self.prefix}/availability"

    @property
    def error(self) -> str:
        return f"{self.prefix}/error"

    @property
    def pause_state(self) -> str:
        return f"{self.prefix}/pause/state"

    @property
    def pause_set(self) -> str:
        return f"{self.prefix}/pause/set"

    def camera(self, name: str) -> str:
        return f"{self.prefix}/camera/{name}"

    def state(self, camera: str) -> str:
        return f"{self.camera(camera)}/state"

    def goto(self, camera: str) -> str:
        return f"{self.camera(camera)}/goto"

    def move(self, camera: str) -> str:
        return f"{self.camera(camera)}/move"

    def aux_set(self, camera: str, output: str) -> str:
        return f"{self.camera(camera)}/aux/{output}/set"

    def tour_set(self, name: str) -> str:
        return f"{self.prefix}/tour/{name}/set"

    def subscriptions(self) -> list[str]:
        """The filters that take every command topic (one level of camera name)."""
        return [
            f"{self.prefix}/camera/+/+",
            f"{self.prefix}/camera/+/aux/+/set",
            self.pause_set,
            self.tour_set("+"),
        ]


# --- what a command asks for -------------------------------------------------------------


@dataclass(frozen=True)
class Manual:
    camera: str
    command: Command
    duration_s: float | None = None


@dataclass(frozen=True)
class Hold:
    camera: str
    duration_s: float | None = None


@dataclass(frozen=True)
class Release:
    camera: str


@dataclass(frozen=True)
class Pause:
    duration_s: float | None = None


@dataclass(frozen=True)
class Unpause:
    pass


@dataclass(frozen=True)
class Switch:
    """A tour, job or alarm to enable (``enabled``) or disable where it is kept."""

    name: str
    enabled: bool


@dataclass(frozen=True)
class Event:
    """An alarm trigger's message: event ``name`` starts (``active``) or ends."""

    name: str
    active: bool


Action = Manual | Hold | Release | Pause | Unpause | Switch | Event


class Trigger(Protocol):
    """An MQTT trigger of an alarm (``scheduler.engine.alarms.MqttTrigger`` is one)."""

    @property
    def topic(self) -> str: ...

    @property
    def on_payload(self) -> str: ...

    @property
    def off_payload(self) -> str | None: ...

    @property
    def event(self) -> str: ...


class Commands(Protocol):
    """What :func:`perform` asks of the engine: the control API's own interface."""

    def manual(
        self, camera: str, command: Command, duration_s: float | None, actor: str
    ) -> dict[str, Any]: ...

    def hold(self, camera: str, duration_s: float | None, actor: str) -> dict[str, Any]: ...

    def release(self, camera: str, actor: str) -> dict[str, Any]: ...

    def pause(
        self, cameras: list[str] | None, duration_s: float | None, actor: str
    ) -> dict[str, Any]: ...

    def unpause(self, cameras: list[str] | None, actor: str) -> dict[str, Any]: ...


class EventTarget(Protocol):
    def event(self, name: str, active: bool, actor: str) -> dict[str, Any]: ...


class SwitchTarget(Protocol):
    def set_enabled(self, name: str, enabled: bool, actor: str) -> dict[str, Any]: ...


def shown(payload: str) -> str:
    return payload if len(payload) <= _SHOWN else payload[:_SHOWN] + "..."


def _words(payload: str) -> list[str]:
    return payload.split()


def _seconds(text: str) -> float:
    return parse_seconds(text)


def _on_off(payload: str, what: str) -> tuple[bool, float | None]:
    """``ON``, ``ON 10s`` or ``OFF`` (any case) -> (on, seconds)."""
    words = _words(payload)
    verb = words[0].upper() if words else ""
    if verb == "ON" and len(words) <= 2:
        return True, _seconds(words[1]) if len(words) == 2 else None
    if verb == "OFF" and len(words) == 1:
        return False, None
    raise ControlError(f"{what} takes ON, ON <duration> (such as ON 10s) or OFF, got {payload!r}")


def _goto(camera: str, cam: Camera, payload: str) -> Manual:
    text = payload.strip().lower()
    if text in ("home", "wash"):
        preset = cam.home if text == "home" else cam.wash_preset
        if preset is None:
            field = "home" if text == "home" else "wash_preset"
            raise ControlError(f"{camera} has no {text} preset (no {field} in the site file)")
        return Manual(camera, GotoPreset(preset))
    if not text:
        raise ControlError("goto takes a preset: 1-32, home or wash")
    command = parse_command(["goto", text])
    return Manual(camera, command)


def _move(camera: str, payload: str) -> Manual:
    words = _words(payload)
    if [w.lower() for w in words] == ["stop"]:
        return Manual(camera, Stop())
    duration = None
    # A direction or speed= never starts with a digit; a duration always does.
    if len(words) > 1 and words[-1][:1].isdigit():
        duration = _seconds(words[-1])
        words = words[:-1]
    if not words:
        raise ControlError("move takes directions and a duration, such as left 2s, or stop")
    return Manual(camera, parse_command(["move", *words]), duration)


def _output(camera: str, cam: Camera, output: str) -> int:
    number = cam.aux_number(output)
    if number is not None:
        return number
    if output.isdigit():
        return int(output)  # the engine refuses an output the site does not declare
    declared = ", ".join(f"{n} (aux {a})" for n, a in sorted(cam.aux.items(), key=lambda i: i[1]))
    raise ControlError(f"{camera} has no output {output!r}; its outputs: {declared or 'none'}")


def _aux(camera: str, cam: Camera, output: str, payload: str) -> Manual:
    number = _output(camera, cam, output)
    on, seconds = _on_off(payload, f"{camera} {output}")
    if not on:
        return Manual(camera, AuxOff(number))
    return Manual(camera, AuxOn(number), seconds)


def _pause(payload: str) -> Pause | Unpause:
    on, seconds = _on_off(payload, "pause")
    return Pause(seconds) if on else Unpause()


def _switch(topics: Topics, topic: str, payload: str) -> Switch | None:
    head, tail = f"{topics.prefix}/tour/", "/set"
    if not (topic.startswith(head) and topic.endswith(tail)):
        return None
    name = topic[len(head) : -len(tail)]
    if not name or "/" in name:
        raise ControlError(f"unknown command topic {topic!r}: a tour takes {head}<name>{tail}")
    word = payload.strip().upper()
    if word not in ("ON", "OFF"):
        raise ControlError(f"tour {name} takes ON (enable) or OFF (disable), got {payload!r}")
    return Switch(name, word == "ON")


def parse_message(topics: Topics, site: Site, topic: str, payload: str) -> Action | None:
    """What a message on a command topic asks for; None: not a command topic of ours.

    Raises a :class:`~scheduler.errors.BbvError` with a one-line message for a
    command that cannot be made (unknown camera, bad payload).
    """
    if topic == topics.pause_set:
        return _pause(payload)
    switch = _switch(topics, topic, payload)
    if switch is not None:
        return switch
    head = f"{topics.prefix}/camera/"
    if not topic.startswith(head):
        return None
    levels = topic[len(head) :].split("/")
    camera, rest = levels[0], levels[1:]
    if rest in (["state"], []):
        return None  # what we publish, not a command
    cam = site.cameras.get(camera)
    if cam is None:
        raise ControlError(f"no camera {camera!r} on site {site.name}")
    match rest:
        case ["goto"]:
            return _goto(camera, cam, payload)
        case ["hold"]:
            text = payload.strip()
            return Hold(camera, _seconds(text) if text else None)
        case ["release"]:
            return Release(camera)
        case ["move"]:
            return _move(camera, payload)
        case ["aux", output, "set"]:
            return _aux(camera, cam, output, payload)
    raise ControlError(
        f"unknown command topic {topic!r}: a camera takes goto, hold, release, move and "
        "aux/<output>/set"
    )


def topic_matches(pattern: str, topic: str) -> bool:
    """Whether ``topic`` matches the subscription filter ``pattern`` (``+`` and ``#``)."""
    want, got = pattern.split("/"), topic.split("/")
    for i, level in enumerate(want):
        if level == "#":
            return i < len(got) or (i == len(got) and i > 0)
        if i >= len(got) or (level != "+" and level != got[i]):
            return False
    return len(want) == len(got)


def trigger_events(
    triggers: Iterable[Trigger], topic: str, payload: str, *, levels_only: bool = False
) -> list[Event]:
    """The events a message on ``topic`` sets off: its ON payload starts a trigger's
    event, its OFF payload (if it has one) ends it, anything else is ignored.

    ``levels_only``: only of triggers with an OFF payload, whose messages are a state
    (the zone is active, or not) rather than a moment (a beam was crossed); the bridge
    takes a retained message as a state, never as a moment (docs/mqtt.md).
    """
    text = payload.strip()
    out = []
    for trigger in triggers:
        if not topic_matches(trigger.topic, topic):
            continue
        if levels_only and trigger.off_payload is None:
            continue
        if text == trigger.on_payload:
            out.append(Event(trigger.event, True))
        elif trigger.off_payload is not None and text == trigger.off_payload:
            out.append(Event(trigger.event, False))
    return out


def perform(action: Action, target: Commands, actor: str) -> dict[str, Any]:
    """Hand ``action`` to the engine; its answer (what the API would answer)."""
    match action:
        case Manual(camera, command, seconds):
            return target.manual(camera, command, seconds, actor)
        case Hold(camera, seconds):
            return target.hold(camera, seconds, actor)
        case Release(camera):
            return target.release(camera, actor)
        case Pause(seconds):
            return target.pause(None, seconds, actor)
        case Unpause():
            return target.unpause(None, actor)
        case Switch(name, enabled):
            switch = getattr(target, "set_enabled", None)
            if switch is None:
                raise ControlError(f"this engine cannot enable or disable tours ({name!r})")
            switched: dict[str, Any] = switch(name, enabled, actor)
            return switched
        case Event(name, active):
            event = getattr(target, "event", None)
            if event is None:
                raise ControlError(f"this engine takes no events (event {name!r})")
            answer: dict[str, Any] = event(name, active, actor)
            return answer
    raise AssertionError(action)  # pragma: no cover - the union is matched whole


def error_document(topic: str, payload: str, err: BbvError | str) -> dict[str, Any]:
    return {"topic": topic, "payload": shown(payload), "error": str(err)}


# --- what the bridge publishes -----------------------------------------------------------


def _bus_fault(bus: Mapping[str, Any] | None) -> str | None:
    if bus is None:
        return "the bus is not open"
    if bus.get("fault"):
        return str(bus["fault"])
    if bus.get("port_state") != "open":
        return f"port {bus.get('port_state')}"
    return None


def camera_states(status: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """Each camera's retained state document, from a status snapshot (``GET /status``)."""
    buses = {b["bus"]: b for b in status.get("buses", [])}
    paused = status.get("engine", {}).get("paused") or {}
    out: dict[str, dict[str, Any]] = {}
    for cam in status.get("cameras", []):
        name = cam["camera"]
        fault = _bus_fault(buses.get(cam.get("bus")))
        out[name] = {
            "camera": name,
            "bus": cam.get("bus"),
            "address": cam.get("address"),
            "owner": cam.get("owner"),
            "holder": cam.get("holder"),
            "tour": cam.get("run"),
            "step": cam.get("step"),
            "step_text": cam.get("step_text"),
            "next_step_at": cam.get("next_step_at"),
            "next_step_text": cam.get("next_step_text"),
            "relays": list(cam.get("relays") or []),
            "moving": bool(cam.get("moving")),
            "last_frame": cam.get("last_frame"),
            "manual_until": cam.get("manual_until"),
            "paused": name in paused,
            "paused_until": paused.get(name),
            "bus_fault": fault is not None,
            "bus_fault_text": fault,
        }
    return out


def pause_document(status: Mapping[str, Any]) -> dict[str, Any]:
    paused = dict(status.get("engine", {}).get("paused") or {})
    return {"paused": bool(paused), "cameras": paused}


def encode(document: Mapping[str, Any]) -> bytes:
    """A document as the bridge publishes it: compact JSON, keys sorted (so an
    unchanged state is byte for byte the same, and is not published again)."""
    return json.dumps(document, sort_keys=True, separators=(",", ":"), default=str).encode()
