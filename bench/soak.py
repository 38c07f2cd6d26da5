"""Soak benchmark: 96 cameras on one bus running short-dwell tours through the engine.

The whole engine runs in real time (system clock, its own threads, APScheduler, the
arbiter) against a pty. A separate reader process (so it competes for no interpreter
lock) reads the other side of the pty and stamps every frame with
``time.monotonic_ns``, the clock the engine paces on. Phases, in one run:

1. idle: the engine runs a site whose tour window is not open; CPU share of one core;
2. soak: every camera walks presets with a dwell of ``--dwell`` seconds, the cameras
   staggered evenly, for ``--seconds`` (60 by default). Printed: dwell-time error (the
   interval between a camera's consecutive go-tos as they arrive, against the plan),
   scheduled-frame lateness (frame start minus its due time, from the arbiter), bus
   utilisation, CPU per frame (the engine process, reader excluded) and RSS;
3. bare loop: the same frames, due at the same offsets, written to a second pty by a
   plain Python deadline loop (``time.sleep`` until due, paced at the frame time):
   the best this machine does without the engine, measured the same way.

Run:  .venv/bin/python bench/soak.py [--seconds 60] [--cameras 96] [--dwell 1.5] [--json]

Aim: lateness p99 under 2 ms and within 2x of the bare loop below 80 % bus
load, RSS under 100 MB, idle CPU near zero.

Long windows (``--long``): the engine joins a window in its middle, as a restart at
night does: 96 cameras in a 12 h window at a 10 s dwell, and in a 24 h window at a
1.5 s dwell (at 1 s, 96 cameras would ask 96 frames/s of a line that carries 80).
Printed per case: how long ``start()`` took and how long it held the engine lock, the
lock's hold times while it then runs (max, p99: every acquisition is timed), each
camera's first scheduled frame after the join (lateness p99, max; aim 5 ms), RSS, CPU
per frame over ``--seconds`` of play, and the bare loop on the same frames.

Run:  .venv/bin/python bench/soak.py --long [--seconds 30] [--json]
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import logging
import multiprocessing
import multiprocessing.connection
import os
import resource
import sys
import tempfile
import textwrap
import threading
import time
import tty
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

from bus import thread_cpu_s  # the single-bus bench beside this one

from scheduler.bus.events import BusEvent, SentFrame
from scheduler.bus.lanes import Lane
from scheduler.bus.pacing import LineFormat
from scheduler.bus.stats import percentile
from scheduler.clock import SystemClock
from scheduler.engine.buses import STARTUP_TAG
from scheduler.engine.recorder import Recorder, Records
from scheduler.engine.runtime import Engine, EngineOptions
from scheduler.engine.safety import MemoryJournal
from scheduler.engine.sources import FileSource
from scheduler.protocol import Frame, FrameReader, GotoPreset, decode
from scheduler.tour.calendar import active_at
from scheduler.tour.compiler import compile_occurrence
from scheduler.tour.loader import load_paths
from scheduler.tour.stream import stream_occurrence
from scheduler.tour.track import stream_tracks

TARGET_P99_MS = 2.0
TARGET_RATIO = 2.0
TARGET_RSS_MB = 100.0
PRESETS = (1, 2, 3, 4)


# --- the far side of the pty ------------------------------------------------------------


def _reader(fd: int, conn: multiprocessing.connection.Connection) -> None:
    """Child process: read until told to stop (or EIO); send back (ns, frame) pairs."""
    import select

    reader = FrameReader()
    out: list[tuple[int, bytes]] = []
    while True:
        ready, _, _ = select.select([fd, conn.fileno()], [], [], 1.0)
        if conn.fileno() in ready:
            break
        if fd not in ready:
            continue
        try:
            data = os.read(fd, 4096)
        except OSError:
            break
        at = time.monotonic_ns()
        for item in reader.feed(data):
            if isinstance(item, Frame):
                out.append((at, item.to_bytes()))
    conn.send(out)
    conn.close()


@dataclass
class Pty:
    master: int
    slave: int
    path: str

    @classmethod
    def open(cls) -> Pty:
        master, slave = os.openpty()
        tty.setraw(slave)
        tty.setraw(master)
        return cls(master, slave, os.ttyname(slave))

    def close(self) -> None:
        for fd in (self.master, self.slave):
            with contextlib.suppress(OSError):
                os.close(fd)


class Listener:
    """The far side of a pty in a child process."""

    def __init__(self, pty: Pty) -> None:
        ctx = multiprocessing.get_context("fork")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_reader, args=(pty.master, child), daemon=True)
        self._proc.start()

    def finish(self) -> list[tuple[float, Frame]]:
        self._conn.send("stop")
        frames = self._conn.recv()
        self._proc.join(5)
        return [(ns / 1e9, Frame.from_bytes(data)) for ns, data in frames]


# --- the site ------------------------------------------------------------------------------


def site_files(
    folder: Path,
    port: str,
    cameras: int,
    dwell: float,
    *,
    open_now: bool,
    seconds: float,
    window_h: float | None = None,
) -> None:
    now = datetime.now(UTC)
    if window_h is not None:
        # A window of ``window_h`` hours, joined in its middle (whole minutes, as the
        # schedule is written; 24 h is from a time to the same time).
        start = now - timedelta(hours=window_h / 2)
        end = start + timedelta(hours=window_h)
    elif open_now:
        # Open a minute ago, closing a few minutes after the soak: the plan the engine
        # holds is what a site with this dwell would hold for that long.
        start, end = now - timedelta(minutes=1), now + timedelta(seconds=seconds + 180)
    else:  # not open yet: nothing to run (idle)
        start, end = now + timedelta(hours=2), now + timedelta(hours=3)
    cams = "\n".join(f"    c{i}: {{address: {i}, home: 1}}" for i in range(1, cameras + 1))
    stagger_ms = int(dwell * 1000 / cameras)
    steps = ", ".join(f"{{goto: {p}}}" for p in PRESETS)
    text = textwrap.dedent(
        f"""\
        site:
          name: soak
          timezone: UTC
          location: {{latitude: 51.5, longitude: 0.0}}
          defaults: {{transit: 0s}}
          buses:
            main: {{port: "{port}"}}
          cameras:
        """
    )
    text += cams + "\n"
    text += textwrap.dedent(
        f"""\
        tours:
          walk:
            cameras: all
            schedule: {{window: {{from: "{start:%H:%M}", to: "{end:%H:%M}"}}}}
            dwell: {int(dwell * 1000)}ms
            stagger: {stagger_ms}ms
            end: stay
            steps: [{steps}]
        """
    )
    (folder / "site.yaml").write_text(text)


def make_engine(folder: Path) -> tuple[Engine, Recorder]:
    clock = SystemClock()
    recorder = Recorder(clock)
    recorder.start()
    engine = Engine(
        FileSource([folder]),
        clock=clock,
        journal=MemoryJournal(),
        records=Records(None, recorder, engine="soak"),
        options=EngineOptions(engine_id="soak", home_on_stop=False),
    )
    return engine, recorder


def cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def rss_mb() -> tuple[float, float]:
    """(current, peak) resident set size of this process in MB."""
    fields: dict[str, float] = {}
    with open("/proc/self/status", encoding="ascii") as status:
        for line in status:
            if line.startswith(("VmRSS:", "VmHWM:")):
                name, value, _unit = line.split()
                fields[name] = float(value) / 1024
    return fields.get("VmRSS:", float("nan")), fields.get("VmHWM:", float("nan"))


def pct(values: list[float], q: float) -> float:
    return percentile(values, q)


# --- phases ---------------------------------------------------------------------------------


def idle_phase(seconds: float, cameras: int, dwell: float) -> float:
    pty = Pty.open()
    with tempfile.TemporaryDirectory() as tmp:
        site_files(Path(tmp), pty.path, cameras, dwell, open_now=False, seconds=seconds)
        engine, recorder = make_engine(Path(tmp))
        engine.start()
        # The start-up stops go out first: two per camera, 1.6 s of line time for 96.
        time.sleep(2 * cameras / LineFormat().frames_per_second() + 1.0)
        before, t0 = cpu_s(), time.monotonic()
        time.sleep(seconds)
        share = (cpu_s() - before) / (time.monotonic() - t0)
        engine.stop()
        recorder.stop()
    pty.close()
    return share


@dataclass
class SoakResult:
    frames: int
    seconds: float
    lateness_ms: list[float]
    dwell_error_ms: list[float]
    utilisation: float
    cpu_per_frame_us: float
    engine_cpu_per_frame_us: float
    arbiter_cpu_per_frame_us: float
    rss_mb: float
    rss_peak_mb: float
    due: list[tuple[float, bytes]]  # (seconds after the soak start, frame) for the bare loop


class TourLateness:
    """A bus listener the benches share: each tour frame's lateness in ms, as the
    arbiter reports it (the first copy of each frame); :meth:`taken` hands over what
    came since it was last called."""

    def __init__(self) -> None:
        self._values: list[float] = []
        self._lock = threading.Lock()

    def __call__(self, event: BusEvent) -> None:
        if isinstance(event, SentFrame) and event.lane is Lane.SCHEDULED and event.copy == 1:
            with self._lock:
                self._values.append(event.lateness * 1000)

    def taken(self) -> list[float]:
        with self._lock:
            values, self._values = self._values, []
        return values


def soak_phase(seconds: float, cameras: int, dwell: float) -> SoakResult:
    pty = Pty.open()
    listener = Listener(pty)
    lateness: list[float] = []
    lock = threading.Lock()

    def listen(event: BusEvent) -> None:
        if isinstance(event, SentFrame) and event.lane is Lane.SCHEDULED and event.copy == 1:
            with lock:
                lateness.append(event.lateness)

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        site_files(folder, pty.path, cameras, dwell, open_now=True, seconds=seconds)
        bundle = load_paths([folder])
        engine, recorder = make_engine(folder)
        engine.start()
        unit = engine.buses["main"]
        unit.arbiter.add_listener(listen)
        # Settle: the start-up stops (two per camera, in the safety lane) go out first and
        # hold the first steps back; every camera then joins its tour at its next step.
        time.sleep(2 * cameras / LineFormat().frames_per_second() + dwell + 2.0)
        with lock:
            lateness.clear()
        frames0 = unit.arbiter.stats().frames_sent
        cpu0, t0, wall0 = cpu_s(), time.monotonic(), datetime.now(UTC)
        eng0, bus0 = thread_cpu_s("bbv-engine"), thread_cpu_s("bbv-bus")
        time.sleep(seconds)
        cpu1, t1 = cpu_s(), time.monotonic()
        eng1, bus1 = thread_cpu_s("bbv-engine"), thread_cpu_s("bbv-bus")
        frames = unit.arbiter.stats().frames_sent - frames0
        with lock:
            measured = list(lateness)  # not the frames held back by the shutdown's stops
        rss, peak = rss_mb()
        engine.stop()
        recorder.stop()
    received = listener.finish()
    pty.close()
    # Dwell error: consecutive go-tos of one camera, as they arrived, against the dwell.
    per_camera: dict[int, list[float]] = {}
    for at, frame in received:
        if t0 <= at <= t1 and isinstance(decode(frame), GotoPreset):
            per_camera.setdefault(frame.address, []).append(at)
    errors = [
        abs((b - a) - dwell) * 1000
        for times in per_camera.values()
        for a, b in itertools.pairwise(times)
    ]
    # The same frames for the bare loop: the compiled plan's commands due in the window.
    tour = bundle.tours["walk"]
    occ = active_at(tour.schedule, bundle.site.place, wall0)
    assert occ is not None
    plan = compile_occurrence(bundle.site, tour, occ)
    offset0 = (wall0 - plan.start).total_seconds()
    due = [
        (c.offset_s - offset0, Frame(c.address, *c.command.payload()).to_bytes())
        for c in plan.commands
        if 0 <= c.offset_s - offset0 < seconds
    ]
    frame_time = LineFormat().frame_time()
    return SoakResult(
        frames=frames,
        seconds=t1 - t0,
        lateness_ms=[x * 1000 for x in measured],
        dwell_error_ms=errors,
        utilisation=frames * frame_time / (t1 - t0),
        cpu_per_frame_us=(cpu1 - cpu0) / max(1, frames) * 1e6,
        engine_cpu_per_frame_us=(eng1 - eng0) / max(1, frames) * 1e6,
        arbiter_cpu_per_frame_us=(bus1 - bus0) / max(1, frames) * 1e6,
        rss_mb=rss,
        rss_peak_mb=peak,
        due=due,
    )


def bare_loop(due: list[tuple[float, bytes]]) -> list[float]:
    """Write the frames at their due times, paced at the frame time; lateness in ms."""
    pty = Pty.open()
    listener = Listener(pty)
    fd = os.open(pty.path, os.O_RDWR | os.O_NOCTTY)
    frame_time = LineFormat().frame_time()
    start = time.monotonic() + 0.5
    lateness: list[float] = []
    free = start
    for offset, data in due:
        not_before = start + offset
        deadline = max(not_before, free)
        remaining = deadline - time.monotonic()
        if remaining > 0:
            time.sleep(remaining)
        began = time.monotonic()
        os.write(fd, data)
        free = max(began, deadline) + frame_time
        lateness.append((began - not_before) * 1000)
    os.close(fd)
    listener.finish()
    pty.close()
    return lateness


# --- long windows -------------------------------------------------------------------------


class TimedLock:
    """An RLock that times every outermost hold (the engine's lock, measured)."""

    def __init__(self) -> None:
        self._lock = threading.RLock()
        self._local = threading.local()
        self.holds: list[float] = []

    def acquire(self, blocking: bool = True, timeout: float = -1) -> bool:
        got = self._lock.acquire(blocking, timeout)
        if got:
            depth = getattr(self._local, "depth", 0)
            if depth == 0:
                self._local.since = time.perf_counter()
            self._local.depth = depth + 1
        return got

    def release(self) -> None:
        self._local.depth -= 1
        if self._local.depth == 0:
            self.holds.append(time.perf_counter() - self._local.since)
        self._lock.release()

    def __enter__(self) -> bool:
        return self.acquire()

    def __exit__(self, *_exc: object) -> None:
        self.release()

    def take(self) -> list[float]:
        out, self.holds = self.holds, []
        return out


@dataclass
class LongResult:
    window_h: float
    dwell_s: float
    start_s: float
    start_lock_max_ms: float
    restart_first_ms: list[float]
    reload_s: float
    reload_lock_max_ms: float
    lock_max_ms: float
    lock_p99_ms: float
    lock_holds: int
    first_late_ms: list[float]
    lateness_ms: list[float]
    frames: int
    seconds: float
    cpu_per_frame_us: float
    rss_mb: float
    rss_peak_mb: float
    bare_ms: list[float]


def long_phase(window_h: float, dwell: float, cameras: int, seconds: float) -> LongResult:
    frame_time = LineFormat().frame_time()
    pty = Pty.open()
    listener = Listener(pty)
    first: dict[int, float] = {}
    lateness: list[float] = []
    guard = threading.Lock()

    stops_left = [0.0]  # when the last start-up stop had left the wire

    def listen(event: BusEvent) -> None:
        if not isinstance(event, SentFrame):
            return
        if event.tag == STARTUP_TAG:
            stops_left[0] = max(stops_left[0], event.at_monotonic + frame_time)
        elif event.lane is Lane.SCHEDULED and event.copy == 1:
            with guard:
                due = event.at_monotonic - event.lateness
                # A frame due while the start-up stops still held the line waits for
                # them by design; a join is judged by the first frame due after them.
                if due >= stops_left[0]:
                    first.setdefault(event.address, event.lateness)
                lateness.append(event.lateness)

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        site_files(
            folder, pty.path, cameras, dwell, open_now=True, seconds=seconds, window_h=window_h
        )
        bundle = load_paths([folder])
        engine, recorder = make_engine(folder)
        timed = TimedLock()
        engine._lock = timed  # type: ignore[assignment]
        t0 = time.perf_counter()
        engine.start()
        start_s = time.perf_counter() - t0
        start_holds = timed.take()
        unit = engine.buses["main"]
        unit.arbiter.add_listener(listen)
        # A restart joins behind its start-up stops (two a camera, on the line first).
        time.sleep(2 * cameras / LineFormat().frames_per_second() + dwell + 1.0)
        with guard:
            restart_first = list(first.values())
        # A join without them: the tour taken away and applied again, mid-window.
        site_text = (folder / "site.yaml").read_text()
        head, tours = site_text.split("tours:\n", 1)
        (folder / "site.yaml").write_text(head)
        engine.reload()
        time.sleep(1.0)
        with guard:
            first.clear()
            stops_left[0] = 0.0
        (folder / "tours.yaml").write_text("tours:\n" + tours)
        timed.take()
        t0 = time.perf_counter()
        engine.reload()
        reload_s = time.perf_counter() - t0
        reload_holds = timed.take()
        time.sleep(dwell + 1.0)
        timed.take()
        with guard:
            lateness.clear()
            rejoin_first = list(first.values())
        frames0 = unit.arbiter.stats().frames_sent
        cpu0, m0, wall0 = cpu_s(), time.monotonic(), datetime.now(UTC)
        time.sleep(seconds)
        cpu1, m1 = cpu_s(), time.monotonic()
        frames = unit.arbiter.stats().frames_sent - frames0
        holds = timed.take()
        with guard:
            measured = list(lateness)
        rss, peak = rss_mb()
        engine.stop()
        recorder.stop()
    listener.finish()
    pty.close()
    # The bare loop on the frames due in the measured stretch, from the same plan.
    tour = bundle.tours["walk"]
    occ = active_at(tour.schedule, bundle.site.place, wall0)
    assert occ is not None
    offset0 = round((wall0 - occ.start).total_seconds() * 1000)
    due: list[tuple[float, bytes]] = []
    for track in stream_tracks(stream_occurrence(bundle.site, tour, occ)).values():
        track.cover(offset0)
        while True:
            for row in track.events:
                if offset0 <= row[0] < offset0 + seconds * 1000:
                    command = track.command(row)
                    frame = Frame(track.address, *command.payload()).to_bytes()
                    due.append(((row[0] - offset0) / 1000, frame))
            if track.exhausted or (track.times and track.times[-1] >= offset0 + seconds * 1000):
                break
            track.drop(len(track.events), 0)
            track.more()
    due.sort(key=lambda item: item[0])
    bare = bare_loop(due)
    return LongResult(
        window_h=window_h,
        dwell_s=dwell,
        start_s=start_s,
        start_lock_max_ms=max(start_holds, default=0.0) * 1000,
        restart_first_ms=[x * 1000 for x in restart_first],
        reload_s=reload_s,
        reload_lock_max_ms=max(reload_holds, default=0.0) * 1000,
        lock_max_ms=max(holds, default=0.0) * 1000,
        lock_p99_ms=pct(holds, 99) * 1000,
        lock_holds=len(holds),
        first_late_ms=[x * 1000 for x in rejoin_first],
        lateness_ms=[x * 1000 for x in measured],
        frames=frames,
        seconds=m1 - m0,
        cpu_per_frame_us=(cpu1 - cpu0) / max(1, frames) * 1e6,
        rss_mb=rss,
        rss_peak_mb=peak,
        bare_ms=bare,
    )


LONG_CASES = ((12.0, 10.0), (24.0, 1.5))
TARGET_FIRST_P99_MS = 5.0


def long_main(seconds: float, cameras: int, as_json: bool) -> int:
    results = []
    for window_h, dwell in LONG_CASES:
        r = long_phase(window_h, dwell, cameras, seconds)
        item: dict[str, Any] = {
            "window_h": window_h,
            "dwell_s": dwell,
            "cameras": cameras,
            "start_s": round(r.start_s, 3),
            "start_lock_max_ms": round(r.start_lock_max_ms, 3),
            "restart_first_frame_lateness_ms": {
                "p50": round(pct(r.restart_first_ms, 50), 3),
                "p99": round(pct(r.restart_first_ms, 99), 3),
                "cameras": len(r.restart_first_ms),
            },
            "reload_s": round(r.reload_s, 3),
            "reload_lock_max_ms": round(r.reload_lock_max_ms, 3),
            "lock_hold_ms": {
                "max": round(r.lock_max_ms, 3),
                "p99": round(r.lock_p99_ms, 3),
                "n": r.lock_holds,
            },
            "first_frame_lateness_ms": {
                "p99": round(pct(r.first_late_ms, 99), 3),
                "max": round(max(r.first_late_ms, default=float("nan")), 3),
                "cameras": len(r.first_late_ms),
            },
            "lateness_ms": {
                "p50": round(pct(r.lateness_ms, 50), 3),
                "p99": round(pct(r.lateness_ms, 99), 3),
                "n": len(r.lateness_ms),
            },
            "bare_loop_lateness_ms": {
                "p50": round(pct(r.bare_ms, 50), 3),
                "p99": round(pct(r.bare_ms, 99), 3),
                "n": len(r.bare_ms),
            },
            "frames_per_s": round(r.frames / r.seconds, 1),
            "cpu_per_frame_us": round(r.cpu_per_frame_us, 1),
            "rss_mb": round(r.rss_mb, 1),
            "rss_peak_mb": round(r.rss_peak_mb, 1),
            "first_frame_p99_within_5_ms": pct(r.first_late_ms, 99) <= TARGET_FIRST_P99_MS,
        }
        results.append(item)
        if as_json:
            continue
        late, bare = item["lateness_ms"], item["bare_loop_lateness_ms"]
        lock, joined = item["lock_hold_ms"], item["first_frame_lateness_ms"]
        print(
            f"long window: {cameras} cameras, {window_h:g} h at a {dwell:g} s dwell, joined mid-way"
        )
        print(
            f"  start         {r.start_s:.3f} s, lock held at most "
            f"{r.start_lock_max_ms:.2f} ms of it"
        )
        restart = item["restart_first_frame_lateness_ms"]
        print(
            f"  restart       first frames due after the start-up stops: p50 "
            f"{restart['p50']:.1f} ms, p99 {restart['p99']:.1f} ms late (the stops' backlog)"
        )
        print(
            f"  re-applied    reload {r.reload_s:.3f} s, lock held at most "
            f"{r.reload_lock_max_ms:.2f} ms of it"
        )
        print(
            f"  lock holds    max {lock['max']:.3f} ms   p99 {lock['p99']:.3f} ms   ({lock['n']}), "
            "playing"
        )
        print(
            f"  first frames  p99 {joined['p99']:.3f} ms   max {joined['max']:.3f} ms late, "
            "after the re-apply "
            f"({joined['cameras']} cameras)"
        )
        print(f"  lateness      p50 {late['p50']:.3f} ms   p99 {late['p99']:.3f} ms")
        print(f"  bare loop     p50 {bare['p50']:.3f} ms   p99 {bare['p99']:.3f} ms")
        print(
            f"  frames        {item['frames_per_s']}/s, CPU per frame "
            f"{item['cpu_per_frame_us']:.0f} us, RSS {r.rss_mb:.1f} MB (peak {r.rss_peak_mb:.1f})"
        )
    if as_json:
        print(json.dumps(results, sort_keys=True))
    return 0


# --- report ---------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--seconds", type=float, default=60.0, help="soak length (60)")
    parser.add_argument("--cameras", type=int, default=96, help="cameras on the bus (96)")
    parser.add_argument("--dwell", type=float, default=1.5, help="dwell per preset, s (1.5)")
    parser.add_argument("--idle", type=float, default=5.0, help="idle phase length, s (5)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--long", action="store_true", help="the long-window cases instead")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    if not 1 <= args.cameras <= 96:
        parser.error("--cameras must be 1-96")
    if args.long:
        return long_main(args.seconds, args.cameras, args.json)

    idle = idle_phase(args.idle, args.cameras, args.dwell)
    soak = soak_phase(args.seconds, args.cameras, args.dwell)
    bare = bare_loop(soak.due)
    late50, late99 = pct(soak.lateness_ms, 50), pct(soak.lateness_ms, 99)
    bare50, bare99 = pct(bare, 50), pct(bare, 99)
    ratio = late99 / bare99 if bare99 > 0 else float("inf")
    result: dict[str, Any] = {
        "cameras": args.cameras,
        "dwell_s": args.dwell,
        "seconds": round(soak.seconds, 2),
        "frames": soak.frames,
        "frames_per_s": round(soak.frames / soak.seconds, 1),
        "bus_utilisation": round(soak.utilisation, 3),
        "dwell_error_ms": {
            "p50": round(pct(soak.dwell_error_ms, 50), 3),
            "p99": round(pct(soak.dwell_error_ms, 99), 3),
            "n": len(soak.dwell_error_ms),
        },
        "lateness_ms": {
            "p50": round(late50, 3),
            "p99": round(late99, 3),
            "n": len(soak.lateness_ms),
        },
        "bare_loop_lateness_ms": {"p50": round(bare50, 3), "p99": round(bare99, 3), "n": len(bare)},
        "lateness_p99_over_bare_p99": round(ratio, 2),
        "cpu_per_frame_us": round(soak.cpu_per_frame_us, 1),
        "engine_thread_cpu_per_frame_us": round(soak.engine_cpu_per_frame_us, 1),
        "arbiter_thread_cpu_per_frame_us": round(soak.arbiter_cpu_per_frame_us, 1),
        "rss_mb": round(soak.rss_mb, 1),
        "rss_peak_mb": round(soak.rss_peak_mb, 1),
        "idle_cpu_share": round(idle, 4),
    }
    checks = {
        "lateness p99 < 2 ms": late99 < TARGET_P99_MS,
        "lateness p99 within 2x of the bare loop": ratio <= TARGET_RATIO,
        "RSS < 100 MB": soak.rss_peak_mb < TARGET_RSS_MB,
        "idle CPU < 1 % of a core": idle < 0.01,
    }
    result["aims_met"] = checks
    if args.json:
        print(json.dumps(result, sort_keys=True))
        return 0
    print(f"soak: {args.cameras} cameras, dwell {args.dwell} s, {soak.seconds:.1f} s real time")
    print(
        f"  frames        {soak.frames} ({soak.frames / soak.seconds:.1f}/s), "
        f"bus utilisation {soak.utilisation * 100:.1f} %"
    )
    err = result["dwell_error_ms"]
    print(
        f"  dwell error   p50 {err['p50']:.3f} ms   p99 {err['p99']:.3f} ms   ({err['n']} dwells)"
    )
    print(f"  lateness      p50 {late50:.3f} ms   p99 {late99:.3f} ms   (engine, scheduled lane)")
    print(f"  bare loop     p50 {bare50:.3f} ms   p99 {bare99:.3f} ms   (same frames, plain loop)")
    print(f"  ratio         engine p99 / bare p99 = {ratio:.2f}")
    print(
        f"  CPU per frame {soak.cpu_per_frame_us:.0f} us (engine thread "
        f"{soak.engine_cpu_per_frame_us:.0f} us, arbiter thread "
        f"{soak.arbiter_cpu_per_frame_us:.0f} us, the rest APScheduler, recorder, GC)"
    )
    print(f"  RSS           {soak.rss_mb:.1f} MB (peak {soak.rss_peak_mb:.1f} MB)")
    print(f"  idle CPU      {idle * 100:.2f} % of one core")
    for name, ok in checks.items():
        print(f"  {'ok  ' if ok else 'MISS'} {name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
