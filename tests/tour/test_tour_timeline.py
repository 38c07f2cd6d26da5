"""Plans over a stretch of time: who drives a camera when, and the picture of a day."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from datetime import UTC, datetime, timedelta
from pathlib import Path

from hypothesis import given, settings
from hypothesis import strategies as st
from tourkit import NIGHT, load, tours_text

from scheduler.protocol import describe
from scheduler.tour.loader import load_paths
from scheduler.tour.svg import render_svg
from scheduler.tour.timeline import (
    Row,
    _Hold,
    _Holds,
    arbitrate,
    busiest,
    camera_runs,
    plans,
    rows,
    tally,
)

TOURS = Path(__file__).resolve().parents[2] / "tours"
SVG = "{http://www.w3.org/2000/svg}"
_EXAMPLE = load_paths([TOURS])


def _bundle():  # type: ignore[no-untyped-def]
    walk = {"cameras": ["gate", "yard"], "schedule": NIGHT, "steps": [{"goto": 3}]}
    wash = {
        "cameras": ["gate"],
        "schedule": {"cron": "0 23 * * *"},
        "steps": [{"goto": "wash"}, {"wash": "5s"}],
    }
    return load(
        {"t.yaml": tours_text({"walk": walk}), "j.yaml": tours_text({"wash": wash}, "jobs")}
    )


def test_a_job_holds_the_camera_and_the_tour_resumes_at_its_next_step() -> None:
    bundle = _bundle()
    start = datetime(2026, 1, 5, 22, 59, 50, tzinfo=UTC)
    end = start + timedelta(seconds=40)
    compiled = plans(bundle, start, end)
    kept, held = arbitrate(rows(compiled, start, end, cameras=["gate"]), compiled)
    # The tour's gotos fall every 13 s from 22:00 (3 s transit + 10 s dwell): 23:00:01
    # and 23:00:14 come while the wash (23:00:00-23:00:18) drives the camera, so they
    # are held back; so is the wash's "return" goto, as the tour takes the camera back.
    assert [
        (r.due.strftime("%H:%M:%S"), r.plan.source, describe(r.command.command)) for r in kept
    ] == [
        ("23:00:00", "wash", "goto 9"),
        ("23:00:13", "wash", "aux wash on"),
        ("23:00:18", "wash", "aux wash off"),
        ("23:00:27", "walk", "goto 3"),
    ]
    assert held == 3


def test_rows_for_one_camera_in_time_order() -> None:
    bundle = _bundle()
    start = datetime(2026, 1, 5, 22, 0, tzinfo=UTC)
    selected = rows(
        plans(bundle, start, start + timedelta(minutes=1)),
        start,
        start + timedelta(minutes=1),
        cameras=["yard"],
    )
    assert [r.due.strftime("%H:%M:%S") for r in selected] == [
        "22:00:00",
        "22:00:11",
        "22:00:22",
        "22:00:33",
        "22:00:44",
        "22:00:55",
    ]
    assert {r.command.camera for r in selected} == {"yard"}


def test_a_trigger_job_that_began_before_the_range_is_included() -> None:
    bundle = _bundle()
    start = datetime(2026, 1, 5, 23, 0, 10, tzinfo=UTC)
    sources = [p.source for p in plans(bundle, start, start + timedelta(seconds=5))]
    assert sources == ["walk", "wash"]


def test_the_picture_of_a_day_is_svg_with_a_row_per_camera() -> None:
    bundle = load_paths([TOURS])
    start = datetime(2026, 1, 6, tzinfo=UTC)
    end = start + timedelta(days=1)
    compiled = plans(bundle, start, end)
    text = render_svg(bundle, compiled, start, end)
    assert text == render_svg(bundle, compiled, start, end)  # the same plan, the same picture
    root = ET.fromstring(text)
    assert root.tag == f"{SVG}svg"
    labels = [t.text for t in root.iter(f"{SVG}text") if t.get("class") == "cam"]
    assert labels == list(bundle.site.cameras)
    nights = [r for r in root.iter(f"{SVG}rect") if r.get("class") == "night"]
    assert len(nights) == 2  # the end of one night and the start of the next
    relays = [r for r in root.iter(f"{SVG}rect") if r.get("class") == "relay"]
    assert any(r.get("fill") == "#f2c230" for r in relays)  # the yard lights
    titles = " ".join(t.text or "" for t in root.iter(f"{SVG}title"))
    assert "nightly-wash" in titles


def test_the_picture_of_one_camera_on_the_autumn_day() -> None:
    bundle = load_paths([TOURS])
    start = datetime(2026, 10, 24, 23, 0, tzinfo=UTC)  # 00:00 BST on the 25-hour day
    end = datetime(2026, 10, 26, 0, 0, tzinfo=UTC)  # 00:00 GMT the next day
    text = render_svg(bundle, plans(bundle, start, end), start, end, cameras=["gate"])
    root = ET.fromstring(text)
    ticks = [t.text for t in root.iter(f"{SVG}text") if t.get("class") == "tick-label"]
    # 25 real hours, a tick every 2 hours in local time: 01:00 is skipped (odd) both
    # times it happens; 02:00 GMT comes three real hours after midnight.
    assert ticks[:3] == ["Sun 25", "02:00", "04:00"]
    assert ticks[-1] == "Mon 26"
    assert [t.text for t in root.iter(f"{SVG}text") if t.get("class") == "cam"] == ["gate"]


_T0 = datetime(2026, 1, 5, tzinfo=UTC)


@settings(max_examples=200, deadline=None)
@given(
    spans=st.lists(st.tuples(st.integers(0, 200), st.integers(1, 120)), min_size=0, max_size=30),
    probes=st.lists(st.integers(-5, 330), min_size=1, max_size=20),
)
def test_the_holds_open_at_an_instant_are_exactly_those_that_contain_it(
    spans: list[tuple[int, int]], probes: list[int]
) -> None:
    # Long holds around short ones, in any order: the look-back may stop only once
    # nothing earlier can reach the instant.
    made = [
        _Hold(_T0 + timedelta(seconds=a), _T0 + timedelta(seconds=a + n), (0, i, _T0), None)  # type: ignore[arg-type]
        for i, (a, n) in enumerate(spans)
    ]
    index = _Holds(made)
    for probe in probes:
        instant = _T0 + timedelta(seconds=probe)
        found = sorted(h.rank[1] for h in index.covering(instant))
        assert found == sorted(h.rank[1] for h in made if h.start <= instant < h.end)


def _counted(kept: list[Row], held: int) -> tuple[dict[str, int], int]:
    sent: dict[str, int] = {}
    for row in kept:
        sent[row.plan.source] = sent.get(row.plan.source, 0) + 1
    return sent, held


@settings(max_examples=60, deadline=None)
@given(
    offset=st.integers(0, 2 * 86_400),
    length=st.integers(1, 6 * 3600),
    camera=st.sampled_from([None, "gate", "quay", "yard"]),
)
def test_a_tally_counts_what_arbitrate_keeps_and_holds_back(
    offset: int, length: int, camera: str | None
) -> None:
    # The example site: a nightly wash and an hourly wiper over the night tour, a day
    # tour, patrols and relays; any stretch of two days, any camera.
    bundle = _EXAMPLE
    start = datetime(2026, 1, 5, tzinfo=UTC) + timedelta(seconds=offset)
    end = start + timedelta(seconds=length)
    everything = plans(bundle, start, end)
    wanted = None if camera is None else [camera]
    selected = everything if camera is None else [p for p in everything if camera in p.cameras()]
    kept, held = arbitrate(rows(selected, start, end, cameras=wanted), everything)
    found = tally(selected, everything, start, end, cameras=wanted)
    sent, _ = _counted(kept, held)
    assert {t.source: t.sent for t in found if t.sent} == sent
    assert sum(t.held for t in found) == held


@settings(max_examples=40, deadline=None)
@given(
    offset=st.integers(0, 2 * 86_400),
    length=st.integers(1, 12 * 3600),
    camera=st.sampled_from([None, "gate", "quay", "car-park"]),
)
def test_runs_per_camera_are_the_rows_arbitrate_keeps_and_holds_back(
    offset: int, length: int, camera: str | None
) -> None:
    bundle = _EXAMPLE
    start = datetime(2026, 1, 5, tzinfo=UTC) + timedelta(seconds=offset)
    end = start + timedelta(seconds=length)
    everything = plans(bundle, start, end)
    wanted = None if camera is None else [camera]
    due = rows(everything, start, end, cameras=wanted)
    kept, _ = arbitrate(due, everything)
    kept_ids = {id(row) for row in kept}
    runs: dict[tuple[str, str], set[int]] = {}
    times: dict[tuple[str, str], list[datetime]] = {}
    counts: dict[tuple[str, str], list[int]] = {}
    for row in due:
        key = (row.command.camera, row.plan.source)
        runs.setdefault(key, set()).add(id(row.plan))
        times.setdefault(key, []).append(row.due)
        counts.setdefault(key, [0, 0])[0 if id(row) in kept_ids else 1] += 1
    found = camera_runs(everything, everything, start, end, cameras=wanted)
    assert {(r.camera, r.source): (r.runs, r.first, r.last, r.sent, r.held) for r in found} == {
        key: (len(runs[key]), min(times[key]), max(times[key]), *counts[key]) for key in runs
    }


def test_a_tally_of_the_wash_over_the_walk() -> None:
    bundle = _bundle()
    start = datetime(2026, 1, 5, 22, 59, 50, tzinfo=UTC)
    end = start + timedelta(seconds=40)
    compiled = plans(bundle, start, end)
    # As arbitrate has it above: the wash's three commands (its way back dropped),
    # and of the walk's gate gotos (23:00:01, :14, :27) the two while the wash holds
    # the gate; the yard's come every 11 s (1 s transit): 22:59:57, 23:00:08, :19.
    found = {
        t.source: (t.runs, t.cameras, t.sent, t.held) for t in tally(compiled, compiled, start, end)
    }
    assert found == {"walk": (1, 2, 1 + 3, 2), "wash": (1, 1, 3, 1)}


@settings(max_examples=300, deadline=None)
@given(
    # More events than whole windows (counted by their edges) and fewer (one by one);
    # some bunched at the edges of whole windows, where the fullest straddles two.
    times=st.lists(
        st.one_of(
            st.integers(0, 5_000),
            st.builds(lambda k, d: max(0, k * 1000 + d), st.integers(0, 5), st.integers(-3, 3)),
        ),
        max_size=200,
    ),
    window=st.sampled_from([1, 7, 250, 1000]),
)
def test_the_busiest_window_is_the_earliest_of_the_fullest(times: list[int], window: int) -> None:
    items = sorted(t << 4 | (t % 3) for t in times)
    plain = [item >> 4 for item in items]
    # Every window that opens with an event, counted by hand.
    counts = [sum(1 for u in plain[i:] if u < t + window) for i, t in enumerate(plain)]
    expected = (max(counts), counts.index(max(counts))) if counts else (0, 0)
    assert busiest(items, window, 4) == expected
    assert busiest(plain, window) == expected, "plain ms"
