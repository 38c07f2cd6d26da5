"""Compile benchmark: a 96-camera site for a day, and 10,000 tours.

Run:  .venv/bin/python bench/compile.py [--tours N] [--repeat R]

1. Builds (in memory) a site with 96 cameras on one 9600 8N1 bus and one tour that
   walks all of them through 32 presets (15 s dwell, 3 s transit, jitter) all day,
   plus an hourly wiper sweep; then times, in one run:
     - validation: load + schema + references + the calendar checks (14-day overlap
       horizon, 1-day bus load by compiling every plan);
     - compiling the day's occurrence (one plan of ~460,000 commands).
2. Compiles 10,000 different tours (each one camera, 2-32 presets, random options)
   for a one-hour window each and prints the time per tour.

Times are the best of ``--repeat`` runs (wall clock, ``time.perf_counter``); peak
memory is measured in a separate pass under ``tracemalloc`` (which slows Python
down, so it is not timed).
"""

from __future__ import annotations

import argparse
import random
import time
import tracemalloc
from collections.abc import Callable
from datetime import UTC, datetime, timedelta
from typing import TypeVar

from scheduler.tour.calendar import Occurrence
from scheduler.tour.compiler import FrameSchedule, compile_occurrence
from scheduler.tour.loader import load_texts
from scheduler.tour.model import Bundle, Tour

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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else "")
    parser.add_argument("--tours", type=int, default=10_000)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()

    files = {"site.yaml": site_yaml(96), "tours.yaml": tours_yaml()}
    validate_s, bundle = best(args.repeat, lambda: load_texts(files, now=NOW))
    tour = bundle.tours["all-day"]
    day = Occurrence(NOW, NOW + timedelta(days=1))
    compile_s, plan = best(args.repeat, lambda: compile_occurrence(bundle.site, tour, day))
    frames = len(plan.commands)
    print("96 cameras x 32-preset tour, one day (9600 8N1, one bus):")
    print(
        f"  validate (schema, references, 14 d overlaps, 1 d bus load): {validate_s * 1000:8.1f} ms"
    )
    print(
        f"  compile one day:                                            {compile_s * 1000:8.1f} ms"
        f"  ({frames:,} commands, {compile_s / frames * 1e6:.2f} us each)"
    )
    print(
        f"  validate + compile a day:                                   "
        f"{(validate_s + compile_s) * 1000:8.1f} ms"
    )
    print(
        f"  peak memory: validate {peak_mib(lambda: load_texts(files, now=NOW)):.1f} MiB, "
        f"compile a day {peak_mib(lambda: compile_occurrence(bundle.site, tour, day)):.1f} MiB"
    )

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
