"""The engine on a fake clock against simulated receivers: what reached the wire, when."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

import pytest

from scheduler.bus.events import SentFrame
from scheduler.bus.lanes import Lane
from scheduler.bus.lease import LeaseState
from scheduler.bus.place import BusPlace
from scheduler.engine.control import CameraBusyError, EngineStoppingError
from scheduler.engine.ownership import Rank
from scheduler.engine.runtime import EngineOptions
from scheduler.engine.safety import MemoryJournal
from scheduler.engine.testing import SITE, HeldJournal, Rig, ScriptedLease, example_texts
from scheduler.errors import ControlError, DatabaseUnavailableError, NotFoundError
from scheduler.protocol import AuxOff, AuxOn, GotoPreset, Move, Pan, RunPatrol, Stop

# Monday 2 March 2026; the site's zone is UTC, so wall times read as written.
T0 = datetime(2026, 3, 2, 9, 59, 50, tzinfo=UTC)
FRAME = 1 / 120  # one frame at 9600 8N1

WALK = """\
tours:
  walk:
    cameras: [gate]
    schedule: {window: {from: "10:00", to: "11:00"}}
    dwell: 10s
    steps:
      - goto: 2
      - goto: 3
      - wash: 5s
      - goto: 4
"""
# Steps of walk on gate (transit 2 s): goto 2 at 0, goto 3 at 12, wash 24-29,
# goto 4 at 29, round two from 41: goto 2 at 41, goto 3 at 53, ...

WASH_JOB = """\
jobs:
  rinse:
    cameras: [gate]
    schedule: {cron: "5 10 * * *"}
    end: stay
    steps:
      - goto: wash
        dwell: 1s
      - wash: 4s
"""


def rig(*texts: str, start: datetime = T0, **kw: object) -> Rig:
    files = {"site.yaml": SITE, **{f"t{i}.yaml": t for i, t in enumerate(texts)}}
    return Rig(files, start, presets={1: [1, 2, 3, 4, 20], 2: [1, 2, 3, 20]}, **kw)  # type: ignore[arg-type]


def at(r: Rig, hh: int, mm: int, ss: float = 0.0) -> float:
    """Seconds since the rig started of a wall time on T0's date."""
    wall = T0.replace(hour=hh, minute=mm, second=0) + timedelta(seconds=ss)
    return (wall - T0).total_seconds()


def sent(r: Rig, address: int, kind: type) -> list[float]:
    return [t for t, c in r.commands(address) if isinstance(c, kind)]


def test_startup_stops_every_camera_first() -> None:
    r = rig(WALK)
    r.run(0.5)
    assert [c for _, c in r.commands(1)][:1] == [Stop()]
    assert [c for _, c in r.commands(2)][:1] == [Stop()]


def test_a_tour_reaches_its_presets_on_time() -> None:
    r = rig(WALK)
    r.run_until(T0.replace(hour=10, minute=1, second=30))
    start = at(r, 10, 0)
    gotos = [(t, c) for t, c in r.commands(1) if isinstance(c, GotoPreset)]
    expected = [(0, 2), (12, 3), (29, 4), (41, 2), (53, 3), (70, 4), (82, 2)]
    got = [(round(t - start, 1), c.preset) for t, c in gotos][: len(expected) - 1]
    # Each go-to leaves within a frame time of its due time (the line is otherwise idle).
    for (due, preset), (t, c) in zip(expected, gotos, strict=False):
        assert c.preset == preset
        assert due <= t - start < due + 2 * FRAME, (due, t - start)
    assert [p for _, p in got] == [2, 3, 4, 2, 3, 4]


def test_batched_feeding_still_sends_every_frame_on_time() -> None:
    options = EngineOptions(engine_id="rig", batch_s=1.0)
    r = rig(WALK, options=options)
    r.run_until(T0.replace(hour=10, minute=1, second=30))
    start = at(r, 10, 0)
    gotos = [round(t - start, 2) for t, c in r.commands(1) if isinstance(c, GotoPreset)]
    assert gotos == [0.0, 12.0, 29.01, 41.0, 53.0, 70.01, 82.0]


def test_the_receiver_rests_at_each_preset_during_its_dwell() -> None:
    r = rig(WALK)
    for second, preset in ((13, 3), (35, 4), (45, 2)):
        r.run_until(T0.replace(hour=10, minute=0, second=second))
        state = r.line.state(1)
        assert (state.preset, state.moving) == (preset, False), second


def test_relays_are_on_for_exactly_their_duration() -> None:
    r = rig(WALK)
    r.run_until(T0.replace(hour=10, minute=1, second=0))
    start = at(r, 10, 0)
    ons, offs = sent(r, 1, AuxOn), sent(r, 1, AuxOff)
    assert [round(t - start, 2) for t in ons] == [24.0], "one wash step in the first minute"
    assert offs[0] - ons[0] == pytest.approx(5.0, abs=2 * FRAME)
    assert not r.line.state(1).relay_on(3)
    assert r.journal.open_entries() == [], "the OFF closed the journal entry"


def test_manual_preempts_and_the_tour_resumes_at_its_next_step() -> None:
    r = rig(WALK)
    r.run_until(T0.replace(hour=10, minute=0, second=5))  # dwelling at preset 2
    reply = r.engine.manual("gate", Move(pan=Pan.LEFT), 3.0, actor="ops")
    assert reply["owner"] == "manual"
    t_cmd = r.clock.monotonic() - r.mono0
    r.run(1.0)
    assert r.status()["cameras"][0]["owner"] == "manual"
    # resume_after is 30 s: manual lapses 30 s after the move ended (t_cmd + 3 + 30).
    r.run_until(T0.replace(hour=10, minute=1, second=30))
    start = at(r, 10, 0)
    after = [(round(t - t_cmd, 2), c) for t, c in r.commands(1) if t >= t_cmd]
    move_at = next(t for t, c in after if isinstance(c, Move))
    stop_at = next(t for t, c in after if isinstance(c, Stop) and t > move_at)
    assert move_at < 3 * FRAME, "the manual move reaches the wire within a few frame times"
    assert stop_at - move_at == pytest.approx(3.0, abs=2 * FRAME)
    lapse = t_cmd + 3.0 + 30.0
    resumed = next(t for t, c in after if isinstance(c, GotoPreset))
    # The tour's steps due while manual had the camera (goto 3 at 12 s, the wash at
    # 24-29 s, goto 4 at 29 s) are not replayed: nothing but the manual move and its
    # stops goes out until the next step due after the lapse, goto 2 at 41 s.
    between = {type(c) for t, c in after if t < resumed}
    assert between == {Move, Stop}
    assert resumed + t_cmd - start == pytest.approx(41.0, abs=2 * FRAME)
    assert resumed + t_cmd > lapse
    assert r.status()["cameras"][0]["owner"] == "tour"


def test_a_manual_command_stops_what_the_tour_had_running() -> None:
    r = rig(WALK)
    r.run_until(T0.replace(hour=10, minute=0, second=26))  # the wash step runs 24-29 s
    assert r.line.state(1).relay_on(3), "the tour's wash is on"
    r.engine.manual("gate", GotoPreset(1), None)
    r.run(0.2)
    assert not r.line.state(1).relay_on(3), "preemption switched the tour's wash off"
    offs = [c for _, c in r.commands(1) if isinstance(c, AuxOff)]
    assert offs, "an OFF went out"


def test_hold_keeps_the_tour_off_until_release() -> None:
    r = rig(WALK)
    r.run_until(T0.replace(hour=10, minute=0, second=5))
    r.engine.hold("1", None)  # by address
    r.run(120)
    assert sent(r, 1, GotoPreset)[-1] - at(r, 10, 0) < 5, "no tour go-to during the hold"
    assert r.status()["cameras"][0]["owner"] == "manual"
    reply = r.engine.release("gate")
    assert reply["message"] == "gate: released; walk drives it"
    t_release = r.clock.monotonic() - r.mono0
    r.run(30)
    later = [t for t in sent(r, 1, GotoPreset) if t > t_release]
    assert later, "the tour resumed after the release"
    offset = (later[0] - at(r, 10, 0)) % 41
    assert offset in (
        pytest.approx(0, abs=0.05),
        pytest.approx(12, abs=0.05),
        pytest.approx(29, abs=0.05),
    )


def test_hold_for_a_duration_ends_by_itself() -> None:
    r = rig(WALK)
    r.run_until(T0.replace(hour=10, minute=0, second=5))
    r.engine.hold("gate", 20.0)
    r.run(19)
    assert r.status()["cameras"][0]["owner"] == "manual"
    r.run(2)
    assert r.status()["cameras"][0]["owner"] == "tour"


def test_the_watchdog_switches_off_a_forgotten_relay() -> None:
    r = rig()
    r.run(1)
    r.engine.manual("gate", AuxOn(2), None)  # wiper on, no --for: the 1 min limit applies
    t_on = r.clock.monotonic() - r.mono0
    r.engine.hold("gate", None)  # keep the session from lapsing first
    r.run(65)
    (off,) = sent(r, 1, AuxOff)
    assert off - t_on == pytest.approx(60.0, abs=3 * FRAME)
    assert not r.line.state(1).relay_on(2)


def test_a_manual_aux_for_a_duration_goes_off_then() -> None:
    r = rig()
    r.run(1)
    r.engine.manual("gate", AuxOn(2), 10.0)
    r.run(12)
    (on,) = sent(r, 1, AuxOn)
    (off,) = sent(r, 1, AuxOff)
    assert off - on == pytest.approx(10.0, abs=2 * FRAME)


def test_startup_switches_journaled_relays_off_before_anything_else() -> None:
    journal = MemoryJournal()
    since = T0 - timedelta(seconds=30)
    r = rig(WALK, journal=journal, start_engine=False)
    journal.record_on(r.place(), 1, 3, since=since, tag="r9:rinse#2", camera="gate")
    r.engine.start(threads=False)
    r.run(0.1)
    first = r.received()[0]
    assert (first.address, first.command) == (1, AuxOff(3)), "the OFF is the first frame"
    assert first.at - r.mono0 < 2 * FRAME
    assert journal.open_entries() == []


def test_startup_leaves_another_site_s_relays_on_a_bus_of_the_same_name_alone() -> None:
    # One database may hold several sites, each with a bus "main" on a line of its own.
    journal = MemoryJournal()
    since = T0 - timedelta(seconds=30)
    r = rig(WALK, journal=journal, start_engine=False)
    elsewhere = [
        BusPlace("another-site", r.place().line, "main"),
        BusPlace.of(r.place().site, "main", "sim://another-line"),
    ]
    for place in elsewhere:
        journal.record_on(place, 1, 3, since=since, tag="wash", camera="gate")
    r.engine.start(threads=False)
    r.run(2)
    assert not any(isinstance(c, AuxOff) for _, c in r.commands(1)), "no OFF here"
    assert [e.place for e in journal.open_entries()] == sorted(elsewhere)
    r.stop()
    assert not any(isinstance(c, AuxOff) for _, c in r.commands(1)), "nor at shutdown"
    assert len(journal.open_entries()) == 2


def test_a_restart_inside_a_window_joins_at_the_next_step() -> None:
    start = T0.replace(hour=10, minute=0, second=30)
    r = rig(WALK, start=start)
    r.run(60)
    gotos = [t for t, c in r.commands(1) if isinstance(c, GotoPreset)]
    # 30 s into the window the step running is goto 4 (29-41): the next step, goto 2,
    # starts at 41 s, 11 s after the start; nothing is sent for the step in progress.
    assert gotos[0] == pytest.approx(11.0, abs=2 * FRAME)


def test_maintenance_preempts_the_tour_which_resumes_after_it() -> None:
    r = rig(WALK, WASH_JOB)
    r.run_until(T0.replace(hour=10, minute=6))
    start = at(r, 10, 0)
    job = at(r, 10, 5)
    cmds = [(round(t - start, 2), c) for t, c in r.commands(1)]
    at_job = [c for t, c in cmds if job - start <= t < job - start + 0.1]
    assert GotoPreset(20) in at_job, "the job went to the wash preset at 10:05:00"
    ons = [t for t, c in cmds if c == AuxOn(3)]
    job_on = [t for t in ons if t >= job - start]
    assert job_on[0] == pytest.approx(job - start + 3.0, abs=2 * FRAME), "2 s transit + 1 s dwell"
    # The job lasts 2 + 1 + 4 = 7 s; the tour then waits for its next step (no replay).
    after = [t for t, c in cmds if isinstance(c, GotoPreset) and t > job - start + 7]
    assert ((after[0]) % 41) in (
        pytest.approx(0, abs=0.05),
        pytest.approx(12, abs=0.05),
        pytest.approx(29, abs=0.05),
    )


def test_a_missed_job_within_the_grace_runs_once_at_start() -> None:
    r = rig(WASH_JOB, start=T0.replace(hour=10, minute=7))  # 2 min after 10:05
    r.run(20)
    assert GotoPreset(20) in [c for _, c in r.commands(1)]


def test_a_job_missed_beyond_the_grace_is_skipped() -> None:
    options = EngineOptions(engine_id="rig", misfire_grace_s=60)
    r = rig(WASH_JOB, start=T0.replace(hour=10, minute=7), options=options)
    r.run(20)
    assert GotoPreset(20) not in [c for _, c in r.commands(1)]


def test_shutdown_stops_switches_off_and_homes() -> None:
    r = rig(WALK)
    r.run_until(T0.replace(hour=10, minute=0, second=26))  # wash on
    r.stop()
    tail = [c for _, c in r.commands(1)][-4:]
    assert Stop() in tail and AuxOff(3) in tail
    assert tail[-1] == GotoPreset(1), "home last"
    assert not r.line.state(1).relay_on(3)
    assert r.journal.open_entries() == []
    with pytest.raises(EngineStoppingError):
        r.engine.manual("gate", Stop(), None)


def test_a_changed_tour_is_picked_up_and_joined_where_it_stands() -> None:
    r = rig(WALK)
    r.run_until(T0.replace(hour=10, minute=0, second=5))
    r.source.change("t0.yaml", WALK.replace("goto: 3", "goto: 4"))
    r.engine.poll()
    r.run(40)
    gotos = [c.preset for t, c in r.commands(1) if isinstance(c, GotoPreset)]
    assert 3 not in gotos, "the new definition runs"
    assert 4 in gotos


def test_a_disabled_tour_stops_and_leaves_nothing_on() -> None:
    r = rig(WALK)
    r.run_until(T0.replace(hour=10, minute=0, second=26))  # wash on
    r.source.change("t0.yaml", None)
    r.engine.poll()
    r.run(1)
    assert not r.line.state(1).relay_on(3)
    assert r.status()["cameras"][0]["owner"] is None


def test_bad_manual_requests_are_refused_clearly() -> None:
    r = rig(WALK)
    with pytest.raises(NotFoundError, match=r"no camera 'gat'.*did you mean 'gate'"):
        r.engine.manual("gat", Stop(), None)
    with pytest.raises(NotFoundError, match="no camera at address 9"):
        r.engine.manual("9", Stop(), None)
    with pytest.raises(ControlError, match="--for applies to move"):
        r.engine.manual("gate", GotoPreset(2), 5.0)


def test_status_says_who_drives_what() -> None:
    r = rig(WALK)
    r.run_until(T0.replace(hour=10, minute=0, second=26))
    status = r.status()
    gate = status["cameras"][0]
    assert (gate["owner"], gate["run"], gate["step"], gate["relays"]) == (
        "tour",
        "walk",
        3,
        ["wash"],
    )
    assert gate["next_step_text"] == "goto 4"
    assert gate["next_step_at"].startswith("2026-03-02T10:00:29")
    (bus,) = status["buses"]
    assert bus["port_state"] == "open" and bus["frames_sent"] > 0


def test_the_example_site_runs_a_night_stretch() -> None:
    """The example tours from tours/, an evening in June: the perimeter walk and lights."""
    start = datetime(2026, 6, 15, 22, 30, tzinfo=UTC)
    r = Rig(example_texts(), start)
    r.run(300)
    status = {c["camera"]: c for c in r.status()["cameras"]}
    assert status["gate"]["run"] == "night-perimeter"
    assert "lights" in status["gate"]["relays"], "yard lights joined for the rest of the night"
    assert r.line.state(1).relay_on(1) and r.line.state(4).relay_on(1)
    perimeter = [c for _, c in r.commands(2) if isinstance(c, GotoPreset)]
    assert {c.preset for c in perimeter} <= {2, 3, 4, 5, 6}
    assert len(perimeter) >= 10
    moves = [t for t, c in r.commands(2) if isinstance(c, Move)]
    stops = [t for t, c in r.commands(2) if isinstance(c, Stop)]
    for t in moves:
        assert any(s - t == pytest.approx(4.0, abs=0.05) for s in stops), "every move stops 4 s on"


def test_manual_is_refused_while_safety_has_the_camera() -> None:
    r = rig(WALK)
    r.engine.ownership.claim("gate", Rank.SAFETY, "safety", r.clock.monotonic())
    with pytest.raises(CameraBusyError):
        r.engine.manual("gate", Stop(), None)


def test_stops_from_manual_control_ride_the_safety_lane() -> None:
    r = rig()
    lanes: list[Lane] = []

    def listen(event: object) -> None:
        if isinstance(event, SentFrame) and event.command == Stop():
            lanes.append(event.lane)

    r.run(1)
    r.engine.buses["main"].arbiter.add_listener(listen)
    r.engine.manual("gate", Stop(), None)
    r.run(1)
    assert lanes and all(lane is Lane.SAFETY for lane in lanes)


def test_a_database_outage_is_reported_and_the_tours_play_on() -> None:
    r = rig(WALK)
    r.run_until(T0.replace(hour=10, minute=0, second=5))
    working = r.source.generation

    def down() -> str:
        raise DatabaseUnavailableError("database at db:5432 is unavailable: connection refused")

    r.source.generation = down  # type: ignore[method-assign]
    r.engine.poll()
    assert any("connection refused" in f for f in r.status()["faults"])
    r.run(30)
    assert GotoPreset(3) in [c for _, c in r.commands(1)], "the walk went on meanwhile"
    r.source.generation = working  # type: ignore[method-assign]
    r.engine.poll()
    assert r.status()["faults"] == []


def test_a_lost_lease_halts_the_engine_without_sending_anything_more() -> None:
    lease = ScriptedLease()
    r = rig(WALK, start_engine=False)
    r.engine._leases = {"main": lease}
    r.engine.start(threads=False)
    halted: list[str] = []
    r.engine.on_halt = halted.append
    r.run_until(T0.replace(hour=10, minute=0, second=26))  # the wash is on
    r.engine.check_leases()
    assert halted == []
    lease.state = LeaseState.LOST
    r.engine.check_leases()
    assert halted == [
        "bus main (PORT) was taken over by another engine".replace(
            "PORT", r.engine.buses["main"].port
        )
    ]
    seen = len(r.received())
    r.stop()
    assert len(r.received()) == seen, "not one frame more: the other engine drives the line"


def test_the_example_nightly_wash_preempts_the_perimeter_walk() -> None:
    """tours/ at 03:20 in June: the staggered wash takes each camera from its walk."""
    start = datetime(2026, 6, 16, 2, 19, 30, tzinfo=UTC)  # 03:19:30 in London (BST)
    r = Rig(example_texts(), start)
    r.run(29)
    assert r.status()["cameras"][0]["run"] == "night-perimeter"
    r.run(2)
    assert r.status()["cameras"][0]["run"] == "nightly-wash"
    r.run_until(start + timedelta(minutes=6))
    wash_at = 30.0  # 03:20:00, seconds after the rig started
    for address, lead in ((1, 0.0), (2, 90.0), (3, 180.0)):  # gate, quay, pontoon: 90 s apart
        cmds = r.commands(address)
        begin = wash_at + lead
        job = [(t, c) for t, c in cmds if begin <= t < begin + 30]
        assert job[0][1] == GotoPreset(20), f"camera {address} went to its wash preset first"
        ons = {c.aux: t for t, c in job if isinstance(c, AuxOn)}
        offs = {c.aux: t for t, c in job if isinstance(c, AuxOff)}
        assert offs[3] - ons[3] == pytest.approx(8.0, abs=2 * FRAME), "wash on for 8 s"
        # The wiper's ON follows the wash's OFF to the same receiver, so it waits out the
        # site's 80 ms address gap; its OFF is on time: on for 6 s less that gap.
        assert offs[2] - ons[2] == pytest.approx(6.0 - 0.08, abs=2 * FRAME), "wiper on 6 s"
        before = [c for t, c in cmds if begin - 5 < t < begin]
        assert not any(isinstance(c, AuxOn) for c in before)
        # After the job (transit + 2 s dwell + 8 + 6 + 2 s), the walk resumes at a step
        # boundary of its own plan: the next command is one of its go-tos or its move.
        after = [c for t, c in cmds if t > offs[2] + 2.1]
        assert isinstance(after[0], GotoPreset | Move) and after[0] != GotoPreset(20)
    still_on = {(e.camera, e.aux) for e in r.journal.open_entries()}
    assert still_on == {("gate", 1), ("car-park", 1)}, "only the yard lights, dusk to dawn"


LAMPS = """\
relays:
  lamps:
    cameras: [gate, quay]
    aux: lights
    schedule: {window: {from: "09:00", to: "12:00"}}
"""


def test_status_lateness_is_of_the_scheduled_lane_without_the_startup_burst() -> None:
    # The lamps' ONs are due at start, with the start-up stops: they wait behind them
    # (and the receivers' address gap), which the all-lanes figure shows as lateness.
    gotos_only = WALK.replace("dwell: 10s", "dwell: 2s").replace("      - wash: 5s\n", "")
    r = rig(gotos_only, LAMPS)
    r.run(60)
    (bus,) = r.status()["buses"]
    assert r.line.state(1).relay_on(1) and r.line.state(2).relay_on(1)
    assert bus["lateness_max_ms"] > 1000 * FRAME, "the lamps' ONs left after the stops"
    gotos = [t for t, c in r.commands(1) if isinstance(c, GotoPreset)]
    assert bus["scheduled_lateness_n"] >= len(gotos) >= 5
    assert bus["scheduled_lateness_max_ms"] == 0.0  # the fake clock's line is exact
    assert bus["scheduled_lateness_p50_ms"] == bus["scheduled_lateness_p99_ms"] == 0.0


def test_an_unreachable_lease_is_logged_and_shown_then_its_return(
    caplog: pytest.LogCaptureFixture,
) -> None:
    lease = ScriptedLease()
    r = rig(WALK, start_engine=False)
    r.engine._leases = {"main": lease}
    r.engine.start(threads=False)
    lease.state = LeaseState.UNCERTAIN
    with caplog.at_level("INFO", logger="scheduler.engine"):
        r.engine.check_leases()
        r.engine.check_leases()
        assert "bus main: lease uncertain" in r.status()["faults"]
        lease.state = LeaseState.HELD
        r.engine.check_leases()
    lines = [rec.getMessage() for rec in caplog.records if "lease" in rec.getMessage()]
    assert lines == [
        "bus main: cannot check its lease (the database is unreachable): "
        "driving on while it is away",
        "bus main: lease checked again: still this engine's",
    ], "once each way, not every second"
    assert r.status()["faults"] == []


class DownJournal(MemoryJournal):
    """A journal that cannot record ONs while ``down``."""

    down = False

    def record_on(self, *args: object, **kw: object) -> None:  # type: ignore[override]
        if self.down:
            raise DatabaseUnavailableError("database at db:5432 is unavailable: refused")
        super().record_on(*args, **kw)  # type: ignore[arg-type]


def test_a_refused_manual_on_hands_the_camera_back_to_its_tour() -> None:
    journal = DownJournal()
    r = rig(WALK, journal=journal)
    r.run_until(T0.replace(hour=10, minute=0, second=5))
    journal.down = True
    with pytest.raises(ControlError, match=r"gate: aux wash on not sent: .*unavailable"):
        r.engine.manual("gate", AuxOn(3), 5.0, actor="ops")
    gate = r.status()["cameras"][0]
    assert (gate["owner"], gate["run"]) == ("tour", "walk"), "not left idle under manual"
    r.run(10)
    assert GotoPreset(3) in [c for _, c in r.commands(1)], "the walk went on at its next step"


def test_a_manual_on_for_longer_than_its_limit_is_refused_with_the_limit() -> None:
    r = rig(WALK)
    r.run(1)
    with pytest.raises(
        ControlError,
        match=r"^gate: wash on for 20s refused: the site's wash limit is 10s "
        r"\(ask for --for 10s or less\)$",
    ):
        r.engine.manual("gate", AuxOn(3), 20.0, actor="ops")
    assert r.status()["cameras"][0]["owner"] is None, "refused before the camera was taken"
    assert "limit" not in r.engine.manual("gate", AuxOn(3), 10.0, actor="ops")["message"]
    reply = r.engine.manual("gate", AuxOn(2), None, actor="ops")
    assert reply["message"].startswith("gate: aux wiper on (until OFF, or the wiper limit of 1m)")


NO_WASHER = SITE.replace(
    "quay: {address: 2, home: 1, wash_preset: 20}", "quay: {address: 2, home: 1, aux: [lights]}"
)


@pytest.mark.parametrize(
    ("command", "message"),
    [
        (AuxOn(3), "quay has no wash output (aux 3) in the site file; its outputs: lights (aux 1)"),
        (AuxOn(5), "quay has no aux 5 in the site file; its outputs: lights (aux 1)"),
    ],
)
def test_a_manual_on_of_an_output_the_camera_does_not_declare_is_refused(
    command: AuxOn, message: str
) -> None:
    r = Rig({"site.yaml": NO_WASHER}, T0)
    r.run(1)
    with pytest.raises(ControlError) as refused:
        r.engine.manual("quay", command, None, actor="ops")
    assert str(refused.value) == message
    r.run(1)
    assert sent(r, 2, AuxOn) == []
    r.engine.manual("quay", AuxOff(3), None, actor="ops")  # an OFF is always allowed
    r.engine.manual("quay", AuxOn(1), None, actor="ops")
    r.run(1)
    assert sent(r, 2, AuxOn) != []


def test_a_hold_that_runs_out_says_so(caplog: pytest.LogCaptureFixture) -> None:
    r = rig(WALK)
    r.run_until(T0.replace(hour=10, minute=0, second=5))
    r.engine.hold("gate", 20.0)
    with caplog.at_level("INFO", logger="scheduler.engine.manual"):
        r.run(21)
    assert "gate: the manual hold ran out" in caplog.messages
    assert [e["action"] for e in r.records.audited][-1] == "hold ran out"


def test_a_manual_session_nobody_uses_lapses_and_says_after_how_long(
    caplog: pytest.LogCaptureFixture,
) -> None:
    r = rig(WALK)
    r.run_until(T0.replace(hour=10, minute=0, second=5))
    r.engine.manual("gate", GotoPreset(4), None, actor="ops")
    with caplog.at_level("INFO", logger="scheduler.engine.manual"):
        r.run(31)
    assert "gate: manual control lapsed: 30s without commands" in caplog.messages


def test_the_example_night_tour_on_an_idle_bus_is_played_on_time() -> None:
    """The perimeter walk alone on the example site (its bus keeps 80 ms between frames
    to one address and sends every stop twice): every scheduled frame leaves on time,
    the go-to after each move's stop too."""
    texts = {k: v for k, v in example_texts().items() if k in ("site.yaml", "night.yaml")}
    start = datetime(2026, 12, 15, 22, 0, tzinfo=UTC)
    r = Rig(texts, start)
    r.run(600)
    (bus,) = r.status()["buses"]
    moves = [t for t, c in r.commands(1) if isinstance(c, Move)]
    assert len(moves) >= 5
    assert bus["scheduled_lateness_n"] > 100
    assert bus["scheduled_lateness_p99_ms"] == 0.0
    assert bus["scheduled_lateness_max_ms"] < 1000 * FRAME


QUAY_WALK = """\
tours:
  quay-walk:
    cameras: [quay]
    schedule: {window: {from: "10:00", to: "11:00"}}
    dwell: 1s
    steps: [{goto: 2}, {goto: 3}]
"""


def test_a_database_that_stops_answering_holds_up_no_camera_and_the_on_is_not_sent_late(
    caplog: pytest.LogCaptureFixture,
) -> None:
    journal = HeldJournal()
    r = rig(WALK, QUAY_WALK, journal=journal)

    def refusals() -> list[str]:
        return [
            rec.getMessage()
            for rec in caplog.records
            if rec.name == "scheduler.engine.safety" and rec.levelname == "ERROR"
        ]

    with caplog.at_level("ERROR", logger="scheduler.engine.safety"):
        r.run_until(T0.replace(hour=10, minute=0, second=24, microsecond=240_000))
        assert refusals() == [], "not refused before its bound"
        r.run_until(T0.replace(hour=10, minute=0, second=24, microsecond=260_000))
    # Said at the bound, while the database still does not answer (not when it does).
    assert refusals() == [
        "bus main: aux 3 ON of camera gate not sent: the relay journal has not recorded it "
        "0.25 s after its time (the database is not answering)"
    ]
    r.run_until(T0.replace(hour=10, minute=0, second=40))
    start = at(r, 10, 0)
    assert len(journal.waiting) == 1, "the wash's ON entry is still being written"
    assert sent(r, 1, AuxOn) == [], "and is not on the wire meanwhile"
    # Everything else went out on time while the write hung: the quay's walk (a step
    # every 3 s) and the gate's own next step after the wash (within a frame or two: the
    # two cameras share the line, and the OFF of the wash goes before the goto at 29 s).
    quay = [t - start for t in sent(r, 2, GotoPreset)]
    assert len(quay) >= 13
    assert all(abs(t - 3.0 * i) <= FRAME for i, t in enumerate(quay)), quay
    gate = [t - start for t in sent(r, 1, GotoPreset)][:3]
    assert all(abs(t - want) <= 2 * FRAME for t, want in zip(gate, [0.0, 12.0, 29.0], strict=True))
    journal.land()  # the database answers, 16 s after the ON was due
    assert journal.open_entries() == [], "the entry that came late is closed as not sent"
    assert journal.history[-1][3] == "not sent"
    r.run(5)
    assert sent(r, 1, AuxOn) == [], "an ON is never sent late"
    assert not r.line.state(1).relay_on(3)


def test_a_journal_that_answers_within_the_bound_has_the_wash_on_as_planned() -> None:
    journal = HeldJournal()
    r = rig(WALK, journal=journal)
    r.run_until(T0.replace(hour=10, minute=0, second=24, microsecond=100_000))
    journal.land()
    r.run(1)
    start = at(r, 10, 0)
    assert [round(t - start, 3) for t in sent(r, 1, AuxOn)] == [24.1], "sent once written"
    assert r.line.state(1).relay_on(3)
    r.run(5)
    assert [round(t - start, 3) for t in sent(r, 1, AuxOff)] == [29.0]


SWEEP = """\
tours:
  sweep:
    cameras: [gate]
    schedule: {window: {from: "10:00", to: "11:00"}}
    steps:
      - move: left
        for: 2s
      - patrol: 1
        for: 20s
      - goto: 3
"""
# Steps of sweep on gate from 10:00: move left 0-2 s (stop at 2.0 and 2.1), patrol 1
# 2.109-22.0 (stop at 22.0 and 22.1), goto 3 at 22.109, round two at 29 s.


def test_an_engine_started_inside_a_patrol_step_runs_the_patrol_for_what_is_left() -> None:
    r = rig(SWEEP, start=T0.replace(hour=10, minute=0, second=10))
    r.run(15)
    patrols = sent(r, 1, RunPatrol)
    assert patrols and patrols[0] < 0.2, "sent again straight after the start-up stops"
    stops = [t for t in sent(r, 1, Stop) if t > 1]
    assert stops and stops[0] == pytest.approx(12.0, abs=FRAME), "and stopped at its end"


def test_a_tour_handed_back_inside_a_patrol_step_runs_the_patrol_for_what_is_left() -> None:
    r = rig(SWEEP)
    r.run_until(T0.replace(hour=10, minute=0, second=5))
    r.engine.hold("gate", None)
    r.run(5)
    r.engine.release("gate")
    released = r.clock.monotonic() - r.mono0
    r.run(1)
    again = [t for t in sent(r, 1, RunPatrol) if t >= released]
    assert again and again[0] - released < 0.1


def test_a_camera_taken_just_after_a_move_ended_gets_no_stop_into_its_next_slew() -> None:
    r = rig(SWEEP)
    r.run_until(T0.replace(hour=10, minute=0, second=22, microsecond=400_000))
    taken = r.clock.monotonic() - r.mono0
    r.engine.manual("gate", GotoPreset(4), None, actor="ops")
    r.run(2)
    assert [t for t in sent(r, 1, Stop) if t > taken - 0.001] == [], "the patrol had stopped"
    assert GotoPreset(4) in [c for t, c in r.commands(1) if t > taken - 0.001]


def test_a_camera_taken_during_a_move_gets_its_stop() -> None:
    r = rig(SWEEP)
    r.run_until(T0.replace(hour=10, minute=0, second=1))
    taken = r.clock.monotonic() - r.mono0
    r.engine.manual("gate", GotoPreset(4), None, actor="ops")
    r.run(1)
    after = [c for t, c in r.commands(1) if t >= taken]
    assert after[:1] == [Stop()] and GotoPreset(4) in after


def test_a_wash_job_joined_mid_way_starts_its_round_again_from_the_wash_preset() -> None:
    r = rig(WASH_JOB, start=T0.replace(hour=10, minute=5, second=2))  # inside its wash step
    r.run(12)
    after = [c for t, c in r.commands(1) if not isinstance(c, Stop)]
    assert after[:3] == [GotoPreset(20), AuxOn(3), AuxOff(3)], "the go-to first, never the ON"
    (on,) = sent(r, 1, AuxOn)
    (goto,) = sent(r, 1, GotoPreset)
    # After the transit and the dwell (the go-to itself left behind the start-up stops).
    assert on - goto == pytest.approx(3.0, abs=3 * FRAME)


def test_a_job_joined_mid_way_past_the_grace_goes_to_its_end_position() -> None:
    job = WASH_JOB.replace("end: stay", "end: return")
    options = EngineOptions(engine_id="rig", misfire_grace_s=1.0)
    r = rig(job, start=T0.replace(hour=10, minute=5, second=2), options=options)
    r.run(12)
    assert sent(r, 1, AuxOn) == [], "no relay step out of order"
    assert [c for _, c in r.commands(1) if isinstance(c, GotoPreset)] == [GotoPreset(1)]


def test_a_job_ending_in_return_hands_the_camera_straight_to_its_tour() -> None:
    job = WASH_JOB.replace("end: stay", "end: return")
    r = rig(WALK, job)
    r.run_until(T0.replace(hour=10, minute=6))
    job_end = at(r, 10, 5, 7.0)  # goto wash, 2 s transit, 1 s dwell, 4 s wash
    after = [(round(t - job_end, 2), c) for t, c in r.commands(1) if t >= job_end - 0.1]
    assert GotoPreset(1) not in [c for _, c in after], "no go-to home for the tour to undo"
    assert after[0][1] == AuxOff(3)
    assert any(isinstance(c, GotoPreset) for _, c in after), "the tour went on"


def test_at_shutdown_every_stop_goes_out_twice_before_the_camera_goes_home() -> None:
    r = rig(WALK)
    r.run_until(T0.replace(hour=10, minute=0, second=30))
    stopped = r.clock.monotonic() - r.mono0
    r.stop()
    tail = [(t, c) for t, c in r.commands(1) if t >= stopped]
    stops = [t for t, c in tail if c == Stop()]
    homes = [t for t, c in tail if c == GotoPreset(1)]
    assert len(stops) == 2 and stops[1] - stops[0] >= 0.1 - 1e-6
    assert homes and homes[0] > stops[1], "home after the stop's repeat"


def test_lights_switch_on_at_their_time_while_the_journal_cannot_record_them() -> None:
    journal = HeldJournal()  # the database has stopped answering
    r = rig(LAMPS, journal=journal)
    r.run(2)
    assert r.line.state(1).relay_on(1) and r.line.state(2).relay_on(1), "the site is lit"
    assert journal.open_entries() == [], "not on disk yet"
    while journal.waiting:
        journal.land()  # the database answers
    assert sorted(e.address for e in journal.open_entries()) == [1, 2], "the entries followed"


def test_a_site_can_keep_every_output_off_while_the_journal_cannot_record_it() -> None:
    journal = HeldJournal()
    site = SITE.replace(
        "relay_limits: {wash: 10s, wiper: 1m, lights: 18h}",
        "relay_limits: {wash: 10s, wiper: 1m, lights: 18h}\n    relays_without_journal: []",
    )
    r = Rig({"site.yaml": site, "t.yaml": LAMPS}, T0, journal=journal)
    r.run(2)
    assert not r.line.state(1).relay_on(1), "waits for its entry"


def test_a_pause_keeps_tours_off_every_camera_until_resumed() -> None:
    r = rig(WALK)
    r.run_until(T0.replace(hour=10, minute=0, second=5))
    reply = r.engine.pause(None, None, actor="ops")
    assert reply["cameras"] == ["gate", "quay"] and reply["until"] is None
    paused_at = r.clock.monotonic() - r.mono0
    assert r.status()["engine"]["paused"] == {"gate": None, "quay": None}
    assert [c["owner"] for c in r.status()["cameras"]] == ["pause", "pause"]
    r.run(40)
    assert [t for t in sent(r, 1, GotoPreset) if t > paused_at] == [], "no step while paused"
    r.engine.unpause(None, actor="ops")
    resumed = r.clock.monotonic() - r.mono0
    r.run(30)
    assert [t for t in sent(r, 1, GotoPreset) if t > resumed], "the walk went on"
    assert r.status()["engine"]["paused"] == {}
    assert [e["action"] for e in r.records.audited][-2:] == ["pause", "resume"]


def test_a_pause_for_a_while_runs_out_and_manual_control_still_works_over_it(
    caplog: pytest.LogCaptureFixture,
) -> None:
    r = rig(WALK)
    r.run_until(T0.replace(hour=10, minute=0, second=5))
    r.engine.pause(["gate"], 20.0, actor="ops")
    until = r.status()["engine"]["paused"]["gate"]
    assert until == T0.replace(hour=10, minute=0, second=25).isoformat()
    r.engine.manual("gate", GotoPreset(4), None, actor="ops")
    r.run(1)
    assert GotoPreset(4) in [c for t, c in r.commands(1) if t >= 15]
    r.engine.release("gate")
    with caplog.at_level("INFO", logger="scheduler.engine.runtime"):
        r.run(20)
    assert "gate: the pause ran out" in caplog.messages
    assert r.status()["cameras"][0]["owner"] == "tour"


def test_a_site_that_says_so_sends_paused_cameras_home() -> None:
    site = SITE.replace("resume_after: 30s", "resume_after: 30s\n    on_pause: home")
    r = Rig({"site.yaml": site, "t.yaml": WALK}, T0, presets={1: [1, 2, 3, 4, 20]})
    r.run_until(T0.replace(hour=10, minute=0, second=5))
    paused = r.clock.monotonic() - r.mono0
    r.engine.pause(None, None, actor="ops")
    r.run(2)
    assert [c for t, c in r.commands(1) if t >= paused] == [GotoPreset(1)], "home, nothing else"
    assert [c for t, c in r.commands(2) if t >= paused] == [GotoPreset(1)]
