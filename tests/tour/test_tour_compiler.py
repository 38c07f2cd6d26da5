"""The compiler: exact plans for small tours, the safety shape of every plan, DST."""

from __future__ import annotations

from bisect import bisect_left
from collections.abc import Callable
from datetime import UTC, datetime, timedelta
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from tourkit import NIGHT, load, tours_text

from scheduler.bus.lanes import Lane
from scheduler.errors import TourError
from scheduler.protocol import (
    Autopan,
    AuxOff,
    AuxOn,
    GotoPreset,
    Move,
    Pan,
    RunPatrol,
    Stop,
    Tilt,
    ZoomLensSpeed,
    describe,
)
from scheduler.tour.calendar import Occurrence, occurrences
from scheduler.tour.compiler import (
    END_STEP,
    FrameSchedule,
    compile_occurrence,
    derive_seed,
    frame_times,
)
from scheduler.tour.loader import load_texts
from scheduler.tour.model import MaintenanceJob, RelayJob, Site, Tour

SITE: Site = load({}).site
T0 = datetime(2026, 1, 5, 22, 0, tzinfo=UTC)


def tour(**fields: Any) -> Tour:
    body = {"name": "t", "cameras": ["gate"], "schedule": NIGHT, "steps": [{"goto": 3}], **fields}
    return Tour.model_validate(body)


def window(seconds: float, start: datetime = T0) -> Occurrence:
    return Occurrence(start, start + timedelta(seconds=seconds))


def lines(plan: FrameSchedule) -> list[tuple[float, str, str]]:
    return [(c.offset_s, c.camera, describe(c.command)) for c in plan.commands]


# --- exact plans ---------------------------------------------------------------------


def test_one_round_of_every_kind_of_step() -> None:
    job = MaintenanceJob.model_validate(
        {
            "name": "j",
            "cameras": ["gate"],
            "schedule": {"cron": "0 3 * * *"},
            "end": "home",
            "steps": [
                {"goto": 3, "dwell": "10s"},  # gate has no transit: the site's 3s
                {"patrol": 1, "for": "20s"},
                {"move": "left", "speed": 0x10, "for": "2s"},
                {"wash": "5s"},
                {"wait": "4s"},
                {"autopan": "1s"},
            ],
        }
    )
    plan = compile_occurrence(SITE, job, Occurrence(T0))
    # The test bus (9600 8N1, no address gap) keeps frames to one address a slot
    # (8.3 ms, 9 on the ms grid) apart, and a stop's two copies 100 ms apart: the
    # command after a Stop waits 109 ms, the one after any other command 9 ms.
    assert lines(plan) == [
        (0.0, "gate", "goto 3"),
        (13.0, "gate", "patrol 1"),
        (33.0, "gate", "stop"),
        (33.109, "gate", "move left pan-speed=0x10 tilt-speed=0x10"),
        (35.0, "gate", "stop"),
        (35.109, "gate", "aux wash on"),
        (40.0, "gate", "aux wash off"),
        (44.0, "gate", "autopan"),
        (45.0, "gate", "stop"),
        (45.109, "gate", "goto 1"),
    ]
    # A job has no window to keep: its end position comes a spacing late.
    assert plan.duration_s == 45.109
    assert plan.kind == "job"
    lanes = {describe(c.command): c.lane for c in plan.commands}
    assert lanes["stop"] is Lane.SAFETY
    assert lanes["aux wash off"] is Lane.SAFETY
    assert lanes["goto 3"] is Lane.SCHEDULED
    tags = [(c.tag.step, c.tag.label) for c in plan.commands]
    assert tags[0] == (0, "goto 3")
    assert tags[2] == (1, "patrol 1 for 20s")
    assert tags[-1] == (END_STEP, "end: home (goto 1)")
    # A step moved by the spacing starts when its command goes and ends when planned.
    assert plan.step_spans("gate")[(0, 2)] == (33.109, 35.0)
    assert plan.step_spans("gate")[(0, 3)] == (35.109, 40.0)


def test_the_window_cuts_the_last_step_and_sends_the_camera_home() -> None:
    plan = compile_occurrence(SITE, tour(steps=[{"goto": 3, "dwell": "10s"}]), window(30))
    assert lines(plan) == [
        (0.0, "gate", "goto 3"),
        (13.0, "gate", "goto 3"),
        (26.0, "gate", "goto 3"),
        (30.0, "gate", "goto 1"),
    ]
    assert plan.duration_s == 30.0
    assert [(s.start_s, s.end_s) for s in plan.spans] == [(0, 13), (13, 26), (26, 30), (30, 30)]


def test_a_patrol_cut_by_the_window_is_stopped_at_the_close() -> None:
    plan = compile_occurrence(SITE, tour(steps=[{"patrol": 2, "for": "1m"}]), window(30))
    # The end position keeps to the close, so the patrol's stop goes a spacing before it.
    assert lines(plan) == [
        (0.0, "gate", "patrol 2"),
        (29.891, "gate", "stop"),
        (30.0, "gate", "goto 1"),
    ]


def test_a_relay_cut_by_the_window_is_switched_off_at_the_close() -> None:
    plan = compile_occurrence(SITE, tour(steps=[{"wiper": "50s"}], end="stay"), window(20))
    assert lines(plan) == [(0.0, "gate", "aux wiper on"), (20.0, "gate", "aux wiper off")]


def test_stagger_and_a_camera_that_gets_no_turn() -> None:
    body = tour(cameras=["gate", "yard", "dock"], stagger="5s", end="stay", steps=[{"goto": 4}])
    plan = compile_occurrence(SITE, body, window(8))
    # yard has a 1s transit; dock would start at 10s, after the 8s window has closed.
    assert lines(plan) == [(0.0, "gate", "goto 4"), (5.0, "yard", "goto 4")]
    assert plan.cameras() == ["gate", "yard"]
    assert plan.addresses == (1, 2, 3)


def test_repeat_a_number_of_rounds_ends_early_in_a_long_window() -> None:
    body = tour(repeat=2, steps=[{"goto": 5, "dwell": "7s"}, {"goto": 6, "dwell": "7s"}])
    plan = compile_occurrence(SITE, body, window(3600))
    assert [t for t, _, _ in lines(plan)] == [0.0, 10.0, 20.0, 30.0, 40.0]
    assert lines(plan)[-1] == (40.0, "gate", "goto 1")
    assert plan.duration_s == 3600.0  # a window occurrence lasts its window
    assert plan.extents() == {"gate": (0.0, 40.0)}


def test_repeat_for_a_duration_after_a_trigger() -> None:
    body = MaintenanceJob.model_validate(
        {
            "name": "j",
            "cameras": ["yard"],
            "schedule": {"at": "03:00"},
            "repeat": "25s",
            "end": "stay",
            "steps": [{"goto": 7, "dwell": "9s"}],
        }
    )
    plan = compile_occurrence(SITE, body, Occurrence(T0))
    assert lines(plan) == [
        (0.0, "yard", "goto 7"),
        (10.0, "yard", "goto 7"),
        (20.0, "yard", "goto 7"),
    ]
    assert plan.duration_s == 25.0


@pytest.mark.parametrize(
    ("direction", "presets", "why"),
    [
        ("forward", [1, 2, 3, 1, 2, 3, 1], "in the written order"),
        ("backward", [3, 2, 1, 3, 2, 1, 3], "in reverse"),
        ("alternate", [1, 2, 3, 2, 1, 2, 3], "back and forth, the turning step once"),
    ],
)
def test_directions(direction: str, presets: list[int], why: str) -> None:
    steps = [{"goto": p, "dwell": "7s"} for p in (1, 2, 3)]
    plan = compile_occurrence(SITE, tour(direction=direction, steps=steps, end="stay"), window(70))
    assert [c.command.preset for c in plan.commands] == presets, why  # type: ignore[attr-defined]


def test_random_order_is_a_shuffle_per_round_and_reproducible() -> None:
    steps = [{"goto": p, "dwell": "1s"} for p in range(1, 9)]
    body = tour(random=True, steps=steps, end="stay")
    first = compile_occurrence(SITE, body, window(4 * 8 * 4))
    again = compile_occurrence(SITE, body, window(4 * 8 * 4))
    assert first == again
    order = [c.command.preset for c in first.commands]  # type: ignore[attr-defined]
    rounds = [order[i : i + 8] for i in range(0, 32, 8)]
    assert all(sorted(r) == list(range(1, 9)) for r in rounds)
    assert len({tuple(r) for r in rounds}) > 1
    later = compile_occurrence(SITE, body, window(128, T0 + timedelta(days=1)))
    assert later.seed == derive_seed("t", T0 + timedelta(days=1)) != first.seed
    pinned = compile_occurrence(
        SITE, tour(random=True, steps=steps, end="stay", seed=7), window(128)
    )
    assert pinned.seed == 7
    assert compile_occurrence(SITE, body, window(128), seed=7).events == pinned.events


def test_jitter_stays_within_its_bound() -> None:
    body = tour(jitter="2s", steps=[{"goto": 3, "dwell": "10s", "transit": "0s"}], end="stay")
    plan = compile_occurrence(SITE, body, window(3600))
    lengths = [s.end_s - s.start_s for s in plan.spans[:-1]]
    assert all(8.0 <= n <= 12.0 for n in lengths)
    assert len(set(lengths)) > 10  # it does vary


def test_named_presets_resolve_per_camera() -> None:
    body = tour(cameras=["gate", "yard"], steps=[{"goto": "home"}], end=5, repeat=1)
    plan = compile_occurrence(SITE, body, window(100))
    assert lines(plan) == [
        (0.0, "gate", "goto 1"),
        (0.0, "yard", "goto 2"),
        (11.0, "yard", "goto 5"),
        (13.0, "gate", "goto 5"),
    ]


def test_a_move_with_zoom_speed_and_one_axis_speed() -> None:
    body = tour(steps=[{"move": "right down in", "pan_speed": 0x40, "zoom_speed": 3, "for": "1s"}])
    commands = [c.command for c in compile_occurrence(SITE, body, window(1)).commands]
    assert commands[0] == ZoomLensSpeed(3)
    assert isinstance(commands[1], Move)
    assert (commands[1].pan, commands[1].tilt, commands[1].pan_speed, commands[1].tilt_speed) == (
        Pan.RIGHT,
        Tilt.DOWN,
        0x40,
        0x20,
    )
    assert commands[2] == Stop()


@pytest.mark.parametrize(
    ("end", "cameras", "last", "why"),
    [
        ("stay", ["gate"], "aux lights off", "stay: nothing after the last step"),
        (7, ["gate"], "goto 7", "a preset"),
        ("return", ["gate"], "goto 1", "return falls back to home"),
        ("return", ["dock"], "aux lights off", "return with no home: the engine hands back"),
    ],
)
def test_end_positions(end: object, cameras: list[str], last: str, why: str) -> None:
    job = MaintenanceJob.model_validate(
        {
            "name": "j",
            "cameras": cameras,
            "schedule": {"at": "03:00"},
            "end": end,
            "steps": [{"lights": "1s"}],
        }
    )
    assert lines(compile_occurrence(SITE, job, Occurrence(T0)))[-1][2] == last, why


def test_relay_schedules() -> None:
    held = RelayJob.model_validate(
        {
            "name": "r",
            "cameras": ["gate", "dock"],
            "aux": "lights",
            "stagger": "2s",
            "schedule": NIGHT,
        }
    )
    assert lines(compile_occurrence(SITE, held, window(600))) == [
        (0.0, "gate", "aux lights on"),
        (2.0, "dock", "aux lights on"),
        (600.0, "gate", "aux lights off"),
        (600.0, "dock", "aux lights off"),
    ]
    timed = RelayJob.model_validate(
        {"name": "r", "cameras": ["gate"], "aux": 5, "schedule": {"at": "18:00"}, "for": "90s"}
    )
    plan = compile_occurrence(SITE, timed, Occurrence(T0))
    assert lines(plan) == [(0.0, "gate", "aux 5 on"), (90.0, "gate", "aux 5 off")]
    assert plan.duration_s == 90.0


def test_a_reference_the_checks_would_refuse_is_a_tour_error() -> None:
    with pytest.raises(TourError, match="camera dock has no home preset"):
        compile_occurrence(SITE, tour(cameras=["dock"]), window(60))
    with pytest.raises(TourError, match="no camera 'nope'"):
        compile_occurrence(SITE, tour(cameras=["nope"]), window(60))
    with pytest.raises(TourError, match="takes no time"):
        compile_occurrence(
            SITE, tour(steps=[{"goto": 3, "dwell": "0s", "transit": "0s"}]), window(9)
        )


# --- DST and midnight -----------------------------------------------------------------


def _night(day: str) -> Occurrence:
    first = datetime.fromisoformat(day).replace(tzinfo=UTC)
    found = occurrences(tour().schedule, SITE.place, first, first + timedelta(days=1))
    return next(o for o in found if o.start.astimezone(SITE.zone).date().isoformat() == day)


@pytest.mark.parametrize(
    ("day", "hours", "why"),
    [
        ("2026-10-24", 9, "22:00 BST to 06:00 GMT: the repeated hour makes the night 9 h"),
        ("2026-03-28", 7, "22:00 GMT to 06:00 BST: the skipped hour makes it 7 h"),
        ("2026-01-05", 8, "an ordinary winter night across midnight"),
    ],
)
def test_a_night_window_across_a_dst_change(day: str, hours: int, why: str) -> None:
    occurrence = _night(day)
    plan = compile_occurrence(SITE, tour(steps=[{"goto": 3, "dwell": "57s"}]), occurrence)
    assert plan.duration_s == hours * 3600, why
    assert plan.commands[-1].offset_s == hours * 3600
    assert plan.due(plan.commands[-1]) == occurrence.end
    # Offsets are real seconds: the wall clock runs through the change.
    local = [plan.due(c).astimezone(SITE.zone) for c in plan.commands]
    assert (local[0].hour, local[-1].hour) == (22, 6)
    zones = {t.tzname() for t in local}
    assert zones == ({"GMT"} if day == "2026-01-05" else {"GMT", "BST"})
    if day == "2026-10-24":
        # 01:xx happens twice, once in each zone, an hour of real time apart.
        doubled = [t for t in local if t.hour == 1]
        assert {t.tzname() for t in doubled} == {"BST", "GMT"}


def test_a_job_in_the_skipped_hour_runs_at_the_transition() -> None:
    # London skips 01:00-02:00 on 2026-03-29 (the US skips 02:00-03:00, hence "the
    # 02:30 job"); the calendar fires a time in the gap at the transition.
    job = MaintenanceJob.model_validate(
        {"name": "j", "cameras": ["gate"], "schedule": {"at": "01:30"}, "steps": [{"wiper": "5s"}]}
    )
    first = datetime(2026, 3, 29, tzinfo=UTC)
    (occurrence,) = occurrences(job.schedule, SITE.place, first, first + timedelta(hours=12))
    plan = compile_occurrence(SITE, job, occurrence)
    assert plan.start == datetime(2026, 3, 29, 1, 0, tzinfo=UTC)
    assert plan.due(plan.commands[0]).astimezone(SITE.zone).strftime("%H:%M %Z") == "02:00 BST"
    assert plan.duration_s == 5.009  # the home goto a spacing after the wiper's OFF


# --- properties -------------------------------------------------------------------


def _ms(low: int, high: int) -> st.SearchStrategy[str]:
    return st.integers(low, high).map(lambda n: f"{n}ms")


# Timed steps as short as validation lets them be on SITE's bus (a frame slot, 9 ms);
# shorter ones are refused by the checks, and their handling has tests of its own
# (test_tour_spacing.py).
TIMED_MIN = 9

STEPS = st.one_of(
    st.builds(
        lambda p, d, t: {"goto": p, "dwell": d, "transit": t},
        st.integers(1, 32),
        _ms(0, 20_000),
        _ms(100, 5000),
    ),
    st.builds(lambda p, f: {"patrol": p, "for": f}, st.integers(1, 2), _ms(TIMED_MIN, 60_000)),
    st.builds(lambda f: {"autopan": f}, _ms(TIMED_MIN, 60_000)),
    st.builds(
        lambda m, s, f: {"move": m, "speed": s, "for": f},
        st.sampled_from(["left", "right up", "in", "down far", "open"]),
        st.integers(0, 0x3F),
        _ms(TIMED_MIN, 10_000),
    ),
    st.builds(lambda f: {"wash": f}, _ms(TIMED_MIN, 10_000)),
    st.builds(lambda f: {"wiper": f}, _ms(TIMED_MIN, 30_000)),
    st.builds(lambda f: {"lights": f}, _ms(TIMED_MIN, 60_000)),
    st.builds(lambda n, f: {"aux": n, "for": f}, st.integers(4, 8), _ms(TIMED_MIN, 10_000)),
    st.builds(lambda f: {"wait": f}, _ms(1, 10_000)),
)


@st.composite
def tours(draw: st.DrawFn) -> tuple[Tour, Occurrence]:
    cameras = draw(st.lists(st.sampled_from(["gate", "yard"]), min_size=1, max_size=2, unique=True))
    steps = draw(st.lists(STEPS, min_size=1, max_size=8))
    # Every step here lasts at least 1 ms, so a round always takes time.
    body: dict[str, Any] = {
        "name": draw(st.sampled_from(["a", "b", "night-walk"])),
        "cameras": cameras,
        "schedule": NIGHT,
        "steps": steps,
        "stagger": f"{draw(st.integers(0, 5000))}ms",
        "jitter": f"{draw(st.integers(0, 3000))}ms",
        "end": draw(st.sampled_from(["home", "stay", 9])),
        "repeat": draw(st.sampled_from(["forever", 1, 3, "90s"])),
    }
    if draw(st.booleans()):
        body["random"] = True
    else:
        body["direction"] = draw(st.sampled_from(["forward", "backward", "alternate"]))
    start = T0 + timedelta(minutes=draw(st.integers(0, 60 * 24 * 30)))
    # Up to 20 minutes: long enough for many rounds and a cut at the close, short enough
    # that a round of the shortest steps compiles in well under a second.
    length = timedelta(milliseconds=draw(st.integers(1, 20 * 60 * 1000)))
    return Tour.model_validate(body), Occurrence(start, start + length)


PROPERTY = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@PROPERTY
@given(tours())
def test_compiling_is_deterministic(case: tuple[Tour, Occurrence]) -> None:
    routine, occurrence = case
    first = compile_occurrence(SITE, routine, occurrence)
    again = compile_occurrence(
        SITE, Tour.model_validate(routine.model_dump(mode="json")), occurrence
    )
    assert first == again
    assert first.commands == again.commands


@PROPERTY
@given(tours())
def test_nothing_runs_outside_the_window(case: tuple[Tour, Occurrence]) -> None:
    routine, occurrence = case
    plan = compile_occurrence(SITE, routine, occurrence)
    offsets = [c.offset_s for c in plan.commands]
    assert offsets == sorted(offsets)
    assert all(0 <= t <= plan.duration_s for t in offsets)
    assert all(0 <= s.start_s <= s.end_s <= plan.duration_s for s in plan.spans)
    assert plan.duration_s == (occurrence.end - occurrence.start).total_seconds()  # type: ignore[operator]


@PROPERTY
@given(tours())
def test_every_on_has_an_off_and_every_movement_a_stop(case: tuple[Tour, Occurrence]) -> None:
    routine, occurrence = case
    plan = compile_occurrence(SITE, routine, occurrence)
    for camera in plan.cameras():
        relays_on: dict[int, float] = {}
        moving = False
        for command in plan.for_camera(camera).commands:
            match command.command:
                case AuxOn(aux=aux):
                    assert aux not in relays_on, "a relay switched on twice"
                    relays_on[aux] = command.offset_s
                case AuxOff(aux=aux):
                    assert aux in relays_on, "an OFF without an ON"
                    del relays_on[aux]
                case Move() | RunPatrol() | Autopan():
                    assert not moving, "a new movement before the last one stopped"
                    moving = True
                case Stop():
                    assert moving, "a stop with nothing moving"
                    moving = False
                case GotoPreset():
                    assert not moving, "a preset sent while a movement is latched"
        assert not relays_on, f"left on: {relays_on}"
        assert not moving, "left moving"


@PROPERTY
@given(tours())
def test_each_step_runs_no_longer_than_written(case: tuple[Tour, Occurrence]) -> None:
    routine, occurrence = case
    plan = compile_occurrence(SITE, routine, occurrence)
    jitter = routine.jitter.total_seconds()
    lengths: dict[str, Callable[[Any], float]] = {
        "goto": lambda s: (
            (s.transit or timedelta(0)).total_seconds()
            + (s.dwell or routine.dwell).total_seconds()
            + jitter
        ),
        "patrol": lambda s: s.for_.total_seconds(),
        "move": lambda s: s.for_.total_seconds(),
        "aux": lambda s: s.for_.total_seconds(),
        "autopan": lambda s: s.autopan.total_seconds(),
        "wait": lambda s: s.wait.total_seconds(),
    }
    written_s = [
        lengths.get(step.verb, lambda s: s.duration.total_seconds())(step) for step in routine.steps
    ]
    for span in plan.spans:
        if span.step == END_STEP:
            continue
        written = written_s[span.step]
        assert span.end_s - span.start_s <= written + 1e-9


@PROPERTY
@given(tours())
def test_frame_times_are_the_plans_times(case: tuple[Tour, Occurrence]) -> None:
    routine, occurrence = case
    plan = compile_occurrence(SITE, routine, occurrence)
    times = frame_times(SITE, routine, occurrence)
    assert times.camera_names == plan.camera_names
    for index, name in enumerate(plan.camera_names):
        mine = plan.for_camera(name).commands
        assert sorted(times.times[index]) == [round(c.offset_s * 1000) for c in mine]
        stops = [round(c.offset_s * 1000) for c in mine if isinstance(c.command, Stop)]
        assert sorted(times.stops[index]) == stops


# Cameras alike (a1-a3), one with another home (b), one with another transit (d), one
# on a bus of its own with an address gap (c): what a plan reads of a camera.
ALIKE = load_texts(
    {
        "site.yaml": """\
site:
  name: alike
  timezone: Europe/London
  location: {latitude: 51.5, longitude: -0.12}
  buses:
    main: {port: "loop://"}
    far: {port: "loop://far", address_gap: 80ms}
  cameras:
    a1: {address: 1, home: 1, wash_preset: 9, bus: main}
    a2: {address: 2, home: 1, wash_preset: 9, bus: main}
    b: {address: 3, home: 2, wash_preset: 9, bus: main}
    a3: {address: 4, home: 1, wash_preset: 9, bus: main}
    d: {address: 5, home: 1, wash_preset: 9, transit: 1s, bus: main}
    c: {address: 1, home: 1, wash_preset: 9, bus: far}
"""
    }
).site


# A go-to at the camera's own transit (or the site's).
SITE_TRANSIT = st.builds(lambda p, d: {"goto": p, "dwell": d}, st.integers(1, 32), _ms(0, 5000))


@st.composite
def plain_jobs(draw: st.DrawFn) -> MaintenanceJob | RelayJob:
    """Jobs that draw nothing (no jitter, no random order), on every camera."""
    stagger = f"{draw(st.integers(0, 5000))}ms"
    if draw(st.integers(0, 4)) == 0:
        body = {"name": "r", "cameras": "all", "aux": "lights", "for": "2s", "stagger": stagger}
        return RelayJob.model_validate({**body, "schedule": {"cron": "0 3 * * *"}})
    return MaintenanceJob.model_validate(
        {
            "name": "j",
            "cameras": "all",
            "schedule": {"cron": "0 3 * * *"},
            "steps": draw(st.lists(st.one_of(STEPS, SITE_TRANSIT), min_size=1, max_size=6)),
            "stagger": stagger,
            "end": draw(st.sampled_from(["home", "stay", "return", 9])),
            "repeat": draw(st.sampled_from([1, 3, "90s"])),
            "direction": draw(st.sampled_from(["forward", "backward", "alternate"])),
        }
    )


def _as_moved(plan: FrameSchedule, camera: str, by_ms: int) -> tuple[list[object], list[object]]:
    """A camera's commands and steps, ``by_ms`` earlier, as values."""
    part = plan.for_camera(camera)
    commands = [
        (round(c.offset_s * 1000) - by_ms, c.command, c.tag.step, c.tag.round, c.tag.label)
        for c in part.commands
    ]
    spans = [
        (round(s.start_s * 1000) - by_ms, round(s.end_s * 1000) - by_ms, s.step, s.round, s.label)
        for s in part.spans
    ]
    return commands, spans


@PROPERTY
@given(plain_jobs())
def test_a_job_on_each_camera_is_the_job_on_that_camera_alone_moved_by_its_stagger(
    job: MaintenanceJob | RelayJob,
) -> None:
    # Cameras alike get one plan worked out once and moved: it must be each camera's own.
    occurrence = Occurrence(T0)
    plan = compile_occurrence(ALIKE, job, occurrence)
    for index, name in enumerate(plan.camera_names):
        alone = job.model_copy(update={"cameras": [name], "stagger": timedelta(0)})
        own = compile_occurrence(ALIKE, alone, occurrence, seed=plan.seed)
        lead = index * round(job.stagger.total_seconds() * 1000)
        assert _as_moved(plan, name, lead) == _as_moved(own, name, 0), name
        assert plan.end_labels[index] == own.end_labels[0]


@st.composite
def walks(draw: st.DrawFn) -> tuple[Tour, Occurrence]:
    """Tours of go-tos alone (one command a step, each at least 100 ms: never closer
    than SITE's spacing), whose frame times may skip rounds."""
    steps = draw(
        st.lists(
            st.builds(
                lambda p, d, t: {"goto": p, "dwell": d, "transit": t},
                st.integers(1, 32),
                _ms(0, 3000),
                _ms(100, 500),
            ),
            min_size=1,
            max_size=6,
        )
    )
    body: dict[str, Any] = {
        "name": "walk",
        "cameras": draw(st.sampled_from([["gate"], ["gate", "yard"]])),
        "schedule": NIGHT,
        "steps": steps,
        "stagger": f"{draw(st.integers(0, 5000))}ms",
        "jitter": f"{draw(st.sampled_from([0, 0, 1, 300, 2000]))}ms",
        "end": draw(st.sampled_from(["home", "stay"])),
        "repeat": draw(st.sampled_from(["forever", 1, 3, 40, "90s"])),
    }
    if draw(st.booleans()):
        body["random"] = True
    else:
        body["direction"] = draw(st.sampled_from(["forward", "backward", "alternate"]))
    length = timedelta(milliseconds=draw(st.integers(1, 30 * 60 * 1000)))
    return Tour.model_validate(body), Occurrence(T0, T0 + length)


@PROPERTY
@given(st.one_of(tours(), walks()), st.floats(0.0, 1.1))
def test_frame_times_since_an_offset_hold_every_time_from_there(
    case: tuple[Tour, Occurrence], where: float
) -> None:
    routine, occurrence = case
    assert occurrence.end is not None
    since = round((occurrence.end - occurrence.start).total_seconds() * 1000 * where)
    whole = frame_times(SITE, routine, occurrence)
    part = frame_times(SITE, routine, occurrence, since_ms=since)
    assert part.camera_names == whole.camera_names
    for full, cut in [
        *zip(whole.times, part.times, strict=True),
        *zip(whole.stops, part.stops, strict=True),
    ]:
        # What is left is the end of the whole, and no time from ``since`` on is missing.
        assert full[len(full) - len(cut) :] == cut
        assert len(cut) >= len(full) - bisect_left(full, since)


def test_frame_times_since_the_last_minute_skip_the_rounds_before() -> None:
    walk = tour(steps=[{"goto": p} for p in range(1, 9)], dwell="15s", jitter="1s")
    night = window(8 * 3600)
    whole = frame_times(SITE, walk, night)
    part = frame_times(SITE, walk, night, since_ms=(8 * 60 - 1) * 60_000)
    (full,), (cut,) = whole.times, part.times
    assert len(full) > 1000 > len(cut) > 3  # the last minute's, and one round or so
    assert full[-len(cut) :] == cut


def test_tours_text_helper_builds_loadable_files() -> None:
    # The property strategies build models directly; the same bodies load from files.
    bundle = load(
        {
            "t.yaml": tours_text(
                {"t": {"cameras": ["gate"], "schedule": NIGHT, "steps": [{"aux": 5, "for": "1s"}]}}
            )
        }
    )
    assert bundle.tours["t"].steps[0].aux == 5  # type: ignore[union-attr]
