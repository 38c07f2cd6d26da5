"""Checks across definitions that need the calendar: overlaps, relay on-times, bus load."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from typing import Any

import pytest
from tourkit import NIGHT, NOW, load, problems, tours_text, without_place

from scheduler.tour.capacity import bus_bounds, bus_peaks
from scheduler.tour.checks import check_calendar
from scheduler.tour.timeline import bus_loads, plans

EVENING = {"window": {"from": "18:00", "to": "23:00"}}


def _tour(cameras: list[str], schedule: dict[str, Any], **fields: Any) -> dict[str, Any]:
    return {"cameras": cameras, "schedule": schedule, "steps": [{"goto": 3}], **fields}


def _found(files: dict[str, str], now: datetime = NOW) -> list[str]:
    return [without_place(p) for p in problems(files, now=now)]


@pytest.mark.parametrize(
    ("evening", "night", "why"),
    [
        (_tour(["gate"], EVENING, priority=5), _tour(["gate"], NIGHT), "a higher priority wins"),
        (_tour(["yard"], EVENING), _tour(["gate"], NIGHT), "different cameras"),
        (
            _tour(["gate"], {"window": {"from": "18:00", "to": "22:00"}}),
            _tour(["gate"], NIGHT),
            "they only touch",
        ),
        (
            _tour(["gate"], {"window": {"from": "18:00", "to": "23:00"}, "days": "sat,sun"}),
            _tour(["gate"], {"window": {"from": "22:00", "to": "06:00"}, "days": "mon-fri"}),
            "different days (the Friday night window ends on Saturday morning)",
        ),
    ],
)
def test_tours_that_do_not_clash(evening: dict[str, Any], night: dict[str, Any], why: str) -> None:
    load({"t.yaml": tours_text({"evening": evening, "night": night})}, now=NOW)


def test_two_tours_at_one_priority_name_both_and_the_first_overlap() -> None:
    found = _found(
        {
            "t.yaml": tours_text(
                {"evening": _tour(["gate"], EVENING), "night": _tour(["yard", "gate"], NIGHT)}
            )
        }
    )
    assert found == [
        "tours.night.schedule: tours evening and night both drive camera gate at priority 0: "
        "first overlap 2026-01-05 22:00:00 GMT (Mon) to 2026-01-05 23:00:00 GMT (Mon); "
        "give one a higher priority or move its schedule"
    ]


def test_a_job_over_a_tour_is_not_a_clash_but_two_jobs_are() -> None:
    wash = {
        "cameras": ["gate"],
        "schedule": {"cron": "0 23 * * *"},
        "steps": [{"goto": "wash"}, {"wash": "5s"}],
    }
    wipe = {
        "cameras": ["gate"],
        "schedule": {"cron": "0 * * * *"},
        "end": "stay",
        "steps": [{"wiper": "30s"}],
    }
    files = {
        "t.yaml": tours_text({"night": _tour(["gate"], NIGHT)}),
        "j.yaml": tours_text({"wash": wash}, "jobs"),
    }
    load(files, now=NOW)  # a job preempts a tour: the normal case
    found = _found({**files, "k.yaml": tours_text({"wipe": wipe}, "jobs")})
    assert found == [
        "jobs.wipe.schedule: maintenance jobs wash and wipe both drive camera gate at priority 0: "
        # wash: 3 s transit + 10 s dwell at the wash preset, 5 s of wash, then home.
        "first overlap 2026-01-05 23:00:00 GMT (Mon) to 2026-01-05 23:00:18 GMT (Mon); "
        "give one a higher priority or move its schedule"
    ]


def test_a_job_that_outlasts_its_interval_overlaps_itself() -> None:
    long = {
        "cameras": ["gate"],
        "schedule": {"every": "1m"},
        "repeat": "90s",
        "end": "stay",
        "steps": [{"goto": 4}],
    }
    found = _found({"j.yaml": tours_text({"long": long}, "jobs")})
    assert found == [
        "jobs.long.schedule: maintenance job long overlaps itself on camera gate: a run lasts past "
        "the next start, first 2026-01-05 12:01:00 GMT (Mon) to 2026-01-05 12:01:30 GMT (Mon)"
    ]


def test_a_relay_window_longer_than_the_limit_on_its_longest_night() -> None:
    site_limits = {
        "relays": {
            "lamp": {
                "cameras": ["gate"],
                "aux": "lights",
                "schedule": {"window": {"from": "dusk", "to": "dawn"}},
            }
        }
    }
    # Within the 18 h default, and within 14 h in June; over 14 h on a January night.
    load({"r.yaml": tours_text(site_limits["relays"], "relays")}, now=NOW)
    from tourkit import SITE

    tight = SITE.replace("  buses:", "  defaults: {relay_limits: {lights: 14h}}\n  buses:")
    from scheduler.errors import ValidationError
    from scheduler.tour.loader import load_texts

    load_texts(
        {"site.yaml": tight, "r.yaml": tours_text(site_limits["relays"], "relays")},
        now=datetime(2026, 6, 21, tzinfo=UTC),
    )
    with pytest.raises(ValidationError) as caught:
        load_texts(
            {"site.yaml": tight, "r.yaml": tours_text(site_limits["relays"], "relays")}, now=NOW
        )
    # Civil dusk in London on 5 January is 16:46:47 GMT, dawn next day 07:24:59.
    assert [without_place(p) for p in caught.value.problems] == [
        "relays.lamp.schedule: lights (aux 1) of camera gate would stay on 14h38m12s from "
        "2026-01-05 16:46:47 GMT (Mon), over the site's limit of 14h (site.defaults.relay_limits)"
    ]


def test_a_tour_that_switches_an_output_a_relay_holds() -> None:
    lamp = {"cameras": ["gate"], "aux": "lights", "schedule": NIGHT}
    flash = _tour(
        ["gate"],
        {"window": {"from": "23:00", "to": "23:30"}},
        steps=[{"lights": "5s"}, {"goto": 3}],
    )
    found = _found(
        {"r.yaml": tours_text({"lamp": lamp}, "relays"), "t.yaml": tours_text({"flash": flash})}
    )
    assert found == [
        "tours.flash.schedule: tour flash switches lights (aux 1) of camera gate while relay lamp "
        "holds it on, first at 2026-01-05 23:00:00 GMT (Mon)"
    ]


def test_bus_load_counts_stops_twice_and_finds_the_busiest_second() -> None:
    # Two cameras move for 100 ms then stop, 5 times a second: per camera per second
    # 5 moves + 10 stop frames (sent twice) = 15 frames; 30 on the bus.
    tour = {
        "cameras": ["gate", "yard"],
        "schedule": {"window": {"from": "22:00", "to": "22:01"}},
        "end": "stay",
        "steps": [{"move": "left", "for": "100ms"}, {"wait": "100ms"}],
    }
    bundle = load({"t.yaml": tours_text({"jog": tour})})
    start = datetime(2026, 1, 5, 22, 0, tzinfo=UTC)
    (load_,) = bus_loads(
        bundle,
        plans(bundle, start, start + timedelta(minutes=1)),
        start,
        start + timedelta(minutes=1),
    )
    assert load_.frames == 2 * 300 * 3  # 300 moves and 300 stops each, stops twice
    assert load_.peak_frames == 30
    assert load_.peak_at == start
    assert load_.peak_sources == ("jog",)
    assert load_.mean_fps == pytest.approx(30.0)
    assert load_.window_capacity == 120
    assert not load_.over
    # The bound from the steps and spans alone never says less than the exact peak.
    # With no address gap the spacing lets a camera have 113 frames a second, so the
    # bound is over the line's 120 and the frames are counted where it is: the same.
    (quick,) = bus_bounds(bundle, start, start + timedelta(minutes=1))
    assert quick.bound >= load_.peak_frames
    assert quick.over
    ((_, peak),) = bus_peaks(bundle, start, start + timedelta(minutes=1))
    assert (peak.frames, peak.at, peak.sources) == (30, start, ("jog",))


def test_a_slower_line_is_over_committed_by_the_same_tour() -> None:
    from tourkit import SITE

    from scheduler.errors import ValidationError
    from scheduler.tour.loader import load_texts

    slow = SITE.replace('main: {port: "loop://"}', 'main: {port: "loop://", baud: 2400, gap: 5ms}')
    tour = {
        "cameras": ["gate", "yard", "dock"],
        "schedule": {"window": {"from": "22:00", "to": "22:01"}},
        "end": "stay",
        "steps": [{"move": "left", "for": "100ms"}, {"wait": "100ms"}],
    }
    with pytest.raises(ValidationError) as caught:
        load_texts({"site.yaml": slow, "t.yaml": tours_text({"jog": tour})}, now=NOW)
    # 2400 baud 8N1 with a 5 ms gap: 33.3 ms + 5 ms a frame, 26 a second; 45 asked.
    assert [without_place(p) for p in caught.value.problems] == [
        "site.buses.main: bus main must carry 45 frames in the second from 2026-01-05 22:00:00 "
        "GMT (Mon) (jog), more than the 26 its line carries at 2400 8N1; stagger the cameras or "
        "lengthen the dwells"
    ]


def test_check_calendar_is_pure_and_repeatable() -> None:
    bundle = load(
        {
            "t.yaml": tours_text(
                {"evening": _tour(["gate"], EVENING), "night": _tour(["gate"], NIGHT)}
            )
        }
    )
    first = check_calendar(bundle, NOW)
    assert first == check_calendar(bundle, NOW)
    assert check_calendar(bundle, NOW, horizon=timedelta(hours=1)) == []  # nothing runs 12-13h
