"""Alarms in tour files: what is accepted, and each mistake with its file:line:column."""

from __future__ import annotations

from datetime import timedelta

import pytest
from tourkit import SITE, load, problems

from scheduler.tour.loader import bundle_from_documents, load_texts, to_yaml
from scheduler.tour.model import topic_problem

GOOD = """\
alarms:
  gate-pir:
    on: {mqtt: site/alarms/gate-pir, payload: "ON", off: "OFF"}
    cameras: [gate, yard]
    goto: {gate: 4, yard: home}
    while: active
    hold: 2m
  door:
    on: {event: door}
    cameras: gate
    goto: wash
    hold: 30s
    retrigger: restart
    rank: above-manual
"""


def test_a_good_file_gives_its_alarms() -> None:
    bundle = load({"a.yaml": GOOD})
    pir, door = bundle.alarms["gate-pir"], bundle.alarms["door"]
    assert (pir.on.mqtt, pir.on.on_payload, pir.on.off) == ("site/alarms/gate-pir", "ON", "OFF")
    assert (pir.preset_for("gate"), pir.preset_for("yard"), pir.hold) == (
        4,
        "home",
        timedelta(minutes=2),
    )
    assert (pir.retrigger, pir.rank, pir.while_) == ("extend", "below-manual", "active")
    assert (door.on.event, door.preset_for("gate"), door.rank) == ("door", "wash", "above-manual")
    assert bundle.routines() == list(bundle.tours.values()), "alarms are not routines"


def test_alarms_are_stored_as_kind_alarm_and_come_back_the_same() -> None:
    bundle = load({"a.yaml": GOOD})
    stored = [d for d in bundle.definitions() if d.kind == "alarm"]
    assert [(d.name, d.cameras, d.schedule) for d in stored] == [
        ("gate-pir", ["gate", "yard"], "on mqtt site/alarms/gate-pir = ON, while active"),
        ("door", ["gate"], "on event door, for 30s"),
    ]
    assert bundle_from_documents(bundle.definitions()).alarms == bundle.alarms
    again = load_texts({"all.yaml": to_yaml(bundle)})
    assert again.alarms == bundle.alarms
    assert 'payload: "ON", off: "OFF"' in to_yaml(bundle), "quoted for YAML 1.1 readers"


def _alarm(body: str) -> str:
    return "alarms:\n  a:\n" + "".join(f"    {line}\n" for line in body.splitlines())


BASE = "on: {event: e}\ncameras: [gate]\ngoto: 3\n"


@pytest.mark.parametrize(
    ("body", "expected", "why"),
    [
        (
            BASE.replace("[gate]", "[gate, gaet]") + "hold: 1m",
            "a.yaml:4:21: alarms.a.cameras[1]: no camera 'gaet' on site test-site; "
            "did you mean 'gate'?",
            "an unknown camera, with the nearest name",
        ),
        (
            BASE.replace("goto: 3", "goto: home").replace("[gate]", "[dock]") + "hold: 1m",
            "a.yaml:5:11: alarms.a.goto: camera dock has no home preset (home: in the site)",
            "a preset name the camera lacks",
        ),
        (
            BASE.replace("goto: 3", "goto: {gate: 3, dock: 2}") + "hold: 1m",
            "a.yaml:5:21: alarms.a.goto.dock: camera 'dock' is not one of this alarm's "
            "cameras (gate)",
            "a per-camera preset for a camera the alarm does not drive",
        ),
        (
            BASE.replace("[gate]", "[gate, yard]").replace("goto: 3", "goto: {gate: 3}")
            + "hold: 1m",
            "a.yaml:5:11: alarms.a.goto: no preset for camera yard; give each camera one",
            "a camera left out of a per-camera goto",
        ),
        (
            BASE + "hold: 2h",
            "a.yaml:6:11: alarms.a.hold: hold 2h is over the site's limit of 1h "
            "(site.defaults.alarm_hold_limit)",
            "a hold over the site's limit",
        ),
        (
            BASE,
            "a.yaml:3:5: alarms.a: an alarm needs hold: (how long, such as 2m) or while: active",
            "neither hold nor while",
        ),
        (
            BASE.replace("{event: e}", "{mqtt: a/b, payload: 'ON'}") + "while: active",
            "a.yaml:3:5: alarms.a: while: active needs an OFF: give on: an off: payload "
            '(off: "OFF") or use hold: instead',
            "while: active with nothing to switch it off",
        ),
        (
            BASE.replace("{event: e}", "{mqtt: a/b, event: e}") + "hold: 1m",
            "a.yaml:3:9: alarms.a.on: on: needs exactly one of mqtt: (a topic) or event: "
            "(a name), not both",
            "both sources",
        ),
        (
            BASE.replace("{event: e}", "{payload: 'ON'}") + "hold: 1m",
            "a.yaml:3:9: alarms.a.on: on: needs exactly one of mqtt: (a topic) or event: "
            "(a name), got neither",
            "no source",
        ),
        (
            BASE.replace("{event: e}", "{event: e, off: 'OFF'}") + "hold: 1m",
            "a.yaml:3:9: alarms.a.on: payload: and off: are for mqtt:; an event is switched "
            "off by bbv event NAME --off or POST /events/NAME {state: off}",
            "payloads on an event",
        ),
        (
            BASE.replace("{event: e}", "{mqtt: 'a/b+/c'}") + "hold: 1m",
            "a.yaml:3:16: alarms.a.on.mqtt: '+' must be a whole level of the topic (a/+/c), "
            "not part of 'b+': 'a/b+/c'",
            "a + inside a level",
        ),
        (
            BASE.replace("{event: e}", "{mqtt: 'a/#/c'}") + "hold: 1m",
            "a.yaml:3:16: alarms.a.on.mqtt: '#' must be the last level of the topic (a/b/#): "
            "'a/#/c'",
            "a # before the last level",
        ),
        (
            BASE.replace("{event: e}", "{mqtt: ''}") + "hold: 1m",
            "a.yaml:3:16: alarms.a.on.mqtt: an MQTT topic cannot be empty: ''",
            "an empty topic",
        ),
        (
            BASE.replace("{event: e}", '{mqtt: "a/\\0"}') + "hold: 1m",
            "a.yaml:3:16: alarms.a.on.mqtt: an MQTT topic cannot hold a NUL character: 'a/\\x00'",
            "a NUL in the topic",
        ),
        (
            BASE + "hold: 1m\nretrigger: again",
            "a.yaml:7:16: alarms.a.retrigger: must be one of extend, restart, ignore, got 'again'",
            "an unknown retrigger",
        ),
        (
            BASE.replace("goto: 3", "goto: 40") + "hold: 1m",
            "a.yaml:5:11: alarms.a.goto: preset must be 1-32, got 40",
            "a preset out of range",
        ),
    ],
    ids=lambda v: v if isinstance(v, str) and len(v) < 60 and "\n" not in v else None,
)
def test_a_mistake_in_an_alarm_is_placed(body: str, expected: str, why: str) -> None:
    found = problems({"a.yaml": _alarm(body)})
    assert expected in found, f"{why}: {found}"


def test_an_alarm_takes_the_name_space_of_tours_and_jobs() -> None:
    tours = (
        "tours:\n  a:\n    cameras: [gate]\n    schedule: {window: {from: '22:00', to: '06:00'}}\n"
    )
    tours += "    steps: [{goto: 3}]\n"
    found = problems({"t.yaml": tours, "a.yaml": _alarm(BASE + "hold: 1m")})
    assert any("a.yaml:2:3: name 'a' is taken by tour a at t.yaml:2" in p for p in found), found


def test_the_site_sets_the_hold_limit() -> None:
    site = SITE.replace("  buses:", "  defaults: {alarm_hold_limit: 3h}\n  buses:")
    bundle = load_texts({"site.yaml": site, "a.yaml": _alarm(BASE + "hold: 2h")})
    assert bundle.alarms["a"].hold == timedelta(hours=2)


@pytest.mark.parametrize(
    ("topic", "ok", "why"),
    [
        ("site/alarms/gate", True, "plain levels"),
        ("site/+/gate", True, "+ as a whole level"),
        ("site/#", True, "# as the last level"),
        ("#", True, "# alone"),
        ("+", True, "+ alone"),
        ("/leading/slash", True, "an empty level is allowed by MQTT"),
        ("site/ünïcode", True, "UTF-8 text"),
        ("", False, "empty"),
        ("a\x00b", False, "NUL"),
        ("a/b#", False, "# inside a level"),
        ("a/#/b", False, "# not last"),
        ("a/+b", False, "+ inside a level"),
        ("\udcff", False, "not encodable as UTF-8"),
    ],
)
def test_topic_syntax(topic: str, ok: bool, why: str) -> None:
    assert (topic_problem(topic) is None) is ok, why
