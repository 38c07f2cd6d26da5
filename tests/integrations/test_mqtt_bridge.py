"""The MQTT bridge against a real broker, with a fake engine behind it.

The shared Mosquitto on 127.0.0.1:1883 serves most tests, each under its own topic
prefix (and discovery prefix); the tests that stop the broker start their own.
Waits wake on messages and on the bridge's connection changes, never on timers.
"""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import textwrap
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from prometheus_client import CollectorRegistry, generate_latest
from prometheus_client.parser import text_string_to_metric_families

from scheduler.engine.metrics import MqttCollector
from scheduler.errors import ControlError, MqttError
from scheduler.integrations.mqtt import MqttBridge
from scheduler.protocol import AuxOn, GotoPreset, Move, Pan
from scheduler.tour.model import Mqtt

from .mqttkit import (
    HOST,
    SITE,
    WAIT_S,
    FakeTarget,
    PrivateBroker,
    Watcher,
    clear_prefix,
    free_port,
    shared_broker,
    site,
    unique_prefix,
)

HERE = Path(__file__).resolve().parent


def config(host: str, port: int, prefix: str, **kw: Any) -> Mqtt:
    return Mqtt(
        broker=f"mqtt://{host}:{port}",
        topic_prefix=prefix,
        discovery_prefix=f"{prefix}/ha",
        keepalive="5s",
        **kw,
    )


@dataclass
class Setup:
    prefix: str
    target: FakeTarget
    bridge: MqttBridge
    watcher: Watcher

    def topic(self, rest: str) -> str:
        return f"{self.prefix}/{rest}"

    def state(self, camera: str) -> dict[str, Any]:
        payload = self.watcher.wait_for(self.topic(f"camera/{camera}/state"))
        state: dict[str, Any] = json.loads(payload)
        return state


def clear_retained(watcher: Watcher, prefix: str | None = None) -> None:
    """Leave nothing retained on the shared broker: what the watcher saw, and under
    ``prefix`` whatever else is there."""
    for topic, payload in list(watcher.latest.items()):
        if payload:
            watcher.publish(topic, b"", retain=True)
    if prefix is not None:
        clear_prefix(*shared_broker(), prefix)


@pytest.fixture
def setup() -> Iterator[Setup]:
    host, port = shared_broker()
    prefix = unique_prefix()
    target = FakeTarget(site())
    watcher = Watcher(host, port, [f"{prefix}/#"])
    bridge = MqttBridge(config(host, port, prefix), target, reconnect_s=(1, 2))
    bridge.start()
    # Its subscriptions went before its "online", on the same connection: in place now.
    watcher.wait_for(f"{prefix}/availability", lambda p: p == b"online")
    try:
        yield Setup(prefix, target, bridge, watcher)
    finally:
        bridge.stop()
        clear_retained(watcher, prefix)
        watcher.close()


def test_availability_and_each_camera_s_state_are_published_retained(setup: Setup) -> None:
    assert setup.watcher.wait_for(setup.topic("availability")) == b"online"
    gate = setup.state("gate")
    assert (gate["camera"], gate["owner"], gate["bus_fault"]) == ("gate", None, False)
    assert setup.state("yard")["address"] == 2
    assert json.loads(setup.watcher.wait_for(setup.topic("pause/state"))) == {
        "paused": False,
        "cameras": {},
    }
    # A client that subscribes later is handed the retained state at once.
    host, port = shared_broker()
    late = Watcher(host, port, [setup.topic("camera/+/state"), setup.topic("availability")])
    try:
        late.wait_for(setup.topic("camera/yard/state"))
        assert all(m.retain for m in late.messages)
    finally:
        late.close()


def test_a_changed_state_is_published_again(setup: Setup) -> None:
    setup.state("gate")
    setup.target.cameras = [
        {
            "camera": "gate",
            "bus": "main",
            "address": 1,
            "owner": "tour",
            "run": "walk",
            "step": 2,
            "step_text": "goto 3",
            "relays": ["lights"],
        },
    ]
    payload = setup.watcher.wait_for(
        setup.topic("camera/gate/state"), lambda p: json.loads(p)["tour"] == "walk"
    )
    assert json.loads(payload)["relays"] == ["lights"]
    # yard is no longer in the status: its retained state is removed.
    setup.watcher.wait_for(setup.topic("camera/yard/state"), lambda p: p == b"")


def test_command_topics_reach_the_engine_in_order_with_their_actor(setup: Setup) -> None:
    w = setup.watcher
    w.publish(setup.topic("camera/gate/goto"), "3")
    w.publish(setup.topic("camera/gate/aux/lights/set"), "ON 10s")
    w.publish(setup.topic("camera/yard/move"), "left 2s")
    w.publish(setup.topic("camera/gate/hold"), "10m")
    w.publish(setup.topic("camera/gate/release"), "")
    w.publish(setup.topic("pause/set"), "ON 30m")
    w.publish(setup.topic("pause/set"), "OFF")
    w.publish(setup.topic("tour/walk/set"), "OFF")
    calls = setup.target.wait_calls(8)
    actor = f"mqtt {setup.prefix}/camera/gate/goto"
    assert calls == [
        ("manual", "gate", GotoPreset(3), None, actor),
        ("manual", "gate", AuxOn(1), 10.0, f"mqtt {setup.prefix}/camera/gate/aux/lights/set"),
        ("manual", "yard", Move(pan=Pan.LEFT), 2.0, f"mqtt {setup.prefix}/camera/yard/move"),
        ("hold", "gate", 600.0, f"mqtt {setup.prefix}/camera/gate/hold"),
        ("release", "gate", f"mqtt {setup.prefix}/camera/gate/release"),
        ("pause", None, 1800.0, f"mqtt {setup.prefix}/pause/set"),
        ("unpause", None, f"mqtt {setup.prefix}/pause/set"),
        ("set_enabled", "walk", False, f"mqtt {setup.prefix}/tour/walk/set"),
    ]


def test_a_refused_command_is_published_on_the_error_topic_and_the_bridge_goes_on(
    setup: Setup,
) -> None:
    w, error = setup.watcher, setup.topic("error")
    setup.target.refuse = ControlError("gate: wash on for 1m refused: the site's wash limit is 10s")
    w.publish(setup.topic("camera/gate/aux/wash/set"), "ON 1m")
    refused = json.loads(w.wait_for(error))
    assert refused == {
        "topic": setup.topic("camera/gate/aux/wash/set"),
        "payload": "ON 1m",
        "error": "gate: wash on for 1m refused: the site's wash limit is 10s",
    }
    # A payload the bridge cannot read is refused without reaching the engine.
    w.publish(setup.topic("camera/gate/goto"), "nowhere")
    w.wait_for(error, lambda p: json.loads(p)["payload"] == "nowhere")
    setup.target.refuse = None
    w.publish(setup.topic("camera/gate/goto"), "2")
    calls = setup.target.wait_calls(2)
    assert calls[-1][:3] == ("manual", "gate", GotoPreset(2))
    assert setup.bridge.counts.commands_refused == 2


def test_discovery_configs_are_retained_and_removed_with_their_camera(setup: Setup) -> None:
    w = setup.watcher
    node = setup.prefix.replace("/", "_")
    yard = setup.topic(f"ha/select/{node}/yard_preset/config")
    doc = json.loads(w.wait_for(yard))
    assert doc["command_topic"] == setup.topic("camera/yard/goto")
    assert doc["availability_topic"] == setup.topic("availability")
    # A reload without yard: its configs go (empty retained payloads), gate's stay.
    without_yard = SITE.replace(
        "    yard: {address: 2, home: 1, aux: {wiper: 2, floodlight: 4}}\n", ""
    ).replace(", floodlight: 6h", "")
    setup.target.site = site(without_yard)
    setup.target.generation = "g2"
    w.wait_for(yard, lambda p: p == b"")
    w.wait_for(setup.topic(f"ha/button/{node}/yard_wiper/config"), lambda p: p == b"")
    assert w.latest[setup.topic(f"ha/select/{node}/gate_preset/config")]


def test_a_start_removes_the_configs_a_former_run_left_for_a_camera_gone() -> None:
    host, port = shared_broker()
    prefix = unique_prefix()
    node = prefix.replace("/", "_")
    ghost = f"{prefix}/ha/sensor/{node}/ghost_owner/config"
    ghost_state = f"{prefix}/camera/ghost/state"
    watcher = Watcher(host, port, [f"{prefix}/#"])
    watcher.publish(ghost, '{"name": "Owner"}', retain=True)
    watcher.publish(ghost_state, '{"camera": "ghost"}', retain=True)
    bridge = MqttBridge(config(host, port, prefix), FakeTarget(site()), reconnect_s=(1, 2))
    bridge.start()
    try:
        watcher.wait_for(ghost, lambda p: p == b"")
        watcher.wait_for(ghost_state, lambda p: p == b"")
    finally:
        bridge.stop()
        clear_retained(watcher, prefix)
        watcher.close()


def test_a_retained_command_is_not_replayed() -> None:
    host, port = shared_broker()
    prefix = unique_prefix()
    watcher = Watcher(host, port, [f"{prefix}/#"])
    watcher.publish(f"{prefix}/camera/gate/goto", "7", retain=True)  # stale, from long ago
    target = FakeTarget(site())
    bridge = MqttBridge(config(host, port, prefix), target, reconnect_s=(1, 2))
    bridge.start()
    try:
        watcher.wait_for(f"{prefix}/availability", lambda p: p == b"online")
        watcher.publish(f"{prefix}/camera/gate/goto", "3")  # live
        calls = target.wait_calls(1)
        assert [c[2] for c in calls] == [GotoPreset(3)], "the stale goto 7 never ran"
    finally:
        bridge.stop()
        clear_retained(watcher, prefix)
        watcher.close()


@dataclass(frozen=True)
class Trig:
    topic: str
    on_payload: str
    off_payload: str | None
    event: str


class Alarmed(FakeTarget):
    triggers: list[Trig]

    def mqtt_triggers(self) -> list[Trig]:
        return list(self.triggers)

    def event(self, name: str, active: bool, actor: str) -> dict[str, Any]:
        return self._call("event", name, active, actor)


def test_alarm_trigger_topics_set_off_events_and_follow_a_reload() -> None:
    host, port = shared_broker()
    prefix = unique_prefix()
    pir, door = f"{prefix}-alarms/pir", f"{prefix}-alarms/door"
    target = Alarmed(site())
    target.triggers = [Trig(pir, "ON", "OFF", "gate-pir")]
    watcher = Watcher(host, port, [f"{prefix}/#"])
    watcher.publish(pir, "ON", retain=True)  # the zone is active on the panel at start
    bridge = MqttBridge(config(host, port, prefix), target, reconnect_s=(1, 2))
    bridge.start()
    try:
        watcher.wait_for(f"{prefix}/availability", lambda p: p == b"online")
        watcher.publish(pir, "OFF")
        watcher.publish(pir, "ON")
        assert target.wait_calls(3) == [
            ("event", "gate-pir", True, f"mqtt {pir}"),
            ("event", "gate-pir", False, f"mqtt {pir}"),
            ("event", "gate-pir", True, f"mqtt {pir}"),
        ]
        target.triggers = [Trig(door, "open", None, "door")]
        target.generation = "g2"
        # The new topic is subscribed once the bridge sees the reload: say it until heard.
        with target.called:
            for _ in range(int(WAIT_S / 0.1)):
                watcher.publish(door, "open")
                if target.called.wait_for(lambda: len(target.calls) > 3, 0.1):
                    break
        assert target.calls[3] == ("event", "door", True, f"mqtt {door}")
        watcher.publish(pir, "ON")  # no longer a trigger
        watcher.publish(f"{prefix}/camera/gate/goto", "5")
        goto = ("manual", "gate", GotoPreset(5), None, f"mqtt {prefix}/camera/gate/goto")
        with target.called:
            assert target.called.wait_for(lambda: goto in target.calls, WAIT_S)
        assert ("event", "gate-pir", True, f"mqtt {pir}") not in target.calls[3:]
    finally:
        bridge.stop()
        watcher.publish(pir, b"", retain=True)
        clear_retained(watcher, prefix)
        watcher.close()


def test_a_retained_trigger_is_a_state_taken_once_and_a_moment_never(tmp_path: Path) -> None:
    """At start a retained ON of a trigger with an OFF starts its alarm, and a retained
    message of a trigger without one (a moment) does not; the same retained state handed
    over again at a reconnect is not taken again."""
    # Persistence: the retained messages outlive the broker's restart below.
    broker = PrivateBroker(tmp_path, f"persistence true\npersistence_location {tmp_path}/\n")
    broker.start()
    host, port = HOST, broker.port
    prefix = unique_prefix()
    pir, beam = f"{prefix}-alarms/pir", f"{prefix}-alarms/beam"
    target = Alarmed(site())
    target.triggers = [Trig(pir, "ON", "OFF", "gate-pir"), Trig(beam, "cut", None, "beam")]
    panel = Watcher(host, port, [f"{prefix}/#"])
    panel.publish(pir, "ON", retain=True)
    panel.publish(beam, "cut", retain=True)
    panel.close()
    bridge = MqttBridge(config(host, port, prefix), target, reconnect_s=(1, 2))
    bridge.start()
    try:
        assert target.wait_calls(1) == [("event", "gate-pir", True, f"mqtt {pir}")]
        broker.stop()
        assert bridge.wait_connected(False, timeout=WAIT_S)
        broker.start()
        assert bridge.wait_connected(timeout=WAIT_S)
        panel = Watcher(host, port, [f"{prefix}/#"])
        # A command behind the retained messages: once it is in, they were all handed over.
        panel.publish(f"{prefix}/camera/gate/release", "")
        release = ("release", "gate", f"mqtt {prefix}/camera/gate/release")
        with target.called:
            assert target.called.wait_for(lambda: release in target.calls, WAIT_S)
        assert target.calls == [("event", "gate-pir", True, f"mqtt {pir}"), release]
        panel.close()
    finally:
        bridge.stop()
        broker.stop()


def test_the_metrics_count_the_connection_and_the_messages(setup: Setup) -> None:
    setup.watcher.publish(setup.topic("camera/gate/goto"), "3")
    setup.target.wait_calls(1)
    registry = CollectorRegistry()
    registry.register(MqttCollector(setup.bridge.counts, setup.bridge.config.broker))
    samples = {
        s.name: s
        for family in text_string_to_metric_families(generate_latest(registry).decode())
        for s in family.samples
    }
    broker = setup.bridge.config.broker
    assert samples["bbv_mqtt_connected"].value == 1.0
    assert samples["bbv_mqtt_connected"].labels == {"broker": broker}
    assert samples["bbv_mqtt_connects_total"].value == 1.0
    assert samples["bbv_mqtt_messages_received_total"].value >= 1
    assert samples["bbv_mqtt_messages_published_total"].value >= 3  # online, 2 states, ...
    assert samples["bbv_mqtt_commands_refused_total"].value == 0


def test_a_credential_variable_unset_is_one_line_at_start() -> None:
    mqtt = Mqtt(broker="mqtt://127.0.0.1", username_env="BBV_TEST_MQTT_USER")
    with pytest.raises(MqttError) as err:
        MqttBridge(mqtt, FakeTarget(site()), env={})
    assert str(err.value) == (
        "mqtt: username_env names BBV_TEST_MQTT_USER, which is not set in the environment: "
        "export BBV_TEST_MQTT_USER=... before bbv run"
    )
    tls = Mqtt(broker="mqtts://127.0.0.1", tls={"ca_file": "no-such-ca.pem"})
    with pytest.raises(MqttError, match=r"tls\.ca_file no-such-ca\.pem is not a readable file"):
        MqttBridge(tls, FakeTarget(site()), env={})


def test_the_broker_going_and_coming_back(tmp_path: Path) -> None:
    broker = PrivateBroker(tmp_path)
    broker.start()
    prefix = unique_prefix()
    target = FakeTarget(site())
    bridge = MqttBridge(config("127.0.0.1", broker.port, prefix), target, reconnect_s=(1, 2))
    bridge.start()
    try:
        assert bridge.wait_connected(True, WAIT_S)
        broker.stop()
        assert bridge.wait_connected(False, WAIT_S)
        assert "not connected" in (bridge.fault() or "")
        reads = len(target.calls)
        broker.start()  # no persistence: everything retained is gone with the old one
        assert bridge.wait_connected(True, WAIT_S + 2)
        assert bridge.fault() is None
        watcher = Watcher("127.0.0.1", broker.port, [f"{prefix}/#"])
        try:
            watcher.wait_for(f"{prefix}/availability", lambda p: p == b"online")
            watcher.wait_for(f"{prefix}/camera/gate/state")
            node = prefix.replace("/", "_")
            watcher.wait_for(f"{prefix}/ha/select/{node}/gate_preset/config")
            late = Watcher("127.0.0.1", broker.port, [f"{prefix}/#"])
            try:  # republished retained: a client that comes later is handed them
                late.wait_for(f"{prefix}/ha/select/{node}/gate_preset/config")
                late.wait_for(f"{prefix}/camera/gate/state")
                assert late.wait_for(f"{prefix}/availability") == b"online"
                assert all(m.retain for m in late.messages)
            finally:
                late.close()
            watcher.publish(f"{prefix}/camera/gate/goto", "4")
            assert target.wait_calls(reads + 1)[-1][2] == GotoPreset(4)
        finally:
            watcher.close()
        assert bridge.counts.connects == 2
    finally:
        bridge.stop()
        broker.stop()


KILLED = """\
import sys
sys.path.insert(0, {here!r})
from mqttkit import FakeTarget, site
from scheduler.integrations.mqtt import MqttBridge
from scheduler.tour.model import Mqtt
bridge = MqttBridge(Mqtt(broker="mqtt://127.0.0.1:{port}", topic_prefix={prefix!r},
                         discovery=False, keepalive="5s"), FakeTarget(site()))
bridge.start()
bridge.wait_connected(True, 10)
print("connected", flush=True)
sys.stdin.read()
"""


def test_the_last_will_says_offline_when_the_engine_dies(tmp_path: Path) -> None:
    broker = PrivateBroker(tmp_path)
    broker.start()
    prefix = unique_prefix()
    watcher = Watcher("127.0.0.1", broker.port, [f"{prefix}/availability"])
    script = textwrap.dedent(KILLED).format(here=str(HERE), port=broker.port, prefix=prefix)
    child = subprocess.Popen(
        [sys.executable, "-c", script], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        assert child.stdout is not None
        assert child.stdout.readline().strip() == "connected"
        watcher.wait_for(f"{prefix}/availability", lambda p: p == b"online")
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=WAIT_S)
        watcher.wait_for(f"{prefix}/availability", lambda p: p == b"offline")
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
        watcher.close()
        broker.stop()


def test_a_clean_stop_says_offline_itself(setup: Setup) -> None:
    setup.watcher.wait_for(setup.topic("availability"), lambda p: p == b"online")
    setup.bridge.stop()
    setup.watcher.wait_for(setup.topic("availability"), lambda p: p == b"offline")
    assert setup.bridge.fault() is None


def _openssl(*args: str) -> None:
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed (needed to make the test's certificates)")
    subprocess.run(["openssl", *args], check=True, capture_output=True)


def certificates(tmp: Path) -> tuple[Path, Path, Path]:
    """A CA, and a server certificate it signed for 127.0.0.1: (ca, cert, key)."""
    ca_key, ca, key, csr, cert = (tmp / n for n in ("ca.key", "ca.pem", "s.key", "s.csr", "s.pem"))
    _openssl(
        "req",
        "-x509",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-days",
        "2",
        "-subj",
        "/CN=test CA",
        "-keyout",
        str(ca_key),
        "-out",
        str(ca),
    )
    _openssl(
        "req",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-subj",
        "/CN=127.0.0.1",
        "-keyout",
        str(key),
        "-out",
        str(csr),
    )
    ext = tmp / "san.cnf"
    ext.write_text("subjectAltName=IP:127.0.0.1\n")
    _openssl(
        "x509",
        "-req",
        "-in",
        str(csr),
        "-CA",
        str(ca),
        "-CAkey",
        str(ca_key),
        "-CAcreateserial",
        "-days",
        "2",
        "-extfile",
        str(ext),
        "-out",
        str(cert),
    )
    return ca, cert, key


def test_tls_with_the_site_s_ca_and_a_refusal_without_it(tmp_path: Path) -> None:
    ca, cert, key = certificates(tmp_path)
    tls_port = free_port()
    broker = PrivateBroker(
        tmp_path,
        f"listener {tls_port} 127.0.0.1\ncafile {ca}\ncertfile {cert}\nkeyfile {key}\n",
    )
    broker.start()
    prefix = unique_prefix()
    good = Mqtt(
        broker=f"mqtts://127.0.0.1:{tls_port}",
        topic_prefix=prefix,
        tls={"ca_file": str(ca)},
        discovery=False,
        keepalive="5s",
    )
    bridge = MqttBridge(good, FakeTarget(site()), reconnect_s=(1, 2))
    bridge.start()
    try:
        assert bridge.wait_connected(True, WAIT_S), bridge.fault()
    finally:
        bridge.stop()
    # The system's CAs do not know the test's CA: verification refuses the broker.
    strict = Mqtt(
        broker=f"mqtts://127.0.0.1:{tls_port}", topic_prefix=prefix, discovery=False, keepalive="5s"
    )
    refused = MqttBridge(strict, FakeTarget(site()), reconnect_s=(1, 2))
    refused.start()
    try:
        with refused.changed:
            assert refused.changed.wait_for(lambda: refused.last_error is not None, WAIT_S)
        assert not refused.connected
    finally:
        refused.stop()
        broker.stop()


def test_credentials_come_from_the_environment(tmp_path: Path) -> None:
    passwd = tmp_path / "passwd"
    if shutil.which("mosquitto_passwd") is None:
        pytest.skip("mosquitto_passwd is not installed (needed for a broker with users)")
    subprocess.run(["mosquitto_passwd", "-b", "-c", str(passwd), "engine", "s3cret"], check=True)
    broker = PrivateBroker(tmp_path, f"password_file {passwd}\n")
    broker.start()
    prefix = unique_prefix()
    mqtt = config("127.0.0.1", broker.port, prefix, username_env="U", password_env="P")
    try:
        bridge = MqttBridge(mqtt, FakeTarget(site()), env={"U": "engine", "P": "s3cret"})
        bridge.start()
        try:
            assert bridge.wait_connected(True, WAIT_S), bridge.fault()
        finally:
            bridge.stop()
        wrong = MqttBridge(mqtt, FakeTarget(site()), env={"U": "engine", "P": "guess"})
        wrong.start()
        try:
            with wrong.changed:
                assert wrong.changed.wait_for(lambda: wrong.last_error is not None, WAIT_S)
            assert not wrong.connected
            assert "s3cret" not in repr(wrong.__dict__) and "guess" not in (wrong.fault() or "")
        finally:
            wrong.stop()
    finally:
        broker.stop()
