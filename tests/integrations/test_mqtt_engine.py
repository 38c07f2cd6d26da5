"""The bridge in front of a real engine: an MQTT goto reaches the simulated receiver,
the engine refuses over MQTT what it refuses over the API, and ``bbv run`` starts and
stops the bridge with the engine (offline on a clean stop)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import textwrap
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from engine.test_processes import Child, free_port, spawn, walk_routines

from scheduler.cli.engine import status_tables
from scheduler.clock import SystemClock
from scheduler.engine.control import ControlClient
from scheduler.engine.recorder import Recorder, Records
from scheduler.engine.runtime import Engine, EngineOptions
from scheduler.engine.safety import MemoryJournal
from scheduler.engine.testing import TextSource
from scheduler.integrations.mqtt import MqttBridge
from scheduler.protocol import AuxOn, Command, GotoPreset, Stop
from scheduler.sim.line import SimLine, TraceEvent

from .mqttkit import WAIT_S, Watcher, clear_prefix, shared_broker, unique_prefix

SITE = """\
site:
  name: mqtt-engine
  timezone: UTC
  location: {{latitude: 51.5, longitude: 0.0}}
  defaults: {{relay_limits: {{wash: 10s}}}}
  buses:
    main: {{port: "{port}"}}
  cameras:
    gate: {{address: 1, home: 1, wash_preset: 20}}
    quay: {{address: 2, home: 1, aux: [lights, wiper]}}
  mqtt:
    broker: "mqtt://{host}:{broker}"
    topic_prefix: {prefix}
    discovery_prefix: {prefix}/ha
    keepalive: 5s
{more}"""


class Wire:
    """What the simulated line's receivers acted on, waited for frame by frame."""

    def __init__(self, line: SimLine) -> None:
        self.seen: list[tuple[int, Command]] = []
        self._cond = threading.Condition()
        line.trace = self._trace

    def _trace(self, event: TraceEvent) -> None:
        # "ignored": a goto of a preset the receiver never saved still reached it.
        if (
            event.kind in ("command", "ignored")
            and event.address is not None
            and event.command is not None
        ):
            with self._cond:
                self.seen.append((event.address, event.command))
                self._cond.notify_all()

    def wait(self, address: int, command: Command) -> None:
        with self._cond:
            assert self._cond.wait_for(lambda: (address, command) in self.seen, WAIT_S), (
                f"{command} never reached {address}: {self.seen[-10:]}"
            )


@dataclass
class Live:
    prefix: str
    engine: Engine
    bridge: MqttBridge
    watcher: Watcher
    wire: Wire


@pytest.fixture
def live() -> Iterator[Live]:
    host, port = shared_broker()
    prefix = unique_prefix()
    name = prefix.replace("/", "-")
    line = SimLine.named(name)
    wire = Wire(line)
    text = SITE.format(port=f"sim://{name}", host=host, broker=port, prefix=prefix, more="")
    engine, recorder = _started({"site.yaml": text})
    watcher = Watcher(host, port, [f"{prefix}/#"])
    assert engine.site.mqtt is not None
    bridge = MqttBridge(engine.site.mqtt, engine, reconnect_s=(1, 2))
    bridge.start()
    watcher.wait_for(f"{prefix}/availability", lambda p: p == b"online")
    try:
        yield Live(prefix, engine, bridge, watcher, wire)
    finally:
        bridge.stop()
        engine.stop()
        recorder.stop()
        watcher.close()
        clear_prefix(host, port, prefix)


def _started(texts: dict[str, str]) -> tuple[Engine, Recorder]:
    """An engine on ``texts`` with the system clock and a recorder of its own, started."""
    clock = SystemClock()
    recorder = Recorder(clock)
    recorder.start()
    engine = Engine(
        TextSource(texts),
        clock=clock,
        journal=MemoryJournal(),
        records=Records(None, recorder, engine="mqtt-test"),
        options=EngineOptions(engine_id="mqtt-test", home_on_stop=False),
    )
    engine.start()
    return engine, recorder


def test_a_goto_published_reaches_the_simulated_receiver(live: Live) -> None:
    live.watcher.publish(f"{live.prefix}/camera/gate/goto", "4")
    live.wire.wait(1, GotoPreset(4))
    state = live.watcher.wait_for(
        f"{live.prefix}/camera/gate/state",
        lambda p: bool(p) and (json.loads(p)["last_frame"] or {}).get("command") == "goto 4",
    )
    assert json.loads(state)["owner"] == "manual"


def test_the_engine_refuses_over_mqtt_what_it_refuses_over_the_api(live: Live) -> None:
    w, error = live.watcher, f"{live.prefix}/error"
    w.publish(f"{live.prefix}/camera/gate/aux/wash/set", "ON 1m")
    refused = json.loads(w.wait_for(error))
    assert "the site's wash limit is 10s" in refused["error"]
    w.publish(f"{live.prefix}/camera/quay/aux/3/set", "ON")
    refused = json.loads(w.wait_for(error, lambda p: b"quay" in p))
    assert "quay has no wash output (aux 3) in the site file" in refused["error"]
    w.publish(f"{live.prefix}/camera/quay/aux/lights/set", "ON 2s")  # declared: it goes
    live.wire.wait(2, AuxOn(1))
    assert (1, AuxOn(3)) not in live.wire.seen and (2, AuxOn(3)) not in live.wire.seen


def test_a_pause_over_mqtt_is_published_retained(live: Live) -> None:
    live.watcher.publish(f"{live.prefix}/pause/set", "ON 30m")
    payload = live.watcher.wait_for(
        f"{live.prefix}/pause/state", lambda p: json.loads(p)["paused"] is True
    )
    assert set(json.loads(payload)["cameras"]) == {"gate", "quay"}
    assert set(live.engine.paused()) == {"gate", "quay"}
    live.watcher.publish(f"{live.prefix}/pause/set", "OFF")
    live.watcher.wait_for(f"{live.prefix}/pause/state", lambda p: json.loads(p)["paused"] is False)


def test_a_camera_gone_in_a_reload_takes_its_configs_and_state_with_it(live: Live) -> None:
    w, node = live.watcher, live.prefix.replace("/", "_")
    quay = f"{live.prefix}/ha/select/{node}/quay_preset/config"
    w.wait_for(quay)
    w.wait_for(f"{live.prefix}/camera/quay/state")
    source = live.engine.source
    assert isinstance(source, TextSource)
    text = source.texts["site.yaml"].replace(
        "    quay: {address: 2, home: 1, aux: [lights, wiper]}\n", ""
    )
    source.change("site.yaml", text)
    live.engine.reload()
    w.wait_for(quay, lambda p: p == b"")
    w.wait_for(f"{live.prefix}/ha/switch/{node}/quay_aux_lights/config", lambda p: p == b"")
    w.wait_for(f"{live.prefix}/camera/quay/state", lambda p: p == b"")
    assert w.latest[f"{live.prefix}/ha/select/{node}/gate_preset/config"], "gate stays"


def test_the_status_shows_the_link(live: Live) -> None:
    live.engine.links["mqtt"] = live.bridge.link
    status = live.engine.status()
    link = status["links"]["mqtt"]
    assert (link["state"], link["broker"], link["prefix"]) == (
        "connected",
        live.bridge.config.broker,
        live.prefix,
    )
    lines = [r for r in status_tables(status) if isinstance(r, str) and r.startswith("mqtt:")]
    assert len(lines) == 1 and lines[0].startswith(
        f"mqtt: connected to {live.bridge.config.broker}"
    )


def test_the_engine_drives_on_without_a_broker() -> None:
    name = f"mqtt-nobroker-{unique_prefix().split('/')[1]}"
    wire = Wire(SimLine.named(name))
    text = SITE.format(
        port=f"sim://{name}", host="127.0.0.1", broker=free_port(), prefix="bbvtest/x", more=""
    )
    engine, recorder = _started({"site.yaml": text})
    assert engine.site.mqtt is not None
    bridge = MqttBridge(engine.site.mqtt, engine, reconnect_s=(1, 2))
    bridge.start()
    try:
        engine.manual("gate", GotoPreset(6), None, actor="test")
        wire.wait(1, GotoPreset(6))
        assert not bridge.connected
        assert (bridge.fault() or "").startswith(f"mqtt: not connected to {bridge.config.broker}")
    finally:
        bridge.stop()
        engine.stop()
        recorder.stop()


def _run(
    tmp_path: Path, text: str, env: dict[str, str] | None = None, api: int | None = None
) -> Child:
    folder = tmp_path / "site"
    folder.mkdir()
    (folder / "site.yaml").write_text(text)
    args = ["run", "--tours", str(folder), "--db", f"sqlite:///{tmp_path / 'bbv.sqlite'}"]
    args += ["--no-live", "--poll", "1s"]
    args += ["--api", f"127.0.0.1:{api}"] if api else ["--no-api"]
    return spawn(args, env={"XDG_DATA_HOME": str(tmp_path / "data"), **(env or {})})


@pytest.mark.slow
def test_bbv_run_bridges_the_site_and_says_offline_when_it_stops(tmp_path: Path) -> None:
    host, port = shared_broker()
    prefix = unique_prefix()
    name = prefix.replace("/", "-")
    text = SITE.format(port=f"sim://{name}", host=host, broker=port, prefix=prefix, more="")
    watcher = Watcher(host, port, [f"{prefix}/#"])
    api = free_port()
    child = _run(tmp_path, text, api=api)
    try:
        watcher.wait_for(f"{prefix}/availability", lambda p: p == b"online", timeout=30)
        link = ControlClient(port=api).status()["links"]["mqtt"]
        assert (link["state"], link["prefix"]) == ("connected", prefix)
        watcher.publish(f"{prefix}/camera/gate/goto", "3")
        watcher.wait_for(
            f"{prefix}/camera/gate/state",
            lambda p: bool(p) and (json.loads(p)["last_frame"] or {}).get("command") == "goto 3",
        )
        child.proc.send_signal(signal.SIGTERM)
        watcher.wait_for(f"{prefix}/availability", lambda p: p == b"offline")
        assert child.proc.wait(timeout=WAIT_S) == 0
    finally:
        child.stop()
        watcher.close()
        clear_prefix(host, port, prefix)


def test_bbv_run_stops_at_once_on_an_unset_credential_variable(tmp_path: Path) -> None:
    more = "    username_env: BBV_TEST_MQTT_NOBODY\n"
    text = SITE.format(
        port="sim://mqtt-unset", host="127.0.0.1", broker=1883, prefix="bbvtest/unset", more=more
    )
    child = _run(tmp_path, text)
    assert child.proc.wait(timeout=30) != 0
    child.wait_eof()
    errors = [line for line in child.text().splitlines() if line.startswith("bbv: error:")]
    assert errors == [
        "bbv: error: mqtt: username_env names BBV_TEST_MQTT_NOBODY, which is not set in the "
        "environment: export BBV_TEST_MQTT_NOBODY=... before bbv run"
    ]
    assert "Traceback" not in child.text()


def test_paho_is_not_imported_without_a_bridge() -> None:
    code = textwrap.dedent(
        """\
        import sys
        import scheduler.cli, scheduler.cli.engine, scheduler.engine.daemon
        import scheduler.engine.runtime, scheduler.engine.metrics, scheduler.tour.model
        print(sorted(m for m in sys.modules if m.startswith(("paho", "scheduler.integrations"))))
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_an_alarm_fires_during_a_pause_over_mqtt_and_the_resume_hands_back() -> None:
    """Paused over MQTT, an MQTT alarm still takes its camera; its OFF gives the camera
    back to the pause (the tour sends nothing), and the resume back to the tour."""
    host, port = shared_broker()
    prefix = unique_prefix()
    name = prefix.replace("/", "-")
    wire = Wire(SimLine.named(name))
    pir = f"{prefix}-panel/pir"
    routines = textwrap.dedent(walk_routines()) + textwrap.dedent(
        f"""\
        alarms:
          gate-pir:
            on: {{mqtt: {pir}, payload: "ON", off: "OFF"}}
            cameras: [gate]
            goto: 7
            while: active
            hold: 10m
        """
    )
    text = SITE.format(port=f"sim://{name}", host=host, broker=port, prefix=prefix, more="")
    engine, recorder = _started({"site.yaml": text, "routines.yaml": routines})
    watcher = Watcher(host, port, [f"{prefix}/#"])
    assert engine.site.mqtt is not None
    bridge = MqttBridge(engine.site.mqtt, engine, reconnect_s=(1, 2))
    bridge.start()
    state = f"{prefix}/camera/gate/state"

    def owner(want: str) -> Callable[[bytes], bool]:
        return lambda p: bool(p) and json.loads(p)["owner"] == want

    try:
        watcher.wait_for(f"{prefix}/availability", lambda p: p == b"online")
        watcher.wait_for(state, owner("tour"))
        watcher.publish(f"{prefix}/pause/set", "ON")
        watcher.wait_for(state, owner("pause"))
        watcher.publish(pir, "ON")
        wire.wait(1, GotoPreset(7))
        fired = wire.seen.index((1, GotoPreset(7)))
        watcher.wait_for(state, owner("alarm"))
        # A timed move of quay: its stop comes 1.5 s later, longer than a walk step.
        moved = len(wire.seen)
        watcher.publish(f"{prefix}/camera/quay/move", "left 1500ms")
        with wire._cond:
            assert wire._cond.wait_for(lambda: (2, Stop()) in wire.seen[moved:], WAIT_S)
        watcher.publish(pir, "OFF")
        watcher.wait_for(state, owner("pause"))
        resumed = len(wire.seen)
        watcher.publish(f"{prefix}/pause/set", "OFF")
        watcher.wait_for(state, owner("tour"))
        walk = ((1, GotoPreset(2)), (1, GotoPreset(3)))
        assert not [s for s in wire.seen[fired:resumed] if s in walk], "the paused walk sent"
        with wire._cond:  # the walk goes on at its next step
            assert wire._cond.wait_for(
                lambda: any(s in walk for s in wire.seen[resumed:]), WAIT_S
            ), wire.seen[resumed:]
    finally:
        bridge.stop()
        engine.stop()
        recorder.stop()
        watcher.publish(pir, b"", retain=True)
        watcher.close()
        clear_prefix(host, port, prefix)
