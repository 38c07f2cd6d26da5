"""The picture of a long stretch: short events stay visible, the legend shows what is drawn."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from datetime import UTC, datetime, timedelta
from pathlib import Path

from tourkit import load, tours_text

from scheduler.protocol import AuxOff, AuxOn
from scheduler.tour.loader import load_paths
from scheduler.tour.model import RelayJob
from scheduler.tour.svg import LABEL_W, MIN_EVENT_PX, RIGHT_PAD, WIDTH, render_svg
from scheduler.tour.timeline import plans, rows

TOURS = Path(__file__).resolve().parents[2] / "tours"
SVG = "{http://www.w3.org/2000/svg}"
RELAY_VERBS = {"wash", "wiper", "lights", "aux"}


def _titled(root: ET.Element, tag: str, cls: str) -> list[tuple[ET.Element, str]]:
    return [
        (e, e.findtext(f"{SVG}title") or "")
        for e in root.iter(f"{SVG}{tag}")
        if e.get("class") == cls
    ]


def test_a_four_second_wash_shows_in_a_twelve_hour_picture() -> None:
    wash = {
        "cameras": ["gate"],
        "schedule": {"cron": "0 3 * * *"},
        "end": "stay",
        "steps": [{"wash": "4s"}],
    }
    bundle = load({"j.yaml": tours_text({"rinse": wash}, "jobs")})
    start = datetime(2026, 1, 5, 20, 0, tzinfo=UTC)
    end = start + timedelta(hours=12)
    root = ET.fromstring(render_svg(bundle, plans(bundle, start, end), start, end))
    # As timed, 4 s of 12 h across the plot is a tenth of a pixel.
    assert 4 / 43_200 * (WIDTH - LABEL_W - RIGHT_PAD) < 0.1
    washes = [e for e, title in _titled(root, "rect", "relay") if "rinse" in title]
    assert len(washes) == 1
    assert float(washes[0].get("width", "0")) >= MIN_EVENT_PX >= 4
    # And a tick across the row says what it is.
    marks = _titled(root, "line", "mark")
    assert [(e.get("data-kind"), "rinse" in title) for e, title in marks] == [("wash", True)]
    (mark, _) = marks[0]
    assert float(mark.get("y2", "0")) - float(mark.get("y1", "0")) >= 30
    assert mark.get("x1") == washes[0].get("x")


def test_a_long_step_is_not_marked() -> None:
    walk = {"cameras": ["gate"], "schedule": {"window": {"from": "22:00", "to": "06:00"}}}
    bundle = load({"t.yaml": tours_text({"walk": {**walk, "steps": [{"goto": 3}]}})})
    start = datetime(2026, 1, 5, 20, 0, tzinfo=UTC)
    end = start + timedelta(hours=12)
    root = ET.fromstring(render_svg(bundle, plans(bundle, start, end), start, end))
    assert _titled(root, "line", "mark") == []


def test_the_legend_shows_only_what_runs_in_the_picture() -> None:
    bundle = load_paths([TOURS])
    # Saturday 22:30 BST to Sunday 10:30: the day tour keeps Sunday off and the
    # workshop floodlight runs on weekdays, so neither is in the picture.
    start = datetime(2026, 6, 13, 21, 30, tzinfo=UTC)
    end = start + timedelta(hours=12)
    compiled = plans(bundle, start, end)
    root = ET.fromstring(render_svg(bundle, compiled, start, end))
    entries = [
        ((t.text or "").strip(), t.findtext(f"{SVG}tspan"))
        for t in root.iter(f"{SVG}text")
        if t.get("class") == "legend"
    ]
    due = rows(compiled, start, end)
    # Routines that move heads are bands; relay schedules and relay-only jobs are
    # drawn as outputs.
    driving = {
        row.plan.source
        for row in due
        if not isinstance(routine := bundle.routine(row.plan.source), RelayJob)
        and any(step.verb not in RELAY_VERBS for step in routine.steps)
    }
    # Outputs switched on or off in it (the yard lights came on before it began).
    outputs = {
        bundle.site.cameras[row.command.camera].aux_name(row.command.command.aux)
        for row in due
        if isinstance(row.command.command, AuxOn | AuxOff)
    }
    assert {name for name, kind in entries if kind != "output"} == driving
    assert {name for name, kind in entries if kind == "output"} == outputs
    assert "day-watch" not in driving
    assert "floodlight" not in outputs
    assert "lights" in outputs
    assert {"day-watch", "workshop-flood"} <= {r.name for r in bundle.routines()}
