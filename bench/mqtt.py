"""MQTT command to the wire: a ``goto`` published on a camera's command topic, until that
frame is on the simulated line.

The engine runs in this process in real time (system clock, its own threads, the
arbiter) on an in-process simulated line ``sim://`` (software-paced, as a pty is),
with the MQTT bridge connected to a broker (the Mosquitto on 127.0.0.1:1883 unless
``--broker`` says). An MQTT client in a separate process (as Home Assistant is one:
it competes for no interpreter lock with the engine) publishes ``goto N`` on camera
``c96``'s goto topic; the latency is the line's own stamp of that frame (its
``TraceEvent.at``, on the system's monotonic clock) minus the instant just before the
publish call. ``--count`` messages (200), each after the previous frame arrived, in
two phases:

1. idle: nothing else on the bus;
2. loaded: 95 other cameras walk presets with a dwell chosen for about 80 % of the
   line's capacity (9600 8N1: 120 frames/s), so a goto waits for the frame on the
   wire and goes ahead of the queued tour frames (the manual lane is above them).

For each phase the same goto is also handed to the engine directly
(``Engine.manual``, the call the bridge makes) as a baseline: the difference is the
broker round trip and the bridge. Printed: p50, p99 and max in ms, and the bus
utilisation the engine measured over the 10 s before the gotos began (the start-up
stops are out of it by then: the idle bus carries nothing; the loaded one, the tour).

``--private`` runs both phases again against a Mosquitto of the bench's own with
``set_tcp_nodelay true``: Mosquitto's default leaves Nagle's algorithm on, and a
message it forwards can wait for the bridge's delayed ACK (40 ms).

Run:  .venv/bin/python bench/mqtt.py [--count 200] [--broker mqtt://127.0.0.1:1883]
                                     [--private] [--json]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import multiprocessing
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from datetime import UTC, datetime, timedelta
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import paho.mqtt.client as paho
from paho.mqtt.enums import CallbackAPIVersion

from scheduler.bus.pacing import LineFormat
from scheduler.bus.stats import percentile
from scheduler.clock import SystemClock
from scheduler.engine.recorder import Recorder, Records
from scheduler.engine.runtime import Engine, EngineOptions
from scheduler.engine.safety import MemoryJournal
from scheduler.engine.sources import FileSource
from scheduler.integrations.mqtt import MqttBridge, no_delay
from scheduler.protocol import GotoPreset
from scheduler.sim.line import SimLine, TraceEvent
from scheduler.tour.model import Mqtt

CAMERAS = 96
BENCH = 96  # the camera the gotos go to; the others walk in the loaded phase
LOAD = 0.72
WAIT_S = 5.0


def site_text(port: str, loaded: bool) -> str:
    fps = LineFormat().frames_per_second()
    walkers = CAMERAS - 1
    dwell_ms = round(walkers / (LOAD * fps) * 1000)
    cams = "\n".join(f"    c{i}: {{address: {i}, home: 1}}" for i in range(1, CAMERAS + 1))
    text = textwrap.dedent(
        f"""\
        site:
          name: mqtt-bench
          timezone: UTC
          location: {{latitude: 51.5, longitude: 0.0}}
          defaults: {{transit: 0s}}
          buses:
            main: {{port: "{port}"}}
          cameras:
        """
    )
    text += cams + "\n"
    if loaded:
        now = datetime.now(UTC)
        start, end = now - timedelta(minutes=1), now + timedelta(hours=1)
        names = ", ".join(f"c{i}" for i in range(1, CAMERAS) if i != BENCH)
        text += textwrap.dedent(
            f"""\
            tours:
              walk:
                cameras: [{names}]
                schedule: {{window: {{from: "{start:%H:%M}", to: "{end:%H:%M}"}}}}
                dwell: {dwell_ms}ms
                stagger: {max(1, dwell_ms // walkers)}ms
                end: stay
                steps: [{{goto: 1}}, {{goto: 2}}, {{goto: 3}}, {{goto: 4}}]
            """
        )
    return text


class Wire:
    """The line's stamps of the gotos camera ``BENCH`` received."""

    def __init__(self, line: SimLine) -> None:
        self.gotos: list[tuple[float, int]] = []
        self.cond = threading.Condition()
        line.trace = self._trace

    def _trace(self, event: TraceEvent) -> None:
        if event.address == BENCH and isinstance(event.command, GotoPreset):
            with self.cond:
                self.gotos.append((event.at, event.command.preset))
                self.cond.notify_all()

    def wait(self, preset: int, after: float) -> float:
        def found() -> float | None:
            return next((at for at, p in self.gotos if p == preset and at >= after), None)

        with self.cond:
            at = self.cond.wait_for(found, WAIT_S)
        if at is None:
            raise SystemExit(f"goto {preset} never reached camera {BENCH}")
        return at


def _publisher(host: str, port: int, topic: str, conn: Connection) -> None:
    """Child process: publish each preset the parent sends, answering the instant
    (``time.monotonic``, the clock the line stamps with) just before the publish."""
    client = paho.Client(CallbackAPIVersion.VERSION2, protocol=paho.MQTTv5)
    client.on_socket_open = no_delay  # as the bridge does (see its docstring)
    client.connect(host, port)
    client.loop_start()
    conn.send(None)  # connected
    while (preset := conn.recv()) is not None:
        began = time.monotonic()
        client.publish(topic, str(preset), qos=0)
        conn.send(began)
    client.disconnect()
    client.loop_stop()


def answer(conn: Connection) -> Any:
    """The publisher's next answer, or the bench stops saying why."""
    if not conn.poll(WAIT_S):
        raise SystemExit("the publisher process did not answer")
    return conn.recv()


def forget(host: str, port: int, topics: list[str]) -> None:
    """Remove what the bench's bridge left retained on the broker."""
    client = paho.Client(CallbackAPIVersion.VERSION2, protocol=paho.MQTTv5)
    client.connect(host, port)
    client.loop_start()
    for info in [client.publish(t, b"", qos=1, retain=True) for t in topics]:
        info.wait_for_publish(WAIT_S)
    client.disconnect()
    client.loop_stop()


def tear_down(
    conn: Connection,
    child: Any,
    *,
    bridge: MqttBridge,
    engine: Engine,
    recorder: Recorder,
    config: Mqtt,
    prefix: str,
    cameras: int,
) -> None:
    """Stop a bench's publisher process, bridge, engine and recorder, and remove what
    the bridge left retained under ``prefix`` (availability, pause, cameras c1-cN)."""
    with contextlib.suppress(OSError):
        conn.send(None)
    child.join(timeout=WAIT_S)
    bridge.stop()
    engine.stop()
    recorder.stop()
    topics = [f"{prefix}/availability", f"{prefix}/pause/state"]
    topics += [f"{prefix}/camera/c{i}/state" for i in range(1, cameras + 1)]
    forget(config.host, config.port, topics)


def measure(count: int, send: Callable[[int], float], wire: Wire) -> list[float]:
    """Latencies of ``count`` gotos; ``send`` sends one and says when it began."""
    out = []
    for i in range(count):
        preset = 5 + i % 8  # never the tour's presets, and a new one each time
        began = send(preset)
        out.append(wire.wait(preset, began) - began)
        time.sleep(0.01)  # a breath between commands, as a person's clicks have
    return out


def summary(values: list[float]) -> dict[str, float]:
    ms = [v * 1000 for v in values]
    return {
        "n": len(ms),
        "p50_ms": round(percentile(ms, 50), 3),
        "p99_ms": round(percentile(ms, 99), 3),
        "max_ms": round(max(ms), 3),
    }


def phase(loaded: bool, count: int, broker: str) -> dict[str, Any]:
    name = f"mqtt-bench-{uuid.uuid4().hex[:8]}"
    prefix = f"bbv-bench/{name}"
    line = SimLine.named(name)
    wire = Wire(line)
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "site.yaml").write_text(site_text(f"sim://{name}", loaded))
        clock = SystemClock()
        recorder = Recorder(clock)
        recorder.start()
        engine = Engine(
            FileSource([Path(tmp)]),
            clock=clock,
            journal=MemoryJournal(),
            records=Records(None, recorder, engine="mqtt-bench"),
            options=EngineOptions(engine_id="mqtt-bench", home_on_stop=False),
        )
        engine.start()
        config = Mqtt(broker=broker, topic_prefix=prefix, discovery=False)
        bridge = MqttBridge(config, engine)
        bridge.start()
        topic = f"{prefix}/camera/c{BENCH}/goto"
        # Spawned, not forked: a fork of this process, its engine and paho threads running,
        # can inherit a lock some thread held and hang.
        spawn = multiprocessing.get_context("spawn")
        ours, theirs = spawn.Pipe()
        child = spawn.Process(
            target=_publisher, args=(config.host, config.port, topic, theirs), daemon=True
        )
        child.start()
        theirs.close()  # the child's end: a child that dies makes recv() fail, not hang
        answer(ours)
        try:
            if not bridge.wait_connected(True, WAIT_S):
                raise SystemExit(f"the bridge could not connect to {broker}")
            # The start-up stops (two per camera) go first, then the tour settles in.
            # The start-up stops (two per camera) leave the 10 s the utilisation is measured
            # over, and the tour fills it.
            time.sleep(2 * CAMERAS / LineFormat().frames_per_second() + 10.0)
            before = engine.status()["buses"][0]  # the last 10 s: the tour alone

            def publish(preset: int) -> float:
                ours.send(preset)
                began: float = answer(ours)
                return began

            def direct(preset: int) -> float:
                began = time.monotonic()
                engine.manual(f"c{BENCH}", GotoPreset(preset), None, actor="bench")
                return began

            via_mqtt = measure(count, publish, wire)
            baseline = measure(count, direct, wire)
            return {
                "phase": "loaded" if loaded else "idle",
                "mqtt": summary(via_mqtt),
                "direct": summary(baseline),
                "utilisation": before["utilisation"],
                "frames_per_s": before["frames_per_s"],
                "drops": before["drops"],
                "tour_lateness_p99_ms": before["scheduled_lateness_p99_ms"],
            }
        finally:
            tear_down(
                ours,
                child,
                bridge=bridge,
                engine=engine,
                recorder=recorder,
                config=config,
                prefix=prefix,
                cameras=CAMERAS,
            )


@contextlib.contextmanager
def private_broker() -> Iterator[str]:
    """``mosquitto`` on a free port with ``set_tcp_nodelay true``; its URL."""
    binary = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = int(sock.getsockname()[1])
    with tempfile.TemporaryDirectory() as tmp:
        conf = Path(tmp) / "mosquitto.conf"
        conf.write_text(
            f"listener {port} 127.0.0.1\nallow_anonymous true\npersistence false\n"
            "set_tcp_nodelay true\n"
        )
        proc = subprocess.Popen([binary, "-c", str(conf)], stderr=subprocess.DEVNULL)
        try:
            deadline = time.monotonic() + WAIT_S
            while True:
                try:
                    socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
                    break
                except OSError:
                    if time.monotonic() > deadline:
                        raise SystemExit(f"mosquitto did not start on port {port}") from None
                    time.sleep(0.02)
            yield f"mqtt://127.0.0.1:{port}"
        finally:
            proc.terminate()
            proc.wait(timeout=WAIT_S)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--count", type=int, default=200)
    parser.add_argument("--broker", default="mqtt://127.0.0.1:1883")
    parser.add_argument(
        "--private",
        action="store_true",
        help="also run against a mosquitto of its own with set_tcp_nodelay true",
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    logging.getLogger("scheduler").setLevel(logging.WARNING)
    results = []
    for loaded in (False, True):
        results.append({"broker": args.broker, **phase(loaded, args.count, args.broker)})
    if args.private:
        with private_broker() as url:
            for loaded in (False, True):
                row = phase(loaded, args.count, url)
                results.append({"broker": "private, set_tcp_nodelay true", **row})
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    load = " ".join(f"{v:.2f}" for v in os.getloadavg())
    print(f"goto published on MQTT -> that frame on the wire; {args.count} messages per phase")
    print(f"machine load average (1, 5, 15 min) at the end: {load} on {os.cpu_count()} cores")
    print(f"{'phase':<8} {'path':<7} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8}  bus")
    broker = None
    for r in results:
        if r["broker"] != broker:
            broker = r["broker"]
            print(f"broker {broker}:")
        load = (
            f"{r['utilisation'] * 100:.0f} % ({r['frames_per_s']:.0f} frames/s, {r['drops']} drops)"
        )
        for path in ("mqtt", "direct"):
            s = r[path]
            print(
                f"{r['phase']:<8} {path:<7} {s['p50_ms']:>8.2f} {s['p99_ms']:>8.2f} "
                f"{s['max_ms']:>8.2f}  {load}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
