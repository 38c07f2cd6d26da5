"""Every schema rule of sites, tours, jobs and relays: one row per rule, with why."""

from __future__ import annotations

import json
from typing import Any

import pytest
from tourkit import NIGHT, SITE, load, problems, tours_text, without_place

from scheduler.errors import ValidationError
from scheduler.tour.loader import load_texts

GOTO = {"goto": 3}


def _tour(**fields: Any) -> dict[str, Any]:
    return {"cameras": ["gate"], "schedule": NIGHT, "steps": [GOTO], **fields}


# (tour body, expected "path: message", why the rule exists)
TOUR_ROWS = [
    (
        _tour(steps=[{"goto": 0}]),
        "tours.t.steps[0].goto: preset must be 1-32, got 0",
        "presets start at 1",
    ),
    (
        _tour(steps=[{"goto": 40}]),
        "tours.t.steps[0].goto: preset must be 1-32, got 40",
        "above the user range",
    ),
    (
        _tour(priority=None),
        "tours.t.priority: priority must be a whole number 0-99, got null",
        "an empty value is null",
    ),
    (
        _tour(steps=[{"goto": 33}]),
        "tours.t.steps[0].goto: preset 33 is special: use tx1500 2 (go to preset 33)",
        "33 is the TX1500 2# key",
    ),
    (
        _tour(steps=[{"goto": 97}]),
        "tours.t.steps[0].goto: preset 97 is special: use patrol 1 (go to preset 97)",
        "special presets only through their named commands",
    ),
    (
        _tour(steps=[{"goto": 99}]),
        "tours.t.steps[0].goto: preset 99 is special: use autopan (go to preset 99) / "
        "report-position (save preset 99)",
        "99 is autopan / report position",
    ),
    (
        _tour(steps=[{"goto": "hom"}]),
        "tours.t.steps[0].goto: 'hom' is not a preset; use 1-32, home or wash; "
        "did you mean 'home'?",
        "named presets are home and wash",
    ),
    (
        _tour(steps=[{"goto": True}]),
        "tours.t.steps[0].goto: preset must be a number 1-32, got true",
        "a YAML true is not preset 1",
    ),
    (
        _tour(steps=[{"move": "left", "pan_speed": 0x41, "for": "2s"}]),
        "tours.t.steps[0].pan_speed: pan speed must be 0x00-0x40 (0-64), got 0x41 (65)",
        "pan speed tops out at 0x40",
    ),
    (
        _tour(steps=[{"move": "up", "tilt_speed": 0x40, "for": "2s"}]),
        "tours.t.steps[0].tilt_speed: tilt speed must be 0x00-0x3F (0-63), got 0x40 (64)",
        "tilt speed tops out at 0x3F",
    ),
    (
        _tour(steps=[{"move": "left", "speed": 0x40, "for": "2s"}]),
        "tours.t.steps[0].speed: speed (pan and tilt) must be 0x00-0x3F (0-63), got 0x40 (64)",
        "one speed for both axes must suit tilt",
    ),
    (
        _tour(steps=[{"move": "left", "speed": "fast", "for": "2s"}]),
        "tours.t.steps[0].speed: speed (pan and tilt) must be a whole number, got 'fast'",
        "speeds are numbers",
    ),
    (
        _tour(steps=[{"move": "left", "speed": 16, "pan_speed": 16, "for": "2s"}]),
        "tours.t.steps[0]: give speed (both axes) or pan_speed/tilt_speed, not both",
        "one way to say a speed",
    ),
    (
        _tour(steps=[{"move": "in", "zoom_speed": 4, "for": "2s"}]),
        "tours.t.steps[0].zoom_speed: zoom lens speed must be 0-3, got 4",
        "zoom lens speed is 0-3",
    ),
    (
        _tour(steps=[{"move": "left right", "for": "2s"}]),
        "tours.t.steps[0].move: left and right cannot be combined",
        "one direction per axis",
    ),
    (
        _tour(steps=[{"move": "lft", "for": "2s"}]),
        "tours.t.steps[0].move: unknown direction 'lft'; did you mean 'left'?",
        "typos get the nearest direction",
    ),
    (
        _tour(steps=[{"move": "left"}]),
        "tours.t.steps[0]: missing 'for'",
        "a move always has a length (then a stop)",
    ),
    (
        _tour(steps=[{"patrol": 3, "for": "1m"}]),
        "tours.t.steps[0].patrol: patrol must be 1-2, got 3",
        "the receivers have patrols 1 and 2",
    ),
    (
        _tour(steps=[{"aux": 9, "for": "5s"}]),
        "tours.t.steps[0].aux: aux must be 1-8 or an output name, got 9",
        "aux outputs 1-8",
    ),
    (
        _tour(steps=[{"aux": 0, "for": "5s"}]),
        "tours.t.steps[0].aux: aux must be 1-8 or an output name, got 0",
        "aux outputs start at 1",
    ),
    (
        _tour(steps=[{"wait": "10"}]),
        "tours.t.steps[0].wait: duration '10' has no unit; write 10s, or write a duration "
        "with units, such as 500ms, 10s, 2m, 1h30m or 1d",
        "a duration has units",
    ),
    (
        _tour(steps=[{"wait": 10}]),
        "tours.t.steps[0].wait: duration 10 has no unit; write 10s, or write a duration with "
        "units, such as 500ms, 10s, 2m, 1h30m or 1d",
        "a bare number is refused",
    ),
    (
        _tour(steps=[{"wait": "0s"}]),
        "tours.t.steps[0].wait: duration '0s' must be longer than 0s",
        "a wait of nothing is a mistake",
    ),
    (
        _tour(steps=[{"wait": "8d"}]),
        "tours.t.steps[0].wait: duration '8d' is longer than 7d",
        "no step lasts a week",
    ),
    (
        _tour(steps=[{"goto": 3, "wash": "5s"}]),
        "tours.t.steps[0]: one step per list item, found goto and wash; start each step with '- '",
        "a forgotten dash joins two steps",
    ),
    (
        _tour(steps=[{"gotoo": 3}]),
        "tours.t.steps[0]: a step needs one of goto, patrol, autopan, move, wash, wiper, lights, "
        "aux, wait (got gotoo); did you mean 'goto'?",
        "an unknown verb gets the nearest one",
    ),
    (
        _tour(steps=["goto 3"]),
        "tours.t.steps[0]: a step is a mapping such as {goto: 3, dwell: 10s}, got 'goto 3'",
        "steps are mappings",
    ),
    (
        _tour(steps=[{"goto": 3, "dwel": "5s"}]),
        "tours.t.steps[0].dwel: unknown key 'dwel'; did you mean 'dwell'?",
        "typos of a step's keys",
    ),
    (_tour(steps=[]), "tours.t.steps: must not be empty", "a tour does something"),
    (
        _tour(dwel="5s"),
        "tours.t.dwel: unknown key 'dwel'; did you mean 'dwell'?",
        "typos of a tour's keys",
    ),
    (
        _tour(repeat=0),
        "tours.t.repeat: repeat must be at least 1 round, got 0",
        "zero rounds is nothing",
    ),
    (
        _tour(repeat="sometimes"),
        "tours.t.repeat: repeat 'sometimes' must be forever, once, a number of rounds (3) or a "
        "duration (2h)",
        "the three ways to repeat",
    ),
    (
        _tour(schedule={"cron": "0 3 * * *"}),
        "tours.t.repeat: repeat forever needs a window schedule to end it; give a number of "
        "rounds (repeat: 3) or a duration (repeat: 20m)",
        "a trigger has no end, so forever would never stop",
    ),
    (
        _tour(random=True, direction="backward"),
        "tours.t.direction: random order has no direction; drop direction: backward",
        "random and a direction contradict",
    ),
    (
        _tour(direction="sideways"),
        "tours.t.direction: must be one of forward, backward, alternate, got 'sideways'",
        "the directions",
    ),
    (_tour(priority=100), "tours.t.priority: priority must be 0-99, got 100", "priority range"),
    (
        _tour(end="somewhere"),
        "tours.t.end: end 'somewhere' must be home, stay, return or a preset 1-32",
        "end positions",
    ),
    (
        _tour(cameras=[]),
        "tours.t.cameras: cameras must be a camera name, a list of names or all, got []",
        "a tour drives some camera",
    ),
    (
        _tour(cameras=["gate", "gate"]),
        "tours.t.cameras: camera 'gate' is listed twice",
        "a camera once per tour",
    ),
    (
        _tour(cameras=["gaet"]),
        "tours.t.cameras[0]: no camera 'gaet' on site test-site; did you mean 'gate'?",
        "camera typos get the nearest name",
    ),
    (
        _tour(steps=[{"wash": "5s"}], cameras=["dock"], end="stay"),
        "tours.t.steps[0].wash: a wash step needs a camera with a wash output; camera dock has "
        "lights 1, wiper 2",
        "no washer on that camera",
    ),
    (
        _tour(steps=[{"goto": "wash"}], cameras=["yard"]),
        "tours.t.steps[0].goto: camera yard has no wash preset (wash_preset: in the site)",
        "goto wash needs a wash preset",
    ),
    (
        _tour(steps=[{"goto": "home"}], cameras=["dock"], end="stay"),
        "tours.t.steps[0].goto: camera dock has no home preset (home: in the site)",
        "goto home needs a home preset",
    ),
    (
        _tour(cameras=["dock"]),
        "tours.t.end: camera dock has no home preset for end: home (the default for tours); "
        "give the camera home: or set end: stay",
        "the default end position needs a home preset",
    ),
    (
        _tour(steps=[{"wash": "20s"}]),
        "tours.t.steps[0].wash: wash (aux 3) on for 20s is over the site's limit of 10s "
        "(site.defaults.relay_limits)",
        "wash pumps have a small limit",
    ),
    (
        _tour(steps=[{"aux": "floodlight", "for": "5s"}]),
        "tours.t.steps[0].aux: camera gate has no 'floodlight' output; it has lights 1, wiper 2, "
        "wash 3",
        "named outputs must exist on the camera",
    ),
    (
        _tour(cameras=["gate", "yard"], steps=[{"aux": "lites", "for": "5s"}]),
        "tours.t.steps[0].aux: cameras gate and yard have no 'lites' output; they have lights 1, "
        "wiper 2, wash 3; did you mean 'lights'?",
        "cameras with the same outputs share one line, in the plural",
    ),
    (
        _tour(schedule={"window": {"from": "18:00", "to": "18:00"}}),
        "tours.t.schedule.window.to: from and to are both 18:00: a window must end after it "
        "starts; for a whole day write window: {from: '00:00', to: '00:00'}",
        "equal ends read as no time as readily as a day",
    ),
    (
        _tour(schedule={"window": {"from": "dusk", "to": "dusk+0m"}}),
        "tours.t.schedule.window.to: from and to are both dusk: a window must end after it "
        "starts; for a whole day write window: {from: '00:00', to: '00:00'}",
        "sun events too, however the same time is written",
    ),
    (
        _tour(dwell="-12s"),
        "tours.t.dwell: duration '-12s' must not be negative",
        "a negative duration is not a typo of the text",
    ),
    (
        _tour(steps=[{"wait": "-5s"}]),
        "tours.t.steps[0].wait: duration '-5s' must not be negative",
        "steps' durations too",
    ),
    (
        _tour(steps=[{"move": "left", "for": "- 3s"}]),
        "tours.t.steps[0].for: duration '- 3s' must not be negative",
        "a spaced sign on a positive-only duration",
    ),
    (
        _tour(jitter=-2),
        "tours.t.jitter: duration -2 must not be negative, and has no unit",
        "a negative number is told both",
    ),
    (
        _tour(repeat="-2h"),
        "tours.t.repeat: repeat '-2h' must not be negative",
        "repeat takes a duration",
    ),
    (
        _tour(schedule={"every": "-15m", "window": NIGHT["window"]}),
        "tours.t.schedule.every: duration '-15m' must not be negative",
        "schedule durations too",
    ),
    (
        _tour(steps=[{"goto": 3, "dwell": "0s", "transit": "0s"}]),
        "tours.t.steps: a round of steps takes no time on camera gate; give a dwell",
        "a round of nothing would loop forever",
    ),
    (
        _tour(steps=[{"move": ["left"], "for": "5ms"}, {"goto": 3}]),
        "tours.t.steps[0].for: 5ms is shorter than two frames to camera gate can be apart on "
        "its bus (9ms: address_gap and frame time); give at least 9ms",
        "a move cannot end sooner than the bus can carry its stop",
    ),
    (
        _tour(steps=[{"goto": 3}, {"wiper": "8ms"}]),
        "tours.t.steps[1].wiper: 8ms is shorter than two frames to camera gate can be apart on "
        "its bus (9ms: address_gap and frame time); give at least 9ms",
        "a relay cannot go off sooner than the bus can carry its OFF",
    ),
    (
        _tour(cameras=["gate", "dock", "yard"], steps=[{"wash": "5s"}], end="stay"),
        "tours.t.steps[0].wash: a wash step needs a camera with a wash output; camera dock has "
        "lights 1, wiper 2",
        "only the camera without a washer is named",
    ),
]


@pytest.mark.parametrize(("body", "expected", "why"), TOUR_ROWS, ids=[r[2] for r in TOUR_ROWS])
def test_tour_rule(body: dict[str, Any], expected: str, why: str) -> None:
    found = [without_place(p) for p in problems({"t.yaml": tours_text({"t": body})})]
    assert expected in found, f"{why}: {found}"


RELAY_ROWS = [
    (
        {"cameras": ["gate"], "aux": "lights", "schedule": {"cron": "0 18 * * *"}},
        "relays.r.for: a relay on a trigger schedule needs for: (how long it stays on)",
        "a triggered relay needs a length",
    ),
    (
        {"cameras": ["gate"], "aux": "lights", "schedule": NIGHT, "for": "1h"},
        "relays.r.for: for: is for trigger schedules; a window already says how long",
        "a window already has a length",
    ),
    (
        {"cameras": ["dock"], "aux": "wash", "schedule": NIGHT},
        "relays.r.aux: camera dock has no 'wash' output; it has lights 1, wiper 2",
        "the output must exist; the camera's outputs are listed, as for a step",
    ),
    (
        {"cameras": ["gate"], "aux": "lights", "schedule": {"at": "03:00"}, "for": "1ms"},
        "relays.r.for: 1ms is shorter than two frames to camera gate can be apart on its bus "
        "(9ms: address_gap and frame time); give at least 9ms",
        "a relay job's OFF needs room on the bus",
    ),
    (
        {"cameras": ["gate"], "aux": "wash", "schedule": {"at": "03:00"}, "for": "30s"},
        "relays.r.for: wash (aux 3) on for 30s is over the site's limit of 10s "
        "(site.defaults.relay_limits)",
        "relay for: within the limit",
    ),
]


@pytest.mark.parametrize(("body", "expected", "why"), RELAY_ROWS, ids=[r[2] for r in RELAY_ROWS])
def test_relay_rule(body: dict[str, Any], expected: str, why: str) -> None:
    found = [without_place(p) for p in problems({"r.yaml": tours_text({"r": body}, "relays")})]
    assert expected in found, f"{why}: {found}"


FLOODLIT_SITE = """\
site:
  name: s
  timezone: Europe/London
  location: {latitude: 51.5, longitude: -0.12}
  buses: {main: {port: "loop://"}}
  cameras:
    gate: {address: 1, home: 1, aux: {lights: 1, wiper: 2, wash: 3, floodlight: 4}}
"""


@pytest.mark.parametrize(
    ("aux", "tail"),
    [
        (
            "floodlite",
            "; it has lights 1, wiper 2, wash 3, floodlight 4; did you mean 'floodlight'?",
        ),
        ("sprinkler", "; it has lights 1, wiper 2, wash 3, floodlight 4"),
    ],
    ids=["misspelt", "not fitted"],
)
def test_a_missing_output_reads_the_same_in_a_relay_and_a_step(aux: str, tail: str) -> None:
    relay = (
        "relays:\n  r:\n    cameras: [gate]\n"
        f"    aux: {aux}\n    schedule: {{at: dusk}}\n    for: 10m\n"
    )
    tour = (
        "tours:\n  t:\n    cameras: [gate]\n    schedule: {window: {from: dusk, to: dawn}}\n"
        f"    end: stay\n    steps:\n      - aux: {aux}\n        for: 5s\n"
    )
    with pytest.raises(ValidationError) as caught:
        load_texts({"site.yaml": FLOODLIT_SITE, "r.yaml": relay, "t.yaml": tour})
    assert caught.value.problems == [
        f"r.yaml:4:10: relays.r.aux: camera gate has no {aux!r} output{tail}",
        f"t.yaml:7:14: tours.t.steps[0].aux: camera gate has no {aux!r} output{tail}",
    ]


def _site(**cameras: Any) -> dict[str, Any]:
    return {
        "name": "s",
        "timezone": "Europe/London",
        "location": {"latitude": 51.5, "longitude": -0.12},
        "buses": {"main": {"port": "loop://"}},
        "cameras": cameras or {"gate": {"address": 1}},
    }


SITE_ROWS = [
    (
        _site(gate={"address": 97}),
        "site.cameras.gate.address: address must be 1-96, got 97",
        "addresses 1-96",
    ),
    (
        _site(gate={"address": 0}),
        "site.cameras.gate.address: address must be 1-96, got 0",
        "address 0 is wire byte",
    ),
    (
        _site(gate={"address": 1, "bus": "main"}, yard={"address": 1, "bus": "spare"})
        | {"buses": {"main": {"port": "loop://"}, "spare": {"port": "loop://"}}},
        "site.buses.spare.port: port loop:// is already bus main's; a line has one bus "
        "(put the cameras of both on one)",
        "one writer per line",
    ),
    (
        _site(gate={"address": 1, "aux": ["lights", "wiper", "lights"]}),
        "site.cameras.gate.aux: aux 'lights' is listed twice",
        "a doubled output is a slip, not two relays",
    ),
    (
        _site(gate={"address": 1}, yard={"address": 1}),
        "site.cameras.yard.address: address 1 on bus main is already camera gate",
        "one receiver per address",
    ),
    (
        _site(gate={"address": 1, "bus": "mian"}),
        "site.cameras.gate.bus: no bus 'mian'; did you mean 'main'?",
        "bus typos",
    ),
    (
        {**_site(), "buses": {"main": {"port": "loop://"}, "east": {"port": "loop://"}}},
        "site.cameras.gate: bus: required, the site has several buses (main, east)",
        "with several buses a camera says which",
    ),
    (
        {**_site(), "timezone": "Europe/Londn"},
        "site.timezone: unknown time zone 'Europe/Londn'; did you mean 'Europe/London'?",
        "zone typos",
    ),
    (
        {**_site(), "buses": {"main": {"port": "loop://", "format": "9N1"}}},
        "site.buses.main.format: format must look like 8N1 (data bits 5-8, parity N/E/O/M/S, "
        "stop bits 1/1.5/2), got '9N1'",
        "line formats",
    ),
    (
        {**_site(), "buses": {"main": {"port": "loop://", "baud": 10}}},
        "site.buses.main.baud: must be at least 50, got 10",
        "baud range of the pacing code",
    ),
    (
        {**_site(), "buses": {"main": {"port": ""}}},
        "site.buses.main.port: must not be empty",
        "a bus has a port",
    ),
    (
        {**_site(), "location": {"latitude": 95, "longitude": 0}},
        "site.location.latitude: must be at most 90, got 95",
        "latitudes",
    ),
    (
        _site(gate={"address": 1, "aux": {"wiper": 9}}),
        "site.cameras.gate.aux.wiper: aux must be 1-8, got 9",
        "aux numbers",
    ),
    (
        _site(gate={"address": 1, "aux": {"wiper": 2, "flood": 2}}),
        "site.cameras.gate.aux: aux 2 is named both 'wiper' and 'flood'",
        "one name per output",
    ),
    (
        _site(gate={"address": 1, "aux": ["wipr"]}),
        "site.cameras.gate.aux: aux list items are lights, wiper or wash (for other outputs "
        "write a mapping such as {floodlight: 4}), got 'wipr'; did you mean 'wiper'?",
        "the list form knows the spec's three",
    ),
    (
        _site(gate={"address": 1, "home": 95}),
        "site.cameras.gate.home: preset 95 is special: use menu (save preset 95)",
        "home is a user preset",
    ),
    (
        {**_site(), "defaults": {"relay_limits": {"wsh": "5s"}}},
        "site.defaults.relay_limits.wsh: no camera has an output called 'wsh'; "
        "did you mean 'wash'?",
        "limit names are output names",
    ),
    (
        {**_site(), "camera": {}},
        "site.camera: unknown key 'camera'; did you mean 'cameras'?",
        "site key typos",
    ),
    (
        _site(all={"address": 1}),
        "site.cameras.all: 'all' means every camera; name it otherwise",
        "all is a keyword",
    ),
    (
        _site(gate={"adress": 1}),
        "site.cameras.gate.adress: unknown key 'adress'; did you mean 'address'?",
        "camera key typos",
    ),
    (
        {
            **_site(gate={"address": 1, "home": 1}, quay={"address": 2}),
            "defaults": {"on_pause": "home"},
        },
        "site.defaults.on_pause: on_pause: home, but camera quay has no home preset; give it "
        "home: or set on_pause: stay",
        "a pause sends cameras home: each needs one",
    ),
    (
        {**_site(gate={"address": 1}, quay={"address": 2}), "defaults": {"on_pause": "home"}},
        "site.defaults.on_pause: on_pause: home, but cameras gate, quay have no home preset; "
        "give them home: or set on_pause: stay",
        "several cameras without a home",
    ),
]


@pytest.mark.parametrize(("site", "expected", "why"), SITE_ROWS, ids=[r[2] for r in SITE_ROWS])
def test_site_rule(site: dict[str, Any], expected: str, why: str) -> None:
    with pytest.raises(ValidationError) as caught:
        load_texts({"site.yaml": json.dumps({"site": site})})
    found = [without_place(p) for p in caught.value.problems]
    assert expected in found, f"{why}: {found}"


def test_every_problem_of_every_file_at_once() -> None:
    bad_tour = tours_text({"a": _tour(steps=[{"goto": 40}]), "b": _tour(priority=-1)})
    bad_job = tours_text(
        {"c": {"cameras": ["gate"], "schedule": {"cron": "0 3 * * *"}, "steps": [{"wash": "1m"}]}},
        "jobs",
    )
    found = [without_place(p) for p in problems({"a.yaml": bad_tour, "c.yaml": bad_job})]
    assert found == [
        "tours.a.steps[0].goto: preset must be 1-32, got 40",
        "tours.b.priority: priority must be 0-99, got -1",
        "jobs.c.steps[0].wash: wash (aux 3) on for 1m is over the site's limit of 10s "
        "(site.defaults.relay_limits)",
    ]


def test_speeds_in_hex_and_defaults_of_a_good_tour() -> None:
    body = _tour(
        steps=[
            {"goto": "home", "dwell": "1.5s"},
            {"move": ["left", "up"], "speed": "0x10", "for": "250ms"},
            {"aux": "wiper", "for": "5s"},
        ]
    )
    bundle = load({"t.yaml": tours_text({"t": body})})
    tour = bundle.tours["t"]
    assert tour.repeat == "forever"
    assert tour.end == "home"
    move = tour.steps[1]
    assert move.move == ("left", "up")
    assert move.speed == 0x10
    assert SITE  # the shared site loaded with it
