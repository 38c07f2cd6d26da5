"""Bus capacity by rates and spans: the bound never says less than the frames, and the
verdict is the exact count's, without counting a whole night."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from tourkit import NOW, tours_text, without_place

from scheduler.tour import capacity
from scheduler.tour.calendar import Occurrence
from scheduler.tour.capacity import Rate, bus_bounds, bus_peaks, camera_rate, epoch_ms
from scheduler.tour.checks import check_calendar
from scheduler.tour.compiler import camera_extents, compile_occurrence
from scheduler.tour.loader import load_texts
from scheduler.tour.model import Bundle
from scheduler.tour.timeline import STOP_COPIES, bus_loads, plans, running

START = datetime(2026, 1, 5, 22, 0, tzinfo=UTC)


def _site(cameras: int, bus: str = '{port: "loop://", address_gap: 80ms}') -> str:
    rows = "\n".join(
        f"    c{n}: {{address: {n}, home: 1, transit: 3s, aux: [wiper]}}"
        for n in range(1, cameras + 1)
    )
    return (
        "site:\n  name: rate-site\n  timezone: Europe/London\n"
        "  location: {latitude: 51.5, longitude: -0.12}\n"
        f"  buses:\n    main: {bus}\n  cameras:\n{rows}\n"
    )


def _bundle(files: dict[str, str], cameras: int = 3, bus: str | None = None) -> Bundle:
    site = _site(cameras) if bus is None else _site(cameras, bus)
    return load_texts({"site.yaml": site, **files})


WINDOW = {"window": {"from": "22:00", "to": "22:05"}}
HOURLY = {"cron": "0 * * * *"}


# On 9600 8N1 with an 80 ms address gap a frame to one address may follow the last
# 80 ms later; a stop's two copies take 180 ms (the second 100 ms after the first).
@pytest.mark.parametrize(
    ("section", "routine", "expected", "why"),
    [
        (
            "tours",
            {
                "cameras": ["c1"],
                "schedule": WINDOW,
                "dwell": "15s",
                "jitter": "1s",
                "steps": [{"goto": 2}, {"goto": 3}],
            },
            Rate(body=1, tail=1, tail_ms=0, total=None),
            "steps of at least 17 s (3 s transit, 15 s less 1 s of jitter): one goto a "
            "second; at the close only the end position",
        ),
        (
            "tours",
            {
                "cameras": ["c1"],
                "schedule": WINDOW,
                "end": "stay",
                "steps": [{"move": "left", "for": "100ms"}, {"wait": "100ms"}],
            },
            # Steps shorter than twice their spacing: the spacing bounds. 999 ms hold
            # 12 spacings of 80 ms or 11 of a stop's 180 ms (22 frames); 12 of one frame
            # and a last stop's two copies.
            Rate(body=14, tail=2, tail_ms=0, total=None),
            "short moves: the spacing bounds, and a cut step's stop may fall at the close",
        ),
        (
            "jobs",
            {"cameras": ["c1"], "schedule": HOURLY, "end": "stay", "steps": [{"wiper": "4s"}]},
            # An ON and an OFF 4 s apart: one boundary a second, two frames in a run.
            # Ending with its round, its last commands may come three stop spacings late.
            Rate(body=2, tail=2, tail_ms=540, total=2),
            "a one-round job counts all its frames",
        ),
        (
            "jobs",
            {
                "cameras": ["c1"],
                "schedule": HOURLY,
                "repeat": 3,
                "steps": [{"goto": 2, "dwell": "5s"}, {"patrol": 1, "for": "10s"}],
            },
            # Boundaries 8 s apart at least; at one, a stop (2 frames) then a goto or
            # patrol (1): 3. Three rounds of goto, patrol and its stop (4), and home.
            Rate(body=3, tail=4, tail_ms=540, total=13),
            "a job of three rounds",
        ),
        (
            "relays",
            {"cameras": ["c1"], "aux": "wiper", "schedule": WINDOW},
            Rate(body=2, tail=1, tail_ms=0, total=2),
            "a relay schedule sends one ON and one OFF",
        ),
    ],
)
def test_rates_from_the_steps(
    section: str, routine: dict[str, Any], expected: Rate, why: str
) -> None:
    bundle = _bundle({"r.yaml": tours_text({"r": routine}, section)})
    assert camera_rate(bundle.site, bundle.routine("r"), "c1") == expected, why


# --- properties: the bound against the frames -----------------------------------------

# Mostly short, so that a few cameras can fill a slow line; some long.
_SHORT = st.one_of(st.integers(80, 300), st.integers(80, 1500))
_STEP = st.one_of(
    st.builds(
        lambda p, d: {"goto": p, "dwell": f"{d}ms"},
        st.integers(2, 30),
        st.integers(0, 4000),
    ),
    st.builds(
        lambda f, z: {"move": "left", "for": f"{f}ms", **({"zoom_speed": 2} if z else {})},
        _SHORT,
        st.booleans(),
    ),
    st.builds(lambda f: {"patrol": 1, "for": f"{f}ms"}, _SHORT),
    st.builds(lambda f: {"wiper": f"{f}ms"}, _SHORT),
    st.builds(lambda f: {"wait": f"{f}ms"}, st.integers(1, 1500)),
)


@st.composite
def _routine(draw: st.DrawFn, cameras: int) -> tuple[str, dict[str, Any]]:
    names = [f"c{n}" for n in range(1, cameras + 1)]
    picked = draw(st.lists(st.sampled_from(names), min_size=1, max_size=cameras, unique=True))
    steps = draw(st.lists(_STEP, min_size=1, max_size=5))
    common: dict[str, Any] = {
        "cameras": picked,
        "steps": steps,
        "stagger": f"{draw(st.integers(0, 900))}ms",
        "end": draw(st.sampled_from(["stay", "home", 1])),
        "jitter": f"{draw(st.sampled_from([0, 0, 300, 1000]))}ms",
        "random": draw(st.booleans()),
    }
    if draw(st.booleans()):
        opens = draw(st.integers(0, 3))
        lasts = draw(st.integers(1, 3))
        window = {"from": f"22:0{opens}", "to": f"22:0{opens + lasts}"}
        return "tours", {**common, "schedule": {"window": window}}
    at = draw(st.integers(0, 4))
    return "jobs", {**common, "schedule": {"at": f"22:0{at}"}, "repeat": draw(st.integers(1, 4))}


@st.composite
def _sites(draw: st.DrawFn) -> tuple[Bundle, datetime, datetime]:
    cameras = draw(st.integers(1, 8))
    baud = draw(st.sampled_from([2400, 2400, 4800, 9600]))
    gap = draw(st.sampled_from([0, 0, 20, 80]))
    bus = f'{{port: "loop://", baud: {baud}, address_gap: {gap}ms}}'
    found = draw(st.lists(_routine(cameras), min_size=1, max_size=3))
    sections: dict[str, dict[str, Any]] = {"tours": {}, "jobs": {}}
    for index, (section, routine) in enumerate(found):
        sections[section][f"r{index}"] = routine
    files = {f"{s}.yaml": tours_text(r, s) for s, r in sections.items() if r}
    bundle = _bundle(files, cameras, bus)
    lo = START + timedelta(seconds=draw(st.integers(0, 180)))
    return bundle, lo, lo + timedelta(seconds=draw(st.integers(5, 240)))


def _weighted(plan_times: list[tuple[int, int]]) -> list[int]:
    """``(ms, copies)`` -> one entry per frame, sorted."""
    return sorted(t for t, copies in plan_times for _ in range(copies))


def _fullest(times: list[int], window: int = 1000) -> int:
    best, first = 0, 0
    for last, t in enumerate(times):
        while t - times[first] >= window:
            first += 1
        best = max(best, last - first + 1)
    return best


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_sites())
def test_a_rate_is_never_below_the_frames_of_a_compiled_run(
    site: tuple[Bundle, datetime, datetime],
) -> None:
    bundle, lo, hi = site
    for routine, occurrence in running(bundle, lo, hi):
        plan = compile_occurrence(bundle.site, routine, occurrence)
        # The spans the check sweeps (a step's span ends when planned; its stop may go
        # a spacing later).
        extents = camera_extents(bundle.site, routine, occurrence)
        for camera in plan.cameras():
            rate = camera_rate(bundle.site, routine, camera)
            first, last = (round(x * 1000) for x in extents[camera])
            mine = plan.for_camera(camera)
            frames = _weighted(
                [
                    (e[0], STOP_COPIES if mine.command_table[e[2]].kind == "stop" else 1)
                    for e in mine.events
                ]
            )
            assert all(first <= t <= last + rate.tail_ms for t in frames)
            body = [t for t in frames if t < last]
            tail = [t for t in frames if t >= last]
            assert _fullest(body) <= rate.body
            assert len(tail) <= rate.tail
            if rate.total is not None:
                assert len(frames) <= rate.total


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_sites())
def test_the_verdict_is_the_exact_counts(site: tuple[Bundle, datetime, datetime]) -> None:
    bundle, lo, hi = site
    (exact,) = bus_loads(bundle, plans(bundle, lo, hi), lo, hi)
    (bound,) = bus_bounds(bundle, lo, hi)
    assert bound.bound >= exact.peak_frames
    assert bound.capacity == exact.window_capacity
    peaks = bus_peaks(bundle, lo, hi)
    refused = [peak for b, peak in peaks if peak.frames > b.capacity]
    assert bool(refused) == exact.over
    for peak in refused:
        # A second that is really over, though not always the busiest of all.
        assert bound.capacity < peak.frames <= exact.peak_frames
        assert peak.at is not None and lo <= peak.at < hi


# --- bounded time ----------------------------------------------------------------------


def _jog(cameras: int, window: dict[str, str]) -> dict[str, str]:
    names = [f"c{n}" for n in range(1, cameras + 1)]
    jog = {
        "cameras": names,
        "schedule": {"window": window},
        "end": "stay",
        "steps": [{"move": "left", "for": "100ms"}, {"wait": "100ms"}],
    }
    return {"t.yaml": tours_text({"jog": jog})}


def _compiled_lengths(monkeypatch: pytest.MonkeyPatch) -> list[timedelta]:
    lengths: list[timedelta] = []
    real = capacity.frame_times

    def spy(site: Any, routine: Any, occurrence: Occurrence, **kw: Any) -> Any:
        lengths.append((occurrence.end or occurrence.start) - occurrence.start)
        return real(site, routine, occurrence, **kw)

    monkeypatch.setattr(capacity, "frame_times", spy)
    return lengths


def test_a_dusk_to_dawn_over_commit_is_refused_from_a_few_minutes_of_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    lengths = _compiled_lengths(monkeypatch)
    from scheduler.errors import ValidationError

    with pytest.raises(ValidationError) as caught:
        load_texts({"site.yaml": _site(16), **_jog(16, {"from": "dusk", "to": "dawn"})}, now=NOW)
    # 16 cameras each get 12 frames a second (a move, a stop twice, spaced): 192.
    # The first second over is tonight's first, after civil dusk (16:46:47 GMT).
    assert [without_place(p) for p in caught.value.problems] == [
        "site.buses.main: bus main must carry 192 frames in the second from 2026-01-05 "
        "16:46:47 GMT (Mon) (jog), more than the 120 its line carries at 9600 8N1; stagger "
        "the cameras or lengthen the dwells"
    ]
    assert caught.value.problems[0].startswith("site.yaml:6:")
    # Compiled only to a cut a few minutes in, never the night.
    assert lengths and max(lengths) <= capacity.STRETCH + 2 * capacity.MARGIN + timedelta(seconds=1)


def test_a_bus_within_capacity_by_its_rates_compiles_nothing(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    lengths = _compiled_lengths(monkeypatch)
    names = [f"c{n}" for n in range(1, 41)]
    walk = {
        "cameras": names,
        "schedule": {"window": {"from": "dusk", "to": "dawn"}},
        "stagger": "250ms",
        "steps": [{"goto": 2, "dwell": "15s"}, {"goto": 3, "dwell": "15s"}],
    }
    bundle = load_texts({"site.yaml": _site(40), "t.yaml": tours_text({"walk": walk})})
    assert check_calendar(bundle, NOW) == []
    assert lengths == []
    (bound,) = bus_bounds(bundle, NOW, NOW + timedelta(days=1))
    # 40 cameras, a goto a second each while they walk; at dawn 40 end positions and
    # as many last steps.
    assert bound.bound == 80
    assert bound.over == ()


def test_windows_are_measured_from_epoch_ms() -> None:
    assert epoch_ms(datetime(1970, 1, 1, 0, 0, 1, 500, tzinfo=UTC)) == 1000
    assert epoch_ms(START) == int(START.timestamp() * 1000)
