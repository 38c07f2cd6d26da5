"""Bus arbiter benchmark over a real pty: throughput, spacing, integrity, stop latency, idle CPU.

A pty accepts bytes instantly, the worst case for pacing: nothing but the arbiter's
own wire-time arithmetic stands between it and a burst. The arbiter writes to the pty's
device side; a separate reader process (so that it competes for no interpreter lock)
reads the other side and stamps every chunk with ``time.monotonic_ns`` (the same
system-wide clock the arbiter uses). Every byte is decoded with ``FrameReader``.

Spacing is measured three ways. The arbiter's own stamps are the starts it booked.
The write calls are stamped again around the transport's ``write`` (a pty has no wire:
the bytes are handed over inside that call), independently of the arbiter's booking.
The reader's stamps add the pty's delivery and the reader's wake-up: when frame n
reaches the reader late and frame n+1 on time, the gap between them looks short
although the writes were a frame time apart. Every reader gap below the target is
therefore checked against the write calls of the same two frames and reported as
either late delivery or writes that really were too close.

Phases: saturation (a producer keeps the scheduled lane full with frames for every
address, while stops are injected in the safety lane at random instants), drain, then
an idle stretch with the arbiter running and nothing queued.

The whole run is made twice by default: once on an otherwise idle machine, and once
with the other core kept busy by a process the bench starts itself (``--load``). CPU
is reported twice, per frame sent while saturated: the arbiter's thread alone (what
the line costs; on Linux, from the thread's own scheduler statistics), and this whole
process (with the producer and the stop injector, which stand in for an engine; the
reader is apart). The target is on the arbiter's thread.

Run:  .venv/bin/python bench/bus.py [--duration 20] [--idle 3] [--load both|no|yes]
                                    [--json] [--check]
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import multiprocessing
import multiprocessing.connection
import os
import random
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from scheduler.bus.arbiter import BusArbiter
from scheduler.bus.events import BusEvent, SentFrame
from scheduler.bus.lanes import Lane
from scheduler.bus.pacing import LineFormat
from scheduler.bus.stats import percentile
from scheduler.bus.transport import Transport, open_transport
from scheduler.errors import QueueFullError
from scheduler.protocol import Command, Frame, FrameReader, Garbage, GotoPreset, Stop, ZoomLensSpeed

TARGET_THROUGHPUT = 0.99
TARGET_MIN_SPACING = 0.99
TARGET_STOP_P99 = 2.0
TARGET_IDLE_CPU = 0.01  # share of one core
TARGET_CPU_PER_FRAME = 300e-6  # seconds of CPU per frame at line rate


def _busy() -> None:
    """Child process: keep a core busy until killed."""
    while True:
        pass


def _reader(fd: int, slave: int, conn: multiprocessing.connection.Connection) -> None:
    """Child process: read the pty until the device side closes; send back the chunks,
    each stamped as the read returned."""
    os.close(slave)
    chunks: list[tuple[int, bytes]] = []
    while True:
        try:
            data = os.read(fd, 4096)
        except OSError:
            break  # EIO: every device-side descriptor is closed
        if not data:
            break
        chunks.append((time.monotonic_ns(), data))
    conn.send(chunks)
    conn.close()


def thread_cpu_s(prefix: str) -> float:
    """CPU seconds used so far by this process's live threads whose name starts with
    ``prefix`` (Linux; NaN elsewhere): nanoseconds from ``schedstat`` where the kernel
    keeps it (a kernel without scheduler statistics reads 0 there), else clock ticks
    from ``stat``. A thread that ends between two readings drops out of the second."""
    if sys.platform != "linux":
        return math.nan
    total = 0.0
    ticks = os.sysconf("SC_CLK_TCK")
    for thread in threading.enumerate():
        if not thread.name.startswith(prefix) or thread.native_id is None:
            continue
        task = f"/proc/self/task/{thread.native_id}"
        try:
            with open(f"{task}/schedstat", encoding="ascii") as schedstat:
                ran_ns = int(schedstat.read().split()[0])
        except (OSError, ValueError, IndexError):
            ran_ns = 0
        if ran_ns > 0:
            total += ran_ns / 1e9
            continue
        try:
            with open(f"{task}/stat", encoding="ascii") as stat:
                fields = stat.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += (int(fields[11]) + int(fields[12])) / ticks  # utime, stime
    return total


class _StampedTransport:
    """The arbiter's real transport, with each write call stamped as it began and ended."""

    def __init__(self, inner: Transport, stamps: list[tuple[float, float]]) -> None:
        self._inner, self._stamps = inner, stamps

    @property
    def url(self) -> str:
        return self._inner.url

    @property
    def is_open(self) -> bool:
        return self._inner.is_open

    def write(self, data: bytes) -> None:
        began = time.monotonic()
        self._inner.write(data)
        self._stamps.append((began, time.monotonic()))

    def read(self, size: int, timeout: float | None) -> bytes:
        return self._inner.read(size, timeout)

    def close(self) -> None:
        self._inner.close()


@dataclass
class Run:
    sent: list[SentFrame] = field(default_factory=list)
    writes: list[tuple[float, float]] = field(default_factory=list)  # (call began, returned)
    stops: list[tuple[float, int]] = field(default_factory=list)  # (submitted, address)
    saturation: tuple[float, float] = (0.0, 0.0)
    cpu_saturated: float = 0.0
    cpu_arbiter: float = 0.0  # the arbiter's thread, while saturated
    cpu_until: float = 0.0  # when both CPU figures were read
    pacing: str = ""
    idle: tuple[float, float] = (0.0, 0.0)  # (wall seconds, cpu seconds)


def _traffic(addresses: int) -> list[tuple[int, Command]]:
    """One frame per address with varied payloads (so that interleaving would show)."""
    out: list[tuple[int, Command]] = []
    for address in range(1, addresses + 1):
        command: Command = (
            GotoPreset(1 + address % 32) if address % 3 else ZoomLensSpeed(address % 4)
        )
        out.append((address, command))
    return out


def _produce(bus: BusArbiter, addresses: int, until: float, stop: threading.Event) -> None:
    # Fill the lane, then sleep while it drains a little: the line stays saturated and
    # the producer wakes a few times a second rather than once per frame.
    traffic, i = _traffic(addresses), 0
    while time.monotonic() < until and not stop.is_set():
        try:
            while True:
                address, command = traffic[i % len(traffic)]
                bus.submit(address, command, lane=Lane.SCHEDULED, block=False, coalesce=False)
                i += 1
        except QueueFullError:
            stop.wait(0.25)


def _inject_stops(
    bus: BusArbiter, args: argparse.Namespace, until: float, run: Run, stop: threading.Event
) -> None:
    rate, addresses = args.stops, args.addresses
    rng = random.Random(457)
    stop.wait(0.5)  # let the queue fill first
    while not stop.is_set():
        stop.wait(rng.uniform(0.5, 1.5) / rate)
        if time.monotonic() >= until or stop.is_set():
            break
        address = rng.randint(1, addresses)
        submitted = time.monotonic()
        bus.submit(address, Stop(), lane=Lane.SAFETY)
        run.stops.append((submitted, address))


def _drive(path: str, fmt: LineFormat, args: argparse.Namespace) -> Run:
    run = Run()
    bus = BusArbiter(
        lambda: _StampedTransport(open_transport(path, fmt), run.writes), fmt, name=path
    )

    def listen(event: BusEvent) -> None:
        if isinstance(event, SentFrame):
            run.sent.append(event)

    bus.add_listener(listen)
    with bus:
        begin = time.monotonic()
        cpu0, arbiter0 = time.process_time(), thread_cpu_s("bbv-bus")
        until = begin + args.duration
        halt = threading.Event()
        workers = [
            threading.Thread(target=_produce, args=(bus, args.addresses, until, halt)),
            threading.Thread(target=_inject_stops, args=(bus, args, until, run, halt)),
        ]
        for worker in workers:
            worker.start()
        for worker in workers:
            worker.join()
        run.saturation = (begin, until)
        run.cpu_saturated = time.process_time() - cpu0
        run.cpu_arbiter = thread_cpu_s("bbv-bus") - arbiter0
        run.cpu_until = time.monotonic()  # the workers stop a little after ``until``
        run.pacing = bus.pacing.value + (" (shared pacer)" if bus.shared else "")
        while bus.stats().queued:  # drain what is left, then measure the idle line
            time.sleep(0.1)
        time.sleep(0.5)
        cpu1, wall1 = time.process_time(), time.monotonic()
        time.sleep(args.idle)
        run.idle = (time.monotonic() - wall1, time.process_time() - cpu1)
    return run


def _spacing(times: list[float], unit: float) -> dict[str, float]:
    gaps = [(b - a) / unit for a, b in itertools.pairwise(times)]
    return {
        "min": min(gaps),
        "p1": percentile(gaps, 1),
        "median": percentile(gaps, 50),
        "p99": percentile(gaps, 99),
        "max": max(gaps),
    }


def _analyse(run: Run, chunks: list[tuple[int, bytes]], fmt: LineFormat) -> dict[str, Any]:
    ft = fmt.frame_time()
    reader = FrameReader()
    seen: list[tuple[float, Frame]] = []
    garbage = shared_reads = 0
    for stamp, data in chunks:
        found = 0
        for item in reader.feed(data):
            if isinstance(item, Garbage):
                garbage += len(item.data)
            else:
                seen.append((stamp / 1e9, item))
                found += 1
        shared_reads += max(0, found - 1)
    garbage += sum(len(g.data) for g in reader.flush() if isinstance(g, Garbage))
    sent_frames = [e.frame for e in run.sent]
    mismatched = sum(1 for a, (_, b) in zip(sent_frames, seen, strict=False) if a != b)
    mismatched += abs(len(sent_frames) - len(seen))
    # One write call per frame sent (a failed write is retried as a new call).
    writes = run.writes if len(run.writes) == len(run.sent) else []

    begin, end = run.saturation
    # Saturated stretch: from the first frame until the producer stopped.
    window = [i for i, e in enumerate(run.sent) if begin <= e.at_monotonic <= end]
    own = [run.sent[i].at_monotonic for i in window]
    calls = [writes[i][0] for i in window if writes]
    wire = [seen[i][0] for i in window if i < len(seen)]

    def rate(times: list[float]) -> float:
        return (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 else math.nan

    limit = fmt.frames_per_second()
    latencies_own: list[float] = []
    latencies_wire: list[float] = []
    for submitted, address in run.stops:
        for i, event in enumerate(run.sent):
            due = event.at_monotonic >= submitted and event.address == address
            if due and isinstance(event.command, Stop):
                latencies_own.append((event.at_monotonic - submitted) / ft)
                if i < len(seen):
                    latencies_wire.append((seen[i][0] - submitted) / ft)
                break
    # How long after its write call returned the reader had each frame (negative: the
    # bytes were across before the call returned to the arbiter's thread).
    delivery = {i: (seen[i][0] - writes[i][1]) * 1e3 for i in window if writes and i < len(seen)}
    short = _short_reader_gaps(window, seen, writes, delivery, ft)
    idle_wall, idle_cpu = run.idle
    # CPU was read once the workers had stopped: per frame sent up to that moment.
    cpu_frames = sum(1 for e in run.sent if begin <= e.at_monotonic <= run.cpu_until)
    return {
        "pacing": run.pacing,
        "line": str(fmt),
        "frame_time_ms": ft * 1e3,
        "line_limit_fps": limit,
        "frames_sent": len(run.sent),
        "frames_read": len(seen),
        "saturated_s": end - begin,
        "throughput_ratio": {"arbiter": rate(own) / limit, "reader": rate(wire) / limit},
        "spacing_frame_times": {
            "arbiter": _spacing(own, ft),
            "write": _spacing(calls, ft) if len(calls) > 1 else {},
            "reader": _spacing(wire, ft),
        },
        "delivery_ms": {
            "min": min(delivery.values(), default=math.nan),
            "median": percentile(list(delivery.values()), 50),
            "p99": percentile(list(delivery.values()), 99),
            "max": max(delivery.values(), default=math.nan),
        },
        "frames_sharing_a_read": shared_reads,
        "short_reader_gaps": short,
        "garbage_bytes": garbage,
        "frames_not_as_sent": mismatched,
        "stop_latency_frame_times": {
            "count": len(latencies_own),
            "arbiter": {
                "p50": percentile(latencies_own, 50),
                "p99": percentile(latencies_own, 99),
                "max": max(latencies_own, default=math.nan),
            },
            "reader": {
                "p50": percentile(latencies_wire, 50),
                "p99": percentile(latencies_wire, 99),
                "max": max(latencies_wire, default=math.nan),
            },
        },
        "cpu_saturated_share": run.cpu_saturated / (run.cpu_until - begin),
        "cpu_per_frame_us": run.cpu_saturated / max(1, cpu_frames) * 1e6,
        "arbiter_cpu_per_frame_us": run.cpu_arbiter / max(1, cpu_frames) * 1e6,
        "cpu_idle_share": idle_cpu / idle_wall,
        "idle_s": idle_wall,
    }


def _short_reader_gaps(
    window: list[int],
    seen: list[tuple[float, Frame]],
    writes: list[tuple[float, float]],
    delivery: dict[int, float],
    ft: float,
) -> dict[str, Any]:
    """Every reader gap below the target, put down to late delivery of its first frame
    (the write calls were a frame time apart) or to writes that were too close."""
    late: list[float] = []  # how much longer the first frame took to reach the reader, ms
    close: list[float] = []  # the write calls' spacing, frame times
    for i, j in itertools.pairwise(window):
        if j >= len(seen) or (seen[j][0] - seen[i][0]) / ft >= TARGET_MIN_SPACING:
            continue
        if not writes:
            close.append(math.nan)
            continue
        apart = (writes[j][0] - writes[i][0]) / ft
        if apart >= TARGET_MIN_SPACING:
            late.append(delivery[i] - delivery[j])
        else:
            close.append(apart)
    return {
        "count": len(late) + len(close),
        "late_delivery": len(late),
        "late_delivery_ms": {
            "min": min(late, default=math.nan),
            "median": percentile(late, 50),
            "max": max(late, default=math.nan),
        },
        "writes_too_close": len(close),
        "write_spacing_of_those": sorted(close)[:10],
    }


def _verdicts(r: dict[str, Any]) -> list[tuple[str, bool]]:
    spacing = r["spacing_frame_times"]
    return [
        (
            f"throughput >= {TARGET_THROUGHPUT} of line limit",
            min(r["throughput_ratio"].values()) >= TARGET_THROUGHPUT,
        ),
        (
            f"spacing >= {TARGET_MIN_SPACING} frame time (arbiter starts and write calls; "
            "no reader gap below it from writes too close)",
            spacing["arbiter"]["min"] >= TARGET_MIN_SPACING
            and bool(spacing["write"])
            and spacing["write"]["min"] >= TARGET_MIN_SPACING
            and r["short_reader_gaps"]["writes_too_close"] == 0,
        ),
        ("zero corrupt or interleaved frames", r["garbage_bytes"] == 0 == r["frames_not_as_sent"]),
        (
            f"stop latency p99 <= {TARGET_STOP_P99} frame times",
            r["stop_latency_frame_times"]["reader"]["p99"] <= TARGET_STOP_P99,
        ),
        (f"idle CPU < {TARGET_IDLE_CPU:.0%} of a core", r["cpu_idle_share"] < TARGET_IDLE_CPU),
        (
            f"arbiter thread's CPU per frame at line rate < {TARGET_CPU_PER_FRAME * 1e6:.0f} us",
            r["arbiter_cpu_per_frame_us"] < TARGET_CPU_PER_FRAME * 1e6,
        ),
    ]


def _report(r: dict[str, Any]) -> None:
    def row(name: str, values: dict[str, float]) -> str:
        return f"  {name:<8} " + "  ".join(f"{k} {v:.4f}" for k, v in values.items())

    print(
        f"bus bench over a pty: {r['line']}, frame {r['frame_time_ms']:.3f} ms, "
        f"limit {r['line_limit_fps']:.1f} frames/s, pacing {r['pacing']}"
    )
    print(
        f"frames sent {r['frames_sent']}, read {r['frames_read']}, "
        f"saturated {r['saturated_s']:.1f} s"
    )
    print("achieved frames/s over the line limit:")
    print("  " + "  ".join(f"{k} {v:.4f}" for k, v in r["throughput_ratio"].items()))
    print("start-to-start spacing over the frame time:")
    print("  (arbiter: the starts it booked; write: each write call's start, stamped around")
    print("  the transport; reader: arrival in a separate process, after the pty's delivery")
    print("  and the reader's wake-up)")
    for side, values in r["spacing_frame_times"].items():
        print(row(side, values) if values else f"  {side:<8} (write calls not aligned)")
    d = r["delivery_ms"]
    print(
        "delivery, reader stamp minus write-call return, ms: "
        + "  ".join(f"{k} {v:.3f}" for k, v in d.items())
    )
    print("  (negative: the bytes were across before the call returned to the arbiter's thread)")
    g = r["short_reader_gaps"]
    lateness = g["late_delivery_ms"]
    print(
        f"reader gaps below {TARGET_MIN_SPACING} frame time: {g['count']} of "
        f"{r['frames_sent'] - 1}; in {g['late_delivery']} the two write calls were "
        f">= {TARGET_MIN_SPACING} apart and the earlier frame took longer to reach the "
        f"reader than the later one (by {lateness['median']:.3f} ms median, "
        f"{lateness['max']:.3f} ms max: delivery jitter, not the arbiter); "
        f"{g['writes_too_close']} from writes too close"
        + (f" {g['write_spacing_of_those']}" if g["writes_too_close"] else "")
    )
    print(f"frames that shared one read with the frame before: {r['frames_sharing_a_read']}")
    print(
        f"corrupt: {r['garbage_bytes']} garbage byte(s), "
        f"{r['frames_not_as_sent']} frame(s) not as sent"
    )
    lat = r["stop_latency_frame_times"]
    print(
        f"stop latency under saturation, submit -> start on the wire, in frame times "
        f"({lat['count']} stops):"
    )
    for side in ("arbiter", "reader"):
        print(row(side, lat[side]))
    print(
        f"CPU: saturated {r['cpu_saturated_share']:.1%} of a core "
        f"({r['cpu_per_frame_us']:.0f} us a frame; the arbiter's thread "
        f"{r['arbiter_cpu_per_frame_us']:.0f} us), "
        f"idle {r['cpu_idle_share']:.2%} over {r['idle_s']:.1f} s"
    )
    for name, ok in _verdicts(r):
        print(f"  [{'PASS' if ok else 'FAIL'}] {name}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--duration", type=float, default=20.0, help="saturated seconds (20)")
    parser.add_argument("--idle", type=float, default=3.0, help="idle seconds measured (3)")
    parser.add_argument("--addresses", type=int, default=96, help="addresses in the traffic (96)")
    parser.add_argument("--stops", type=float, default=4.0, help="stops injected per second (4)")
    parser.add_argument("--baud", type=int, default=9600)
    parser.add_argument("--format", default="8N1")
    parser.add_argument(
        "--load",
        choices=("both", "no", "yes"),
        default="both",
        help="run idle, with the other core loaded by a busy process, or both (both)",
    )
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    parser.add_argument("--check", action="store_true", help="exit 1 when a target is missed")
    args = parser.parse_args(argv)
    fmt = LineFormat.parse(args.format, args.baud)
    modes = {"both": (False, True), "no": (False,), "yes": (True,)}[args.load]
    results: dict[str, dict[str, Any]] = {}
    for loaded in modes:
        hog = None
        if loaded:
            hog = multiprocessing.get_context("fork").Process(target=_busy, daemon=True)
            hog.start()
        try:
            results["loaded" if loaded else "idle"] = _one_run(fmt, args)
        finally:
            if hog is not None:
                hog.kill()
                hog.join()
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        for name, result in results.items():
            print(f"=== {name} machine" + (": the other core busy" if name == "loaded" else ""))
            _report(result)
    missed = any(not ok for r in results.values() for _, ok in _verdicts(r))
    return 1 if args.check and missed else 0


def _one_run(fmt: LineFormat, args: argparse.Namespace) -> dict[str, Any]:
    master, slave = os.openpty()
    path = os.ttyname(slave)
    parent_end, child_end = multiprocessing.Pipe(duplex=False)
    # Fork before any thread exists; the child keeps only the reading side.
    child = multiprocessing.get_context("fork").Process(
        target=_reader, args=(master, slave, child_end), daemon=True
    )
    child.start()
    os.close(master)
    try:
        run = _drive(path, fmt, args)
    finally:
        os.close(slave)
    chunks: list[tuple[int, bytes]] = parent_end.recv() if parent_end.poll(10) else []
    child.join(5)
    return _analyse(run, chunks, fmt)


if __name__ == "__main__":
    sys.exit(main())
