"""Alarms in the engine, on a fake clock against simulated receivers: an event takes
the cameras to their presets, holds them, and hands them back to the tour below."""

from __future__ import annotations

from datetime import datetime
from itertools import pairwise

import pytest

from scheduler.engine.alarms import MqttTrigger
from scheduler.engine.control import CameraBusyError
from scheduler.engine.testing import SITE, Rig
from scheduler.errors import NotFoundError
from scheduler.protocol import GotoPreset, Move, Pan

from .test_engine import FRAME, T0, WALK

# Steps of walk on gate: goto 2 at 10:00:00, goto 3 at :12, wash :24-:29, goto 4 at :29,
# goto 2 at :41, goto 3 at :53, ...
ALARMS = """\
alarms:
  gate-pir:
    on: {mqtt: test-site/alarms/gate-pir, payload: "ON", off: "OFF"}
    cameras: [gate, quay]
    goto: {gate: 20, quay: 3}
    while: active
    hold: 1m
  door:
    on: {event: door-contact}
    cameras: [gate]
    goto: 20
    hold: 15s
    retrigger: restart
    rank: above-manual
  beam:
    on: {event: beam}
    cameras: [quay]
    goto: home
    hold: 10s
    retrigger: ignore
"""


def rig(*texts: str) -> Rig:
    files = {"site.yaml": SITE, **{f"t{i}.yaml": t for i, t in enumerate(texts)}}
    return Rig(files, T0, presets={1: [1, 2, 3, 4, 20], 2: [1, 2, 3, 20]})


def at(hh: int, mm: int, ss: float = 0.0) -> datetime:
    return T0.replace(hour=hh, minute=mm, second=int(ss), microsecond=int(ss % 1 * 1e6))


def gotos(r: Rig, address: int, after: float = 0.0) -> list[tuple[float, int]]:
    return [
        (t, c.preset) for t, c in r.commands(address) if isinstance(c, GotoPreset) and t >= after
    ]


def since(r: Rig) -> float:
    return r.clock.monotonic() - r.mono0


def owner(r: Rig, camera: str) -> str | None:
    cams = {c["camera"]: c for c in r.status()["cameras"]}
    return cams[camera]["owner"]  # type: ignore[no-any-return]


def audited(r: Rig) -> list[str]:
    return [str(e["action"]) for e in r.records.audited if str(e["action"]).startswith("alarm")]


def test_an_event_sends_each_camera_its_preset_and_holds_it_from_the_tour() -> None:
    r = rig(WALK, ALARMS)
    r.run_until(at(10, 0, 5))
    t_event = since(r)
    reply = r.engine.event("gate-pir", True, actor="panel")
    assert [a["what"] for a in reply["alarms"]] == ["start"]
    r.run(1.0)
    assert gotos(r, 1, t_event)[0][1] == 20
    assert gotos(r, 2, t_event)[0][1] == 3
    assert gotos(r, 1, t_event)[0][0] - t_event < 3 * FRAME, "on the wire within frames"
    assert (owner(r, "gate"), owner(r, "quay")) == ("alarm", "alarm")
    r.run_until(at(10, 0, 40))
    # The tour's steps at :12 and :29 are not sent while the alarm holds the camera.
    assert [p for _, p in gotos(r, 1, t_event)] == [20]
    assert audited(r) == ["alarm gate-pir started, holds until 10:01:05"]
    assert r.records.audited[-1]["actor"] == "panel"


def test_an_off_ends_a_while_active_alarm_and_the_tour_goes_on_at_its_next_step() -> None:
    r = rig(WALK, ALARMS)
    r.run_until(at(10, 0, 5))
    r.engine.event("gate-pir", True, actor="panel")
    r.run_until(at(10, 0, 20))
    t_off = since(r)
    reply = r.engine.event("gate-pir", False, actor="panel")
    assert [a["what"] for a in reply["alarms"]] == ["end"]
    assert owner(r, "gate") == "tour"
    r.run_until(at(10, 0, 45))
    # Nothing is replayed: the next goto is the tour's step due after the OFF (goto 4 at :29).
    first = gotos(r, 1, t_off)[0]
    assert first[1] == 4
    assert first[0] + r.mono0 == pytest.approx(r.mono(at(10, 0, 29)), abs=3 * FRAME)
    assert audited(r)[-1] == "alarm gate-pir ended: off"


def test_a_hold_runs_out_by_itself_and_hands_back() -> None:
    r = rig(WALK, ALARMS)
    r.run_until(at(10, 0, 5))
    r.engine.event("door-contact", True, actor="door")
    r.run_until(at(10, 0, 19.9))
    assert owner(r, "gate") == "alarm"
    r.run_until(at(10, 0, 20.1))
    assert owner(r, "gate") == "tour"
    assert audited(r) == [
        "alarm door started, holds until 10:00:20",
        "alarm door ended: hold ran out",
    ]
    assert r.records.audited[-1]["actor"] == "engine"


def test_a_repeat_extends_the_hold_from_itself_and_is_logged_once_a_second() -> None:
    r = rig(WALK, ALARMS)
    r.run_until(at(10, 0, 5))
    t_event = since(r)
    r.engine.event("gate-pir", True, actor="panel")
    for _ in range(50):  # a chattering contact: 50 ONs in half a second
        r.run(0.01)
        r.engine.event("gate-pir", True, actor="panel")
    r.run(1.0)
    reply = r.engine.event("gate-pir", True, actor="panel")
    assert [a["what"] for a in reply["alarms"]] == ["extend"]
    t_last = since(r)
    log = audited(r)
    assert log[0].startswith("alarm gate-pir started")
    # The repeats within a second of the start are counted into the next entry.
    assert log[1:] == ["alarm gate-pir extended, holds until 10:01:06 (51 repeats)"]
    # An extend sends no goto again.
    assert [p for _, p in gotos(r, 1, t_event)] == [20]
    r.run_until(r.wall(r.mono0 + t_last + 59.9))
    assert owner(r, "gate") == "alarm"
    r.run(0.2)
    assert owner(r, "gate") == "tour"


def test_a_restart_sends_the_gotos_again_and_ignore_changes_nothing() -> None:
    r = rig(WALK, ALARMS)
    r.run_until(at(10, 0, 5))
    r.engine.event("door-contact", True, actor="door")
    r.engine.event("beam", True, actor="beam")
    r.run(5.0)
    t = since(r)
    r.engine.event("door-contact", True, actor="door")
    reply = r.engine.event("beam", True, actor="beam")
    assert [a["what"] for a in reply["alarms"]] == ["unchanged"]
    r.run(1.0)
    assert [p for _, p in gotos(r, 1, t)] == [20], "the restart sent goto 20 again"
    assert gotos(r, 2, t) == [], "the ignored repeat sent nothing"
    r.run_until(at(10, 0, 19.9))
    assert owner(r, "gate") == "alarm", "the restart held it 15 s from the repeat"
    assert owner(r, "quay") is None, "beam's hold ran out 10 s after its first ON"


def test_manual_control_wins_over_an_alarm_and_hands_the_camera_to_it() -> None:
    r = rig(WALK, ALARMS)
    r.run_until(at(10, 0, 5))
    r.engine.manual("gate", Move(pan=Pan.LEFT), 2.0, actor="ops")
    r.run(0.5)
    t_event = since(r)
    r.engine.event("gate-pir", True, actor="panel")
    r.run(1.0)
    assert owner(r, "gate") == "manual"
    assert gotos(r, 1, t_event) == [], "the operator has the camera"
    assert [p for _, p in gotos(r, 2, t_event)] == [3], "quay is the alarm's"
    # Manual lapses 30 s after the move ended (10:00:37): the alarm, still on, takes over.
    r.run_until(at(10, 0, 38))
    assert owner(r, "gate") == "alarm"
    assert [p for _, p in gotos(r, 1, t_event)] == [20]


def test_an_alarm_ranked_above_manual_refuses_the_operator() -> None:
    r = rig(WALK, ALARMS)
    r.run_until(at(10, 0, 5))
    r.engine.manual("gate", Move(pan=Pan.LEFT), 2.0, actor="ops")
    r.run(0.5)
    t_event = since(r)
    r.engine.event("door-contact", True, actor="door")
    r.run(1.0)
    assert owner(r, "gate") == "alarm"
    assert [p for _, p in gotos(r, 1, t_event)] == [20]
    with pytest.raises(CameraBusyError, match="alarm door, which the site ranks above manual"):
        r.engine.manual("gate", GotoPreset(2), None, actor="ops")


def test_an_alarm_runs_during_a_pause_and_the_pause_takes_the_camera_back() -> None:
    r = rig(WALK, ALARMS)
    r.run_until(at(10, 0, 5))
    r.engine.pause(None, None, actor="ops")
    r.run(1.0)
    t_event = since(r)
    r.engine.event("door-contact", True, actor="door")
    r.run(1.0)
    assert owner(r, "gate") == "alarm"
    assert [p for _, p in gotos(r, 1, t_event)] == [20]
    r.run_until(at(10, 0, 45))
    assert owner(r, "gate") == "pause"
    assert [p for _, p in gotos(r, 1, t_event)] == [20], "the paused tour sends nothing"


def test_an_unknown_event_is_refused_by_name() -> None:
    r = rig(WALK, ALARMS)
    with pytest.raises(NotFoundError, match=r"no alarm fires on event 'door-contct'.*door-contact"):
        r.engine.event("door-contct", True, actor="x")


def test_an_off_to_a_hold_alarm_or_an_alarm_that_is_off_changes_nothing() -> None:
    r = rig(WALK, ALARMS)
    r.run_until(at(10, 0, 5))
    assert r.engine.event("gate-pir", False, actor="p")["alarms"][0]["what"] == "unchanged"
    r.engine.event("door-contact", True, actor="door")
    assert r.engine.event("door-contact", False, actor="d")["alarms"][0]["what"] == "unchanged"
    assert owner(r, "gate") == "alarm"


def test_a_flood_of_events_leaves_the_last_state() -> None:
    r = rig(WALK, ALARMS)
    r.run_until(at(10, 0, 5))
    t_flood = since(r)
    for i in range(1000):
        r.engine.event("gate-pir", i % 2 == 0, actor="panel")
        if i % 10 == 0:
            r.run(0.01)
    assert owner(r, "gate") == "tour", "the last event was an OFF"
    t_last = since(r)
    r.engine.event("gate-pir", True, actor="panel")
    r.run(1.5)
    assert owner(r, "gate") == "alarm"
    # 501 starts, but at most one alarm goto a second reaches each camera; the one held
    # back for the last start goes at the end of its second.
    flood = [t for t, p in gotos(r, 1, t_flood) if p == 20]
    assert len(flood) <= 3, flood
    assert all(b - a >= 1.0 - FRAME for a, b in pairwise(flood))
    assert flood[-1] > t_last, "the last start's goto went out"
    # Each start and end is logged, in order: 500 of each, then the last start.
    log = [line.split(",")[0] for line in audited(r)]
    assert log[-3:] == [
        "alarm gate-pir started",
        "alarm gate-pir ended: off",
        "alarm gate-pir started",
    ]
    assert r.engine.alarms.activations == {"gate-pir": 501}


def test_the_mqtt_triggers_are_the_alarms_fired_from_mqtt() -> None:
    r = rig(WALK, ALARMS)
    assert r.engine.mqtt_triggers() == [
        MqttTrigger("test-site/alarms/gate-pir", "ON", "OFF", "gate-pir"),
    ]


def test_an_alarm_disabled_while_on_ends_and_hands_back() -> None:
    r = rig(WALK, ALARMS)
    r.run_until(at(10, 0, 5))
    r.engine.event("door-contact", True, actor="door")
    r.run(1.0)
    r.source.change("t1.yaml", ALARMS.replace("hold: 15s", "hold: 20s"))
    reply = r.engine.reload()
    assert "door" in reply["changed"]
    assert owner(r, "gate") == "tour"
    assert audited(r)[-1] == "alarm door ended: its definition changed or was disabled"


def test_alarm_activations_are_counted_in_the_metrics() -> None:
    r = rig(WALK, ALARMS)
    r.run_until(at(10, 0, 5))
    r.engine.event("door-contact", True, actor="door")
    r.run(20.0)
    r.engine.event("door-contact", True, actor="door")
    text = r.engine.metrics()[0].decode()
    assert 'bbv_alarm_activations_total{alarm="door"} 2.0' in text
    assert 'bbv_alarm_activations_total{alarm="gate-pir"} 0.0' in text
    assert 'bbv_alarm_active{alarm="door"} 1.0' in text
