"""Real processes: ``bbv run`` driving ``bbv simulate`` over a pty.

Each test starts the simulator and one or two engines as child processes and reads
what the simulated receivers saw from the simulator's JSON trace. Bounded: every wait
has a deadline of a few seconds, and every child is killed at the end.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any, TypeVar

import pytest

from scheduler.bus.lease import TAKEOVER_GRACE_S

pytestmark = pytest.mark.slow

BBV = [str(Path(sys.executable).parent / "bbv")]
T = TypeVar("T")


@dataclass
class Child:
    """A child process whose output lines are collected as they come.

    Waits are on a condition the reader thread signals for every line, never on a
    poll; timing comes from the stamps the simulator prints, not from pipe arrival.
    """

    proc: subprocess.Popen[str]
    lines: list[tuple[float, str]] = field(default_factory=list)
    arrived: threading.Condition = field(default_factory=threading.Condition)
    reader: threading.Thread | None = None

    def start_reader(self) -> None:
        def read() -> None:
            assert self.proc.stdout is not None
            for line in self.proc.stdout:
                with self.arrived:
                    self.lines.append((time.monotonic(), line.rstrip("\n")))
                    self.arrived.notify_all()

        self.reader = threading.Thread(target=read, daemon=True)
        self.reader.start()

    def wait_for(self, find: Callable[[], T | None], timeout: float, what: str) -> T:
        """Wait until ``find()`` answers (checked at each new line) or fail after ``timeout``."""
        end = time.monotonic() + timeout
        with self.arrived:
            while True:
                found = find()
                if found is not None:
                    return found
                left = end - time.monotonic()
                if left <= 0:
                    text = "\n".join(line for _, line in self.lines[-30:])
                    raise AssertionError(f"{what} within {timeout} s; last lines:\n{text}")
                self.arrived.wait(left)

    def wait_line(self, pred: Callable[[str], bool], timeout: float) -> tuple[float, str]:
        def find() -> tuple[float, str] | None:
            return next(((at, line) for at, line in self.lines if pred(line)), None)

        return self.wait_for(find, timeout, "no matching line")

    def wait_eof(self, timeout: float = 5.0) -> None:
        """Wait until every line the process wrote has been read."""
        assert self.reader is not None
        self.reader.join(timeout)

    def text(self) -> str:
        return "\n".join(line for _, line in self.lines)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=5)


def spawn(args: list[str], env: dict[str, str] | None = None) -> Child:
    proc = subprocess.Popen(
        [*BBV, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, **(env or {})},
    )
    child = Child(proc)
    child.start_reader()
    return child


class Sim:
    """``bbv simulate --trace --json`` on a pty or TCP port: the receivers' side.

    Event times are the simulator's own: ``monotonic`` is when its line took the frame
    in, on the system's monotonic clock, the one this process's ``time.monotonic``
    reads too.
    """

    def __init__(self, port: str = "pty") -> None:
        self.child = spawn(["simulate", "--port", port, "--addresses", "1-4", "--trace", "--json"])
        _, first = self.child.wait_line(lambda line: '"listening"' in line, 10)
        self.url = json.loads(first)["url"]

    def events(self) -> list[tuple[float, dict[str, Any]]]:
        out = []
        for _, line in list(self.child.lines):
            if line.startswith("{"):
                event = json.loads(line)
                if "command" in event:
                    out.append((float(event["monotonic"]), event))
        return out

    def wait_command(self, address: int, command: str, timeout: float, after: float = 0.0) -> float:
        def find() -> float | None:
            for at, event in self.events():
                if at >= after and event.get("address") == address and event["command"] == command:
                    return at
            return None

        try:
            return self.child.wait_for(find, timeout, f"{command!r} to camera {address}")
        except AssertionError:
            seen = [(round(a, 2), e.get("address"), e["command"]) for a, e in self.events()[-20:]]
            raise AssertionError(
                f"{command!r} never reached camera {address}; last: {seen}"
            ) from None


SITE = """\
site:
  name: proc-site
  timezone: UTC
  location: {{latitude: 51.5, longitude: 0.0}}
  defaults: {{resume_after: 20s, transit: 0s, relay_limits: {{wash: 10s}}}}
  buses:
    main: {{port: "{port}"}}
  cameras:
    gate: {{address: 1, home: 1, wash_preset: 20}}
    quay: {{address: 2, home: 1}}
"""


def write_site(folder: Path, port: str, routines: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "site.yaml").write_text(SITE.format(port=port))
    (folder / "routines.yaml").write_text(textwrap.dedent(routines))
    return folder


def walk_routines() -> str:
    start = (datetime.now(UTC) - timedelta(minutes=1)).strftime("%H:%M")
    # A window that ends before midnight would close during a test run late in the
    # day; a window of "00:00" to "23:59" would too at 23:59. This opened a minute ago
    # and runs until the same time tomorrow, minus a minute.
    end = (datetime.now(UTC) - timedelta(minutes=2)).strftime("%H:%M")
    return f"""\
    tours:
      walk:
        cameras: [gate]
        schedule: {{window: {{from: "{start}", to: "{end}"}}}}
        dwell: 1s
        steps: [{{goto: 2}}, {{goto: 3}}]
    """


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def sim() -> Iterator[Sim]:
    sim = Sim()
    yield sim
    sim.child.stop()


@pytest.fixture
def children() -> Iterator[list[Child]]:
    made: list[Child] = []
    yield made
    for child in made:
        child.stop()


def run_engine(
    tmp_path: Path, folder: Path, children: list[Child], api: int | None = None
) -> Child:
    args = ["run", "--tours", str(folder), "--db", f"sqlite:///{tmp_path / 'bbv.sqlite'}"]
    args += ["--no-live", "--poll", "1s"]
    args += ["--api", f"127.0.0.1:{api}"] if api else ["--no-api"]
    child = spawn(args, env={"XDG_DATA_HOME": str(tmp_path / "data")})
    children.append(child)
    return child


def walk_with_api(tmp_path: Path, port: str, children: list[Child]) -> tuple[Child, int]:
    """An engine walking ``gate`` on the line at ``port``, its control API up: the
    engine and the API's port."""
    folder = write_site(tmp_path / "site", port, walk_routines())
    api = free_port()
    engine = run_engine(tmp_path, folder, children, api=api)
    engine.wait_line(lambda line: "control API on" in line, 15)
    return engine, api


def test_run_drives_the_simulator_and_stops_cleanly_on_sigterm(
    tmp_path: Path, sim: Sim, children: list[Child]
) -> None:
    folder = write_site(tmp_path / "site", sim.url, walk_routines())
    engine = run_engine(tmp_path, folder, children)
    engine.wait_line(lambda line: "running site proc-site" in line, 15)
    # Joined at its next step: the walk alternates goto 2 / goto 3 every second.
    t2 = sim.wait_command(1, "goto 2", 5)
    t3 = sim.wait_command(1, "goto 3", 5, after=t2)
    assert 0.9 < t3 - t2 < 1.2, f"dwell of 1 s came out as {t3 - t2:.3f} s"
    engine.proc.send_signal(signal.SIGTERM)
    assert engine.proc.wait(timeout=10) == 0
    assert "stopping (SIGTERM)" in engine.text()
    home = sim.wait_command(1, "goto 1", 2, after=t3)
    assert home > t3, "the camera went home on the way out"


def test_control_reaches_the_wire_while_it_runs(
    tmp_path: Path, sim: Sim, children: list[Child]
) -> None:
    _, api = walk_with_api(tmp_path, sim.url, children)
    sent = time.monotonic()
    control = bbv_api(api, "control", "quay", "move", "left", "--for", "1s")
    assert control.returncode == 0, control.stderr
    assert control.stdout.startswith("quay: move left")
    moved = sim.wait_command(2, "move left pan-speed=0x20 tilt-speed=0x20", 3, after=sent)
    stopped = sim.wait_command(2, "stop", 3, after=moved)
    assert 0.95 < stopped - moved < 1.2
    status = bbv_api(api, "status", "--json")
    cams = {c["camera"]: c for c in json.loads(status.stdout)["cameras"]}
    assert cams["quay"]["owner"] == "manual" and cams["gate"]["owner"] == "tour"


def test_report_position_through_the_engine_returns_the_receivers_answer(
    tmp_path: Path, sim: Sim, children: list[Child]
) -> None:
    _, api = walk_with_api(tmp_path, sim.url, children)
    asked = bbv_api(api, "control", "quay", "report-position", "--json")
    assert asked.returncode == 0, asked.stderr
    reply = json.loads(asked.stdout)
    sim.wait_command(2, "report-position", 5)
    position = reply["position"]
    assert set(position) == {"pan", "tilt", "zoom", "focus"}
    assert all(isinstance(v, int) and 0 <= v <= 1023 for v in position.values())
    assert reply["message"].startswith("quay: position pan ")


def test_a_site_file_naming_another_port_moves_the_running_engine_to_it(
    tmp_path: Path, children: list[Child]
) -> None:
    first, second = Sim("tcp://127.0.0.1:0"), Sim("tcp://127.0.0.1:0")
    children += [first.child, second.child]
    folder = write_site(tmp_path / "site", first.url, walk_routines())
    engine = run_engine(tmp_path, folder, children)
    engine.wait_line(lambda line: "running site proc-site" in line, 15)
    first.wait_command(1, "goto 2", 5)
    (folder / "site.yaml").write_text(SITE.format(port=second.url))
    _, moved = engine.wait_line(lambda line: ": open on " in line, 15)
    assert second.url.replace("tcp://", "socket://") in moved
    left = time.monotonic()
    second.wait_command(1, "goto 2", 5)
    second.wait_command(1, "goto 3", 5)
    assert [e for at, e in first.events() if at > left] == [], "the old line is left alone"
    assert "Traceback" not in engine.text()
    assert engine.proc.poll() is None


def test_pause_and_resume_from_the_command_line(
    tmp_path: Path, sim: Sim, children: list[Child]
) -> None:
    _, api = walk_with_api(tmp_path, sim.url, children)
    sim.wait_command(1, "goto 2", 5)

    paused = bbv_api(api, "pause", "--for", "10m")
    assert paused.returncode == 0, paused.stderr
    assert paused.stdout.startswith("paused every camera until ")
    status = json.loads(bbv_api(api, "status", "--json").stdout)
    assert set(status["engine"]["paused"]) == {"gate", "quay"}
    assert {c["owner"] for c in status["cameras"]} == {"pause"}
    resumed = bbv_api(api, "resume")
    assert (resumed.returncode, resumed.stdout) == (0, "resumed: gate, quay\n")
    back = time.monotonic()
    # The walk goes on (goto 2 and goto 3 alternate every second).
    sim.wait_command(1, "goto 3", 5, after=back)
    status = json.loads(bbv_api(api, "status", "--json").stdout)
    assert status["engine"]["paused"] == {}


ALARM = """\
    alarms:
      gate-pir:
        on: {event: pir}
        cameras: [gate]
        goto: 7
        while: active
        hold: 10m
"""


def test_an_event_from_the_command_line_sends_the_alarms_goto_and_its_off_hands_back(
    tmp_path: Path, sim: Sim, children: list[Child]
) -> None:
    folder = write_site(tmp_path / "site", sim.url, walk_routines().rstrip(" ") + ALARM)
    api = free_port()
    engine = run_engine(tmp_path, folder, children, api=api)
    engine.wait_line(lambda line: "control API on" in line, 15)
    sim.wait_command(1, "goto 2", 5)
    asked = time.monotonic()
    fired = bbv_api(api, "event", "pir")
    assert fired.returncode == 0, fired.stderr
    assert fired.stdout.startswith("pir on: gate-pir start until "), fired.stdout
    # The receiver's own stamp: goto 7 reached the line after the command was run.
    seen = sim.wait_command(1, "goto 7", 5, after=asked)
    status = json.loads(bbv_api(api, "status", "--json").stdout)
    cams = {c["camera"]: c for c in status["cameras"]}
    assert (cams["gate"]["owner"], cams["gate"]["holder"]) == ("alarm", "alarm:gate-pir")
    off = bbv_api(api, "event", "pir", "--off")
    assert (off.returncode, off.stdout) == (0, "pir off: gate-pir end\n")
    # The walk takes the camera back at its next step.
    sim.wait_command(1, "goto 2", 5, after=seen)
    unknown = bbv_api(api, "event", "pri")
    assert unknown.returncode == 1
    assert unknown.stderr.startswith("bbv: error: engine at http://127.0.0.1:")
    assert "no alarm fires on event 'pri'; did you mean 'pir'?" in unknown.stderr


def test_a_second_engine_on_the_bus_is_refused(
    tmp_path: Path, sim: Sim, children: list[Child]
) -> None:
    folder = write_site(tmp_path / "site", sim.url, walk_routines())
    first = run_engine(tmp_path, folder, children)
    first.wait_line(lambda line: "running site proc-site" in line, 15)
    second = run_engine(tmp_path, folder, children)
    assert second.proc.wait(timeout=15) == 1
    second.wait_eof()
    assert f"is driven by another engine (pid {first.proc.pid} on host" in second.text()
    assert first.proc.poll() is None, "the first engine runs on"


WASH_NOW = """\
jobs:
  rinse:
    cameras: [gate]
    schedule: {{at: "{at}"}}
    end: stay
    steps: [{{wash: 8s}}]
"""


def test_kill_9_mid_wash_then_restart_switches_the_wash_off(
    tmp_path: Path, sim: Sim, children: list[Child]
) -> None:
    # A job due a minute ago, inside the misfire grace: it runs at once when the engine
    # starts, so the wash relay goes on right away.
    at = (datetime.now(UTC) - timedelta(minutes=1)).strftime("%H:%M")
    folder = write_site(tmp_path / "site", sim.url, WASH_NOW.format(at=at))
    first = run_engine(tmp_path, folder, children)
    on = sim.wait_command(1, "aux wash on", 15)
    os.kill(first.proc.pid, signal.SIGKILL)  # the wash lasts 8 s: killed in the middle
    first.proc.wait(timeout=5)
    assert not any(e["command"] == "aux wash off" for _, e in sim.events()), "still on"
    spawned = time.monotonic()
    second = run_engine(tmp_path, folder, children)
    running, _ = second.wait_line(lambda line: "running site proc-site" in line, 15)
    off = sim.wait_command(1, "aux wash off", 5, after=on)
    assert off - running < 1.0, "OFF within a second of the engine's start"
    assert off - spawned < 5.0
    print(f"wash OFF {off - spawned:.2f} s after the restart was spawned")
    assert "1 relay(s) were left ON: switched OFF" in second.text()
    # Stopped cleanly, the engine sends the camera home last: by the time the simulator
    # shows that, it shows everything the engine sent before it.
    second.proc.send_signal(signal.SIGTERM)
    assert second.proc.wait(timeout=10) == 0
    sim.wait_command(1, "goto 1", 5, after=off)
    ons = [e for _, e in sim.events() if e["command"] == "aux wash on"]
    assert len(ons) == 1, "the interrupted job is not run again"


# --- PostgreSQL: a standby takes the bus over -------------------------------------------


@pytest.fixture
def pg_engine_url() -> Iterator[str]:
    """A database of its own on the test server, so no other test's tables interfere."""
    base = os.environ.get("BBV_TEST_PG_URL")
    if not base:
        pytest.skip("BBV_TEST_PG_URL is not set: the PostgreSQL standby test is skipped")
    import psycopg
    from sqlalchemy.engine import make_url

    from scheduler.bus.lease import libpq_conninfo

    name = f"bbv_engine_{os.getpid()}"
    try:
        admin = psycopg.connect(libpq_conninfo(base), autocommit=True, connect_timeout=3)
    except psycopg.Error as err:
        pytest.skip(f"no PostgreSQL server answers at BBV_TEST_PG_URL: {err}")
    with admin:
        admin.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
        admin.execute(f'CREATE DATABASE "{name}"')
    yield make_url(base).set(database=name).render_as_string(hide_password=False)
    with psycopg.connect(libpq_conninfo(base), autocommit=True, connect_timeout=3) as admin:
        admin.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@pytest.mark.pg
def test_a_standby_takes_over_when_the_active_engine_dies(
    tmp_path: Path, children: list[Child], pg_engine_url: str
) -> None:
    sim = Sim("tcp://127.0.0.1:0")  # a serial device server both hosts could reach
    children.append(sim.child)
    at = (datetime.now(UTC) - timedelta(minutes=1)).strftime("%H:%M")
    folder = write_site(tmp_path / "site", sim.url, WASH_NOW.format(at=at))
    base = ["run", "--tours", str(folder), "--db", pg_engine_url, "--no-api", "--no-live"]
    env = {"XDG_DATA_HOME": str(tmp_path / "data")}
    active = spawn(base, env=env)
    children.append(active)
    on = sim.wait_command(1, "aux wash on", 20)
    standby = spawn([*base, "--standby"], env=env)
    children.append(standby)
    standby.wait_line(lambda line: "standby: waiting for the lease of bus main" in line, 15)
    time.sleep(0.5)
    assert "running site" not in standby.text(), "the standby does not drive the bus"
    killed = time.monotonic()
    os.kill(active.proc.pid, signal.SIGKILL)
    took, _ = standby.wait_line(lambda line: "lease of bus main taken" in line, 10)
    off = sim.wait_command(1, "aux wash off", 15, after=on)
    assert took - killed < 3.0, f"took over {took - killed:.2f} s after the kill"
    # Nothing from the standby before the grace an engine cut off from the database
    # has to fence in; then the wash goes OFF at once.
    first = min(at for at, _ in sim.events() if at > took)
    assert first - took >= TAKEOVER_GRACE_S, f"first frame {first - took:.2f} s after the lease"
    assert off - killed < TAKEOVER_GRACE_S + 4.0
    print(f"standby: lease {took - killed:.2f} s, wash OFF {off - killed:.2f} s after kill -9")


def engine_on_a_line_that_goes(tmp_path: Path, children: list[Child]) -> tuple[Child, int, int]:
    """An engine with its API on a serial device server (a simulator on TCP) that is
    killed once the walk has started: the engine, the server's port and the API's."""
    first = Sim("tcp://127.0.0.1:0")
    children.append(first.child)
    port = int(first.url.rsplit(":", 1)[1])
    engine, api = walk_with_api(tmp_path, first.url, children)
    first.wait_command(1, "goto 2", 5)
    first.child.proc.kill()
    first.child.proc.wait(timeout=5)
    engine.wait_line(lambda line: "reopening with back-off" in line, 10)
    return engine, port, api


def bbv_api(api: int, *args: str) -> subprocess.CompletedProcess[str]:
    """``bbv ARGS --api 127.0.0.1:API``, run to its end."""
    return subprocess.run(
        [*BBV, *args, "--api", f"127.0.0.1:{api}"],
        check=False,
        capture_output=True,
        text=True,
        timeout=15,
    )


def test_the_port_vanishing_and_coming_back_needs_no_restart(
    tmp_path: Path, children: list[Child]
) -> None:
    from scheduler.engine.control import ControlClient

    engine, port, api = engine_on_a_line_that_goes(tmp_path, children)
    client = ControlClient("127.0.0.1", api)
    (fault,) = client.status()["faults"]
    assert fault.startswith("bus main: port socket://") and "lost" in fault
    second = Sim(f"tcp://127.0.0.1:{port}")  # the same address comes back
    children.append(second.child)
    arrived = min(
        second.wait_command(1, "goto 2", 15),
        second.wait_command(1, "goto 3", 15),
    )
    # A second of the line's own stamps after the first frame: what came in it.
    second.wait_command(1, "goto 2", 5, after=arrived + 1.0)
    early = [at for at, _ in second.events() if at < arrived + 1.0]
    assert len(early) <= 3, f"no burst of stale frames after the reconnect: {len(early)}"
    assert engine.proc.poll() is None, "the engine ran on throughout"
    engine.wait_line(lambda line: "port back after" in line, 5)
    assert client.status()["faults"] == []


def test_a_manual_goto_while_the_port_is_gone_is_dropped_not_sent_when_it_returns(
    tmp_path: Path, children: list[Child]
) -> None:
    engine, port, api = engine_on_a_line_that_goes(tmp_path, children)
    asked = time.monotonic()
    control = bbv_api(api, "control", "quay", "goto", "7")
    answered = time.monotonic() - asked
    assert control.returncode != 0, control.stdout
    (line,) = control.stderr.strip().splitlines()
    assert "quay: goto 7 dropped, not sent: not on the wire within 1 s" in line, line
    assert answered < 5, f"answered in {answered:.1f} s"
    stop = bbv_api(api, "control", "quay", "stop")
    assert stop.returncode == 0, stop.stderr
    assert "quay: stop queued, not sent yet" in stop.stdout, "a stop is kept for the line"
    second = Sim(f"tcp://127.0.0.1:{port}")  # the same address comes back
    children.append(second.child)
    back = second.wait_command(1, "goto 2", 15)
    # The walk's next steps arrive, the stop too, and the goto asked for while the port
    # was gone never does: it was dropped, not kept for later.
    second.wait_command(2, "stop", 5)
    second.wait_command(1, "goto 3", 5, after=back)
    second.wait_command(1, "goto 2", 5, after=back + 0.5)
    assert [e for _, e in second.events() if e.get("address") == 2 and "goto" in e["command"]] == []
    assert engine.proc.poll() is None


@pytest.mark.pg
def test_an_engine_cut_off_from_the_database_fences_before_the_standby_drives(
    tmp_path: Path, children: list[Child], pg_engine_url: str
) -> None:
    from .test_lease import Link

    # A serial device server taking one client at a time: the standby gets the line
    # only once the active engine has let go of it.
    sim = Sim("tcp://127.0.0.1:0")
    children.append(sim.child)
    folder = write_site(tmp_path / "site", sim.url, walk_routines())
    link = Link(pg_engine_url)  # the active engine's own link to the database
    base = ["run", "--tours", str(folder), "--no-api", "--no-live"]
    env = {"XDG_DATA_HOME": str(tmp_path / "data")}
    active = spawn([*base, "--db", link.url], env=env)
    children.append(active)
    sim.wait_command(1, "goto 2", 20)
    standby = spawn([*base, "--db", pg_engine_url, "--standby"], env=env)
    children.append(standby)
    standby.wait_line(lambda line: "standby: waiting for the lease of bus main" in line, 15)
    time.sleep(1.5)  # the active engine's lease checks see the standby waiting
    cut = time.monotonic()
    link.cut()
    fenced, _ = active.wait_line(lambda line: "a standby was waiting for the bus" in line, 5)
    closed, _ = active.wait_line(lambda line: "fenced: port" in line and "closed" in line, 5)
    took, _ = standby.wait_line(lambda line: "lease of bus main taken" in line, 10)
    drives, _ = standby.wait_line(lambda line: "running site proc-site" in line, 15)
    assert fenced - cut < 1.5, f"fenced {fenced - cut:.2f} s after the link was cut"
    assert closed < took + TAKEOVER_GRACE_S, "the port was let go within the standby's grace"
    after = [(round(at - cut, 2), e["command"]) for at, e in sim.events() if at > closed]
    assert after and after[0][0] >= round(took + TAKEOVER_GRACE_S - cut, 2), (
        f"nothing on the line from the fence to the standby's start: {after[:3]}"
    )
    sim.wait_command(1, "goto 2", 5, after=drives)
    assert active.proc.poll() is None, "the fenced engine waits for its lease"
    link.restore()  # it learns the standby took the bus, and stops sending nothing more
    assert active.proc.wait(timeout=10) == 3
    assert "was taken over by another engine" in active.text()
    assert standby.proc.poll() is None


# --- relays OFF first, before the site loads --------------------------------------------


def _logged_at(line: str) -> datetime:
    """The stamp an engine log line carries (local time, to the millisecond)."""
    return datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f").astimezone()


def test_after_kill_9_the_wash_goes_off_before_the_site_is_loaded(
    tmp_path: Path, sim: Sim, children: list[Child]
) -> None:
    at = (datetime.now(UTC) - timedelta(minutes=1)).strftime("%H:%M")
    folder = write_site(tmp_path / "site", sim.url, WASH_NOW.format(at=at))
    first = run_engine(tmp_path, folder, children)
    on = sim.wait_command(1, "aux wash on", 15)
    os.kill(first.proc.pid, signal.SIGKILL)
    first.proc.wait(timeout=5)
    second = run_engine(tmp_path, folder, children)
    off = sim.wait_command(1, "aux wash off", 5, after=on)
    second.wait_line(lambda line: "running site proc-site" in line, 15)
    # The engine looks at the journal itself once it has loaded the site, and says so:
    # by the stamp of that line the OFF had already reached the line.
    _, safe = second.wait_line(lambda line: "journal shows aux 3 of camera 1 ON" in line, 5)
    reached = next(
        e["time"] for t, e in sim.events() if t == off and e["command"] == "aux wash off"
    )
    assert datetime.fromisoformat(reached) < _logged_at(safe)
    lines = second.text().splitlines()
    early = next(i for i, line in enumerate(lines) if "switched OFF before the site loaded" in line)
    assert "bus main: 1 of 1 relay(s)" in lines[early]
    assert early < next(i for i, line in enumerate(lines) if "journal shows aux 3" in line)
    second.proc.send_signal(signal.SIGTERM)
    assert second.proc.wait(timeout=10) == 0


def test_a_second_engine_refused_the_line_leaves_the_first_s_relay_on(
    tmp_path: Path, sim: Sim, children: list[Child]
) -> None:
    at = (datetime.now(UTC) - timedelta(minutes=1)).strftime("%H:%M")
    folder = write_site(tmp_path / "site", sim.url, WASH_NOW.format(at=at))
    first = run_engine(tmp_path, folder, children)
    on = sim.wait_command(1, "aux wash on", 15)
    # The journal shows the wash ON, as after a crash: but its engine runs and holds the
    # line, so the second process must neither send the OFF nor start.
    second = run_engine(tmp_path, folder, children)
    assert second.proc.wait(timeout=15) == 1
    second.wait_eof()
    (line,) = second.text().splitlines()
    assert line.startswith("bbv: error: bus main (") and "is driven by another engine" in line
    stopping = time.monotonic()
    first.proc.send_signal(signal.SIGTERM)
    assert first.proc.wait(timeout=10) == 0
    # The camera goes home last on the way out: everything sent before is in by then.
    sim.wait_command(1, "goto 1", 5, after=on)
    offs = [t for t, e in sim.events() if e["command"] == "aux wash off" and t > on]
    assert offs and min(offs) > stopping, "the wash went OFF only when its engine stopped"
