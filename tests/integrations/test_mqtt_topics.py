"""The bridge's pure half: what a message on a topic asks of the engine, and what a
status snapshot publishes. Each row says why it is there."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import pytest

from scheduler.errors import BbvError
from scheduler.integrations.mqtt_topics import (
    Event,
    Hold,
    Manual,
    Pause,
    Release,
    Switch,
    Topics,
    Unpause,
    camera_states,
    encode,
    parse_message,
    pause_document,
    perform,
    topic_matches,
    trigger_events,
)
from scheduler.protocol import AuxOff, AuxOn, GotoPreset, Move, Pan, Stop, Tilt

from .mqttkit import FakeTarget, site

T = Topics("bbv/yard")
SITE = site()
C = "bbv/yard/camera"

PARSED: list[tuple[str, str, object, str]] = [
    (f"{C}/gate/goto", "3", Manual("gate", GotoPreset(3)), "a preset number"),
    (
        f"{C}/gate/goto",
        " HOME ",
        Manual("gate", GotoPreset(1)),
        "home, any case: the camera's home",
    ),
    (f"{C}/gate/goto", "wash", Manual("gate", GotoPreset(20)), "wash: its wash_preset"),
    (f"{C}/gate/hold", "", Hold("gate", None), "an empty hold: until released"),
    (f"{C}/gate/hold", "10m", Hold("gate", 600.0), "a hold with a duration"),
    (f"{C}/gate/release", "", Release("gate"), "release takes any payload"),
    (f"{C}/gate/move", "left 2s", Manual("gate", Move(pan=Pan.LEFT), 2.0), "a timed move"),
    (
        f"{C}/gate/move",
        "left up",
        Manual("gate", Move(pan=Pan.LEFT, tilt=Tilt.UP)),
        "two directions, latched until a stop",
    ),
    (f"{C}/gate/move", "stop", Manual("gate", Stop()), "stop"),
    (f"{C}/gate/aux/lights/set", "ON", Manual("gate", AuxOn(1)), "an output by name, on"),
    (f"{C}/gate/aux/lights/set", "on 10s", Manual("gate", AuxOn(1), 10.0), "on for a while"),
    (f"{C}/gate/aux/lights/set", "OFF", Manual("gate", AuxOff(1)), "off"),
    (f"{C}/yard/aux/floodlight/set", "ON", Manual("yard", AuxOn(4)), "a site-named output"),
    (
        f"{C}/yard/aux/3/set",
        "ON",
        Manual("yard", AuxOn(3)),
        "a number the site does not declare: made, for the engine to refuse as the API does",
    ),
    ("bbv/yard/pause/set", "ON", Pause(None), "pause until resumed"),
    ("bbv/yard/pause/set", "ON 30m", Pause(1800.0), "pause for a while"),
    ("bbv/yard/pause/set", "off", Unpause(), "resume"),
    ("bbv/yard/tour/walk/set", "ON", Switch("walk", True), "a tour enabled"),
    ("bbv/yard/tour/walk/set", " off ", Switch("walk", False), "disabled, any case and blanks"),
    (f"{C}/gate/state", "{}", None, "our own state: not a command"),
    ("bbv/other/camera/gate/goto", "3", None, "another prefix: not ours"),
]


@pytest.mark.parametrize(("topic", "payload", "action", "why"), PARSED, ids=[r[3] for r in PARSED])
def test_a_message_asks_for(topic: str, payload: str, action: object, why: str) -> None:
    assert parse_message(T, SITE, topic, payload) == action, why


REFUSED: list[tuple[str, str, str, str]] = [
    ("bbv/yard/tour/walk/set", "maybe", "tour walk takes ON (enable) or OFF", "a bad switch"),
    ("bbv/yard/tour/a/b/set", "ON", "a tour takes bbv/yard/tour/<name>/set", "a name with a /"),
    (f"{C}/nobody/goto", "3", "no camera 'nobody'", "an unknown camera"),
    (
        f"{C}/gate/goto",
        "33",
        "reserved by the spec",
        "a special preset is reached only by its name",
    ),
    (f"{C}/gate/goto", "0", "1-32", "presets are 1-32"),
    (f"{C}/gate/goto", "", "goto takes a preset", "an empty goto"),
    (f"{C}/yard/goto", "wash", "no wash preset", "a camera without a wash preset"),
    (f"{C}/gate/hold", "10", "write 10s", "a bare number is no duration"),
    (f"{C}/gate/move", "sideways", "unknown direction", "a direction that is none"),
    (f"{C}/gate/move", "left 9d", "7d", "past the longest duration the API takes"),
    (f"{C}/gate/aux/floodlight/set", "ON", "no output 'floodlight'", "gate has no floodlight"),
    (f"{C}/gate/aux/lights/set", "OFF 5s", "ON, ON <duration>", "OFF takes no duration"),
    (f"{C}/gate/aux/lights/set", "maybe", "ON, ON <duration>", "not ON or OFF"),
    ("bbv/yard/pause/set", "ON soon", "duration", "a pause duration that is none"),
    (f"{C}/gate/zoom", "in", "unknown command topic", "a verb the bridge does not take"),
]


@pytest.mark.parametrize(("topic", "payload", "says", "why"), REFUSED, ids=[r[3] for r in REFUSED])
def test_a_message_is_refused_in_one_line(topic: str, payload: str, says: str, why: str) -> None:
    with pytest.raises(BbvError) as err:
        parse_message(T, SITE, topic, payload)
    assert says in str(err.value), why
    assert "\n" not in str(err.value)


MATCHES = [
    ("a/b", "a/b", True, "the same topic"),
    ("a/+", "a/b", True, "+ takes one level"),
    ("a/+", "a/b/c", False, "+ takes one level only"),
    ("a/#", "a/b/c", True, "# takes the rest"),
    ("a/#", "a", True, "# takes its parent too"),
    ("a/b", "a/c", False, "another level"),
    ("a/b/c", "a/b", False, "shorter"),
]


@pytest.mark.parametrize(("pattern", "topic", "hit", "why"), MATCHES, ids=[r[3] for r in MATCHES])
def test_topic_filters(pattern: str, topic: str, hit: bool, why: str) -> None:
    assert topic_matches(pattern, topic) is hit, why


@dataclass(frozen=True)
class Trig:
    topic: str
    on_payload: str
    off_payload: str | None
    event: str


def test_trigger_payloads_start_and_end_their_events() -> None:
    triggers = [Trig("site/pir/+", "ON", "OFF", "pir"), Trig("site/door", "open", None, "door")]
    assert trigger_events(triggers, "site/pir/gate", "ON") == [Event("pir", True)]
    assert trigger_events(triggers, "site/pir/gate", "OFF") == [Event("pir", False)]
    assert trigger_events(triggers, "site/pir/gate", "maybe") == [], "neither: ignored"
    assert trigger_events(triggers, "site/door", "closed") == [], "no OFF payload: ignored"
    assert trigger_events(triggers, "site/door", "open") == [Event("door", True)]
    # A retained message is a state: only a trigger with an OFF payload has one.
    assert trigger_events(triggers, "site/pir/gate", "ON", levels_only=True) == [Event("pir", True)]
    assert trigger_events(triggers, "site/door", "open", levels_only=True) == [], "a moment"


def test_perform_calls_the_control_interface_with_the_actor() -> None:
    target = FakeTarget(SITE)
    perform(Manual("gate", GotoPreset(3)), target, "mqtt t")
    perform(Hold("gate", 5.0), target, "mqtt t")
    perform(Release("gate"), target, "mqtt t")
    perform(Pause(60.0), target, "mqtt t")
    perform(Unpause(), target, "mqtt t")
    perform(Switch("walk", True), target, "mqtt t")
    assert target.calls == [
        ("manual", "gate", GotoPreset(3), None, "mqtt t"),
        ("hold", "gate", 5.0, "mqtt t"),
        ("release", "gate", "mqtt t"),
        ("pause", None, 60.0, "mqtt t"),
        ("unpause", None, "mqtt t"),
        ("set_enabled", "walk", True, "mqtt t"),
    ]


def test_an_event_needs_an_engine_that_takes_events() -> None:
    with pytest.raises(BbvError, match="takes no events"):
        perform(Event("pir", True), FakeTarget(SITE), "mqtt t")

    class Alarmed(FakeTarget):
        def event(self, name: str, active: bool, actor: str) -> dict[str, Any]:
            return self._call("event", name, active, actor)

    target = Alarmed(SITE)
    perform(Event("pir", False), target, "mqtt site/pir")
    assert target.calls == [("event", "pir", False, "mqtt site/pir")]


STATUS: dict[str, Any] = {
    "engine": {"generation": "g", "paused": {"yard": "2026-03-02T10:30:00+00:00"}},
    "cameras": [
        {
            "camera": "gate",
            "bus": "main",
            "address": 1,
            "owner": "tour",
            "holder": "tour:walk@1",
            "run": "walk",
            "step": 2,
            "step_text": "goto 3",
            "next_step_at": "2026-03-02T10:00:12+00:00",
            "next_step_text": "wash 5s",
            "relays": ["lights"],
            "moving": False,
            "last_frame": {"at": "2026-03-02T10:00:00+00:00", "command": "goto 3", "tag": "t"},
            "manual_until": None,
        },
        {"camera": "yard", "bus": "north", "address": 2, "relays": []},
    ],
    "buses": [
        {"bus": "main", "port_state": "open", "fault": None},
        {"bus": "north", "port_state": "lost", "fault": None},
    ],
}


def test_camera_states_carry_the_status_and_the_bus_fault() -> None:
    states = camera_states(STATUS)
    gate, yard = states["gate"], states["yard"]
    assert (gate["owner"], gate["tour"], gate["step"], gate["next_step_text"]) == (
        "tour",
        "walk",
        2,
        "wash 5s",
    )
    assert gate["relays"] == ["lights"] and gate["last_frame"]["command"] == "goto 3"
    assert (gate["bus_fault"], gate["paused"]) == (False, False)
    assert (yard["bus_fault"], yard["bus_fault_text"]) == (True, "port lost")
    assert (yard["paused"], yard["paused_until"]) == (True, "2026-03-02T10:30:00+00:00")
    assert pause_document(STATUS) == {
        "paused": True,
        "cameras": {"yard": "2026-03-02T10:30:00+00:00"},
    }


def test_an_unchanged_state_encodes_to_the_same_bytes() -> None:
    a, b = camera_states(STATUS)["gate"], dict(reversed(camera_states(STATUS)["gate"].items()))
    assert encode(a) == encode(b)
