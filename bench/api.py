"""Control API under load: what 200 clients hammering ``GET /status`` cost the tours.

The engine runs in this process in real time (system clock, its own threads,
APScheduler, the arbiter) on the simulated line ``sim://`` (software-paced, as a pty
is), with its control API on 127.0.0.1 at a free port: 96 cameras walking presets
at a 1.5 s dwell, the site of ``bench/soak.py`` (its helpers build the site and the
engine). Scheduled-frame lateness (frame start minus its due time, from the
arbiter's own events, tour frames only) is measured for ``--seconds`` in each of:

1. quiet: nothing asks the API anything;
2. loaded: a separate process (so that it competes for no interpreter lock) keeps
   ``--clients`` requests in flight at all times, each a fresh connection sending
   ``GET /status`` and reading the answer to its end, then the next at once. It runs
   on one thread over a selector, so that the load is the server's work, not the
   clients' threads;
3. elsewhere: the same clients against a control API that the engine has no part in
   (another process serving a copy of the engine's status): what the clients and an
   HTTP server cost the machine alone, the floor the loaded phase is to be read
   against on a machine of few cores.

Printed: lateness p50 and p99 in each phase and the ratios of the p99s; for the
loaded phase the requests made, the share answered 200 within 1 s, refusals (503),
failures, answer times (p50, p99, max), the rate and the status builds a second the
engine made; CPU share of this process (the API's child process is not counted: it
is the HTTP server, the engine is this one).

Run:  .venv/bin/python bench/api.py [--seconds 10] [--clients 200] [--cameras 96]
                                    [--dwell 1.5] [--json]

(three phases of ``--seconds`` each, after a start-up of a few seconds)
"""

from __future__ import annotations

import argparse
import errno
import json
import logging
import math
import multiprocessing
import multiprocessing.connection
import selectors
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from soak import cpu_s, make_engine, pct, rss_mb, site_files  # the soak bench beside this one

from scheduler.bus.events import BusEvent, SentFrame
from scheduler.bus.lanes import Lane
from scheduler.bus.pacing import LineFormat
from scheduler.engine.control import ControlServer

ANSWER_BOUND_S = 1.0
GIVE_UP_S = 10.0  # a request outstanding this long counts as failed


# --- the clients, in a child process ------------------------------------------------------


@dataclass
class _Request:
    began: float
    data: bytearray
    sent: bool = False


def _hammer(
    address: tuple[str, int], clients: int, conn: multiprocessing.connection.Connection
) -> None:
    """Child process: keep ``clients`` status requests in flight until told to stop;
    send back (answer time, status) per request, status 0 for a failed one."""
    line = f"GET /status HTTP/1.1\r\nHost: {address[0]}\r\nConnection: close\r\n\r\n".encode()
    selector = selectors.DefaultSelector()
    results: list[tuple[float, int]] = []

    def start() -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setblocking(False)
        code = sock.connect_ex(address)
        if code not in (0, errno.EINPROGRESS):
            sock.close()
            results.append((0.0, 0))
            return
        selector.register(sock, selectors.EVENT_WRITE, _Request(time.monotonic(), bytearray()))

    def finish(sock: socket.socket, request: _Request, status: int) -> None:
        selector.unregister(sock)
        sock.close()
        results.append((time.monotonic() - request.began, status))

    for _ in range(clients):
        start()
    conn.send("started")
    while not conn.poll():
        for key, _mask in selector.select(timeout=0.05):
            sock, request = key.fileobj, key.data
            assert isinstance(sock, socket.socket) and isinstance(request, _Request)
            try:
                if not request.sent:
                    if sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR):
                        raise ConnectionRefusedError
                    sock.send(line)  # a fresh socket's buffer takes it whole
                    request.sent = True
                    selector.modify(sock, selectors.EVENT_READ, request)
                    continue
                chunk = sock.recv(65536)
            except OSError:
                finish(sock, request, 0)
                start()
                continue
            if chunk:
                request.data += chunk
                continue
            head = bytes(request.data[:16]).split()
            finish(sock, request, int(head[1]) if len(head) > 1 and head[1].isdigit() else 0)
            start()
        now = time.monotonic()
        for key in list(selector.get_map().values()):
            stale = key.data
            assert isinstance(stale, _Request) and isinstance(key.fileobj, socket.socket)
            if now - stale.began > GIVE_UP_S:
                finish(key.fileobj, stale, 0)
                start()
    # Those still in flight and older than the bound have missed it; younger ones are
    # left out (they may yet make it).
    now = time.monotonic()
    for key in list(selector.get_map().values()):
        request = key.data
        assert isinstance(request, _Request)
        if now - request.began > ANSWER_BOUND_S:
            results.append((now - request.began, -1))
    conn.send(results)
    conn.close()


class Clients:
    """``clients`` status requests kept in flight by a child process."""

    def __init__(self, address: tuple[str, int], clients: int) -> None:
        ctx = multiprocessing.get_context("fork")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_hammer, args=(address, clients, child), daemon=True)
        self._proc.start()
        if not self._conn.poll(10):
            raise RuntimeError("the status clients did not start")
        self._conn.recv()

    def finish(self) -> list[tuple[float, int]]:
        self._conn.send("stop")
        results: list[tuple[float, int]] = self._conn.recv()
        self._proc.join(5)
        return results


# A control API in a process of its own, serving what it reads on its stdin as the status.
_ELSEWHERE = """
import json, sys
from scheduler.engine.control import ControlServer

class Copy:
    def status(self):
        return STATUS

STATUS = json.loads(sys.stdin.readline())
server = ControlServer(Copy(), "127.0.0.1", 0)
server.start()
print(server.address[1], flush=True)
sys.stdin.read()
server.stop()
"""


class Elsewhere:
    """A control API the engine has no part in, serving ``status``."""

    def __init__(self, status: dict[str, Any]) -> None:
        self._proc = subprocess.Popen(
            [sys.executable, "-c", _ELSEWHERE],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        assert self._proc.stdin is not None and self._proc.stdout is not None
        self._proc.stdin.write(json.dumps(status, default=str) + "\n")
        self._proc.stdin.flush()
        self.address = ("127.0.0.1", int(self._proc.stdout.readline()))

    def close(self) -> None:
        assert self._proc.stdin is not None
        self._proc.stdin.close()
        self._proc.wait(5)


# --- the engine ------------------------------------------------------------------------------


@dataclass
class Phase:
    lateness_ms: list[float]
    seconds: float
    cpu_share: float
    builds: int  # status builds the engine made


class _Counted:
    """The engine as the API's target, counting its status builds."""

    def __init__(self, engine: Any) -> None:
        self._engine, self.builds = engine, 0

    def status(self) -> dict[str, Any]:
        self.builds += 1
        answer: dict[str, Any] = self._engine.status()
        return answer

    def __getattr__(self, name: str) -> Any:
        return getattr(self._engine, name)


def run(seconds: float, clients: int, cameras: int, dwell: float) -> dict[str, Any]:
    lateness: list[float] = []
    guard = threading.Lock()

    def listen(event: BusEvent) -> None:
        if isinstance(event, SentFrame) and event.lane is Lane.SCHEDULED and event.copy == 1:
            with guard:
                lateness.append(event.lateness)

    def phase() -> Phase:
        with guard:
            lateness.clear()
        cpu0, t0, builds0 = cpu_s(), time.monotonic(), target.builds
        time.sleep(seconds)
        cpu1, t1, builds1 = cpu_s(), time.monotonic(), target.builds
        with guard:
            taken = [x * 1000 for x in lateness]
        return Phase(taken, t1 - t0, (cpu1 - cpu0) / (t1 - t0), builds1 - builds0)

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        port = f"sim://api-bench?addresses=1-{cameras}"
        site_files(folder, port, cameras, dwell, open_now=True, seconds=3 * seconds + 30)
        engine, recorder = make_engine(folder)
        target = _Counted(engine)
        server = ControlServer(target, "127.0.0.1", 0)
        engine.start()
        server.start()
        try:
            engine.buses["main"].arbiter.add_listener(listen)
            # The start-up stops (two a camera, in the safety lane) go out first and hold
            # the first steps back; every camera then joins its tour at its next step.
            time.sleep(2 * cameras / LineFormat().frames_per_second() + dwell + 2.0)
            quiet = phase()
            load = Clients(server.address, clients)
            try:
                loaded = phase()
            finally:
                answers = load.finish()
            rss, peak = rss_mb()
            other = Elsewhere(engine.status())
            try:
                load = Clients(other.address, clients)
                try:
                    elsewhere = phase()
                finally:
                    load.finish()
            finally:
                other.close()
        finally:
            server.stop()
            engine.stop()
            recorder.stop()

    ok = [t for t, status in answers if status == 200]
    within = sum(1 for t in ok if t <= ANSWER_BOUND_S)
    q99, l99 = pct(quiet.lateness_ms, 99), pct(loaded.lateness_ms, 99)
    e99 = pct(elsewhere.lateness_ms, 99)

    def stats(values: list[float]) -> dict[str, float | int]:
        return {
            "p50": round(pct(values, 50), 3),
            "p99": round(pct(values, 99), 3),
            "max": round(max(values, default=math.nan), 3),
            "n": len(values),
        }

    return {
        "cameras": cameras,
        "dwell_s": dwell,
        "clients": clients,
        "seconds": seconds,
        "quiet": {"lateness_ms": stats(quiet.lateness_ms), "cpu_share": round(quiet.cpu_share, 3)},
        "loaded": {
            "lateness_ms": stats(loaded.lateness_ms),
            "cpu_share": round(loaded.cpu_share, 3),
            "requests": len(answers),
            "answered_200": len(ok),
            "answered_200_within_1s": within,
            "share_within_1s": round(within / len(answers), 4) if answers else math.nan,
            "refused_503": sum(1 for _, status in answers if status == 503),
            "failed": sum(1 for _, status in answers if status == 0),
            "in_flight_at_end": sum(1 for _, status in answers if status == -1),
            "answer_ms": stats([t * 1000 for t in ok]),
            "answers_per_s": round(len(ok) / loaded.seconds, 1),
            "status_builds_per_s": round(loaded.builds / loaded.seconds, 1),
        },
        "elsewhere": {"lateness_ms": stats(elsewhere.lateness_ms)},
        "lateness_p99_loaded_over_quiet": round(l99 / q99, 2) if q99 > 0 else math.inf,
        "lateness_p99_loaded_over_elsewhere": round(l99 / e99, 2) if e99 > 0 else math.inf,
        "rss_mb": round(rss, 1),
        "rss_peak_mb": round(peak, 1),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--seconds", type=float, default=10.0, help="each phase, s (10)")
    parser.add_argument("--clients", type=int, default=200, help="requests in flight (200)")
    parser.add_argument("--cameras", type=int, default=96, help="cameras on the bus (96)")
    parser.add_argument("--dwell", type=float, default=1.5, help="dwell per preset, s (1.5)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    if not 1 <= args.cameras <= 96:
        parser.error("--cameras must be 1-96")
    if args.clients < 1:
        parser.error("--clients must be at least 1")
    result = run(args.seconds, args.clients, args.cameras, args.dwell)
    if args.json:
        print(json.dumps(result, sort_keys=True))
        return 0
    quiet, loaded = result["quiet"], result["loaded"]
    q, lo, answer = quiet["lateness_ms"], loaded["lateness_ms"], loaded["answer_ms"]
    print(
        f"api: {args.cameras} cameras, dwell {args.dwell} s, {args.seconds:g} s a phase, "
        f"{args.clients} status requests in flight when loaded"
    )
    print(
        f"  quiet     lateness p50 {q['p50']:.3f} ms   p99 {q['p99']:.3f} ms   "
        f"({q['n']} frames), CPU {quiet['cpu_share'] * 100:.0f} % of a core"
    )
    print(
        f"  loaded    lateness p50 {lo['p50']:.3f} ms   p99 {lo['p99']:.3f} ms   "
        f"({lo['n']} frames), CPU {loaded['cpu_share'] * 100:.0f} % of a core"
    )
    e = result["elsewhere"]["lateness_ms"]
    print(
        f"  elsewhere lateness p50 {e['p50']:.3f} ms   p99 {e['p99']:.3f} ms   "
        f"({e['n']} frames), the same clients against another process's API"
    )
    print(f"  ratio     loaded p99 / quiet p99 = {result['lateness_p99_loaded_over_quiet']:.2f}")
    print(
        f"  ratio     loaded p99 / elsewhere p99 = "
        f"{result['lateness_p99_loaded_over_elsewhere']:.2f}"
    )
    print(
        f"  requests  {loaded['requests']}: {loaded['share_within_1s'] * 100:.1f} % answered "
        f"200 within 1 s, {loaded['answered_200']} answered 200, {loaded['refused_503']} "
        f"refused 503, {loaded['failed']} failed, {loaded['in_flight_at_end']} still in "
        f"flight after 1 s at the end"
    )
    print(
        f"  answers   p50 {answer['p50']:.1f} ms   p99 {answer['p99']:.1f} ms   max "
        f"{answer['max']:.1f} ms   ({loaded['answers_per_s']}/s)"
    )
    print(f"  builds    {loaded['status_builds_per_s']} status builds/s in the engine when loaded")
    print(f"  RSS       {result['rss_mb']} MB (peak {result['rss_peak_mb']} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
