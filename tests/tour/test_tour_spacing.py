"""Commands to one address keep the bus arbiter's spacing, so an idle bus plays a plan on time."""

from __future__ import annotations

import math
from collections.abc import Sequence
from datetime import UTC, datetime, timedelta
from itertools import pairwise
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_tour_compiler import T0, tours, window
from tourkit import NIGHT
from tourkit import SITE as SITE_TEXT

from scheduler.bus.events import BusEvent, SentFrame
from scheduler.bus.lanes import Lane
from scheduler.bus.transport import Transport
from scheduler.engine.buses import arbiter_for
from scheduler.protocol import Command, GotoPreset, Stop, describe
from scheduler.testing import FakeClock, NullPort
from scheduler.tour.calendar import Occurrence
from scheduler.tour.compiler import (
    FrameSchedule,
    TimedCommand,
    address_spacing,
    compile_occurrence,
    frame_times,
    longest_run,
)
from scheduler.tour.loader import load_paths, load_texts
from scheduler.tour.model import MaintenanceJob, RelayJob, Site, Tour
from scheduler.tour.timeline import plans

TOURS = Path(__file__).resolve().parents[2] / "tours"
PLAIN: Site = load_texts({"site.yaml": SITE_TEXT}).site
GAPPED: Site = load_texts(
    {"site.yaml": SITE_TEXT.replace('port: "loop://"', 'port: "loop://", address_gap: 80ms')}
).site


def lines(plan: FrameSchedule) -> list[tuple[float, str]]:
    return [(c.offset_s, describe(c.command)) for c in plan.commands]


def too_close(site: Site, plan: FrameSchedule) -> list[tuple[TimedCommand, TimedCommand]]:
    """Pairs of one camera's commands closer than the arbiter lets them leave."""
    out = []
    for name in plan.cameras():
        bus = site.buses[site.cameras[name].bus or ""]
        commands = plan.for_camera(name).commands
        for a, b in pairwise(commands):
            if round(b.offset_s - a.offset_s, 6) < round(address_spacing(bus, a.command), 6):
                out.append((a, b))
    return out


def test_the_spacing_follows_the_bus() -> None:
    plain, gapped = PLAIN.buses["main"], GAPPED.buses["main"]
    assert address_spacing(plain, GotoPreset(3)) == pytest.approx(8 / 960)  # one frame
    assert address_spacing(plain, Stop()) == pytest.approx(0.1 + 8 / 960)  # its copy first
    assert address_spacing(gapped, GotoPreset(3)) == pytest.approx(0.08)
    assert address_spacing(gapped, Stop()) == pytest.approx(0.18)


# --- the rules on small plans ----------------------------------------------------------


def tour(**fields: Any) -> Tour:
    body = {"name": "t", "cameras": ["gate"], "schedule": NIGHT, "end": "home", **fields}
    return Tour.model_validate(body)


def test_the_step_after_a_stop_waits_for_its_copies_and_nothing_after_drifts() -> None:
    steps = [{"move": "left", "for": "4s"}, {"goto": 5, "dwell": "10s", "transit": "2s"}]
    plan = compile_occurrence(GAPPED, tour(steps=steps, repeat=2), window(60))
    assert lines(plan) == [
        (0.0, "move left pan-speed=0x20 tilt-speed=0x20"),
        (4.0, "stop"),
        (4.18, "goto 5"),  # the stop's copy 100 ms on, then the 80 ms address gap
        (16.0, "move left pan-speed=0x20 tilt-speed=0x20"),  # 4 + 12: the plan's time
        (20.0, "stop"),
        (20.18, "goto 5"),
        (32.0, "goto 1"),
    ]
    # The goto's step starts when its command goes and ends when planned.
    assert plan.step_spans("gate")[(0, 1)] == (4.18, 16.0)


def test_a_zoom_speed_and_its_move_are_a_spacing_apart() -> None:
    steps = [{"move": "in", "zoom_speed": 2, "for": "1s"}]
    plan = compile_occurrence(GAPPED, tour(steps=steps, repeat=1, end="stay"), window(60))
    assert [t for t, _ in lines(plan)] == [0.0, 0.08, 1.0]


def test_at_the_close_the_cut_steps_stop_goes_early_and_the_end_position_on_time() -> None:
    plan = compile_occurrence(GAPPED, tour(steps=[{"patrol": 1, "for": "1m"}]), window(30))
    assert lines(plan) == [(0.0, "patrol 1"), (29.82, "stop"), (30.0, "goto 1")]
    assert plan.duration_s == 30.0


def test_a_step_pushed_past_its_planned_end_is_left_out() -> None:
    steps = [
        {"patrol": 1, "for": "5s"},
        {"goto": 3, "transit": "0s", "dwell": "100ms"},  # 5.0-5.1, but 5.18 is the soonest
        {"goto": 4, "transit": "0s", "dwell": "10s"},
    ]
    plan = compile_occurrence(GAPPED, tour(steps=steps, repeat=1, end="stay"), window(60))
    assert lines(plan) == [(0.0, "patrol 1"), (5.0, "stop"), (5.18, "goto 4")]
    assert [(s.step, s.start_s, s.end_s) for s in plan.spans] == [(0, 0.0, 5.0), (2, 5.18, 15.1)]


def test_a_step_that_would_start_early_to_leave_room_at_the_close_is_left_out() -> None:
    # goto 3 every 9.95 s; the second would start 50 ms before the close, where the end
    # position must go: it cannot be pulled before its start, so it is not run.
    steps = [{"goto": 3, "transit": "0s", "dwell": "9950ms"}]
    plan = compile_occurrence(GAPPED, tour(steps=steps), window(10))
    assert lines(plan) == [(0.0, "goto 3"), (10.0, "goto 1")]
    assert [(s.start_s, s.end_s) for s in plan.spans] == [(0.0, 9.95), (10.0, 10.0)]
    times = frame_times(GAPPED, tour(steps=steps), window(10))
    assert times.times == ([0, 10_000],)


def test_a_relay_hold_shorter_than_the_spacing_is_not_run() -> None:
    job = RelayJob.model_validate(
        {"name": "r", "cameras": ["gate"], "aux": "lights", "schedule": NIGHT}
    )
    assert lines(compile_occurrence(GAPPED, job, window(0.05))) == []
    assert lines(compile_occurrence(GAPPED, job, window(0.08))) == [
        (0.0, "aux lights on"),
        (0.08, "aux lights off"),
    ]


def test_a_jobs_end_position_may_come_late_within_its_longest_run() -> None:
    job = MaintenanceJob.model_validate(
        {
            "name": "j",
            "cameras": ["gate"],
            "schedule": {"at": "03:00"},
            "end": "home",
            "steps": [{"move": "in", "zoom_speed": 2, "for": "1ms"}],
        }
    )
    plan = compile_occurrence(GAPPED, job, Occurrence(T0))
    # The move a spacing after its zoom speed, the stop after it, home after the stop.
    assert lines(plan)[1:] == [
        (0.08, "move in pan-speed=0x20 tilt-speed=0x20"),
        (0.16, "stop"),
        (0.34, "goto 1"),
    ]
    bound = longest_run(GAPPED, job)
    assert bound is not None and plan.duration_s <= bound.total_seconds()


# --- properties --------------------------------------------------------------------


PROPERTY = settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@PROPERTY
@given(tours(), st.sampled_from([PLAIN, GAPPED]))
def test_every_plan_keeps_the_spacing_within_its_window(
    case: tuple[Tour, Occurrence], site: Site
) -> None:
    routine, occurrence = case
    plan = compile_occurrence(site, routine, occurrence)
    assert too_close(site, plan) == []
    assert all(0 <= c.offset_s <= plan.duration_s for c in plan.commands)
    assert all(0 <= s.start_s <= s.end_s <= plan.duration_s for s in plan.spans)
    times = frame_times(site, routine, occurrence)
    for index, name in enumerate(plan.camera_names):
        mine = plan.for_camera(name).commands
        assert times.times[index] == [round(c.offset_s * 1000) for c in mine]


@PROPERTY
@given(tours(), st.sampled_from([PLAIN, GAPPED]))
def test_a_job_run_keeps_the_spacing_and_its_longest_run(
    case: tuple[Tour, Occurrence], site: Site
) -> None:
    routine, occurrence = case
    if routine.repeat == "forever":
        return
    plan = compile_occurrence(site, routine, Occurrence(occurrence.start))
    assert too_close(site, plan) == []
    bound = longest_run(site, routine)
    assert bound is not None and plan.duration_s <= bound.total_seconds() + 1e-9


def test_the_example_tours_keep_the_spacing() -> None:
    bundle = load_paths([TOURS])
    start = datetime(2026, 12, 15, 12, 0, tzinfo=UTC)
    compiled = plans(bundle, start, start + timedelta(days=1))
    assert len(compiled) >= 4
    assert all(too_close(bundle.site, plan) == [] for plan in compiled)


# --- against the arbiter itself -----------------------------------------------------


def _lateness(site: Site, due: Sequence[tuple[float, Command]]) -> list[float]:
    """Play commands to one address on an idle arbiter set up like the site's bus (a
    fake clock); the lateness of each command's first frame."""
    clock = FakeClock(T0)
    bus = site.buses["main"]
    port: Transport = NullPort("test://port")
    # The arbiter the engine builds for the bus, on a port of the test's own.
    arbiter = arbiter_for(bus, clock, port=lambda: port, name=f"test://{id(due)}")
    seen: list[BusEvent] = []
    arbiter.add_listener(seen.append)
    arbiter.open()
    base = clock.monotonic()
    for offset, command in due:
        lane = Lane.SAFETY if isinstance(command, Stop) else Lane.SCHEDULED
        arbiter.submit(1, command, lane=lane, not_before=base + offset)
    for _ in range(1000):
        step = arbiter.pump()
        if step is None:
            break
        clock.advance_to(max(step, clock.monotonic()))
    arbiter.close(drain=False)
    return [e.lateness for e in seen if isinstance(e, SentFrame) and e.copy == 1]


@pytest.mark.parametrize("site", [PLAIN, GAPPED], ids=["no gap", "80 ms gap"])
def test_the_arbiter_sends_commands_so_spaced_on_time_and_no_sooner(site: Site) -> None:
    bus = site.buses["main"]
    after_stop = math.ceil(round(address_spacing(bus, Stop()) * 1e6) / 1000) / 1000  # ms grid
    on_time = _lateness(site, [(0.0, Stop()), (after_stop, GotoPreset(5))])
    assert max(on_time) < 1e-9
    early = _lateness(site, [(0.0, Stop()), (after_stop - 0.001, GotoPreset(5))])
    assert max(early) > 0.0002, "a millisecond less and the goto leaves late"
