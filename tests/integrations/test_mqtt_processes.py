"""Real processes end to end: ``bbv simulate`` on a pty, ``bbv run`` from a SQLite
store with its MQTT bridge on the broker, an alarm panel and a home automation as
plain MQTT clients of the test.

Waits are on messages, output lines and the simulator's own stamps, never on a timer.
"""

from __future__ import annotations

import json
import signal
import subprocess
import textwrap
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from engine.test_processes import BBV, Child, Sim, bbv_api, free_port, spawn, walk_routines

from scheduler.engine.control import ControlClient

from .mqttkit import WAIT_S, Watcher, clear_prefix, shared_broker, unique_prefix

pytestmark = pytest.mark.slow

SITE = """\
site:
  name: mqtt-proc
  timezone: UTC
  location: {{latitude: 51.5, longitude: 0.0}}
  defaults: {{resume_after: 20s, transit: 0s, relay_limits: {{wash: 10s}}}}
  buses:
    main: {{port: "{port}"}}
  cameras:
    gate: {{address: 1, home: 1, wash_preset: 20}}
    quay: {{address: 2, home: 1}}
  mqtt:
    broker: "mqtt://{host}:{broker}"
    topic_prefix: {prefix}
    discovery_prefix: {prefix}/ha
    keepalive: 5s
"""

ALARM = """\
alarms:
  gate-pir:
    on: {{mqtt: {topic}, payload: "ON", off: "OFF"}}
    cameras: [gate]
    goto: 7
    while: active
    hold: 10m
"""


@dataclass
class Site:
    folder: Path
    db: str
    prefix: str
    pir: str
    watcher: Watcher
    env: dict[str, str]

    def state(self, camera: str) -> str:
        return f"{self.prefix}/camera/{camera}/state"


@pytest.fixture
def site(tmp_path: Path) -> Iterator[tuple[Site, Sim]]:
    """The site with its walk and its MQTT alarm, applied to a store; the simulator."""
    host, port = shared_broker()
    prefix = unique_prefix()
    pir = f"{prefix}-panel/zone/gate-pir"
    sim = Sim()
    folder = tmp_path / "site"
    folder.mkdir()
    (folder / "site.yaml").write_text(
        SITE.format(port=sim.url, host=host, broker=port, prefix=prefix)
    )
    walk = textwrap.dedent(walk_routines())
    (folder / "routines.yaml").write_text(walk + ALARM.format(topic=pir))
    db = f"sqlite:///{tmp_path / 'bbv.sqlite'}"
    applied = subprocess.run(
        [*BBV, "tour", "apply", str(folder), "--db", db],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert applied.returncode == 0, applied.stderr
    watcher = Watcher(host, port, [f"{prefix}/#", pir])
    env = {"XDG_DATA_HOME": str(tmp_path / "data")}
    try:
        yield Site(folder, db, prefix, pir, watcher, env), sim
    finally:
        sim.child.stop()
        watcher.publish(pir, b"", retain=True)
        watcher.close()
        clear_prefix(host, port, prefix)


def run(site: Site, api: int) -> Child:
    args = ["run", "--db", site.db, "--no-live", "--poll", "1s", "--api", f"127.0.0.1:{api}"]
    child = spawn(args, env=site.env)
    child.wait_line(lambda line: "control API on" in line, 20)
    return child


def stop(child: Child) -> None:
    child.proc.send_signal(signal.SIGTERM)
    assert child.proc.wait(timeout=WAIT_S) == 0
    child.stop()


def owner_is(want: str | None) -> Any:
    def check(payload: bytes) -> bool:
        return bool(payload) and json.loads(payload)["owner"] == want

    return check


def audit_of(site: Site, api: int, count: int) -> list[dict[str, Any]]:
    """The alarm's audit entries once ``count`` of them are in the database (the engine
    records off its lock; each try is a read of the log, bounded by a deadline)."""
    client = ControlClient(port=api)
    deadline = time.monotonic() + WAIT_S
    while True:
        entries = client.request("GET", "/log?kind=audit&limit=50")["entries"]
        alarms = [e for e in entries if str(e.get("action", "")).startswith("alarm gate-pir")]
        if len(alarms) >= count or time.monotonic() > deadline:
            return alarms


def test_an_mqtt_alarm_takes_the_camera_and_its_off_hands_it_back_to_the_tour(
    site: tuple[Site, Sim],
) -> None:
    s, sim = site
    api = free_port()
    engine = run(s, api)
    try:
        s.watcher.wait_for(f"{s.prefix}/availability", lambda p: p == b"online", timeout=30)
        sim.wait_command(1, "goto 2", 10)
        s.watcher.wait_for(s.state("gate"), owner_is("tour"))

        asked = time.monotonic()
        s.watcher.publish(s.pir, "ON")
        # The receiver's own stamp: the alarm's goto reached the line after the message.
        seen = sim.wait_command(1, "goto 7", 5, after=asked)
        state = json.loads(s.watcher.wait_for(s.state("gate"), owner_is("alarm")))
        assert state["holder"] == "alarm:gate-pir"

        s.watcher.publish(s.pir, "OFF")
        s.watcher.wait_for(s.state("gate"), owner_is("tour"))
        # The walk takes the camera back at its next step (goto 2 and 3 alternate).
        back = min(
            sim.wait_command(1, "goto 2", 5, after=seen),
            sim.wait_command(1, "goto 3", 5, after=seen),
        )
        assert back > seen

        entries = audit_of(s, api, 2)
        actors = {e["actor"] for e in entries}
        assert actors == {f"mqtt {s.pir}"}, entries
    finally:
        stop(engine)
    # The command line reads the same from the database.
    log = subprocess.run(
        [*BBV, "log", "audit", "--db", s.db, "--json"],
        capture_output=True,
        text=True,
        timeout=30,
        check=True,
    )
    lines = [json.loads(line) for line in log.stdout.splitlines()]
    alarms = [(e["actor"], e["action"].split(",")[0]) for e in lines if "gate-pir" in e["action"]]
    assert sorted(alarms) == [
        (f"mqtt {s.pir}", "alarm gate-pir ended: off"),
        (f"mqtt {s.pir}", "alarm gate-pir started"),
    ]


def test_a_zone_active_on_the_panel_at_start_fires_its_alarm(site: tuple[Site, Sim]) -> None:
    s, sim = site
    # The panel's state, retained, from before the engine started.
    s.watcher.publish(s.pir, "ON", retain=True)
    started = time.monotonic()
    engine = run(s, free_port())
    try:
        seen = sim.wait_command(1, "goto 7", 30, after=started)
        s.watcher.wait_for(s.state("gate"), owner_is("alarm"), timeout=30)
        # The panel clears the zone, retained as panels do: the walk has the camera again.
        s.watcher.publish(s.pir, "OFF", retain=True)
        s.watcher.wait_for(s.state("gate"), owner_is("tour"))
        sim.wait_command(1, "goto 2", 5, after=seen)
    finally:
        stop(engine)


def test_a_tour_is_switched_off_and_on_from_the_command_line_and_over_mqtt(
    site: tuple[Site, Sim],
) -> None:
    s, sim = site
    api = free_port()
    engine = run(s, api)
    try:
        s.watcher.wait_for(s.state("gate"), owner_is("tour"), timeout=30)
        off = bbv_api(api, "tour", "disable", "walk")
        assert off.returncode == 0, off.stderr
        assert off.stdout.startswith("disabled tour walk (revision "), off.stdout
        s.watcher.wait_for(s.state("gate"), owner_is(None))
        status = ControlClient(port=api).status()
        assert {c["camera"]: c["run"] for c in status["cameras"]}["gate"] is None
        stored = subprocess.run(
            [*BBV, "tour", "show", "walk", "--db", s.db, "--json"],
            capture_output=True,
            text=True,
            timeout=30,
            check=True,
        )
        assert json.loads(stored.stdout)["enabled"] is False

        asked = time.monotonic()
        s.watcher.publish(f"{s.prefix}/tour/walk/set", "ON")
        s.watcher.wait_for(s.state("gate"), owner_is("tour"))
        sim.wait_command(1, "goto 2", 5, after=asked)
    finally:
        stop(engine)
