"""What a wake-up costs on this machine: the floor under every CPU-per-frame figure.

A software-paced line is written by a thread that sleeps until each frame's slot and
wakes to write it: once a frame, whatever the code does. This bench measures, in one
run and with the thread's own CPU clock (``time.thread_time_ns``):

1. **a bare writer**: sleep to an absolute deadline one frame time on (9600 8N1:
   8.3 ms), then write one 8-byte frame to a pty that another process reads. Waited
   three ways: on a :class:`~scheduler.clock.Wakeup` (what the bus threads wait on),
   on a :class:`threading.Event`, and with ``time.sleep`` (which nothing can cut short).
   No Python thread that writes a frame per wake-up costs less than this here.
2. **the arbiter's step** (``BusArbiter.pump``: choose the frame, book it, tell the
   listeners), with no I/O and on a clock the bench steps by hand, so that only the
   arbiter's own code is timed. Once back to back, and once after a real sleep of one
   frame time before each step, as the arbiter's thread runs it. The ratio is what
   coming back to the processor after a sleep costs the same code: its caches and
   predictors were someone else's meanwhile. On a busy virtual machine it can be
   several times the step's own cost.

``bench/bus.py`` reports what the arbiter's thread costs per frame on a saturated line:
about the bare writer plus the step after a sleep, measured here in the same minutes.

Run:  .venv/bin/python bench/wake.py [--frames 400] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import os
import sys
import threading
import time
import tty
from datetime import UTC, datetime
from typing import Any

from scheduler.bus.arbiter import BusArbiter
from scheduler.bus.events import BusEvent, SentFrame
from scheduler.bus.pacing import LineFormat
from scheduler.bus.stats import percentile
from scheduler.clock import Signal, Wakeup
from scheduler.protocol import GotoPreset, encode
from scheduler.testing import NullPort


def _reader(fd: int, slave: int) -> None:
    """Child process: read the pty until its device side closes."""
    os.close(slave)
    while True:
        try:
            if not os.read(fd, 4096):
                return
        except OSError:
            return


def _bare_writer(fd: int, period: float, frames: int, how: str) -> list[float]:
    """CPU seconds of each iteration that slept to its deadline and wrote one frame (an
    iteration already past its deadline writes at once and is not counted)."""
    data = encode(1, GotoPreset(1)).to_bytes()
    signal: Wakeup | threading.Event = Wakeup() if how == "wakeup" else threading.Event()
    costs: list[float] = []
    deadline = time.monotonic()
    for _ in range(frames):
        began = time.thread_time_ns()
        deadline += period
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            os.write(fd, data)
            deadline = time.monotonic()  # behind: start again from now
            continue
        if how == "sleep":
            time.sleep(remaining)
        else:
            signal.wait(remaining)
        os.write(fd, data)
        costs.append((time.thread_time_ns() - began) / 1e9)
    return costs


class _SteppedClock:
    """A clock the bench moves by hand: no lock, no sleep, so that it costs nothing."""

    def __init__(self) -> None:
        self.at = 1000.0
        self._wall = datetime(2026, 1, 1, tzinfo=UTC)

    def monotonic(self) -> float:
        return self.at

    def now(self) -> datetime:
        return self._wall

    def wait(self, event: Signal, timeout: float | None) -> bool:
        return event.is_set()

    def sleep(self, seconds: float) -> None:
        self.at += max(0.0, seconds)


def _steps(frames: int, nap: float) -> list[float]:
    """CPU seconds of each arbiter step that sent a frame, each after ``nap`` seconds
    of real sleep."""
    clock = _SteppedClock()
    bus = BusArbiter(NullPort, LineFormat(), clock, name="null://port", pacer=False)
    sent: list[BusEvent] = []
    bus.add_listener(sent.append)
    bus.open()
    costs: list[float] = []
    try:
        while len(costs) < frames:
            for address in range(1, 97):
                bus.submit(address, GotoPreset(1 + address % 32), block=False, coalesce=False)
            while len(costs) < frames:
                if nap:
                    time.sleep(nap)
                before = len(sent)
                began = time.thread_time_ns()
                step_at = bus.pump()
                cost = (time.thread_time_ns() - began) / 1e9
                if any(isinstance(e, SentFrame) for e in sent[before:]):
                    costs.append(cost)  # a step that only worked out a wait is not one
                if step_at is None:
                    break
                clock.at = max(clock.at, step_at)
    finally:
        bus.close(drain=False)
    return costs


def _summary(costs: list[float]) -> dict[str, float]:
    if not costs:
        return dict.fromkeys(("p50_us", "mean_us", "p99_us"), math.nan)
    return {
        "p50_us": percentile(costs, 50) * 1e6,
        "mean_us": sum(costs) / len(costs) * 1e6,
        "p99_us": percentile(costs, 99) * 1e6,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--frames", type=int, default=400, help="iterations of each (400)")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = parser.parse_args(argv)
    if args.frames < 10:
        parser.error("--frames must be at least 10")
    period = LineFormat().frame_time()
    master, slave = os.openpty()
    tty.setraw(slave)
    child = multiprocessing.get_context("fork").Process(
        target=_reader, args=(master, slave), daemon=True
    )
    child.start()
    os.close(master)
    results: dict[str, Any] = {"frame_time_ms": period * 1e3}
    try:
        for how in ("wakeup", "event", "sleep"):
            results[f"bare_writer_{how}"] = _summary(_bare_writer(slave, period, args.frames, how))
    finally:
        os.close(slave)
        child.join(5)
    results["step_back_to_back"] = _summary(_steps(args.frames, 0.0))
    results["step_after_a_sleep"] = _summary(_steps(args.frames, period))
    hot, cold = results["step_back_to_back"]["mean_us"], results["step_after_a_sleep"]["mean_us"]
    results["after_a_sleep_over_back_to_back"] = cold / hot
    results["writer_and_step_us"] = results["bare_writer_wakeup"]["mean_us"] + cold
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    print(
        f"what a wake-up costs here: CPU of the thread, {args.frames} iterations each, "
        f"a frame time of {period * 1e3:.2f} ms (9600 8N1)"
    )

    def row(name: str, r: dict[str, float]) -> str:
        figures = f"mean {r['mean_us']:6.1f} us  p50 {r['p50_us']:6.1f}  p99 {r['p99_us']:6.1f}"
        return f"  {name:<13} {figures}"

    print("bare writer (sleep to the next deadline, write 8 bytes to a pty), waiting on:")
    for how, name in (("wakeup", "a Wakeup"), ("event", "an Event"), ("sleep", "time.sleep")):
        print(row(name, results[f"bare_writer_{how}"]))
    print("the arbiter's step (choose, book, tell; no I/O):")
    print(row("back to back", results["step_back_to_back"]))
    print(row("after a sleep", results["step_after_a_sleep"]))
    print(
        f"the same step costs {results['after_a_sleep_over_back_to_back']:.1f} times as much "
        f"after a sleep; a bare writer's wake-up and the step after a sleep come to "
        f"{results['writer_and_step_us']:.0f} us a frame here (bench/bus.py measures the two "
        "together, in the arbiter's thread)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
