"""Many buses from one process: 1, 4 and 16 saturated lines on ptys, and what they cost.

Each bus is a :class:`BusArbiter` writing to its own pty at 9600 8N1 (120 frames/s);
one producer thread keeps every bus's scheduled lane busy, as an engine thread would:
every 5 ms it tops each bus up to 6 queued frames (50 ms of its line), a few
submissions a bus, as an engine's runners submit a few steps at a time
(``--feed-every 0.25 --depth 256`` fills the queues in bursts of hundreds of frames
instead, each holding the interpreter lock for 10-16 ms). The time each of its
batches took is reported. A separate reader process (so that it competes for no
interpreter lock) reads every pty and stamps each chunk with ``time.monotonic_ns``.

Per bus it reports the throughput ratio (frames/s over the line limit) from the
arbiter's own starts and from the reader's stamps, and the smallest start-to-start
spacing the arbiter booked, and where the line's time went (frame times lost to frames
a little late and to stalls, and made up at the spacing floor); for the process, the
CPU time it used while saturated as a share of one core, and that CPU per frame sent.
With ``--load`` a busy process started by the bench keeps the other core loaded
meanwhile.

Each count is then run again as a bare loop, the floor the arbiters are measured
against on the same machine in the same minute: one thread writes a ready frame to
every pty when its line allows, by the same pacing arithmetic (:mod:`scheduler.bus.
pacing`) and the same learned lead and bounded spin (:mod:`scheduler.bus.waker`), with
no queue, no decision, no producer and no events (``--no-bare`` skips it).

Run:  .venv/bin/python bench/multibus.py [--buses 1,4,16] [--duration 10] [--load]
                                        [--own-threads] [--no-bare] [--json]
                                        [--feed-every 0.005] [--depth 6]
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import multiprocessing
import multiprocessing.connection
import os
import selectors
import sys
import threading
import time
import tty
from contextlib import ExitStack
from dataclasses import dataclass, field
from typing import Any

from bus import _busy, _traffic  # the single-bus bench beside this one

from scheduler.bus import pacing
from scheduler.bus.arbiter import BusArbiter
from scheduler.bus.events import BusEvent, SentFrame
from scheduler.bus.lanes import Lane
from scheduler.bus.pacer import tune_thread
from scheduler.bus.pacing import LineFormat
from scheduler.bus.stats import percentile
from scheduler.bus.waker import WRITE_GUARD, WakeTuner
from scheduler.errors import QueueFullError
from scheduler.protocol import FrameReader, Garbage, encode

TARGET_THROUGHPUT = 0.99
TARGET_CPU_16 = 0.25  # share of one core for 16 buses


def _reader(
    masters: list[int], slaves: list[int], conn: multiprocessing.connection.Connection
) -> None:
    """Child process: read every pty until each device side closes; send back per bus
    the time each frame was complete."""
    for slave in slaves:
        os.close(slave)
    selector = selectors.DefaultSelector()
    for index, fd in enumerate(masters):
        selector.register(fd, selectors.EVENT_READ, index)
    readers = [FrameReader() for _ in masters]
    stamps: list[list[float]] = [[] for _ in masters]
    garbage = [0] * len(masters)
    open_count = len(masters)
    while open_count:
        for key, _ in selector.select():
            index = key.data
            try:
                data = os.read(key.fd, 4096)
            except OSError:
                data = b""
            if not data:
                selector.unregister(key.fd)
                open_count -= 1
                continue
            now = time.monotonic_ns() / 1e9
            for item in readers[index].feed(data):
                if isinstance(item, Garbage):
                    garbage[index] += len(item.data)
                else:
                    stamps[index].append(now)
    conn.send((stamps, garbage))
    conn.close()


@dataclass
class Feed:
    """How the producer feeds the lines, and how long each of its batches took."""

    every: float
    depth: int
    batches: list[float] = field(default_factory=list)


def _produce(
    buses: list[BusArbiter],
    sent: list[list[float]],
    feed: Feed,
    until: float,
    halt: threading.Event,
) -> None:
    # Wake every ``feed.every`` seconds and top each bus up to ``feed.depth`` queued
    # frames, as an engine's runners submit a few steps at a time: the lines stay
    # saturated, and no batch holds the interpreter lock for long.
    traffic = _traffic(6)
    submitted = [0] * len(buses)
    while time.monotonic() < until and not halt.is_set():
        began = time.perf_counter()
        for index, bus in enumerate(buses):
            try:
                for _ in range(feed.depth - (submitted[index] - len(sent[index]))):
                    address, command = traffic[submitted[index] % len(traffic)]
                    bus.submit(address, command, lane=Lane.SCHEDULED, block=False, coalesce=False)
                    submitted[index] += 1
            except QueueFullError:
                pass
        feed.batches.append(time.perf_counter() - began)
        halt.wait(feed.every)


def _bare_loop(fds: list[int], fmt: LineFormat, until: float) -> list[list[float]]:
    """Write a frame to every line as soon as its pace allows until ``until``, as the
    arbiters do but with nothing else to do; each line's write starts."""
    tune_thread()
    slot, slack = fmt.frame_time(), pacing.DEFAULT_SLACK
    tolerance = slack * slot
    frames = [encode(address, command).to_bytes() for address, command in _traffic(6)]
    tuner = WakeTuner(learn=True)
    count = len(fds)
    due: list[float | None] = [None] * count
    last: list[float | None] = [None] * count
    starts: list[list[float]] = [[] for _ in fds]
    aimed = False
    while True:
        now = time.monotonic()
        if now >= until:
            return starts
        slots = [pacing.next_slot(due[i], last[i], slot, slack) for i in range(count)]
        # As the shared pacer does: every line whose step has come (a lead before its
        # slot, or within the join after that), written in the order of their slots.
        horizon = now + tuner.lead + tuner.join
        batch = sorted(
            (s.target, s.earliest, i) for i, s in enumerate(slots) if s.target <= horizon
        )
        if batch:
            if aimed:
                tuner.ready(batch[0][0] - time.monotonic())
            aimed = False
            for _, earliest, i in batch:
                while time.monotonic() < earliest + WRITE_GUARD:
                    pass
                began = time.monotonic()
                os.write(fds[i], frames[len(starts[i]) % len(frames)])
                planned = pacing.planned_start(due[i], -math.inf, began, tolerance, slot)
                due[i] = pacing.next_due(planned, began, slot)
                last[i] = began
                starts[i].append(began)
            continue
        soonest = min(s.target for s in slots)
        step_at = tuner.step_at(soonest, soonest)
        assert step_at is not None
        timeout = step_at - time.monotonic()
        aimed = timeout > 0
        if aimed:
            time.sleep(timeout)


def _ptys_read_elsewhere(
    count: int,
) -> tuple[list[tuple[int, int]], multiprocessing.connection.Connection, Any]:
    """``count`` ptys whose device sides a reader process (:func:`_reader`) reads: the
    pairs (this process keeps the slaves), the pipe its stamps come back on, the child."""
    pairs = [os.openpty() for _ in range(count)]
    masters = [m for m, _ in pairs]
    parent_end, child_end = multiprocessing.Pipe(duplex=False)
    child = multiprocessing.get_context("fork").Process(
        target=_reader, args=(masters, [s for _, s in pairs], child_end), daemon=True
    )
    child.start()
    for master in masters:
        os.close(master)
    return pairs, parent_end, child


def _run_bare(count: int, duration: float, fmt: LineFormat) -> dict[str, Any]:
    pairs, parent_end, child = _ptys_read_elsewhere(count)
    fds = []
    for _, slave in pairs:
        tty.setraw(slave)  # as pyserial opens a port: bytes pass unchanged
        os.set_blocking(slave, False)
        fds.append(slave)
    begin = time.monotonic()
    cpu0 = time.process_time()
    starts = _bare_loop(fds, fmt, begin + duration)
    cpu1, wall1 = time.process_time(), time.monotonic()
    for fd in fds:
        os.close(fd)
    parent_end.recv() if parent_end.poll(10) else None
    child.join(5)
    wall0 = begin + 0.5  # measured from the same point as the arbiters
    limit = fmt.frames_per_second()
    ratios = [_rate([t for t in line if wall0 <= t <= wall1]) / limit for line in starts]
    frames = sum(len(line) for line in starts)
    return {
        "throughput_min": min(ratios),
        "throughput_mean": sum(ratios) / count,
        "cpu_share_of_a_core": (cpu1 - cpu0) / (wall1 - begin),
        "cpu_per_frame_us": (cpu1 - cpu0) / frames * 1e6 if frames else math.nan,
    }


def _rate(times: list[float]) -> float:
    return (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 else math.nan


def _run(
    count: int, duration: float, fmt: LineFormat, feed: Feed, *, own_threads: bool
) -> dict[str, Any]:
    pairs, parent_end, child = _ptys_read_elsewhere(count)
    paths = [os.ttyname(s) for _, s in pairs]
    sent: list[list[float]] = [[] for _ in range(count)]

    def listener(index: int) -> Any:
        def listen(event: BusEvent) -> None:
            if isinstance(event, SentFrame):
                sent[index].append(event.at_monotonic)

        return listen

    with ExitStack() as stack:
        buses = []
        for index, path in enumerate(paths):
            bus = BusArbiter(path, fmt, capacity=256, pacer=False if own_threads else None)
            bus.add_listener(listener(index))
            buses.append(stack.enter_context(bus))
        halt = threading.Event()
        begin = time.monotonic()
        until = begin + duration
        producer = threading.Thread(target=_produce, args=(buses, sent, feed, until, halt))
        producer.start()
        time.sleep(0.5)  # the lanes fill and every line is busy: measure from here
        cpu0, wall0 = time.process_time(), time.monotonic()
        frames0 = sum(len(s) for s in sent)
        producer.join()
        cpu1, wall1 = time.process_time(), time.monotonic()
        frames1 = sum(len(s) for s in sent)
        pacing = sorted({bus.pacing.value for bus in buses})
        threads = sorted({"shared" if bus.shared else "own" for bus in buses})
        rss = _rss_mb()
        thread_count = threading.active_count()
        for bus in buses:
            bus.close(drain=False)
    for _, slave in pairs:
        os.close(slave)
    stamps, garbage = parent_end.recv() if parent_end.poll(10) else ([[]] * count, [0] * count)
    child.join(5)

    limit = fmt.frames_per_second()
    ft = fmt.frame_time()
    own_ratios, reader_ratios, min_spacing = [], [], []
    # Where the line's time went: every gap over a frame time is lost time, made up
    # (up to the pacing's slack) by gaps under it. Stalls (a gap of 1.2 frame times
    # and more) are the thread held up; the rest, frames a little late.
    late = stalled = made_up = 0.0
    stalls = 0
    for index in range(count):
        window = [t for t in sent[index] if wall0 <= t <= wall1]
        own_ratios.append(_rate(window) / limit)
        wire = [t for t in stamps[index] if wall0 <= t <= wall1]
        reader_ratios.append(_rate(wire) / limit)
        gaps = [(b - a) / ft for a, b in itertools.pairwise(window)]
        min_spacing.append(min(gaps) if gaps else math.nan)
        for gap in gaps:
            if gap < 1.0:
                made_up += 1.0 - gap
            elif gap < 1.2:
                late += gap - 1.0
            else:
                stalled += gap - 1.0
                stalls += 1
    frames = frames1 - frames0
    cpu = cpu1 - cpu0
    wall = wall1 - wall0
    return {
        "buses": count,
        "pacing": pacing,
        "threads": threads,
        "measured_s": wall,
        "frames": frames,
        "frames_per_s": frames / wall,
        "throughput_ratio": {
            "arbiter_min": min(own_ratios),
            "arbiter_mean": sum(own_ratios) / count,
            "reader_min": min(reader_ratios),
            "reader_mean": sum(reader_ratios) / count,
        },
        "min_spacing_frame_times": min(min_spacing),
        "per_bus_frame_times": {
            "lost_late": late / count,
            "lost_to_stalls": stalled / count,
            "stalls": stalls / count,
            "made_up": made_up / count,
        },
        "garbage_bytes": sum(garbage),
        "cpu_share_of_a_core": cpu / wall,
        "cpu_per_frame_us": cpu / frames * 1e6 if frames else math.nan,
        "rss_mb": rss,
        "threads_alive": thread_count,
        "feed": {
            "every_s": feed.every,
            "depth": feed.depth,
            "batch_ms_p50": percentile(feed.batches, 50) * 1e3,
            "batch_ms_max": max(feed.batches, default=math.nan) * 1e3,
        },
    }


def _rss_mb() -> float:
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return math.nan


def _report(results: list[dict[str, Any]], loaded: bool) -> None:
    print(
        "many buses from one process over ptys, 9600 8N1 (limit 120 frames/s a bus)"
        + (", other core loaded by a busy process" if loaded else "")
    )
    print(
        f"{'buses':>5}  {'frames/s':>8}  {'thru min/mean (arbiter)':>24}  "
        f"{'thru min/mean (reader)':>23}  {'min gap':>7}  {'CPU':>6}  {'CPU/frame':>9}  pacing"
    )
    for r in results:
        t = r["throughput_ratio"]
        print(
            f"{r['buses']:>5}  {r['frames_per_s']:>8.1f}  "
            f"{t['arbiter_min']:>11.4f} / {t['arbiter_mean']:.4f}  "
            f"{t['reader_min']:>10.4f} / {t['reader_mean']:.4f}  "
            f"{r['min_spacing_frame_times']:>7.4f}  {r['cpu_share_of_a_core']:>6.1%}  "
            f"{r['cpu_per_frame_us']:>6.0f} us  {','.join(r['pacing'])}"
            f" ({','.join(r['threads'])} thread)"
        )
        print(f"       RSS {r['rss_mb']:.1f} MB, {r['threads_alive']} threads")
        lost = r["per_bus_frame_times"]
        print(
            f"       per bus, in frame times: {lost['lost_late']:.1f} lost to frames a little "
            f"late, {lost['lost_to_stalls']:.1f} to {lost['stalls']:.1f} stalls (gaps of 1.2 "
            f"and more), {lost['made_up']:.1f} made up at the spacing floor"
        )
        f = r["feed"]
        print(
            f"       producer: a batch every {f['every_s'] * 1e3:.0f} ms topping each bus up "
            f"to {f['depth']} queued, each batch {f['batch_ms_p50']:.2f} ms p50, "
            f"{f['batch_ms_max']:.2f} ms max"
        )
        bare = r.get("bare_loop")
        if bare:
            print(
                f"       bare loop: thru min/mean {bare['throughput_min']:.4f} / "
                f"{bare['throughput_mean']:.4f}, CPU {bare['cpu_share_of_a_core']:.1%} "
                f"({bare['cpu_per_frame_us']:.0f} us a frame)"
            )
        if r["garbage_bytes"]:
            print(f"       {r['garbage_bytes']} garbage byte(s) read")
    for r in results:
        ok = min(r["throughput_ratio"].values()) >= TARGET_THROUGHPUT
        print(f"  [{'PASS' if ok else 'FAIL'}] {r['buses']} bus(es): every bus >= 0.99 of its line")
        if r["buses"] >= 16:
            ok = r["cpu_share_of_a_core"] < TARGET_CPU_16
            print(f"  [{'PASS' if ok else 'FAIL'}] {r['buses']} buses: under 25% of one core")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--buses", default="1,4,16", help="bus counts to run (1,4,16)")
    parser.add_argument("--duration", type=float, default=10.0, help="seconds per run (10)")
    parser.add_argument("--load", action="store_true", help="load the other core meanwhile")
    parser.add_argument(
        "--own-threads", action="store_true", help="a thread per bus, not the shared pacer"
    )
    parser.add_argument(
        "--no-bare", action="store_true", help="skip the bare-loop run of each count"
    )
    parser.add_argument(
        "--feed-every",
        type=float,
        default=0.005,
        help="seconds between the producer's batches (0.005; 0.25 tops the queues up in "
        "bursts of hundreds of frames)",
    )
    parser.add_argument(
        "--depth", type=int, default=6, help="frames the producer keeps queued per bus (6)"
    )
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = parser.parse_args(argv)
    if not 0 < args.feed_every <= 1 or not 1 <= args.depth <= 256:
        parser.error("--feed-every must be 0-1 s and --depth 1-256 frames")
    fmt = LineFormat()
    results = []
    for count in (int(n) for n in args.buses.split(",")):
        hog = None
        if args.load:
            hog = multiprocessing.get_context("fork").Process(target=_busy, daemon=True)
            hog.start()
        try:
            feed = Feed(args.feed_every, args.depth)
            result = _run(count, args.duration, fmt, feed, own_threads=args.own_threads)
            if not args.no_bare:
                result["bare_loop"] = _run_bare(count, args.duration, fmt)
            results.append(result)
        finally:
            if hog is not None:
                hog.kill()
                hog.join()
    if args.json:
        print(json.dumps({"loaded": args.load, "runs": results}, indent=2))
    else:
        _report(results, args.load)
    return 0


if __name__ == "__main__":
    sys.exit(main())
