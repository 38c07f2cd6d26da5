"""``bbv tour preview``'s summary of the example site: what runs on each camera, the
outputs' on-time and the load on the bus, against figures worked out here from the
compiled plans and the listing's rows."""

from __future__ import annotations

import json
import re
from bisect import bisect_left
from collections import defaultdict
from datetime import UTC, datetime, timedelta
from pathlib import Path
from zoneinfo import ZoneInfo

import pytest

from scheduler.cli import main
from scheduler.cli.output import format_time
from scheduler.protocol import AuxOff, AuxOn, Stop
from scheduler.tour.calendar import occurrences
from scheduler.tour.compiler import FrameSchedule, compile_occurrence
from scheduler.tour.loader import load_paths
from scheduler.tour.model import Bundle
from scheduler.tour.timeline import arbitrate, plans, rows, running

ROOT = Path(__file__).resolve().parents[2]
ZONE = ZoneInfo("Europe/London")
# Monday evening to Tuesday morning in summer (BST): the day tours' evening and
# morning, the night walk, the yard lights, the floodlight's end, the 03:20 wash.
START = datetime(2026, 6, 15, 19, 0, tzinfo=UTC)
END = START + timedelta(hours=12)
WINDOW = ("tour", "preview", "tours/", "--from", "2026-06-15T20:00", "--for", "12h")
# A fixed "today" (not the window's dates), so every time carries its date.
TODAY = datetime(2026, 7, 1, 12, 0, tzinfo=UTC)


@pytest.fixture(autouse=True)
def _fixed(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(ROOT)
    monkeypatch.setattr("scheduler.cli.tours._now", lambda: TODAY)


@pytest.fixture(scope="module")
def bundle() -> Bundle:
    return load_paths([ROOT / "tours"])


@pytest.fixture(scope="module")
def compiled(bundle: Bundle) -> list[FrameSchedule]:
    # Each occurrence compiled on its own, from the calendar.
    return [
        compile_occurrence(bundle.site, routine, occurrence)
        for routine, occurrence in running(bundle, START, END)
    ]


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str]:
    code = main(list(argv))
    out, _ = capsys.readouterr()
    return code, out


def _shown(instant: datetime) -> str:
    return format_time(instant, ZONE, now=TODAY, precision="seconds")


def _expected_runs(
    compiled: list[FrameSchedule],
) -> dict[tuple[str, str], tuple[int, datetime, datetime, int, int]]:
    """``(camera, source) -> (runs, first due, last due, sent, held)`` from the listing's
    rows and what arbitrate keeps of them."""
    due = rows(compiled, START, END)
    kept, _ = arbitrate(due, compiled)
    kept_ids = {id(row) for row in kept}
    runs: dict[tuple[str, str], set[int]] = defaultdict(set)
    times: dict[tuple[str, str], list[datetime]] = defaultdict(list)
    sent: dict[tuple[str, str], int] = defaultdict(int)
    held: dict[tuple[str, str], int] = defaultdict(int)
    for row in due:
        key = (row.command.camera, row.plan.source)
        runs[key].add(id(row.plan))
        times[key].append(row.due)
        if id(row) in kept_ids:
            sent[key] += 1
        else:
            held[key] += 1
    return {
        key: (len(runs[key]), min(times[key]), max(times[key]), sent[key], held[key])
        for key in runs
    }


def _spells(
    compiled: list[FrameSchedule],
) -> dict[tuple[str, int], list[tuple[datetime, datetime]]]:
    """Every ON to its OFF, per camera and output, whole (not cut to the window)."""
    out: dict[tuple[str, int], list[tuple[datetime, datetime]]] = defaultdict(list)
    for plan in compiled:
        since: dict[tuple[str, int], datetime] = {}
        for command in plan.commands:
            what = command.command
            if isinstance(what, AuxOn):
                since.setdefault((command.camera, what.aux), plan.due(command))
            elif isinstance(what, AuxOff) and (command.camera, what.aux) in since:
                began = since.pop((command.camera, what.aux))
                out[(command.camera, what.aux)].append((began, plan.due(command)))
    return out


def test_the_summary_says_what_runs_on_each_camera(
    capsys: pytest.CaptureFixture[str], compiled: list[FrameSchedule]
) -> None:
    code, out = run(capsys, *WINDOW, "--json")
    assert code == 0
    (summary,) = [json.loads(line) for line in out.splitlines()]
    expected = _expected_runs(compiled)
    found = {
        (camera["camera"], r["source"]): (
            r["runs"],
            datetime.fromisoformat(r["first"]),
            datetime.fromisoformat(r["last"]),
            r["commands"],
            r["held"],
        )
        for camera in summary["cameras"]
        for r in camera["runs"]
    }
    assert found == expected
    assert summary["commands"] == sum(e[3] for e in expected.values())
    assert summary["held"] == sum(e[4] for e in expected.values())
    # Every camera of the site, in its order; the day tours' evening and morning runs.
    assert [c["camera"] for c in summary["cameras"]] == [
        "gate",
        "quay",
        "pontoon",
        "car-park",
        "workshop",
    ]
    (gate_day,) = [r for r in summary["cameras"][0]["runs"] if r["source"] == "day-watch"]
    assert len(gate_day["spans"]) == gate_day["runs"] == 2


def test_the_summary_text_fits_80_columns_and_names_each_run(
    capsys: pytest.CaptureFixture[str], compiled: list[FrameSchedule]
) -> None:
    code, out = run(capsys, *WINDOW)
    assert code == 0
    lines = out.splitlines()
    assert max(map(len, lines)) <= 80
    expected = _expected_runs(compiled)
    runs, first, last, sent, held = expected[("gate", "nightly-wash")]
    at = lines.index("gate  #1 on main")
    block = lines[at : lines.index("", at)]
    # The nightly wash: one short run, with its first and last command's times.
    (index,) = [i for i, line in enumerate(block) if line.startswith("  nightly-wash job")]
    assert block[index].endswith(f"  {_shown(first)} to {_shown(last)}")
    counts = f"{runs} run, {sent} sent" + (f", {held} held back" if held else "")
    assert block[index + 1].strip() == counts
    # The hourly wiper: its dozen runs as one stretch.
    runs, first, last, sent, held = expected[("gate", "wiper-sweep")]
    assert runs == 12
    (index,) = [i for i, line in enumerate(block) if line.startswith("  wiper-sweep job")]
    assert block[index].endswith(f"  {_shown(first)} to {_shown(last)}")
    assert block[index + 1].strip() == f"12 runs, {sent} sent"
    assert lines[1] == (
        f"{sum(e[3] for e in expected.values()):,} commands, "
        f"{sum(e[4] for e in expected.values()):,} held back (--list prints each one)"
    )


def test_the_summary_gives_each_output_its_time_on(
    capsys: pytest.CaptureFixture[str], bundle: Bundle, compiled: list[FrameSchedule]
) -> None:
    code, out = run(capsys, *WINDOW, "--json")
    assert code == 0
    (summary,) = [json.loads(line) for line in out.splitlines()]
    outputs = {
        (camera["camera"], o["name"]): (o["on_s"], o["longest_s"], o["times"])
        for camera in summary["cameras"]
        for o in camera["outputs"]
    }
    # The yard lights from the calendar: dusk + 10 min to dawn, one night in the window.
    (night,) = occurrences(bundle.jobs["yard-lights"].schedule, bundle.site.place, START, END)
    assert night.end is not None
    lights = (min(night.end, END) - max(night.start, START)).total_seconds()
    assert outputs[("gate", "lights")] == (lights, lights, 1)
    assert outputs[("car-park", "lights")] == (lights, lights, 1)
    # The workshop floodlight came on at 17:30, before the window: only 20:00-22:00 counts.
    assert outputs[("workshop", "floodlight")] == (7200.0, 7200.0, 1)
    # Wipes and washes: every ON to its OFF in the plans, none of them overlapping.
    spells = _spells(compiled)
    for (camera, number), found in spells.items():
        name = bundle.site.cameras[camera].aux_name(number)
        if name not in ("wiper", "wash"):
            continue
        inside = [(a, b) for a, b in found if a < END and b > START]
        lengths = [(min(b, END) - max(a, START)).total_seconds() for a, b in inside]
        assert all(
            b1 <= a2 for (_, b1), (a2, _) in zip(sorted(inside), sorted(inside)[1:], strict=False)
        )
        assert outputs[(camera, name)] == (
            pytest.approx(sum(lengths)),
            max(lengths),
            len(inside),
        )
    # Twelve hourly 6 s wipes, and the wash cycle's wipe after its wash.
    on, longest, times = outputs[("gate", "wiper")]
    assert (times, longest) == (13, 6.0)
    assert 72 < on < 78


def test_the_summary_gives_the_busiest_second_of_the_bus(
    capsys: pytest.CaptureFixture[str], compiled: list[FrameSchedule]
) -> None:
    # Every frame on the line (a stop twice: the arbiter repeats stops), held back or not.
    times = sorted(
        row.due
        for row in rows(compiled, START, END)
        for _ in range(2 if isinstance(row.command.command, Stop) else 1)
    )
    counts = [bisect_left(times, t + timedelta(seconds=1)) - i for i, t in enumerate(times)]
    peak = max(counts)
    peak_at = times[counts.index(peak)]
    code, out = run(capsys, *WINDOW, "--json")
    assert code == 0
    (summary,) = [json.loads(line) for line in out.splitlines()]
    (bus,) = summary["buses"]
    assert (bus["bus"], bus["frames"], bus["peak_fps"]) == ("main", len(times), peak)
    assert datetime.fromisoformat(bus["peak_at"]) == peak_at
    assert bus["mean_fps"] == round(len(times) / 43_200, 6)
    assert bus["capacity_fps"] == 120
    code, out = run(capsys, *WINDOW)
    assert code == 0
    lines = out.splitlines()
    at = lines.index("bus main: 9600 8N1, up to 120 frames/s")
    assert lines[at + 1] == f"  {len(times):,} frames, mean {len(times) / 43_200:.3f} frames/s"
    at_ms = format_time(peak_at, ZONE, now=TODAY, precision="ms")
    assert lines[at + 2] == (
        f"  busiest second: {peak} frames/s ({100 * peak / 120:.0f}% of 120) at {at_ms}"
    )


def test_a_summary_of_one_camera_and_of_nothing(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    code, out = run(capsys, *WINDOW, "--camera", "car-park")
    assert code == 0
    lines = out.splitlines()
    assert re.match(r"[\d,]+ commands on car-park[,( ]", lines[1])
    assert [line for line in lines if line.endswith(" on main")] == ["car-park  #4 on main"]
    (tmp_path / "site.yaml").write_text(
        (ROOT / "tours" / "site.yaml").read_text(encoding="utf-8"), encoding="utf-8"
    )
    code, out = run(capsys, "tour", "preview", str(tmp_path), "--from", "2026-06-15T20:00")
    assert code == 0
    lines = out.splitlines()
    assert lines[0] == (
        "nothing runs from 2026-06-15 20:00:00.000 BST to 2026-06-15 21:00:00.000 BST"
    )
    assert lines[2:4] == ["gate  #1 on main", "  nothing runs"]
    assert "  busiest second: none (no frames)" in lines


def test_the_listing_is_there_with_list(capsys: pytest.CaptureFixture[str]) -> None:
    short = ("tour", "preview", "tours/", "--from", "2026-06-16T03:20", "--for", "10s")
    code, out = run(capsys, *short, "--camera", "gate", "--list", "--json")
    assert code == 0
    records = [json.loads(line) for line in out.splitlines()]
    assert records[0]["type"] == "command"
    assert (records[0]["source"], records[0]["command"]) == ("nightly-wash", "goto 20")


def test_plans_are_what_the_preview_summarises(
    bundle: Bundle, compiled: list[FrameSchedule]
) -> None:
    # The occurrences compiled here one by one are the preview's plans (those that run
    # in the window), so the figures above are of the same plans.
    assert [(p.source, p.start) for p in plans(bundle, START, END)] == [
        (p.source, p.start) for p in compiled if p.end > START or p.duration_s == 0
    ]
