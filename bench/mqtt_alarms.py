"""Alarms over MQTT: a panel's message on a trigger topic to the alarm's goto on the line,
and a flood of them.

The engine runs in this process in real time (system clock, its own threads,
APScheduler, the arbiter) on the simulated line ``sim://``, on ``bench/soak.py``'s
site (96 cameras) with alarms fired from MQTT topics, and the MQTT bridge connected to
a broker (the Mosquitto on 127.0.0.1:1883 unless ``--broker`` says). The panel is an
MQTT client in a process of its own (spawned; it competes for no interpreter lock with
the engine). Times on the line are the simulated receivers' own stamps (on the
monotonic clock the panel stamps its publishes with).

(a) Latency: ``--events`` times, ``ON`` published on an alarm's trigger topic, then
    the time until that alarm's ``goto 9`` is on the line, then ``OFF``. Ten alarms on
    cameras c1-c10 take turns, so that no camera's alarm goto is held back (an alarm
    sends at most one goto a second a camera). Twice: an idle bus (no tour window
    open) and a bus at about 80 % load (every camera walking presets at ``--dwell``).
    Printed: p50, p99, max and the bus utilisation the arbiter measured.
(b) Flood: on the loaded bus, ``--flood`` messages in one second from the panel over
    four alarms on c50-c53 (random ON and OFF, paced evenly, QoS 1). Printed: the
    tour frames' lateness p99 (the arbiter's own figure) over the flood second and the
    two after it, against the same length of run just before and again after, without
    events (two baselines: this machine's own noise), and against the four alarms
    fired on once each, together (``bench/alarms.py``'s ``once_each``: what their
    gotos alone cost the tours); RSS; and whether each alarm's
    state afterwards is the one its last message asked for (on: it holds its camera
    and its goto was the last frame to it; off: the tour has it).

``--private`` runs it all again against a Mosquitto of the bench's own with
``set_tcp_nodelay true`` (see ``bench/mqtt.py`` and docs/mqtt.md).

Run:  .venv/bin/python bench/mqtt_alarms.py [--events 200] [--flood 1000] [--dwell 1.0]
                                            [--broker mqtt://127.0.0.1:1883] [--private]
                                            [--json]
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import multiprocessing
import os
import random
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Callable
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import paho.mqtt.client as paho
from alarms import ALARM_PRESET, FLOOD_ALARMS, after_flood, once_each  # the alarm bench
from mqtt import private_broker, tear_down  # the MQTT goto bench beside this one
from paho.mqtt.enums import CallbackAPIVersion
from soak import (  # the soak bench beside this one
    TourLateness,
    make_engine,
    pct,
    rss_mb,
    site_files,
)

from scheduler.bus.pacing import LineFormat
from scheduler.engine.runtime import Engine
from scheduler.integrations.mqtt import MqttBridge, no_delay
from scheduler.protocol import GotoPreset
from scheduler.sim.line import SimLine, TraceEvent
from scheduler.tour.model import Mqtt

CAMERAS = 96
TURNS = 10  # latency alarms, on c1-c10
EVERY_S = 1.05  # an alarm's next start comes after its camera's one-a-second goto
WAIT_S = 5.0


def alarms_text(panel: str) -> str:
    lines = ["alarms:"]
    for k in range(TURNS):
        lines.append(
            f'  pir{k}: {{on: {{mqtt: {panel}/pir{k}, payload: "ON", off: "OFF"}}, '
            f"cameras: [c{1 + k}], goto: {ALARM_PRESET}, while: active, hold: 10m}}"
        )
    for k in range(FLOOD_ALARMS):
        lines.append(
            f'  flood{k}: {{on: {{mqtt: {panel}/flood{k}, payload: "ON", off: "OFF"}}, '
            f"cameras: [c{50 + k}], goto: {ALARM_PRESET}, while: active, hold: 10m}}"
        )
    return "\n".join(lines) + "\n"


def _panel(host: str, port: int, conn: Connection) -> None:
    """Child process: publish what the parent asks. ``(topic, payload)``: one message,
    answered with the instant (``time.monotonic``) just before the publish; ``[(due,
    topic, payload), ...]``: a flood, each at its due instant, answered when the broker
    has them all."""
    client = paho.Client(CallbackAPIVersion.VERSION2, protocol=paho.MQTTv5)
    client.on_socket_open = no_delay
    client.max_queued_messages_set(0)
    client.max_inflight_messages_set(1000)
    client.connect(host, port)
    client.loop_start()
    conn.send(None)  # connected
    while (asked := conn.recv()) is not None:
        if isinstance(asked, tuple):
            began = time.monotonic()
            client.publish(asked[0], asked[1], qos=0)
            conn.send(began)
            continue
        infos = []
        for due, topic, payload in asked:
            pause = due - time.monotonic()
            if pause > 0:
                time.sleep(pause)
            infos.append(client.publish(topic, payload, qos=1))
        for info in infos:
            info.wait_for_publish(WAIT_S)
        conn.send(time.monotonic())
    client.disconnect()
    client.loop_stop()


def answer(conn: Connection, timeout: float = WAIT_S) -> Any:
    if not conn.poll(timeout):
        raise SystemExit("the panel process did not answer")
    return conn.recv()


class Wire:
    """The line's stamps of the alarm gotos, by address."""

    def __init__(self, line: SimLine) -> None:
        self.gotos: list[tuple[float, int]] = []
        self.cond = threading.Condition()
        line.trace = self._trace

    def _trace(self, event: TraceEvent) -> None:
        if event.address is not None and event.command == GotoPreset(ALARM_PRESET):
            with self.cond:
                self.gotos.append((event.at, event.address))
                self.cond.notify_all()

    def wait(self, address: int, after: float) -> float | None:
        def found() -> float | None:
            return next((at for at, a in self.gotos if a == address and at >= after), None)

        with self.cond:
            at: float | None = self.cond.wait_for(found, WAIT_S)
        return at


def latency(
    engine: Engine, wire: Wire, conn: Connection, panel: str, events: int
) -> dict[str, Any]:
    took: list[float] = []
    lost = 0
    utilisation: list[float] = []
    started = [-math.inf] * TURNS
    for i in range(events):
        k = i % TURNS
        wait = started[k] + EVERY_S - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        conn.send((f"{panel}/pir{k}", "ON"))
        sent: float = answer(conn)
        started[k] = sent
        seen = wire.wait(1 + k, sent)
        if seen is None:
            lost += 1
        else:
            took.append((seen - sent) * 1000)
        utilisation.append(engine.buses["main"].arbiter.stats().utilisation)
        conn.send((f"{panel}/pir{k}", "OFF"))
        answer(conn)
    return {
        "p50_ms": round(pct(took, 50), 2),
        "p99_ms": round(pct(took, 99), 2),
        "max_ms": round(max(took, default=math.nan), 2),
        "n": len(took),
        "lost": lost,
        "utilisation": round(sum(utilisation) / len(utilisation), 3),
    }


def flood(
    engine: Engine,
    line: SimLine,
    bridge: MqttBridge,
    conn: Connection,
    *,
    panel: str,
    events: int,
    lateness: Callable[[], list[float]],
) -> dict[str, Any]:
    per = events // FLOOD_ALARMS
    rng = random.Random(7)
    plans = [[rng.random() < 0.5 for _ in range(per)] for _ in range(FLOOD_ALARMS)]
    before = lateness()  # the tour's lateness over the 3 s before (see run)

    def fire(on: bool) -> None:
        at = time.monotonic() + 0.01
        payload = "ON" if on else "OFF"
        conn.send([(at, f"{panel}/flood{k}", payload) for k in range(FLOOD_ALARMS)])
        answer(conn, WAIT_S)

    once = once_each(fire, lateness)
    start = time.monotonic() + 0.05
    messages = sorted(
        (start + i / per + k / events, f"{panel}/flood{k}", "ON" if on else "OFF")
        for k in range(FLOOD_ALARMS)
        for i, on in enumerate(plans[k])
    )
    conn.send(messages)
    done: float = answer(conn, 10 * WAIT_S)
    took = done - start
    during, after, right = after_flood(engine, line, plans, took, lateness)
    return {
        "events": len(messages),
        "seconds": round(took, 3),
        "lateness_p99_ms_without": round(pct(before, 99), 3),
        "lateness_p99_ms_with": round(pct(during, 99), 3),
        "lateness_p99_ms_once_each": round(pct(once, 99), 3),
        "lateness_p99_ms_without_after": round(pct(after, 99), 3),
        "lateness_n": [len(before), len(during), len(after)],
        "alarms_right": right,
        "alarms": FLOOD_ALARMS,
        # Messages the bridge refused (its queue full, or the engine said no).
        "refused": bridge.counts.commands_refused,
    }


def run(events: int, flood_events: int, dwell: float, broker: str) -> dict[str, Any]:
    out: dict[str, Any] = {"broker": broker, "cameras": CAMERAS, "dwell_s": dwell}
    for phase, open_now in (("idle", False), ("loaded", True)):
        name = f"mqtt-alarms-{phase}-{uuid.uuid4().hex[:8]}"
        prefix, panel = f"bbv-bench/{name}", f"bbv-bench/{name}-panel"
        line = SimLine.named(name, range(1, CAMERAS + 1))
        wire = Wire(line)
        tour = TourLateness()
        listen, taken = tour, tour.taken

        with tempfile.TemporaryDirectory() as tmp:
            folder = Path(tmp)
            seconds = events * EVERY_S / TURNS * 2 + 120
            site_files(folder, f"sim://{name}", CAMERAS, dwell, open_now=open_now, seconds=seconds)
            (folder / "alarms.yaml").write_text(alarms_text(panel))
            engine, recorder = make_engine(folder)
            engine.start()
            config = Mqtt(broker=broker, topic_prefix=prefix, discovery=False)
            bridge = MqttBridge(config, engine)
            bridge.start()
            spawn = multiprocessing.get_context("spawn")
            ours, theirs = spawn.Pipe()
            child = spawn.Process(
                target=_panel, args=(config.host, config.port, theirs), daemon=True
            )
            child.start()
            theirs.close()
            answer(ours, 30)
            try:
                if not bridge.wait_connected(True, WAIT_S):
                    raise SystemExit(f"the bridge could not connect to {broker}")
                engine.buses["main"].arbiter.add_listener(listen)
                # The start-up stops go first, and the tour catches up on its start-up
                # burst; the utilisation the arbiter gives is over its last 10 s.
                settle = 2 * CAMERAS / LineFormat().frames_per_second() + dwell + 2.0
                time.sleep(max(settle, 15.0 if open_now else 11.0))
                out[phase] = latency(engine, wire, ours, panel, events)
                if open_now:
                    # The latency phase's gotos and hand-backs settle first: a baseline
                    # taken at once still carried them (p99 60-80 ms before, 1-2 after).
                    time.sleep(6.0)
                    taken()
                    time.sleep(3.0)
                    out["flood"] = flood(
                        engine,
                        line,
                        bridge,
                        ours,
                        panel=panel,
                        events=flood_events,
                        lateness=taken,
                    )
                rss, peak = rss_mb()
                out[f"{phase}_rss_mb"] = round(rss, 1)
                out[f"{phase}_rss_peak_mb"] = round(peak, 1)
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
    return out


def report(result: dict[str, Any], events: int) -> None:
    print(f"broker {result['broker']}:")
    for phase in ("idle", "loaded"):
        r = result[phase]
        print(
            f"  {phase:7} ON -> goto p50 {r['p50_ms']:.2f} ms   p99 {r['p99_ms']:.2f} ms   "
            f"max {r['max_ms']:.2f} ms   ({r['n']} of {events} seen, {r['lost']} lost; bus "
            f"{r['utilisation'] * 100:.0f} % busy)"
        )
    f = result["flood"]
    print(
        f"  flood   {f['events']} messages in {f['seconds']:.2f} s over {FLOOD_ALARMS} alarms: "
        f"tour lateness p99 {f['lateness_p99_ms_with']:.3f} ms with, "
        f"{f['lateness_p99_ms_once_each']:.3f} ms with each alarm fired once, "
        f"{f['lateness_p99_ms_without']:.3f} ms without just before, "
        f"{f['lateness_p99_ms_without_after']:.3f} ms without after "
        f"({'/'.join(str(n) for n in f['lateness_n'])} frames before/with/after, 3 s each)"
    )
    print(
        f"          final state right for {f['alarms_right']} of {f['alarms']} alarms, "
        f"{f['refused']} messages refused"
    )
    print(
        f"  RSS     {result['loaded_rss_mb']} MB after the flood "
        f"(peak {result['loaded_rss_peak_mb']} MB)"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--events", type=int, default=200, help="events per latency phase (200)")
    parser.add_argument("--flood", type=int, default=1000, help="messages in the flood second")
    parser.add_argument("--dwell", type=float, default=1.0, help="dwell per preset, s (1.0)")
    parser.add_argument("--broker", default="mqtt://127.0.0.1:1883")
    parser.add_argument(
        "--private",
        action="store_true",
        help="also run against a mosquitto of its own with set_tcp_nodelay true",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    results = [run(args.events, args.flood, args.dwell, args.broker)]
    if args.private:
        with private_broker() as url:
            row = run(args.events, args.flood, args.dwell, url)
            results.append({**row, "broker": f"{url} (private, set_tcp_nodelay true)"})
    if args.json:
        print(json.dumps(results, sort_keys=True))
        return 0
    load = " ".join(f"{v:.2f}" for v in os.getloadavg())
    print(
        f"alarms over MQTT: {CAMERAS} cameras, dwell {args.dwell} s when loaded; {args.events} "
        f"ON messages a phase -> goto {ALARM_PRESET} on the line"
    )
    print(f"machine load average (1, 5, 15 min) at the end: {load} on {os.cpu_count()} cores")
    for result in results:
        report(result, args.events)
    return 0


if __name__ == "__main__":
    sys.exit(main())
