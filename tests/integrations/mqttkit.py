"""Test helpers for the MQTT bridge: a broker to talk to, a watching client, a fake engine.

``broker()`` is the Mosquitto on 127.0.0.1:1883 (the test skips, saying so, when
nothing answers); :class:`PrivateBroker` starts a ``mosquitto -p PORT`` of its own for
the tests that stop the broker. :class:`Watcher` subscribes and keeps what arrives,
and its waits wake on each message, never on a timer.
"""

from __future__ import annotations

import itertools
import os
import shutil
import socket
import subprocess
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import paho.mqtt.client as paho
import pytest
from paho.mqtt.enums import CallbackAPIVersion

from scheduler.protocol import Command
from scheduler.tour.loader import load_texts
from scheduler.tour.model import Site

HOST, PORT = "127.0.0.1", 1883
WAIT_S = 10.0
_count = itertools.count(1)


def answers(host: str, port: int, timeout: float = 0.5) -> bool:
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return True
    except OSError:
        return False


def shared_broker() -> tuple[str, int]:
    if not answers(HOST, PORT):
        pytest.skip(f"no MQTT broker answers on {HOST}:{PORT} (start mosquitto to run this)")
    return HOST, PORT


def unique_prefix() -> str:
    """A topic prefix no other test (or run) shares."""
    return f"bbvtest/{uuid.uuid4().hex[:10]}-{next(_count)}"


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind((HOST, 0))
        return int(sock.getsockname()[1])


class PrivateBroker:
    """``mosquitto -p PORT`` of the test's own, started and stopped at will (same port)."""

    def __init__(self, tmp: Path, extra: str = "") -> None:
        binary = shutil.which("mosquitto") or (
            "/usr/sbin/mosquitto" if os.access("/usr/sbin/mosquitto", os.X_OK) else None
        )
        if binary is None:
            pytest.skip("the mosquitto binary is not installed (needed for a private broker)")
        self.binary, self.port = binary, free_port()
        self.conf = tmp / "mosquitto.conf"
        anonymous = "false" if "password_file" in extra else "true"
        # Started as root, mosquitto becomes user mosquitto, who cannot read the test's files.
        if os.geteuid() == 0:
            extra = "user root\n" + extra
        self.conf.write_text(
            f"listener {self.port} {HOST}\nallow_anonymous {anonymous}\npersistence false\n" + extra
        )
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        self.proc = subprocess.Popen(
            [self.binary, "-c", str(self.conf)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        deadline = time.monotonic() + WAIT_S
        while not answers(HOST, self.port, timeout=0.2):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                err = self.proc.stderr.read().decode() if self.proc.stderr else ""
                raise AssertionError(f"mosquitto did not start on {self.port}: {err}")
            threading.Event().wait(0.02)  # connection attempts, not a sleep on the outcome

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            self.proc.wait(timeout=WAIT_S)
        self.proc = None


@dataclass
class Message:
    topic: str
    payload: bytes
    retain: bool


class Watcher:
    """A plain MQTT client that keeps every message of its subscriptions."""

    def __init__(self, host: str, port: int, topics: list[str]) -> None:
        self.messages: list[Message] = []
        self.latest: dict[str, bytes] = {}
        self._cond = threading.Condition()
        self._connected = threading.Event()
        self._topics = topics
        self.client = paho.Client(CallbackAPIVersion.VERSION2, protocol=paho.MQTTv5)
        self.client.on_connect = self._on_connect
        self.client.on_message = self._on_message
        self.client.connect(host, port)
        self.client.loop_start()
        assert self._connected.wait(WAIT_S), "the watcher could not connect"

    def _on_connect(self, client: paho.Client, *_args: Any) -> None:
        client.subscribe([(t, 1) for t in self._topics])
        self._connected.set()

    def _on_message(self, _client: paho.Client, _userdata: Any, msg: paho.MQTTMessage) -> None:
        with self._cond:
            self.messages.append(Message(msg.topic, bytes(msg.payload), bool(msg.retain)))
            self.latest[msg.topic] = bytes(msg.payload)
            self._cond.notify_all()

    def wait(self, find: Callable[[], Any], what: str, timeout: float = WAIT_S) -> Any:
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                found = find()
                if found is not None and found is not False:
                    return found
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"timed out waiting for {what}")
                self._cond.wait(left)

    def wait_for(
        self, topic: str, pred: Callable[[bytes], bool] = bool, timeout: float = WAIT_S
    ) -> bytes:
        def find() -> bytes | None:
            for msg in reversed(self.messages):
                if msg.topic == topic:
                    return msg.payload if pred(msg.payload) else None
            return None

        found: bytes = self.wait(find, f"a message on {topic}", timeout)
        return found

    def publish(self, topic: str, payload: str | bytes, *, retain: bool = False) -> None:
        self.client.publish(topic, payload, qos=1, retain=retain).wait_for_publish(WAIT_S)

    def close(self) -> None:
        self.client.disconnect()
        self.client.loop_stop()


SITE = """\
site:
  name: mqtt-site
  timezone: UTC
  location: {latitude: 51.5, longitude: 0.0}
  defaults: {relay_limits: {wash: 10s, wiper: 1m, lights: 18h, floodlight: 6h}}
  buses:
    main: {port: sim://mqtt-unused}
  cameras:
    gate: {address: 1, home: 1, wash_preset: 20}
    yard: {address: 2, home: 1, aux: {wiper: 2, floodlight: 4}}
"""


def site(text: str = SITE) -> Site:
    return load_texts({"site.yaml": text}).site


@dataclass
class FakeTarget:
    """An engine as the bridge sees it: calls are recorded, ``refuse`` makes them fail."""

    site: Site
    calls: list[tuple[Any, ...]] = field(default_factory=list)
    refuse: Exception | None = None
    generation: str = "g1"
    cameras: list[dict[str, Any]] = field(default_factory=list)
    paused: dict[str, str | None] = field(default_factory=dict)
    called: threading.Condition = field(default_factory=threading.Condition)

    def _call(self, *call: Any) -> dict[str, Any]:
        with self.called:
            self.calls.append(call)
            self.called.notify_all()
        if self.refuse is not None:
            raise self.refuse
        return {"message": "ok"}

    def wait_calls(self, count: int, timeout: float = WAIT_S) -> list[tuple[Any, ...]]:
        deadline = time.monotonic() + timeout
        with self.called:
            while len(self.calls) < count:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"{len(self.calls)} call(s), wanted {count}: {self.calls}")
                self.called.wait(left)
            return list(self.calls)

    def status(self) -> dict[str, Any]:
        cameras = self.cameras or [
            {
                "camera": n,
                "bus": c.bus,
                "address": c.address,
                "owner": None,
                "run": None,
                "relays": [],
            }
            for n, c in self.site.cameras.items()
        ]
        return {
            "engine": {"generation": self.generation, "paused": dict(self.paused)},
            "cameras": cameras,
            "buses": [{"bus": "main", "port_state": "open", "fault": None}],
        }

    def manual(
        self, camera: str, command: Command, duration_s: float | None, actor: str
    ) -> dict[str, Any]:
        return self._call("manual", camera, command, duration_s, actor)

    def hold(self, camera: str, duration_s: float | None, actor: str) -> dict[str, Any]:
        return self._call("hold", camera, duration_s, actor)

    def release(self, camera: str, actor: str) -> dict[str, Any]:
        return self._call("release", camera, actor)

    def pause(
        self, cameras: list[str] | None, duration_s: float | None, actor: str
    ) -> dict[str, Any]:
        return self._call("pause", cameras, duration_s, actor)

    def unpause(self, cameras: list[str] | None, actor: str) -> dict[str, Any]:
        return self._call("unpause", cameras, actor)

    def set_enabled(self, name: str, enabled: bool, actor: str) -> dict[str, Any]:
        return self._call("set_enabled", name, enabled, actor)


def clear_prefix(host: str, port: int, prefix: str) -> None:
    """Remove every retained message under ``prefix`` from the broker.

    The broker hands a new subscription its retained messages before anything
    published after the subscription, so once a marker published afterwards has come
    back, every retained message under the prefix is in hand.
    """
    watcher = Watcher(host, port, [f"{prefix}/#"])
    try:
        marker = f"{prefix}/cleanup-{uuid.uuid4().hex[:6]}"
        watcher.publish(marker, b"x")
        watcher.wait_for(marker)
        for msg in list(watcher.messages):
            if msg.retain and msg.payload:
                watcher.publish(msg.topic, b"", retain=True)
    finally:
        watcher.close()
