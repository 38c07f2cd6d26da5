"""Compile and check benchmark: a 96-camera site for a day, many tours, an over-commit.

Run:  .venv/bin/python bench/compile.py [--tours N] [--validate-tours N ...] [--repeat R]

1. Builds (in memory) a site with 96 cameras on one 9600 8N1 bus and one tour that
   walks all of them through 32 presets (15 s dwell, 3 s transit, jitter) all day,
   plus an hourly wiper sweep; then times, in one run:
     - validation: load + schema + references + the calendar checks (14-day overlap
       horizon, 1-day bus load), from midnight (the day's close is the range's end)
       and from 13:17 (the close falls inside it, where the bound cannot decide and
       the frames around it are counted);
     - compiling the day's occurrence (one plan of ~460,000 commands);
     - what the engine does instead before it plays the day: stream it and load each
       camera's first chunk, at midnight and moved on to 13:17 (a restart mid-day);
     - ``bbv tour preview --for 24h`` of the site, in-process (its summary: the
       listing of every command is behind ``--list``), and as a user runs it: the
       ``bbv`` command next to this interpreter in a new process, so its start and
       its imports count (wall clock, from start to exit).
2. Validates ``--validate-tours`` tours (default 5,000 and 10,000; each on one camera,
   2-8 presets, in one of the day's windows, none overlapping): the whole load from
   YAML, reading the YAML alone (with libyaml, and with PyYAML's Python parser, what
   a machine without libyaml uses), and the calendar checks alone.
3. Refuses an over-committed bus written dusk to dawn (16 cameras jogging 100 ms
   moves on one 9600 8N1 line), and prints the problem.
4. Compiles ``--tours`` different tours (each one camera, 2-32 presets, random
   options) for a one-hour window each and prints the time per tour.

Times are the best of ``--repeat`` runs (wall clock, ``time.perf_counter``) unless
said otherwise; peak memory is measured in a separate pass under ``tracemalloc``
(which slows Python down, so it is not timed).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import random
import shutil
import subprocess
import sys
import tempfile
import time
import tracemalloc
from collections.abc import Callable, Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import TypeVar

from scheduler.cli import main as bbv
from scheduler.errors import ValidationError
from scheduler.tour import yamlsource
from scheduler.tour.calendar import Occurrence
from scheduler.tour.checks import check_calendar
from scheduler.tour.compiler import FrameSchedule, compile_occurrence
from scheduler.tour.loader import load_texts
from scheduler.tour.model import Bundle, Tour
from scheduler.tour.stream import stream_occurrence
from scheduler.tour.track import stream_tracks
from scheduler.tour.yamlsource import parse_yaml

T = TypeVar("T")
NOW = datetime(2026, 3, 2, tzinfo=UTC)  # a Monday in winter time, Europe/London


def site_yaml(cameras: int) -> str:
    lines = [
        "site:",
        "  name: bench-96",
        "  timezone: Europe/London",
        "  location: {latitude: 51.5, longitude: -0.12}",
        "  buses:",
        "    main: {port: 'sim://main', baud: 9600, format: 8N1, address_gap: 80ms}",
        "  cameras:",
    ]
    for address in range(1, cameras + 1):
        lines.append(f"    cam{address:02d}: {{address: {address}, home: 1, wash_preset: 32}}")
    return "\n".join(lines) + "\n"


def tours_yaml() -> str:
    steps = "\n".join(f"      - goto: {p}" for p in range(1, 33))
    return f"""\
tours:
  all-day:
    cameras: all
    schedule: {{window: {{from: "00:00", to: "00:00"}}}}
    dwell: 15s
    jitter: 1s
    stagger: 250ms
    steps:
{steps}
jobs:
  wiper-sweep:
    cameras: all
    schedule: {{cron: "30 * * * *"}}
    stagger: 2s
    end: stay
    steps:
      - wiper: 4s
"""


def best(runs: int, work: Callable[[], T]) -> tuple[float, T]:
    """The fastest of ``runs`` timings of ``work`` and its last result.

    The previous run's result is dropped before the clock starts: freeing a day's
    plan (about 0.1 s for 460,000 rows) is not part of compiling the next one.
    """
    fastest = float("inf")
    result: T | None = None
    for _ in range(runs):
        result = None
        began = time.perf_counter()
        result = work()
        fastest = min(fastest, time.perf_counter() - began)
    assert result is not None
    return fastest, result


def peak_mib(work: Callable[[], object]) -> float:
    tracemalloc.start()
    try:
        work()
        return tracemalloc.get_traced_memory()[1] / 2**20
    finally:
        tracemalloc.stop()


def random_tours(count: int, bundle: Bundle) -> list[Tour]:
    rng = random.Random(20260302)
    names = list(bundle.site.cameras)
    tours = []
    for index in range(count):
        steps: list[dict[str, object]] = [
            {"goto": rng.randint(1, 32), "dwell": f"{rng.randint(5, 30)}s"}
            for _ in range(rng.randint(2, 32))
        ]
        if rng.random() < 0.3:
            steps.append({"move": rng.choice(["left", "right up", "in"]), "for": "2s"})
        if rng.random() < 0.2:
            steps.append({"patrol": rng.randint(1, 2), "for": "1m"})
        tours.append(
            Tour.model_validate(
                {
                    "name": f"t{index}",
                    "cameras": [rng.choice(names)],
                    "schedule": {"window": {"from": "22:00", "to": "23:00"}},
                    "random": rng.random() < 0.3,
                    "jitter": f"{rng.randint(0, 3)}s",
                    "steps": steps,
                }
            )
        )
    return tours


def many_tours_yaml(count: int, cameras: int = 96) -> str:
    """``count`` tours, each on one camera in a window of its own: a camera's day is
    cut into as many windows as it has tours (a minute apart), so none overlap."""
    rng = random.Random(20260302)
    per_camera = -(-count // cameras)
    slot = 1440 // per_camera
    lines = ["tours:"]
    for index in range(count):
        camera, turn = index % cameras + 1, index // cameras
        opens, closes = turn * slot, turn * slot + slot - 1
        lines += [
            f"  t{index}:",
            f"    cameras: [cam{camera:02d}]",
            f'    schedule: {{window: {{from: "{opens // 60:02d}:{opens % 60:02d}", '
            f'to: "{closes // 60:02d}:{closes % 60:02d}"}}}}',
            f"    jitter: {rng.randint(0, 3)}s",
            "    steps:",
        ]
        lines += [
            f"      - {{goto: {rng.randint(1, 32)}, dwell: {rng.randint(5, 30)}s}}"
            for _ in range(rng.randint(2, 8))
        ]
    return "\n".join(lines) + "\n"


def over_commit_yaml(cameras: int = 16) -> str:
    names = ", ".join(f"cam{n:02d}" for n in range(1, cameras + 1))
    return f"""\
tours:
  jog:
    cameras: [{names}]
    schedule: {{window: {{from: dusk, to: dawn}}}}
    end: stay
    steps:
      - move: left
        for: 100ms
      - wait: 100ms
"""


def refused(files: dict[str, str]) -> list[str]:
    try:
        load_texts(files, now=NOW)
    except ValidationError as err:
        return list(err.problems)
    return []


def preview(files: dict[str, str], *argv: str) -> str:
    with tempfile.TemporaryDirectory() as where:
        for name, text in files.items():
            (Path(where) / name).write_text(text, encoding="utf-8")
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            code = bbv(["tour", "preview", where, *argv])
        assert code == 0, out.getvalue()
        return out.getvalue()


def preview_from_shell(files: dict[str, str], *argv: str) -> str:
    """``bbv tour preview`` in a process of its own, as typed at a shell."""
    # The console script installed beside this interpreter, else the one on PATH.
    beside = Path(sys.executable).with_name("bbv")
    command = str(beside) if beside.exists() else shutil.which("bbv")
    assert command is not None, "no bbv command: install the project (pip install -e .)"
    with tempfile.TemporaryDirectory() as where:
        for name, text in files.items():
            (Path(where) / name).write_text(text, encoding="utf-8")
        done = subprocess.run(
            [command, "tour", "preview", where, *argv],
            capture_output=True,
            text=True,
            check=False,
        )
    assert done.returncode == 0, done.stderr
    return done.stdout


@contextlib.contextmanager
def _without_libyaml() -> Iterator[None]:
    fast = yamlsource._compose_c
    yamlsource._compose_c = None
    try:
        yield
    finally:
        yamlsource._compose_c = fast


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else "")
    parser.add_argument("--tours", type=int, default=10_000)
    parser.add_argument("--validate-tours", type=int, nargs="*", default=[5_000, 10_000])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()

    files = {"site.yaml": site_yaml(96), "tours.yaml": tours_yaml()}
    validate_s, bundle = best(args.repeat, lambda: load_texts(files, now=NOW))
    midday = NOW + timedelta(hours=13, minutes=17)
    midday_s, _ = best(args.repeat, lambda: load_texts(files, now=midday))
    tour = bundle.tours["all-day"]
    day = Occurrence(NOW, NOW + timedelta(days=1))
    compile_s, plan = best(args.repeat, lambda: compile_occurrence(bundle.site, tour, day))
    frames = len(plan.commands)
    print("96 cameras x 32-preset tour, one day (9600 8N1, one bus):")
    print(
        f"  validate from 00:00 (schema, references, 14 d overlaps, 1 d bus load): "
        f"{validate_s * 1000:8.1f} ms"
    )
    print(
        f"  validate from 13:17 (the close in range: frames counted around it): "
        f"{midday_s * 1000:8.1f} ms"
    )
    print(
        f"  compile one day:                                                      "
        f"{compile_s * 1000:8.1f} ms  ({frames:,} commands, {compile_s / frames * 1e6:.2f} us each)"
    )
    print(
        f"  validate + compile a day:                                             "
        f"{(validate_s + compile_s) * 1000:8.1f} ms"
    )
    print(
        f"  peak memory: validate {peak_mib(lambda: load_texts(files, now=NOW)):.1f} MiB, "
        f"compile a day {peak_mib(lambda: compile_occurrence(bundle.site, tour, day)):.1f} MiB"
    )

    def ready(at: datetime) -> int:
        # What the engine compiles before it plays: the stream's first chunk of every
        # camera, moved on to ``at`` (a restart in the middle of the day).
        tracks = stream_tracks(stream_occurrence(bundle.site, tour, day))
        offset = round((at - day.start).total_seconds() * 1000)
        for track in tracks.values():
            track.cover(offset)
        return sum(len(t.events) for t in tracks.values())

    ready_s, held = best(args.repeat, lambda: ready(NOW))
    midday_ready_s, _ = best(args.repeat, lambda: ready(midday))
    print(
        f"  the engine ready to play it (streamed: first chunks):                 "
        f"{ready_s * 1000:8.1f} ms  ({held:,} commands held)"
    )
    print(
        f"  validate + ready:                                                     "
        f"{(validate_s + ready_s) * 1000:8.1f} ms"
    )
    print(
        f"  the engine ready after a restart at 13:17 (streamed to there):        "
        f"{midday_ready_s * 1000:8.1f} ms"
    )
    span = ("--from", "2026-03-02", "--for", "24h")
    preview_s, text = best(args.repeat, lambda: preview(files, *span))
    print(
        f"  bbv tour preview --for 24h (in-process, summary):                      "
        f"{preview_s * 1000:8.1f} ms"
    )
    print("    " + text.splitlines()[0])
    shell_s, shell_text = best(args.repeat, lambda: preview_from_shell(files, *span))
    assert shell_text == text, "the preview differs from the shell"
    print(
        f"  bbv tour preview --for 24h (from the shell: a new process, wall time): "
        f"{shell_s * 1000:8.1f} ms"
    )

    for count in args.validate_tours:
        many = {"site.yaml": site_yaml(96), "tours.yaml": many_tours_yaml(count)}
        began = time.perf_counter()
        loaded = load_texts(many, now=NOW)
        whole_s = time.perf_counter() - began
        checks_s, found = best(args.repeat, lambda: check_calendar(loaded, NOW))  # noqa: B023
        assert not found, found[:3]
        text = many["tours.yaml"]
        read_s, _ = best(args.repeat, lambda: parse_yaml(text))  # noqa: B023
        with _without_libyaml():
            python_s, _ = best(1, lambda: parse_yaml(text))  # noqa: B023
        print(f"{count:,} tours (one camera each, 2-8 presets, windows that do not overlap):")
        print(f"  validate from YAML (once):                              {whole_s:8.2f} s")
        print(f"  read the YAML alone, libyaml:                           {read_s:8.2f} s")
        print(f"  read the YAML alone, Python parser (once):              {python_s:8.2f} s")
        print(f"  the calendar checks alone (overlaps, relays, bus load): {checks_s:8.2f} s")

    over = {"site.yaml": site_yaml(16), "tours.yaml": over_commit_yaml(16)}
    began_cpu = time.process_time()
    refuse_s, lines = best(args.repeat, lambda: refused(over))
    cpu = (time.process_time() - began_cpu) / args.repeat
    assert lines, "the over-commit was accepted"
    print("16 cameras jogging dusk to dawn on one 9600 8N1 line (an over-commit):")
    print(f"  refused in {refuse_s * 1000:.1f} ms ({cpu * 1000:.1f} ms of CPU a run, mean):")
    print(f"    {lines[0]}")

    tours = random_tours(args.tours, bundle)
    hour = Occurrence(NOW + timedelta(hours=22), NOW + timedelta(hours=23))

    def compile_all() -> list[FrameSchedule]:
        return [compile_occurrence(bundle.site, t, hour) for t in tours]

    many_s, compiled = best(args.repeat, compile_all)
    commands = sum(len(p.commands) for p in compiled)
    print(f"{args.tours:,} tours (one camera, 2-32 presets, one-hour window each):")
    print(
        f"  compile all: {many_s * 1000:.1f} ms, {many_s / args.tours * 1e6:.1f} us per tour "
        f"({commands / args.tours:.0f} commands per tour on average)"
    )
    print(f"  peak memory holding all plans: {peak_mib(compile_all):.1f} MiB")


if __name__ == "__main__":
    main()
