"""What the console reads of the engine: the day's timeline picture and the journals."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from datetime import UTC, date, datetime, timedelta
from pathlib import Path

import pytest

from scheduler.bus.place import BusPlace
from scheduler.engine.console import (
    Drawings,
    day_span,
    draw_apart,
    draw_day,
    log_entries,
    timeline_svg,
)
from scheduler.engine.testing import Rig, example_texts
from scheduler.errors import EngineError, NotFoundError, UsageError
from scheduler.protocol import GotoPreset
from scheduler.store import Journal, open_database
from scheduler.testing import FakeClock
from scheduler.tour.loader import load_paths
from scheduler.tour.svg import LABEL_W, MIN_EVENT_PX, RIGHT_PAD, WIDTH

TOURS = Path(__file__).resolve().parents[2] / "tours"
SVG = "{http://www.w3.org/2000/svg}"
PLOT_W = WIDTH - LABEL_W - RIGHT_PAD


def _now_line(svg: str) -> ET.Element | None:
    root = ET.fromstring(svg)
    return next((g for g in root.iter(f"{SVG}g") if g.get("id") == "now"), None)


def test_the_day_is_local_midnight_to_midnight_and_23_hours_when_the_clocks_go_forward() -> None:
    site = load_paths([TOURS]).site  # Europe/London
    start, end = day_span(date(2026, 3, 29), site)
    assert (start, end - start) == (datetime(2026, 3, 29, 0, 0, tzinfo=UTC), timedelta(hours=23))
    start, end = day_span(date(2026, 7, 1), site)
    assert (start, end - start) == (datetime(2026, 6, 30, 23, 0, tzinfo=UTC), timedelta(hours=24))


def test_today_has_a_now_line_where_now_is() -> None:
    bundle = load_paths([TOURS])
    now = datetime(2026, 1, 6, 15, 0, tzinfo=UTC)  # 15:00 in London in winter
    svg = timeline_svg(bundle, None, now)
    line = _now_line(svg)
    assert line is not None
    (stroke,) = line.iter(f"{SVG}line")
    assert float(stroke.get("x1", "0")) == pytest.approx(LABEL_W + 15 / 24 * PLOT_W, abs=0.1)
    assert "now 15:00" in "".join(line.itertext())
    # The picture is the preview's: every tour of the day is in it.
    assert "day-watch" in svg
    assert "night-perimeter" in svg


def test_an_event_drawn_wider_than_it_lasts_carries_its_timed_width() -> None:
    # A viewer zooming into the day draws the hourly 6 s wipe as timed, not 4 px wide.
    svg = ET.fromstring(timeline_svg(load_paths([TOURS]), date(2026, 1, 6), T0))
    wipes = [
        r
        for r in svg.iter(f"{SVG}rect")
        if r.get("class") == "relay" and "wiper-sweep" in (r.findtext(f"{SVG}title") or "")
    ]
    assert len(wipes) == 24 * 5  # every hour, on each of the five cameras
    for wipe in wipes:
        assert float(wipe.get("width", "0")) == MIN_EVENT_PX
        assert float(wipe.get("data-w", "0")) == pytest.approx(6 / 86_400 * PLOT_W, abs=1e-4)
    lights = [
        r for r in svg.iter(f"{SVG}rect") if "yard-lights" in (r.findtext(f"{SVG}title") or "")
    ]
    assert lights and all(r.get("data-w") is None for r in lights)
    axis = (svg.get("data-start"), svg.get("data-end"), svg.get("data-plot-x0"))
    assert axis == ("2026-01-06T00:00:00+00:00", "2026-01-07T00:00:00+00:00", str(LABEL_W))


def test_a_day_is_drawn_once_and_the_now_line_moves_on_it() -> None:
    bundle = load_paths([TOURS])
    kept = Drawings(draw=draw_day)
    day = date(2026, 1, 6)
    at_three = timeline_svg(bundle, day, datetime(2026, 1, 6, 15, 0, tzinfo=UTC), kept=kept)
    at_four = timeline_svg(bundle, day, datetime(2026, 1, 6, 16, 0, tzinfo=UTC), kept=kept)
    assert kept.drawn == 1
    lines = [_now_line(svg) for svg in (at_three, at_four)]
    assert ["".join(g.itertext()) for g in lines if g is not None] == ["now 15:00", "now 16:00"]
    # Without its now line the picture is the one drawn, byte for byte.
    assert _without_now(at_three) == _without_now(at_four) == draw_day(bundle, day)
    # Other definitions (a reload) or another day: drawn anew; the oldest of more
    # than it keeps goes.
    timeline_svg(load_paths([TOURS]), day, T0, kept=kept)
    assert kept.drawn == 2
    for n in range(1, 5):
        timeline_svg(bundle, day + timedelta(days=n), T0, kept=kept)
    assert kept.drawn == 6
    timeline_svg(bundle, day, T0, kept=kept)
    assert kept.drawn == 7


def _without_now(svg: str) -> str:
    start = svg.find('<g id="now"')
    return svg if start < 0 else svg[:start] + svg[svg.index("</g>\n", start) + 5 :]


def test_a_picture_drawn_in_a_process_of_its_own_is_the_one_drawn_here() -> None:
    bundle = load_paths([TOURS])
    assert draw_apart(bundle, date(2026, 1, 6)) == draw_day(bundle, date(2026, 1, 6))


def test_a_drawing_that_does_not_finish_in_time_is_refused_in_one_line() -> None:
    with pytest.raises(
        EngineError, match=r"^the timeline of 2026-01-06 was not drawn within 0.01 s$"
    ):
        draw_apart(load_paths([TOURS]), date(2026, 1, 6), timeout_s=0.01)


def test_another_day_has_no_now_line() -> None:
    bundle = load_paths([TOURS])
    now = datetime(2026, 1, 6, 15, 0, tzinfo=UTC)
    assert _now_line(timeline_svg(bundle, date(2026, 1, 5), now)) is None
    assert "Mon 05 Jan 2026 00:00" in timeline_svg(bundle, date(2026, 1, 5), now)


@pytest.fixture
def journal(tmp_path: Path) -> Journal:
    clock = FakeClock(datetime(2026, 1, 6, 12, 0, tzinfo=UTC))
    db = open_database(f"sqlite:///{tmp_path / 'bbv.sqlite'}")
    journal = Journal(db, clock=clock)
    at = clock.now()
    site = load_paths([TOURS]).site
    main = BusPlace.of(site.name, "main", site.buses["main"].port)
    journal.audit(actor="ops", action="goto 4", source="api", camera="gate", at=at)
    journal.record_on(main, 5, 4, since=at + timedelta(seconds=1), tag="r:flood", camera="workshop")
    journal.audit(
        actor="ops", action="hold", source="api", camera="quay", at=at + timedelta(seconds=2)
    )
    journal.record_on(
        main, 1, 3, since=at + timedelta(seconds=3), tag="manual:gate:", camera="gate"
    )
    journal.record_off(main, 1, 3, at=at + timedelta(seconds=13), reason="watchdog")
    return journal


def test_the_log_merges_audit_and_relays_newest_first(journal: Journal) -> None:
    site = load_paths([TOURS]).site
    entries = log_entries(journal, limit=10, site=site)
    assert [(e["kind"], e["camera"]) for e in entries] == [
        ("relay", "gate"),
        ("audit", "quay"),
        ("relay", "workshop"),
        ("audit", "gate"),
    ]
    gate_wash, _, flood, goto = entries
    assert (gate_wash["output"], gate_wash["off_reason"]) == ("wash", "watchdog")
    assert gate_wash["off_at"] == "2026-01-06T12:00:13.000+00:00"
    assert (flood["output"], flood["aux"], flood["off_at"]) == ("floodlight", 4, None)
    assert (goto["action"], goto["actor"], goto["at"]) == (
        "goto 4",
        "ops",
        "2026-01-06T12:00:00.000+00:00",
    )


def test_the_log_filters_by_camera_and_kind_and_stops_at_the_limit(journal: Journal) -> None:
    gate = log_entries(journal, limit=10, camera="gate")
    assert [e["kind"] for e in gate] == ["relay", "audit"]
    assert [e["camera"] for e in log_entries(journal, limit=10, kind="audit")] == ["quay", "gate"]
    relays = log_entries(journal, limit=10, kind="relay", camera="workshop")
    assert [e["tag"] for e in relays] == ["r:flood"]
    assert [e["camera"] for e in log_entries(journal, limit=2)] == ["gate", "quay"]


@pytest.mark.parametrize(
    ("limit", "kind", "message"),
    [
        (0, None, "limit must be 1-1000, got 0"),  # nothing asked for
        (1001, None, "limit must be 1-1000, got 1001"),  # above the bound
        (10, "runs", "kind must be audit or relay, got 'runs'"),  # runs are not served
    ],
)
def test_the_log_refuses_what_it_does_not_serve(
    journal: Journal, limit: int, kind: str | None, message: str
) -> None:
    with pytest.raises(UsageError, match=message):
        log_entries(journal, limit=limit, kind=kind)


T0 = datetime(2026, 1, 6, 15, 0, tzinfo=UTC)


def test_the_engine_draws_its_own_day_and_names_its_cameras_in_the_log() -> None:
    rig = Rig(example_texts(), T0)
    svg = rig.engine.timeline_svg(None)
    assert _now_line(svg) is not None
    assert "harbour-yard" in svg
    assert _now_line(rig.engine.timeline_svg(date(2026, 1, 7))) is None
    rig.engine.manual("gate", GotoPreset(4), None, actor="ops@desk")
    rig.run(1)
    # No database behind the rig: the audit entries are the ones it remembers.
    (entry,) = rig.engine.log_entries(10, "1", "audit")  # camera 1 is the gate
    assert (entry["camera"], entry["actor"], entry["kind"]) == ("gate", "ops@desk", "audit")
    assert "goto 4" in entry["action"]
    assert rig.engine.log_entries(10, None, "relay") == []
    with pytest.raises(NotFoundError, match="no camera 'gat'"):
        rig.engine.log_entries(10, "gat", None)


def test_status_declares_each_cameras_presets_and_outputs_with_their_limits() -> None:
    rig = Rig(example_texts(), T0)
    cameras = {c["camera"]: c for c in rig.status()["cameras"]}
    assert (cameras["gate"]["home"], cameras["gate"]["wash_preset"]) == (1, 20)
    assert cameras["car-park"]["wash_preset"] is None
    assert cameras["car-park"]["outputs"] == [
        {"name": "lights", "aux": 1, "limit": "18h", "limit_s": 64800.0},
        {"name": "wiper", "aux": 2, "limit": "1m", "limit_s": 60.0},
    ]
    flood = cameras["workshop"]["outputs"][-1]
    assert (flood["name"], flood["aux"], flood["limit"]) == ("floodlight", 4, "6h")
    assert cameras["gate"]["description"] == "main gate and barrier"
