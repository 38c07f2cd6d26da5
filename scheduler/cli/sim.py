"""``bbv simulate``: serve simulated receivers on a pty or a TCP port, with a tap."""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import threading
from collections.abc import Iterator
from dataclasses import asdict
from datetime import datetime, timedelta
from types import FrameType
from typing import Any

from scheduler.cli.output import emit, emit_json
from scheduler.clock import Clock, SystemClock
from scheduler.protocol import describe
from scheduler.sim.addresses import format_addresses, parse_addresses
from scheduler.sim.line import LineStats, SimLine, TraceEvent
from scheduler.sim.serve import open_endpoint, serve
from scheduler.sim.tap import Tap, open_tap
from scheduler.tour.duration import parse_duration

# Enough to look back over a trace; a line left running for days stays bounded.
_HISTORY = 10_000

_EPILOG = """\
examples:
  bbv simulate --port pty --trace
      simulating 96 receivers (1-96) on /dev/pts/5
      (then, elsewhere: bbv send --port /dev/pts/5 3 goto 1)
  bbv simulate --port tcp://127.0.0.1:0 --addresses 1-8,12 --trace --json
      listens on a free port and prints it; open it as socket://127.0.0.1:PORT
  bbv simulate --port pty --duration 30s     stop by itself after 30 s
  bbv simulate --port pty --tap tcp://127.0.0.1:0
      simulating 96 receivers (1-96) on /dev/pts/5; tap on tcp://127.0.0.1:40123
      (then, elsewhere, as many as you like: bbv monitor --port tcp://127.0.0.1:40123)

Each receiver keeps pan/tilt moving at the commanded speed until a stop, goes to
saved presets, switches relays 1-8, runs autopan and patrols 1 (presets 1-16) and
2 (presets 17-32), and answers REPORT POSITION on the same port. --trace prints
one time-stamped line per frame saying what the receiver did. SIGINT or SIGTERM
stops it (exit 0) and prints a summary of what the line carried.

--tap copies every byte the line receives to every client of a TCP port, for
bbv monitor: the line's own port stays free for the controller. The tap is read-only
(what a client sends is thrown away) and never holds up the line: a client that falls
more than 64 KiB behind is disconnected, and the simulator says so.
"""


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add this group's commands to ``sub``."""
    p = sub.add_parser(
        "simulate",
        help="serve simulated RX457/RX557 receivers on a pty or TCP port",
        description=(
            "Serve a line of simulated BBV receivers on a pty (prints the device to open) "
            "or on tcp://HOST:PORT (like a serial device server)."
        ),
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--port",
        required=True,
        help="'pty', or tcp://HOST:PORT (port 0 picks a free one)",
    )
    p.add_argument(
        "--addresses",
        default="1-96",
        help="receivers to simulate: numbers and ranges 1-96, e.g. 1-8,12,20-24 (default 1-96)",
    )
    p.add_argument(
        "--tap",
        metavar="URL",
        help="also copy what the line receives to every client of tcp://HOST:PORT "
        "(port 0 picks a free one), for bbv monitor",
    )
    p.add_argument("--trace", action="store_true", help="print what each receiver does")
    p.add_argument("--json", action="store_true", help="print JSON lines instead of text")
    p.add_argument(
        "--duration",
        metavar="DURATION",
        help="stop after DURATION, such as 30s or 2h (default: run until SIGINT or SIGTERM)",
    )
    p.set_defaults(handler=_simulate)


def _duration(text: str | None) -> float | None:
    # 0s is a length here: serve, print the device or port, stop (how a script learns it).
    return None if text is None else parse_duration(text, "--duration").total_seconds()


class _Printer:
    """Prints trace events and notes as text or JSON lines, flushed at once so a
    process reading the pipe sees them as they happen."""

    def __init__(self, clock: Clock, as_json: bool) -> None:
        self._clock = clock
        self._json = as_json
        self._start = clock.monotonic()

    def _stamp(self) -> tuple[datetime, float]:
        return self._clock.now(), self._clock.monotonic() - self._start

    def line(self, text: str, data: dict[str, Any]) -> None:
        if self._json:
            emit_json(data)
        else:
            emit(text)
        sys.stdout.flush()

    def note(self, text: str) -> None:
        wall, elapsed = self._stamp()
        self.line(
            f"{wall:%H:%M:%S.%f}"[:-3] + f"  ---  {text}",
            {"event": "note", "time": wall.isoformat(), "elapsed": round(elapsed, 6), "text": text},
        )

    def event(self, event: TraceEvent) -> None:
        # Stamped when the line took the frame in, not when it is printed: a reader of
        # the pipe times what the receivers did, whatever the pipe's delay.
        now, mono = self._clock.now(), self._clock.monotonic()
        wall = now - timedelta(seconds=max(0.0, mono - event.at))
        data: dict[str, Any] = {
            "event": event.kind,
            "time": wall.isoformat(),
            "elapsed": round(event.at - self._start, 6),
            "monotonic": round(event.at, 6),
            "text": event.text,
        }
        who = "---"
        words = ""
        if event.address is not None:
            data["address"] = event.address
            who = f"#{event.address:<2}"
        if event.frame is not None:
            data["hex"] = event.frame.hex()
        if event.command is not None:
            data["kind"] = event.command.kind
            data["command"] = words = describe(event.command)
        if event.data:
            data["answer" if event.kind == "report" else "data"] = event.data.hex(" ").upper()
        head = f"{wall:%H:%M:%S.%f}"[:-3] + f"  {who}  "
        self.line(head + (f"{words}: {event.text}" if words else event.text), data)


def _summary(stats: LineStats) -> str:
    return (
        f"{stats.frames} frame(s): {stats.delivered} delivered, {stats.unaddressed} to no "
        f"receiver, {stats.unlawful} unlawful, {stats.ignored} ignored; "
        f"{stats.garbage_bytes} garbage byte(s) ({stats.bad_checksums} bad checksum(s)); "
        f"{stats.reports} position report(s)"
    )


@contextlib.contextmanager
def _stop_on_signals() -> Iterator[tuple[threading.Event, int | None]]:
    """SIGINT / SIGTERM set an event and wake ``select`` through a pipe."""
    stop = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield stop, None
        return
    read_fd, write_fd = os.pipe()
    os.set_blocking(read_fd, False)
    os.set_blocking(write_fd, False)

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    old_wakeup = signal.set_wakeup_fd(write_fd)
    try:
        yield stop, read_fd
    finally:
        signal.set_wakeup_fd(old_wakeup)
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        os.close(read_fd)
        os.close(write_fd)


def _simulate(args: argparse.Namespace) -> int:
    addresses = parse_addresses(args.addresses)
    duration = _duration(args.duration)
    clock = SystemClock()
    printer = _Printer(clock, args.json)
    line = SimLine(addresses, clock=clock, history=_HISTORY)
    if args.trace:
        line.trace = printer.event
    note = printer.note if args.trace else (lambda text: None)
    endpoint = open_endpoint(args.port, note)
    tap: Tap | None = None
    started = clock.monotonic()
    try:
        # A tap client dropped for falling behind is said even without --trace.
        tap = open_tap(args.tap, note, warn=printer.note) if args.tap is not None else None
        # Handlers first: a script may signal as soon as it reads the first line.
        with _stop_on_signals() as (stop, wake_fd):
            _announce(printer, endpoint.where, endpoint.url, addresses, tap)
            serve(
                line,
                endpoint,
                clock=clock,
                duration=duration,
                stop_requested=stop.is_set,
                wake_fd=wake_fd,
                tap=tap,
            )
    finally:
        endpoint.close()
        if tap is not None:
            tap.close()
    stats = line.stats()
    seconds = clock.monotonic() - started
    data: dict[str, Any] = {"event": "stopped", "seconds": round(seconds, 3), **asdict(stats)}
    text = f"stopped after {seconds:.1f} s: {_summary(stats)}"
    if tap is not None:
        data.update(tap_clients=tap.served, tap_dropped=tap.dropped)
        text += f"; tap: {tap.served} client(s), {tap.dropped} dropped for falling behind"
    printer.line(text, data)
    return 0


def _announce(
    printer: _Printer, where: str, url: str, addresses: tuple[int, ...], tap: Tap | None
) -> None:
    span = format_addresses(addresses)
    open_hint = "" if url == where else f" (open {url})"
    data: dict[str, Any] = {
        "event": "listening",
        "port": where,
        "url": url,
        "addresses": span,
        "receivers": len(addresses),
    }
    tap_hint = ""
    if tap is not None:
        data.update(tap=tap.where, tap_url=tap.url)
        tap_hint = f"; tap on {tap.where} (bbv monitor --port {tap.where})"
    printer.line(
        f"simulating {len(addresses)} receivers ({span}) on {where}{open_hint}{tap_hint}", data
    )
