"""The console's timeline picture: what drawing a day costs, and what it costs the tours.

1. Drawing: the site of ``bench/compile.py`` (96 cameras on one 9600 8N1 bus walking
   32 presets all day at a 15 s dwell, an hourly wiper sweep) drawn for one day as
   ``GET /timeline.svg`` draws it: compiled, drawn, the now line added. Printed: the
   first drawing (compile and draw apart), a kept one (the now line alone, the median
   of ``--repeat``), and the picture's size.
2. Bus timing: an engine in this process in real time on ``sim://`` with 96 cameras
   walking presets at a 1.5 s dwell (the site and engine of ``bench/soak.py``).
   Scheduled-frame lateness (frame start minus due time, tour frames, from the
   arbiter's events) for ``--seconds`` each:
     - quiet: nothing else runs;
     - apart: a thread of the engine's process asks for the 96-camera day over and
       over, never kept, each drawn in a process of its own as the engine draws it
       (the worst case: every request a new day or new definitions);
     - kept: ten requests a second for the kept picture (what consoles refreshing
       every minute cost once the day is drawn, many times over);
     - busy core: no drawing, but another process spinning at nice +10: what any
       competitor for the CPU costs on this host, against which to read "apart";
     - in process: the day drawn over and over on that thread itself (how it would
       be drawn without a process of its own). Last, because what it leaves in the
       heap weighs on whatever runs after it.

Run:  .venv/bin/python bench/console.py [--seconds 10] [--repeat 20] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

from compile import NOW, site_yaml, tours_yaml  # the compile bench beside this one
from soak import make_engine, pct, site_files  # and the soak bench

from scheduler.bus.events import BusEvent, SentFrame
from scheduler.bus.lanes import Lane
from scheduler.bus.pacing import LineFormat
from scheduler.engine.console import Drawings, day_span, draw_apart, draw_day, timeline_svg
from scheduler.engine.testing import TextSource
from scheduler.tour.model import Bundle
from scheduler.tour.svg import render_svg
from scheduler.tour.timeline import plans

CAMERAS = 96
DWELL_S = 1.5
PICTURES = ("apart", "kept", "in process")
SPIN = "import os\nos.nice(10)\nwhile True:\n    pass\n"


def bench_bundle() -> Bundle:
    return TextSource({"site.yaml": site_yaml(CAMERAS), "tours.yaml": tours_yaml()}).load().bundle


def drawing(repeat: int) -> dict[str, Any]:
    bundle = bench_bundle()
    day = NOW.date()
    start, end = day_span(day, bundle.site)
    t0 = time.perf_counter()
    compiled = plans(bundle, start, end)
    t1 = time.perf_counter()
    render_svg(bundle, compiled, start, end)
    t2 = time.perf_counter()
    kept = Drawings(draw=draw_day)
    now = NOW + timedelta(hours=13, minutes=17)
    t3 = time.perf_counter()
    first = timeline_svg(bundle, day, now, kept=kept)
    t4 = time.perf_counter()
    again = []
    for i in range(repeat):
        a = time.perf_counter()
        timeline_svg(bundle, day, now + timedelta(minutes=i), kept=kept)
        again.append(time.perf_counter() - a)
    return {
        "cameras": CAMERAS,
        "commands": sum(len(p.spans) for p in compiled),
        "compile_s": round(t1 - t0, 3),
        "draw_s": round(t2 - t1, 3),
        "first_s": round(t4 - t3, 3),
        "kept_ms": round(statistics.median(again) * 1000, 3),
        "svg_mb": round(len(first.encode()) / 1e6, 2),
        "drawn": kept.drawn,
    }


def timing(seconds: float) -> dict[str, Any]:
    lateness: list[float] = []
    guard = threading.Lock()

    def listen(event: BusEvent) -> None:
        if isinstance(event, SentFrame) and event.lane is Lane.SCHEDULED and event.copy == 1:
            with guard:
                lateness.append(event.lateness * 1000)

    bundle = bench_bundle()
    day = NOW.date()
    kept = Drawings(draw=draw_day)
    timeline_svg(bundle, day, NOW, kept=kept)  # drawn once, before the kept phase
    ways = {"in process": draw_day, "apart": draw_apart}

    def phase(work: str | None) -> dict[str, Any]:
        stop = threading.Event()
        done = [0]

        def draw() -> None:
            while not stop.is_set():
                if work == "kept":
                    timeline_svg(bundle, day, datetime.now(UTC), kept=kept)
                    stop.wait(0.1)
                else:
                    assert work is not None
                    timeline_svg(bundle, day, datetime.now(UTC), kept=Drawings(draw=ways[work]))
                done[0] += 1

        thread = threading.Thread(target=draw, daemon=True) if work in PICTURES else None
        with guard:
            lateness.clear()
        hog = subprocess.Popen([sys.executable, "-c", SPIN]) if work == "busy core" else None
        if thread is not None:
            thread.start()
        time.sleep(seconds)
        with guard:
            taken = list(lateness)
        stop.set()
        if thread is not None:
            thread.join()
        if hog is not None:
            hog.kill()
            hog.wait()
        return {
            "lateness_p50_ms": round(pct(taken, 50), 3),
            "lateness_p99_ms": round(pct(taken, 99), 3),
            "lateness_max_ms": round(max(taken, default=float("nan")), 3),
            "frames": len(taken),
            "pictures": done[0],
        }

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        port = f"sim://console-bench?addresses=1-{CAMERAS}"
        site_files(folder, port, CAMERAS, DWELL_S, open_now=True, seconds=3 * seconds + 30)
        engine, recorder = make_engine(folder)
        engine.start()
        try:
            engine.buses["main"].arbiter.add_listener(listen)
            # The start-up stops go out first and hold the first steps back.
            time.sleep(2 * CAMERAS / LineFormat().frames_per_second() + DWELL_S + 2.0)
            return {
                "seconds": seconds,
                # In process last: what it leaves in the heap must not weigh on the others.
                "quiet": phase(None),
                "apart": phase("apart"),
                "kept": phase("kept"),
                "busy core": phase("busy core"),
                "in process": phase("in process"),
            }
        finally:
            engine.stop()
            recorder.stop()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="each timing phase")
    parser.add_argument("--repeat", type=int, default=20, help="kept pictures timed")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    result = {"drawing": drawing(args.repeat), "timing": timing(args.seconds)}
    if args.json:
        print(json.dumps(result))
        return 0
    d = result["drawing"]
    print(f"day picture of {d['cameras']} cameras ({d['commands']:,} commands):")
    print(f"  compile {d['compile_s']:.2f} s + draw {d['draw_s']:.2f} s")
    print(f"  first request {d['first_s']:.2f} s, kept {d['kept_ms']:.2f} ms, {d['svg_mb']} MB")
    t = result["timing"]
    print(f"scheduled lateness, {CAMERAS} cameras at a {DWELL_S} s dwell, {t['seconds']:g} s each:")
    for name in ("quiet", "apart", "kept", "busy core", "in process"):
        p = t[name]
        extra = f", {p['pictures']} pictures" if name in PICTURES else ""
        print(
            f"  {name:10} p50 {p['lateness_p50_ms']:.3f} ms  p99 {p['lateness_p99_ms']:.3f} ms  "
            f"max {p['lateness_max_ms']:.3f} ms  ({p['frames']} frames{extra})"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
