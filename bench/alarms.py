"""Alarms: an event on the control API to the alarm's goto on the line, and a flood.

The engine runs in this process in real time (system clock, its own threads,
APScheduler, the arbiter) on the simulated line ``sim://`` with its control API on
127.0.0.1 at a free port; the site is ``bench/soak.py``'s (its helpers build it) with
alarms added. Times on the line are the simulated receivers' own stamps
(``Reception.at``, on the monotonic clock the client stamps its requests with).

(a) Latency: ``--events`` times, ``POST /events/pir`` (state on) from a client on a
    kept-alive connection, then the time until the alarm's ``goto 9`` to camera c1 is
    on the line (received), then ``{"state": "off"}`` and a pause so the next start is
    a start. Twice: on an idle bus (no tour window open) and on a bus at about 80 %
    load (``--cameras`` cameras walking presets at ``--dwell``). Printed: p50, p99,
    max, and the bus utilisation the arbiter measured.
(b) Flood: on the loaded bus, ``--flood`` events in one second, as the MQTT bridge
    hands them on (``Engine.event`` from threads of this process: four, each driving
    its own alarm on its own camera with random ON and OFF, paced evenly; what the
    HTTP server costs per request is ``bench/api.py``'s subject). Printed: the
    scheduled-frame lateness p99 (the arbiter's own figure, tour frames only) over the
    flood second and the two after it, against the same length of run just before
    and again 1.5 s after, without events (two baselines: this machine's own noise),
    and against the four alarms fired on once each, together (:func:`once_each`:
    what their gotos alone cost the tours, taking slots before them by rank);
    the cost of one ``Engine.event`` call; RSS; and whether each alarm's state
    afterwards is the one its last event asked for (on: it holds its camera, its goto
    the last frame to it on the line; off: the tour has it).

Run:  .venv/bin/python bench/alarms.py [--events 200] [--flood 1000] [--cameras 96]
                                       [--dwell 1.0] [--json]
"""

from __future__ import annotations

import argparse
import http.client
import json
import logging
import math
import random
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from soak import (  # the soak bench beside this one
    TourLateness,
    make_engine,
    pct,
    rss_mb,
    site_files,
)

from scheduler.bus.pacing import LineFormat
from scheduler.clock import SystemClock
from scheduler.engine.control import ControlServer
from scheduler.engine.runtime import Engine
from scheduler.protocol import GotoPreset
from scheduler.sim.line import SimLine

ALARM_PRESET = 9  # the tours walk presets 1-4: a goto 9 is the alarm's
FLOOD_ALARMS = 4
WAIT_S = 2.0  # a goto not on the line this long after its event counts as lost


def _alarms_text() -> str:
    lines = ["alarms:"]
    lines.append(
        f"  pir: {{on: {{event: pir}}, cameras: [c1], goto: {ALARM_PRESET}, while: active, "
        "hold: 10m}"
    )
    for k in range(FLOOD_ALARMS):
        # Cameras far from c1, each its own alarm: one connection's events, in order.
        lines.append(
            f"  flood{k}: {{on: {{event: flood{k}}}, cameras: [c{50 + k}], "
            f"goto: {ALARM_PRESET}, while: active, hold: 10m}}"
        )
    return "\n".join(lines) + "\n"


class Api:
    """One kept-alive connection to the control API."""

    def __init__(self, address: tuple[str, int]) -> None:
        self._conn = http.client.HTTPConnection(*address, timeout=10)

    def event(self, name: str, on: bool) -> dict[str, Any]:
        body = json.dumps({"state": "on" if on else "off", "actor": "bench"})
        self._conn.request("POST", f"/events/{name}", body, {"Content-Type": "application/json"})
        resp = self._conn.getresponse()
        answer: dict[str, Any] = json.loads(resp.read())
        if resp.status != 200:
            raise RuntimeError(f"POST /events/{name}: {resp.status} {answer}")
        return answer

    def close(self) -> None:
        self._conn.close()


def _goto_after(line: SimLine, address: int, after: float, timeout: float) -> float | None:
    """The line's stamp of the first alarm goto to ``address`` received after ``after``."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        for r in reversed(line.received):
            if r.at <= after:
                break
            if r.address == address and r.command == GotoPreset(ALARM_PRESET):
                return r.at
        time.sleep(0.0005)
    return None


def latency(engine: Engine, line: SimLine, api: Api, events: int) -> dict[str, Any]:
    took: list[float] = []
    lost = 0
    utilisation: list[float] = []
    for _ in range(events):
        sent = time.monotonic()
        api.event("pir", True)
        seen = _goto_after(line, 1, sent, WAIT_S)
        if seen is None:
            lost += 1
        else:
            took.append((seen - sent) * 1000)
        utilisation.append(engine.buses["main"].arbiter.stats().utilisation)
        api.event("pir", False)
        # The next ON is a start, and its goto is not held back (one a second a camera).
        time.sleep(1.05)
    return {
        "p50_ms": round(pct(took, 50), 2),
        "p99_ms": round(pct(took, 99), 2),
        "max_ms": round(max(took, default=math.nan), 2),
        "n": len(took),
        "lost": lost,
        "utilisation": round(sum(utilisation) / len(utilisation), 3),
    }


def once_each(fire: Callable[[bool], None], lateness: Callable[[], list[float]]) -> list[float]:
    """The flood's reference: its alarms fired on once each, at the same moment, then
    off; the tours' lateness over the 3 s after the ON. On a loaded bus their gotos
    (manual lane, before the tours) leave a backlog the tours work off in the spare
    slots: that is what the alarms cost, whatever number of events fired them."""
    fire(True)
    time.sleep(3.0)
    taken = lateness()
    fire(False)
    # The tours take their cameras back at their next step, and no camera's next
    # alarm goto is held back (one a second a camera).
    time.sleep(3.0)
    lateness()
    return taken


def after_flood(
    engine: Engine,
    line: SimLine,
    plans: list[list[bool]],
    took: float,
    lateness: Callable[[], list[float]],
) -> tuple[list[float], list[float], int]:
    """The flood's end, ``took`` seconds after it began: the tours' lateness over the
    flood second and the two after it, again over 3 s without events (this machine's
    noise), and how many alarms are in the state their last event asked for (on: it
    holds its camera, c50 onwards, and its goto was the last frame to it; off: the
    tour has it)."""
    time.sleep(max(0.0, 3.0 - took))
    during = lateness()
    time.sleep(1.5)  # a goto held back (one a second a camera) goes meanwhile
    lateness()
    time.sleep(3.0)
    after = lateness()
    right = 0
    status = {c["camera"]: c for c in engine.status()["cameras"]}
    for k, plan in enumerate(plans):
        camera, wanted, address = f"c{50 + k}", plan[-1], 50 + k
        on = engine.alarms.book.is_on(f"flood{k}")
        owner = status[camera]["owner"]
        alarm_gotos = [
            r.at
            for r in line.received
            if r.address == address and r.command == GotoPreset(ALARM_PRESET)
        ]
        last_any = [r.at for r in line.received if r.address == address and r.command]
        at_preset = bool(alarm_gotos) and last_any[-1] == alarm_gotos[-1]
        if on == wanted and (owner == "alarm") == wanted and (at_preset or not wanted):
            right += 1
    return during, after, right


def flood(
    engine: Engine, line: SimLine, events: int, lateness: Callable[[], list[float]]
) -> dict[str, Any]:
    per = events // FLOOD_ALARMS
    rng = random.Random(7)
    plans = [[rng.random() < 0.5 for _ in range(per)] for _ in range(FLOOD_ALARMS)]
    before = lateness()  # scheduled lateness over the 3 s before (see run)

    def fire(on: bool) -> None:
        for k in range(FLOOD_ALARMS):
            engine.event(f"flood{k}", on, actor="bench")

    once = once_each(fire, lateness)
    sent = [0] * FLOOD_ALARMS
    errors: list[str] = []
    start = time.monotonic() + 0.05

    calls: list[float] = []

    def drive(k: int) -> None:
        try:
            for i, on in enumerate(plans[k]):
                due = start + i / per  # paced evenly over the second
                pause = due - time.monotonic()
                if pause > 0:
                    time.sleep(pause)
                t0 = time.perf_counter()
                engine.event(f"flood{k}", on, actor="bench")
                calls.append(time.perf_counter() - t0)
                sent[k] += 1
        except Exception as err:  # reported, not raised, from a thread
            errors.append(repr(err))

    threads = [threading.Thread(target=drive, args=(k,)) for k in range(FLOOD_ALARMS)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    took = time.monotonic() - start
    during, after, right = after_flood(engine, line, plans, took, lateness)
    return {
        "events": sum(sent),
        "seconds": round(took, 3),
        "event_call_us": {
            "p50": round(pct([c * 1e6 for c in calls], 50), 1),
            "p99": round(pct([c * 1e6 for c in calls], 99), 1),
        },
        "errors": errors[:3],
        "lateness_p99_ms_without": round(pct(before, 99), 3),
        "lateness_p99_ms_with": round(pct(during, 99), 3),
        "lateness_p99_ms_once_each": round(pct(once, 99), 3),
        "lateness_p99_ms_without_after": round(pct(after, 99), 3),
        "lateness_n": [len(before), len(during), len(after)],
        "alarms_right": right,
        "alarms": FLOOD_ALARMS,
    }


def run(events: int, flood_events: int, cameras: int, dwell: float) -> dict[str, Any]:
    out: dict[str, Any] = {"cameras": cameras, "dwell_s": dwell}
    for phase, open_now in (("idle", False), ("loaded", True)):
        name = f"alarms-bench-{phase}"
        line = SimLine.named(name, range(1, cameras + 1), clock=SystemClock())
        tour = TourLateness()
        listen, taken = tour, tour.taken

        with tempfile.TemporaryDirectory() as tmp:
            folder = Path(tmp)
            seconds = events * 1.1 + 60
            port = f"sim://{name}?addresses=1-{cameras}"
            site_files(folder, port, cameras, dwell, open_now=open_now, seconds=seconds)
            (folder / "alarms.yaml").write_text(_alarms_text())
            engine, recorder = make_engine(folder)
            server = ControlServer(engine, "127.0.0.1", 0)
            engine.start()
            server.start()
            api = Api(server.address)
            try:
                engine.buses["main"].arbiter.add_listener(listen)
                # The start-up stops go first; the utilisation the arbiter gives is over
                # its last 10 s, so the idle phase waits them out of it.
                # At 80 % load the tours catch up on the start-up burst at a fifth of
                # the line: 15 s is well past it.
                settle = 2 * cameras / LineFormat().frames_per_second() + dwell + 2.0
                time.sleep(max(settle, 15.0 if open_now else 11.0))
                out[phase] = latency(engine, line, api, events)
                if open_now:
                    taken()
                    time.sleep(3.0)
                    out["flood"] = flood(engine, line, flood_events, taken)
                rss, peak = rss_mb()
                out[f"{phase}_rss_mb"] = round(rss, 1)
                out[f"{phase}_rss_peak_mb"] = round(peak, 1)
            finally:
                api.close()
                server.stop()
                engine.stop()
                recorder.stop()
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--events", type=int, default=200, help="events per latency phase (200)")
    parser.add_argument("--flood", type=int, default=1000, help="events in the flood second")
    parser.add_argument("--cameras", type=int, default=96, help="cameras on the bus (96)")
    parser.add_argument("--dwell", type=float, default=1.0, help="dwell per preset, s (1.0)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    if not 54 <= args.cameras <= 96:
        parser.error("--cameras must be 54-96 (the flood's alarms are on c50-c53)")
    result = run(args.events, args.flood, args.cameras, args.dwell)
    if args.json:
        print(json.dumps(result, sort_keys=True))
        return 0
    print(
        f"alarms: {args.cameras} cameras, dwell {args.dwell} s when loaded; "
        f"{args.events} events a phase, POST /events/pir -> goto {ALARM_PRESET} on the line"
    )
    for phase in ("idle", "loaded"):
        r = result[phase]
        print(
            f"  {phase:7} event -> goto p50 {r['p50_ms']:.2f} ms   p99 {r['p99_ms']:.2f} ms   "
            f"max {r['max_ms']:.2f} ms   ({r['n']} seen, {r['lost']} lost; bus "
            f"{r['utilisation'] * 100:.0f} % busy)"
        )
    f = result["flood"]
    print(
        f"  flood   {f['events']} events in {f['seconds']:.2f} s over {FLOOD_ALARMS} alarms: "
        f"tour lateness p99 {f['lateness_p99_ms_with']:.3f} ms with, "
        f"{f['lateness_p99_ms_once_each']:.3f} ms with each alarm fired once, "
        f"{f['lateness_p99_ms_without']:.3f} ms without just before, "
        f"{f['lateness_p99_ms_without_after']:.3f} ms without 1.5 s after "
        f"({'/'.join(str(n) for n in f['lateness_n'])} frames before/with/after, 3 s each)"
    )
    print(
        f"          Engine.event p50 {f['event_call_us']['p50']:.0f} us   "
        f"p99 {f['event_call_us']['p99']:.0f} us a call"
    )
    print(
        f"          final state right for {f['alarms_right']} of {f['alarms']} alarms"
        + (f"; errors: {f['errors']}" if f["errors"] else "")
    )
    print(
        f"  RSS     {result['loaded_rss_mb']} MB after the flood "
        f"(peak {result['loaded_rss_peak_mb']} MB)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
