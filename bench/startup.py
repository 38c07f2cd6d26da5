"""Start-up after a crash: from a new ``bbv run`` process to the wash OFF on the wire.

Real processes, as in production: ``bbv simulate --port tcp://127.0.0.1:0 --trace
--json`` is the line (a serial device server), stamping each frame it takes in with
its own monotonic clock, the one this process reads too. Each run: the running
engine switches the wash of camera 1 on through its control API (``wash on`` for
60 s), the simulator shows the ON, the engine is killed with SIGKILL, and a new
``bbv run`` is started; the figure is from ``time.monotonic()`` just before its
``Popen`` to the simulator's stamp of the ``aux wash off`` that follows. The new
engine is the next run's running engine, so each run costs one process start.

Also shown per run: when the new engine logged ``running site`` (as its line
arrived on the pipe), which is after the OFF once the OFF goes out first.

Runs are done twice: idle, then with the other core loaded by a busy process the
bench starts itself (``--load`` only: just loaded; ``--idle``: just idle). The
database is one SQLite file of the bench's own; the site (``--tours`` tours on one
camera, none overlapping) is read from files with ``bbv run --tours``; the line
lock directory is the bench's own (``BBV_LOCK_DIR``).

Measured on 2 cores with 100 tours, 10 runs each: before the OFFs went first, 0.93-1.05
s idle (6 of 10 within 1 s) and 0.87-1.00 s loaded; with them, 0.17-0.39 s idle and
0.17-0.68 s loaded (10 of 10 each), ``running site`` 1.0-2.0 s.

Printed: each run's time, then the max and the count within ``BOUND_S``.

Run:  .venv/bin/python bench/startup.py [--runs 10] [--tours 100] [--idle | --load] [--json]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bus import _busy  # the single-bus bench beside this one

from scheduler.engine.control import ControlClient

BBV = str(Path(sys.executable).parent / "bbv")
BOUND_S = 1.0
WAIT_S = 30.0  # the most any one step may take before the bench gives up

SITE = """\
site:
  name: startup-bench
  timezone: UTC
  location: {{latitude: 51.5, longitude: 0.0}}
  defaults: {{resume_after: 20s, relay_limits: {{wash: 120s}}}}
  buses:
    main: {{port: "{port}"}}
  cameras:
    gate: {{address: 1, home: 1, wash_preset: 20}}
    quay: {{address: 2, home: 1}}
"""


def tours_yaml(count: int) -> str:
    """``count`` tours on camera quay, each a one-minute window ten minutes after the
    last, so none overlaps: what the engine loads and checks at start."""
    lines = ["tours:"]
    for i in range(count):
        start = i * 10
        end = start + 1
        lines += [
            f"  walk-{i}:",
            "    cameras: [quay]",
            f'    schedule: {{window: {{from: "{start // 60:02}:{start % 60:02}", '
            f'to: "{end // 60:02}:{end % 60:02}"}}}}',
            "    dwell: 5s",
            f"    steps: [{{goto: {i % 30 + 2}}}, {{goto: {(i + 1) % 30 + 2}}}]",
        ]
    return "\n".join(lines) + "\n"


@dataclass
class Child:
    """A child process whose output lines are kept, stamped as they arrive."""

    proc: subprocess.Popen[str]
    lines: list[tuple[float, str]] = field(default_factory=list)
    arrived: threading.Condition = field(default_factory=threading.Condition)
    ended: bool = False  # every line it wrote has been read

    @classmethod
    def spawn(cls, args: list[str], env: dict[str, str]) -> Child:
        proc = subprocess.Popen(
            [BBV, *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env={**os.environ, **env},
        )
        child = cls(proc)
        threading.Thread(target=child._read, daemon=True).start()
        return child

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self.arrived:
                self.lines.append((time.monotonic(), line.rstrip("\n")))
                self.arrived.notify_all()
        with self.arrived:
            self.ended = True
            self.arrived.notify_all()

    def wait_for(self, find: Callable[[], Any], what: str) -> Any:
        end = time.monotonic() + WAIT_S
        with self.arrived:
            while (found := find()) is None:
                left = end - time.monotonic()
                if left <= 0 or self.ended:
                    tail = "\n".join(line for _, line in self.lines[-20:])
                    raise SystemExit(f"startup bench: no {what}; last lines:\n{tail}")
                self.arrived.wait(left)
            return found

    def wait_line(self, text: str) -> float:
        def find() -> float | None:
            return next((at for at, line in self.lines if text in line), None)

        at: float = self.wait_for(find, repr(text))
        return at

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)


class Sim:
    """The simulator: frames as (its monotonic stamp, address, command words)."""

    def __init__(self, env: dict[str, str]) -> None:
        args = ["simulate", "--port", "tcp://127.0.0.1:0", "--addresses", "1-4"]
        self.child = Child.spawn([*args, "--trace", "--json"], env)
        self.child.wait_line('"listening"')
        first = next(line for _, line in self.child.lines if '"listening"' in line)
        self.url: str = json.loads(first)["url"]

    def wait_command(self, address: int, command: str, after: float) -> float:
        def find() -> float | None:
            for _, line in self.child.lines:
                if not line.startswith("{"):
                    continue
                event = json.loads(line)
                at = float(event.get("monotonic", -1.0))
                same = event.get("address") == address and event.get("command") == command
                if same and at >= after:
                    return at
            return None

        at: float = self.child.wait_for(find, f"{command!r} to camera {address}")
        return at


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Run:
    off_s: float  # from just before Popen to the OFF's stamp in the simulator
    running_s: float  # from just before Popen to the "running site" line on the pipe


def _engine(folder: Path, db: str, env: dict[str, str]) -> tuple[Child, int]:
    api = _free_port()
    args = ["run", "--tours", str(folder), "--db", db, "--no-live", "--api", f"127.0.0.1:{api}"]
    return Child.spawn(args, env), api


def _wash_on(engine: Child, api: int, sim: Sim) -> float:
    engine.wait_line("control API on")
    asked = time.monotonic()
    ControlClient("127.0.0.1", api, timeout=10.0).control("gate", ["wash", "on"], 60.0)
    return sim.wait_command(1, "aux wash on", after=asked)


def measure(runs: int, tours: int, work: Path) -> list[Run]:
    env = {"BBV_LOCK_DIR": str(work / "locks"), "XDG_DATA_HOME": str(work / "data")}
    (work / "locks").mkdir(exist_ok=True)
    sim = Sim(env)
    folder = work / "site"
    folder.mkdir(exist_ok=True)
    (folder / "site.yaml").write_text(SITE.format(port=sim.url))
    (folder / "tours.yaml").write_text(tours_yaml(tours))
    db = f"sqlite:///{work / 'bbv.sqlite'}"
    engine, api = _engine(folder, db, env)
    out: list[Run] = []
    try:
        for _ in range(runs):
            on = _wash_on(engine, api, sim)
            os.kill(engine.proc.pid, signal.SIGKILL)
            engine.kill()
            spawned = time.monotonic()
            engine, api = _engine(folder, db, env)
            off = sim.wait_command(1, "aux wash off", after=on)
            running = engine.wait_line("running site")
            out.append(Run(off - spawned, running - spawned))
    finally:
        engine.proc.send_signal(signal.SIGTERM)
        try:
            engine.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            engine.kill()
        sim.child.kill()
    return out


def _phase(name: str, runs: list[Run]) -> dict[str, Any]:
    offs = [r.off_s for r in runs]
    return {
        "phase": name,
        "off_s": [round(v, 3) for v in offs],
        "running_s": [round(r.running_s, 3) for r in runs],
        "max_s": round(max(offs), 3),
        "within": sum(v <= BOUND_S for v in offs),
        "runs": len(offs),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--tours", type=int, default=100, help="tours in the site (100)")
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--idle", action="store_true", help="only the idle phase")
    which.add_argument("--load", action="store_true", help="only the loaded phase")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    phases = ["idle"] if args.idle else ["loaded"] if args.load else ["idle", "loaded"]
    results = []
    for name in phases:
        busy = None
        if name == "loaded":
            busy = multiprocessing.Process(target=_busy, daemon=True)
            busy.start()
        try:
            with tempfile.TemporaryDirectory(prefix="bbv-startup-") as work:
                results.append(_phase(name, measure(args.runs, args.tours, Path(work))))
        finally:
            if busy is not None:
                busy.terminate()
                busy.join()
    if args.json:
        print(json.dumps(results))
        return 0
    print(f"start of a new `bbv run` -> wash OFF on the wire ({os.cpu_count()} cores)")
    for phase in results:
        print(f"\n{phase['phase']}:")
        for i, (off, running) in enumerate(zip(phase["off_s"], phase["running_s"], strict=True)):
            print(f"  run {i + 1:2}: OFF {off:6.3f} s   'running site' {running:6.3f} s")
        print(
            f"  max {phase['max_s']:.3f} s; {phase['within']} of {phase['runs']} "
            f"within {BOUND_S:g} s"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
