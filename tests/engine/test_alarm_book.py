"""What each event does to an alarm (the pure book, on plain monotonic seconds)."""

from __future__ import annotations

import pytest

from scheduler.engine.alarms import LOG_EVERY_S, AlarmBook, MqttTrigger, fired_by, mqtt_triggers
from scheduler.tour.model import Alarm

LIMIT = 3600.0


def alarm(**kw: object) -> Alarm:
    body: dict[str, object] = {"name": "a", "on": {"event": "e"}, "cameras": ["gate"], "goto": 3}
    body.update(kw)
    if "hold" not in body and "while" not in body:
        body["hold"] = "10s"
    return Alarm.model_validate(body)


@pytest.mark.parametrize(
    ("kw", "events", "whats", "on_at_end", "why"),
    [
        ({}, [(0, True)], ["start"], True, "an ON starts"),
        ({}, [(0, True), (11, None)], ["start", "end"], False, "the hold runs out"),
        (
            {},
            [(0, True), (5, True), (14, None)],
            ["start", "extend"],
            True,
            "extend from the repeat",
        ),
        ({}, [(0, True), (5, True), (15, None)], ["start", "extend", "end"], False, "then ends"),
        (
            {"retrigger": "restart"},
            [(0, True), (5, True)],
            ["start", "restart"],
            True,
            "a restart",
        ),
        (
            {"retrigger": "ignore"},
            [(0, True), (5, True), (10, None)],
            ["start", "end"],
            False,
            "an ignored repeat leaves the end where it was",
        ),
        ({}, [(0, True), (1, False)], ["start"], True, "an OFF does not end a plain hold"),
        (
            {"while": "active", "hold": None, "on": {"mqtt": "t", "off": "OFF"}},
            [(0, True), (100, False)],
            ["start", "end"],
            False,
            "OFF ends while: active",
        ),
        (
            {"while": "active", "hold": None, "on": {"mqtt": "t", "off": "OFF"}},
            [(0, True), (LIMIT, None)],
            ["start", "end"],
            False,
            "the site's limit caps a lost OFF",
        ),
        (
            {"while": "active", "hold": "1m", "on": {"mqtt": "t", "off": "OFF"}},
            [(0, True), (60, None)],
            ["start", "end"],
            False,
            "hold caps while: active",
        ),
        ({}, [(0, False)], [], False, "an OFF to an alarm that is off"),
    ],
)
def test_events(
    kw: dict[str, object],
    events: list[tuple[float, bool | None]],
    whats: list[str],
    on_at_end: bool,
    why: str,
) -> None:
    one = alarm(**kw)
    book = AlarmBook()
    seen = []
    for now, active in events:
        if active is None:
            changes = book.expire(now)
        elif active:
            changes = [c for c in [book.on(one, now, limit_s=LIMIT)] if c is not None]
        else:
            changes = [c for c in [book.off(one, now)] if c is not None]
        seen += [c.what for c in changes]
    assert seen == whats, why
    assert book.is_on("a") is on_at_end, why


def test_repeats_within_a_second_are_counted_into_the_next_entry() -> None:
    one = alarm(retrigger="restart")
    book = AlarmBook()
    assert book.on(one, 0.0, limit_s=LIMIT) is not None
    quiet = [book.on(one, 0.1 * i, limit_s=LIMIT) for i in range(1, 9)]
    assert all(c is not None and not c.log and not c.sends_goto for c in quiet)
    logged = book.on(one, LOG_EVERY_S, limit_s=LIMIT)
    assert logged is not None and logged.log and logged.sends_goto
    assert logged.repeats == 9
    book.on(one, LOG_EVERY_S + 0.1, limit_s=LIMIT)
    (ended,) = book.expire(100.0)
    assert (ended.what, ended.repeats, ended.reason) == ("end", 1, "hold ran out")


def test_an_event_fires_its_alarms_and_every_alarm_fires_by_its_own_name() -> None:
    alarms = {
        "a": alarm(),
        "b": alarm(name="b", on={"event": "e"}),
        "c": alarm(name="c", on={"mqtt": "site/c"}),
    }
    assert [a.name for a in fired_by(alarms, "e")] == ["a", "b"]
    assert [a.name for a in fired_by(alarms, "c")] == ["c"]
    assert fired_by(alarms, "x") == []
    assert mqtt_triggers(alarms.values()) == [MqttTrigger("site/c", "ON", None, "c")]
