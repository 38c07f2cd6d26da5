"""``bbv send``, ``bbv monitor`` and ``bbv replay``: a telemetry line from the command line.

``send`` and ``replay`` write through the bus arbiter (paced, stops repeated), so they
put on the wire exactly what the engine would. ``monitor`` only reads.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import json
import signal
import sys
import threading
from collections import Counter
from collections.abc import Iterator
from datetime import datetime
from pathlib import Path
from types import FrameType
from typing import Any

from scheduler.bus.arbiter import BusArbiter
from scheduler.bus.events import BusEvent, PortEvent, PortState, SentFrame
from scheduler.bus.lanes import Lane
from scheduler.bus.monitor import Seen, watch
from scheduler.bus.pacing import LineFormat
from scheduler.bus.record import (
    Record,
    frame_json,
    frame_text,
    garbage_json,
    garbage_text,
    parse_records,
    spaced_hex,
)
from scheduler.bus.report import Answer, await_report
from scheduler.bus.ticket import TicketState
from scheduler.bus.transport import open_transport
from scheduler.cli.output import emit, emit_json, warn
from scheduler.cli.wire import command_from_words, parse_address
from scheduler.clock import SystemClock
from scheduler.errors import BusError, FrameError, RecordError, TransportError
from scheduler.protocol import Command, ReportPosition, Stop, decode
from scheduler.protocol.text import __doc__ as GRAMMAR
from scheduler.tour.duration import parse_duration

_PORTS = """
ports: a device path (/dev/ttyUSB0, /dev/serial/by-id/...), socket://HOST:PORT (a serial
device server), rfc2217://HOST:PORT, loop:// (a loopback, for trying things out) or
sim://... (simulated receivers). Device paths are opened exclusively.
"""

_SEND_EPILOG = (
    _PORTS
    + """
A stop goes in the safety lane and is sent twice (100 ms apart); anything else goes in
the manual lane. Movement is latched: a head keeps moving until it gets a stop.
report-position then reads the 12-byte answer from the port's receive pair and prints
pan, tilt, zoom and focus (0-1023); no answer within --answer-timeout is an error (the
spec marks the answer as proposed: receivers without it stay silent).

examples:
  bbv send --port /dev/ttyUSB0 1 goto 3
  bbv send --port /dev/ttyUSB0 12 move left speed=0x10
  bbv send --port /dev/ttyUSB0 12 stop
  bbv send --port socket://10.0.0.5:4001 --baud 4800 96 wash on
  bbv send --port /dev/ttyUSB0 12 report-position

command words:
"""
    + "\n".join((GRAMMAR or "").splitlines()[4:])
)

_MONITOR_EPILOG = (
    _PORTS
    + """
Each line is an ISO 8601 time stamp (UTC), the frame's bytes and what they mean; bytes
that are no frame are printed as "skipped". It shows what arrives once the port is open
(bytes already waiting are discarded). Stop with Ctrl-C or SIGTERM (exit 0), or give
--count/--duration. Its output (text or --json) can be fed back to bbv replay; the
"listening on" line at the start and the summary at the end (frames per address and
command kind, garbage bytes, duration) go to stderr, as JSON with --json.

A port has one reader: a monitor cannot watch the pty or device a controller drives.
To watch simulated receivers, start bbv simulate with --tap tcp://127.0.0.1:0 and give
the tap it prints (tcp://HOST:N, or socket://HOST:N): any number of monitors can read
it at once. A sim:// line lives inside its own process and cannot be monitored.

examples:
  bbv monitor --port /dev/ttyUSB1
  bbv monitor --port tcp://127.0.0.1:40123          a bbv simulate --tap
  bbv monitor --port /dev/ttyUSB1 --json --duration 60s > line.jsonl
  bbv monitor --port socket://10.0.0.5:4002 --count 10
"""
)

_REPLAY_EPILOG = (
    _PORTS
    + """
FILE holds bbv monitor output (text or JSON lines) or plain hex lines, one or more whole
frames per line ("-" reads stdin); blank lines, "#" comments and "skipped" records are
ignored. The whole file is checked before anything is sent. Frames go out exactly as
recorded (no merging, no extra stop repeats), as fast as the line allows, or with
--timed at the recorded intervals.

examples:
  bbv replay --port /dev/ttyUSB0 line.jsonl
  bbv replay --port /dev/ttyUSB0 --timed line.txt
  echo "B0 00 00 07 00 03 BF 0B" | bbv replay --port loop:// -
"""
)

_LANES = {lane.name.lower(): lane for lane in Lane}


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``send``, ``monitor`` and ``replay`` to ``sub``."""
    port = argparse.ArgumentParser(add_help=False)
    line = port.add_argument_group("line")
    line.add_argument("--port", required=True, metavar="URL", help="device path or URL")
    line.add_argument("--baud", type=int, default=9600, help="baud rate (default 9600)")
    line.add_argument(
        "--format", default="8N1", metavar="8N1", help="data bits, parity, stop bits (8N1)"
    )

    p = sub.add_parser(
        "send",
        parents=[port],
        help="send one command through the bus arbiter",
        description="Send COMMAND to ADDRESS (1-96) and wait until it is on the wire.",
        epilog=_SEND_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("address", help="camera address 1-96")
    p.add_argument("words", nargs="+", metavar="COMMAND", help="command words (see below)")
    p.add_argument("--lane", choices=list(_LANES), help="priority lane (default: see below)")
    p.add_argument(
        "--timeout", default="5s", metavar="DURATION", help="wait for the wire (default 5s)"
    )
    p.add_argument(
        "--answer-timeout",
        default="1s",
        metavar="DURATION",
        help="report-position: wait for the answer (default 1s)",
    )
    p.add_argument("--json", action="store_true", help="print JSON lines")
    p.set_defaults(handler=_send)

    p = sub.add_parser(
        "monitor",
        parents=[port],
        help="print every frame seen on a line, time-stamped",
        description="Print every frame (and any garbage) seen on a line until Ctrl-C.",
        epilog=_MONITOR_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--json", action="store_true", help="print JSON lines")
    p.add_argument("--count", type=int, metavar="N", help="stop after N frames")
    p.add_argument("--duration", metavar="DURATION", help="stop after DURATION, such as 60s or 1h")
    p.set_defaults(handler=_monitor)

    p = sub.add_parser(
        "replay",
        parents=[port],
        help="send a recorded file of frames through the bus arbiter",
        description="Send every frame of FILE through the bus arbiter.",
        epilog=_REPLAY_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("file", metavar="FILE", help='recorded frames ("-" for stdin)')
    p.add_argument("--timed", action="store_true", help="keep the recorded intervals")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(handler=_replay)


def _line_format(args: argparse.Namespace) -> LineFormat:
    return LineFormat.parse(args.format, args.baud)


def _seconds(text: str | None, option: str) -> float | None:
    """A flag's duration above 0s in the one grammar (:mod:`scheduler.tour.duration`)."""
    return None if text is None else parse_duration(text, option, positive=True).total_seconds()


class _Journal:
    """Collects what the arbiter reports (on its thread) for printing afterwards."""

    def __init__(self) -> None:
        self.sent: list[SentFrame] = []
        self.port_error: str | None = None

    def __call__(self, event: BusEvent) -> None:
        if isinstance(event, SentFrame):
            self.sent.append(event)
        elif isinstance(event, PortEvent) and event.state is PortState.LOST:
            self.port_error = event.error


def _send(args: argparse.Namespace) -> int:
    address = parse_address(args.address)
    command = command_from_words(args.words)
    lane = _LANES[args.lane] if args.lane else _default_lane(command)
    timeout = _seconds(args.timeout, "--timeout")
    answer_timeout = _seconds(args.answer_timeout, "--answer-timeout")
    assert timeout is not None and answer_timeout is not None  # both have defaults
    asks = isinstance(command, ReportPosition)
    journal = _Journal()
    bus = BusArbiter(args.port, _line_format(args))
    bus.add_listener(journal)
    answer: Answer | None = None
    with bus:
        ticket = bus.submit(address, command, lane=lane)
        state = ticket.wait(timeout)
        if asks and state is TicketState.SENT:
            answer = await_report(bus.receive, address, answer_timeout, SystemClock())
            answered = SystemClock().now()
        bus.close(drain=False)
    for event in journal.sent:
        if args.json:
            extra = {"copy": event.copy, "lane": lane.name.lower()}
            emit_json({**frame_json(event.wall, event.frame), **extra})
        else:
            emit(frame_text(event.wall, event.frame))
    if state is not TicketState.SENT:
        why = f": {journal.port_error}" if journal.port_error else ""
        raise BusError(f"not sent within {timeout:g} s on {args.port}{why}")
    if command.latches_motion and not args.json:
        hint = f"bbv send --port {args.port} {address} stop"
        warn(f"bbv: note: movement is latched; end it with: {hint}")
    if answer is not None:
        _print_answer(answer, address, args, answered, answer_timeout)
    return 0


def _print_answer(
    answer: Answer, address: int, args: argparse.Namespace, at: datetime, waited: float
) -> None:
    report = answer.report
    if report is None:
        heard = answer.heard()
        got = f" (received {heard})" if heard else ""
        raise BusError(
            f"no position report from address {address} within {waited:g} s"
            f"{got}; the spec marks REPORT POSITION as proposed, so receivers may not answer"
        )
    values = {name: getattr(report, name) for name in ("pan", "tilt", "zoom", "focus")}
    if args.json:
        emit_json(
            {
                "at": at.isoformat(),
                "address": address,
                "answer": spaced_hex(report.to_bytes()),
                "kind": "position",
                **values,
            }
        )
    else:
        words = " ".join(f"{name} {value}" for name, value in values.items())
        answer_hex = spaced_hex(report.to_bytes())
        emit(f"{at.isoformat()}  {answer_hex}  address {address}: position {words}")


def _default_lane(command: Command) -> Lane:
    return Lane.SAFETY if isinstance(command, Stop) else Lane.MANUAL


def _monitor(args: argparse.Namespace) -> int:
    if args.count is not None and args.count < 1:
        raise BusError(f"--count must be at least 1, got {args.count}")
    duration = _seconds(args.duration, "--duration")
    url = _monitor_url(args.port)
    tally = _Tally()

    def report(seen: Seen) -> None:
        tally.add(seen)
        if seen.frame is not None:
            if args.json:
                emit_json(frame_json(seen.at, seen.frame))
            else:
                emit(frame_text(seen.at, seen.frame))
        elif seen.garbage is not None:
            if args.json:
                emit_json(garbage_json(seen.at, seen.garbage))
            else:
                emit(garbage_text(seen.at, seen.garbage))
        sys.stdout.flush()  # a pipe into a file or `tail` sees each frame as it comes

    try:
        transport = open_transport(url, _line_format(args))
    except TransportError as err:
        if _not_shared(err):
            raise TransportError(
                f"{err}; a monitor cannot share a port with the program that drives it; "
                + _TAP_HINT
            ) from err
        raise
    clock = SystemClock()
    started = clock.monotonic()
    # stderr, so that stdout stays a recording bbv replay reads back.
    _status(args, f"listening on {args.port}", {"event": "listening", "port": args.port})
    try:
        with _sigterm_interrupts():
            watch(transport, clock, report, count=args.count, duration=duration)
    except KeyboardInterrupt:
        pass  # Ctrl-C (or SIGTERM) is how a monitor is meant to end: exit 0, as bbv simulate
    finally:
        seconds = clock.monotonic() - started  # before close: a socket's close takes 0.3 s
        transport.close()
        _status(args, tally.text(args.port, seconds), tally.json(args.port, seconds))
    return 0


_TAP_HINT = (
    "to watch simulated receivers, serve them with bbv simulate --tap tcp://127.0.0.1:0 "
    "and monitor the tap it prints"
)


def _monitor_url(port: str) -> str:
    """The URL to open: ``tcp://`` (as ``bbv simulate --tap`` prints it) is pyserial's
    ``socket://``; ``sim://`` is refused."""
    scheme, sep, rest = port.strip().partition("://")
    if not sep:
        return port
    if scheme.lower() == "tcp":
        return f"socket://{rest}"
    if scheme.lower() == "sim":
        raise TransportError(
            f"cannot monitor {port}: a sim:// line lives inside the process that opened it, "
            f"so another process sees nothing; {_TAP_HINT}"
        )
    return port


# A device another program holds (flock, or busy), or a one-client server that has its client.
_NOT_SHARED = frozenset({errno.EAGAIN, errno.EBUSY, errno.ECONNREFUSED})


def _not_shared(err: BaseException) -> bool:
    """Whether opening failed because someone else has the port."""
    seen: BaseException | None = err
    while seen is not None:
        if isinstance(seen, ConnectionRefusedError) or getattr(seen, "errno", None) in _NOT_SHARED:
            return True
        seen = seen.__cause__ or seen.__context__
    return False


@contextlib.contextmanager
def _sigterm_interrupts() -> Iterator[None]:
    """SIGTERM ends the watch as Ctrl-C does (summary, exit 0); main thread only."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _status(args: argparse.Namespace, text: str, data: dict[str, Any]) -> None:
    if args.json:
        warn(json.dumps(data, sort_keys=True))
    else:
        warn(f"bbv: {text}")
    sys.stderr.flush()


class _Tally:
    """What a monitor saw: frames per address and command kind, and garbage bytes."""

    def __init__(self) -> None:
        self.frames = 0
        self.garbage_bytes = 0
        self.kinds: dict[int, Counter[str]] = {}

    def add(self, seen: Seen) -> None:
        if seen.frame is not None:
            self.frames += 1
            try:
                kind = decode(seen.frame).kind
            except FrameError:
                kind = "unlawful"
            self.kinds.setdefault(seen.frame.address, Counter())[kind] += 1
        elif seen.garbage is not None:
            self.garbage_bytes += len(seen.garbage)

    def text(self, port: str, seconds: float) -> str:
        per = "; ".join(
            f"address {address}: "
            + ", ".join(f"{n} {kind}" for kind, n in sorted(self.kinds[address].items()))
            for address in sorted(self.kinds)
        )
        return (
            f"watched {port} for {seconds:.1f} s: {self.frames} frame(s)"
            + (f" ({per})" if per else "")
            + f", {self.garbage_bytes} garbage byte(s)"
        )

    def json(self, port: str, seconds: float) -> dict[str, Any]:
        return {
            "event": "summary",
            "port": port,
            "seconds": round(seconds, 3),
            "frames": self.frames,
            "addresses": {
                str(address): dict(sorted(self.kinds[address].items()))
                for address in sorted(self.kinds)
            },
            "garbage_bytes": self.garbage_bytes,
        }


def _read_records(name: str) -> list[Record]:
    if name == "-":
        return parse_records(sys.stdin, "<stdin>")
    path = Path(name)
    try:
        with path.open(encoding="utf-8") as handle:
            records = parse_records(handle, name)
    except OSError as err:
        raise RecordError(f"cannot read {name}: {err.strerror or err}") from err
    except UnicodeDecodeError as err:
        raise RecordError(f"{name}: not a text file ({err.reason})") from err
    return records


def _replay(args: argparse.Namespace) -> int:
    records = _read_records(args.file)
    source = "<stdin>" if args.file == "-" else args.file
    if not records:
        raise RecordError(f"{source}: no frames to replay")
    if args.timed:
        for record in records:
            if record.at is None:
                raise RecordError(
                    f"{source}:{record.line}: no time stamp (--timed needs bbv monitor output)"
                )
    clock = SystemClock()
    journal = _Journal()
    bus = BusArbiter(args.port, _line_format(args), clock)
    bus.add_listener(journal)
    with bus:
        start = clock.monotonic()
        first = records[0].at
        tickets = []
        last = start
        for record in records:
            not_before = None
            if args.timed and record.at is not None and first is not None:
                not_before = start + (record.at - first).total_seconds()
                last = max(last, not_before)
            tickets.append(
                bus.submit(
                    record.frame.address,
                    record.command,
                    lane=Lane.SCHEDULED,
                    not_before=not_before,
                    coalesce=False,
                    copies=1,
                )
            )
        # The recording's span plus the line's own pace, and room for a port to come back.
        deadline = last + (len(records) + 1) * bus.slot + 10.0
        for ticket in tickets:
            ticket.wait(max(0.0, deadline - clock.monotonic()))
        # Before closing: pyserial's socket:// close alone sleeps 0.3 s.
        elapsed = clock.monotonic() - start
        bus.close(drain=False)
    sent = sum(1 for t in tickets if t.state is TicketState.SENT)
    starts = [event.at_monotonic for event in journal.sent]
    # Start-to-start over the frames after the first: what the line carried, not setup.
    rate = (len(starts) - 1) / (starts[-1] - starts[0]) if len(starts) > 1 else None
    summary = {
        "file": source,
        "frames": len(records),
        "sent": sent,
        "seconds": round(elapsed, 3),
        "frames_per_second": None if rate is None else round(rate, 2),
        "line_limit": round(1.0 / bus.slot, 2),
        "timed": bool(args.timed),
    }
    if args.json:
        emit_json(summary)
    else:
        # A rate needs two frames on the wire.
        pace = "" if rate is None else f"{summary['frames_per_second']} frames/s; "
        emit(
            f"replayed {sent} of {len(records)} frame(s) from {source} in {elapsed:.2f} s "
            f"({pace}line limit {summary['line_limit']} frames/s)"
        )
    if sent != len(records):
        why = f": {journal.port_error}" if journal.port_error else ""
        raise BusError(f"{len(records) - sent} frame(s) not sent on {args.port}{why}")
    return 0
