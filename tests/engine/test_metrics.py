"""Prometheus metrics: scraped from an engine on the simulated line and parsed back."""

from __future__ import annotations

import http.client
import re
from collections import Counter
from collections.abc import Iterator
from datetime import datetime
from pathlib import Path
from typing import Any

import pytest
from prometheus_client import CONTENT_TYPE_LATEST
from prometheus_client.parser import text_string_to_metric_families
from prometheus_client.samples import Sample

from scheduler.bus.events import BusEvent, SentFrame
from scheduler.bus.lanes import Lane
from scheduler.bus.lease import LeaseState
from scheduler.engine.control import ControlServer
from scheduler.engine.metrics import (
    LATENESS_BUCKETS,
    BusCounts,
    EngineMetrics,
    MqttCollector,
    MqttCounts,
)
from scheduler.engine.runtime import Engine
from scheduler.engine.testing import SITE, Rig, ScriptedLease
from scheduler.protocol import AuxOff, AuxOn, Command, Move, Pan

from .test_engine import LAMPS, T0, WALK

FRAME = 1 / 120  # one frame at 9600 8N1
DOC = Path(__file__).resolve().parents[2] / "docs" / "metrics.md"
# WALK on gate from 10:00: goto 2 at 0, goto 3 at 12, wash 24-29, goto 4 at 29, again
# from 41.

WASH = 3  # the wash's aux number in the rig's site


def rig(*texts: str, start: datetime = T0, **kw: Any) -> Rig:
    files = {"site.yaml": SITE, **{f"t{i}.yaml": t for i, t in enumerate(texts)}}
    return Rig(files, start, presets={1: [1, 2, 3, 4, 20], 2: [1, 2, 3, 20]}, **kw)


def at(hh: int, mm: int, ss: int = 0) -> datetime:
    return T0.replace(hour=hh, minute=mm, second=ss)


def events(r: Rig) -> list[BusEvent]:
    """Every event of the rig's bus from now on, as the engine's own listener sees them."""
    seen: list[BusEvent] = []
    r.engine.buses["main"].arbiter.add_listener(seen.append)
    return seen


def scrape_text(text: str) -> dict[str, list[Sample]]:
    """Samples by family name as exposed (a counter's with its ``_total``)."""
    out: dict[str, list[Sample]] = {}
    for family in text_string_to_metric_families(text):
        name = family.name + "_total" if family.type == "counter" else family.name
        out[name] = list(family.samples)
    return out


def scrape(metrics: EngineMetrics) -> dict[str, list[Sample]]:
    body, _ = metrics.render()
    return scrape_text(body.decode())


def value(
    samples: dict[str, list[Sample]], name: str, sample: str | None = None, **labels: str
) -> float:
    (found,) = [
        s
        for s in samples[name]
        if s.name == (sample or name) and labels.items() <= s.labels.items()
    ]
    return found.value


def by(samples: dict[str, list[Sample]], name: str, label: str) -> dict[str, float]:
    return {s.labels[label]: s.value for s in samples[name]}


def test_frames_counted_are_the_frames_the_line_received() -> None:
    r = rig(WALK)
    metrics = EngineMetrics(r.engine)
    seen = events(r)
    r.run_until(at(10, 1, 30))
    got = scrape(metrics)
    lanes = by(got, "bbv_bus_frames_sent_total", "lane")
    assert sum(lanes.values()) == len(r.received()) >= 14
    sent = Counter(e.lane.name.lower() for e in seen if isinstance(e, SentFrame))
    assert lanes == {lane.name.lower(): sent[lane.name.lower()] for lane in Lane}
    assert lanes["safety"] >= 4, "the start-up stops, each twice, and the timed OFFs"
    assert lanes["scheduled"] >= 8
    assert value(got, "bbv_bus_port_state", state="open") == 1
    assert sum(by(got, "bbv_bus_port_state", "state").values()) == 1
    assert by(got, "bbv_bus_lease_state", "state") == {
        "held": 1,
        "uncertain": 0,
        "contested": 0,
        "lost": 0,
        "fenced": 0,
    }
    assert by(got, "bbv_engine_state", "state")["running"] == 1
    assert value(got, "bbv_build_info", version="0.1.0") == 1
    stats = r.engine.buses["main"].arbiter.stats()
    assert value(got, "bbv_bus_utilisation_ratio", bus="main") == stats.utilisation > 0


def test_drops_and_queued_frames_are_the_arbiters() -> None:
    r = rig()
    metrics = EngineMetrics(r.engine)
    r.run(1)
    r.engine.manual("gate", Move(pan=Pan.LEFT), None, actor="ops")
    r.engine.manual("gate", Move(pan=Pan.RIGHT), None, actor="ops")  # before the first left
    queued = by(scrape(metrics), "bbv_bus_queued_frames", "lane")
    assert queued == {"safety": 0, "manual": 1, "scheduled": 0, "background": 0}
    r.run(1)
    got = scrape(metrics)
    assert by(got, "bbv_bus_frames_dropped_total", "reason") == {
        "late": 0,
        "superseded": 1,
        "withdrawn": 0,
        "cancelled": 0,
        "closed": 0,
    }
    assert sum(by(got, "bbv_bus_queued_frames", "lane").values()) == 0


def test_a_timed_wash_counts_its_duration_as_relay_on_seconds() -> None:
    r = rig(WALK)
    metrics = EngineMetrics(r.engine)
    r.run_until(at(10, 0, 26))  # the wash went on at 10:00:24
    wash = {"camera": "gate", "output": "wash"}
    assert value(scrape(metrics), "bbv_relay_on_seconds_total", **wash) == pytest.approx(2.0)
    r.run_until(at(10, 0, 40))
    ((on, _),) = [(t, c) for t, c in r.commands(1) if c == AuxOn(WASH)]
    ((off, _),) = [(t, c) for t, c in r.commands(1) if c == AuxOff(WASH)]
    seconds = value(scrape(metrics), "bbv_relay_on_seconds_total", **wash)
    assert seconds == pytest.approx(off - on, abs=1e-3)
    assert seconds == pytest.approx(5.0, abs=2 * FRAME)
    r.run_until(at(10, 1, 4))  # the next wash is due at 10:01:05
    assert value(scrape(metrics), "bbv_relay_on_seconds_total", **wash) == seconds


def test_the_lateness_histogram_counts_the_scheduled_frames_sent() -> None:
    r = rig(WALK)
    metrics = EngineMetrics(r.engine)
    seen = events(r)
    r.run_until(at(10, 2))
    got = scrape(metrics)
    scheduled = [
        e for e in seen if isinstance(e, SentFrame) and e.lane is Lane.SCHEDULED and e.copy == 1
    ]
    name = "bbv_bus_scheduled_lateness_seconds"
    count = value(got, name, f"{name}_count", bus="main")
    assert count == len(scheduled) >= 8
    assert value(got, name, f"{name}_sum") == pytest.approx(sum(e.lateness for e in scheduled))
    buckets = [s for s in got[name] if s.name == f"{name}_bucket"]
    assert [s.labels["le"] for s in buckets] == [*map(repr, LATENESS_BUCKETS), "+Inf"]
    assert [s.value for s in buckets] == sorted(s.value for s in buckets), "cumulative"
    assert buckets[-1].value == count


def test_the_lateness_histogram_leaves_out_the_startup_burst_as_status_does() -> None:
    # The lamps' ONs are due at start with the start-up stops, and wait behind them.
    r = rig(WALK, LAMPS)
    metrics = EngineMetrics(r.engine)
    seen = events(r)
    r.run_until(at(10, 1))
    name = "bbv_bus_scheduled_lateness_seconds"
    count = value(scrape(metrics), name, f"{name}_count")
    (bus,) = r.status()["buses"]
    assert count == bus["scheduled_lateness_n"] >= 5
    scheduled = [e for e in seen if isinstance(e, SentFrame) and e.lane is Lane.SCHEDULED]
    assert len(scheduled) == count + 2, "all but the two lamps' ONs"


@pytest.mark.parametrize(
    ("lateness", "bucket", "why"),
    [
        (0.0, 0, "on time: the first bucket"),
        (-1e-9, 0, "a rounding below zero is on time too"),
        (0.0005, 0, "a value on a bound is in that bound's bucket (le)"),
        (0.00051, 1, "just above a bound is in the next"),
        (FRAME, 4, "one frame time late: 5-10 ms"),
        (5.0, len(LATENESS_BUCKETS) - 1, "the highest bound"),
        (60.0, len(LATENESS_BUCKETS), "above every bound: only +Inf"),
    ],
)
def test_lateness_bucket(lateness: float, bucket: int, why: str) -> None:
    counts = BusCounts()
    counts.scheduled(lateness)
    expected = [0] * (len(LATENESS_BUCKETS) + 1)
    expected[bucket] = 1
    assert counts.lateness == expected, why


def test_a_watchdog_cut_is_counted() -> None:
    r = rig()
    metrics = EngineMetrics(r.engine)
    r.run(1)
    r.engine.manual("gate", AuxOn(2), None, actor="ops")  # wiper on, its 1 min limit applies
    r.engine.hold("gate", None)
    r.run(30)
    assert value(scrape(metrics), "bbv_bus_watchdog_cuts_total", bus="main") == 0
    r.run(35)
    got = scrape(metrics)
    assert value(got, "bbv_bus_watchdog_cuts_total", bus="main") == 1
    wiper = value(got, "bbv_relay_on_seconds_total", camera="gate", output="wiper")
    assert wiper == pytest.approx(60.0, abs=3 * FRAME)


def test_a_fenced_bus_shows_its_states_and_its_counts_carry_on_once_reopened() -> None:
    lease = ScriptedLease()
    r = rig(WALK, start_engine=False)
    r.engine._leases = {"main": lease}
    r.engine.start(threads=False)
    metrics = EngineMetrics(r.engine)
    r.run_until(at(10, 0, 26))  # mid-wash
    lease.state = LeaseState.CONTESTED
    r.engine.check_leases()
    r.run(5)
    fenced = scrape(metrics)
    assert value(fenced, "bbv_bus_lease_state", state="fenced") == 1
    assert value(fenced, "bbv_bus_port_state", state="closed") == 1
    assert sum(by(fenced, "bbv_bus_frames_sent_total", "lane").values()) == len(r.received())
    washed = value(fenced, "bbv_relay_on_seconds_total", output="wash")
    assert washed == pytest.approx(2.0, abs=2 * FRAME), "the fence switched the wash OFF"
    old = r.engine.buses["main"]
    lease.state = LeaseState.HELD
    r.engine.check_leases()
    assert r.engine.buses["main"] is not old, "a fresh unit, fresh arbiter"
    r.run_until(at(10, 1, 30))
    back = scrape(metrics)
    assert value(back, "bbv_bus_lease_state", state="held") == 1
    assert value(back, "bbv_bus_port_state", state="open") == 1
    assert sum(by(back, "bbv_bus_frames_sent_total", "lane").values()) == len(r.received())
    assert value(back, "bbv_relay_on_seconds_total", output="wash") > washed


def test_two_engines_in_one_process_keep_their_own_registries() -> None:
    busy, idle = rig(WALK), rig()
    busy_metrics, idle_metrics = EngineMetrics(busy.engine), EngineMetrics(idle.engine)
    busy.run_until(at(10, 1))
    idle.run_until(at(10, 1))
    assert busy_metrics.registry is not idle_metrics.registry
    busy_frames = sum(by(scrape(busy_metrics), "bbv_bus_frames_sent_total", "lane").values())
    idle_frames = sum(by(scrape(idle_metrics), "bbv_bus_frames_sent_total", "lane").values())
    assert (busy_frames, idle_frames) == (len(busy.received()), len(idle.received()))
    assert busy_frames > idle_frames


class Target:
    """A control target: a rig's engine."""

    def __init__(self, engine: Engine) -> None:
        self.engine = engine

    def status(self) -> dict[str, Any]:
        return self.engine.status()

    def manual(
        self, camera: str, command: Command, duration_s: float | None, actor: str
    ) -> dict[str, Any]:
        return self.engine.manual(camera, command, duration_s, actor)

    def hold(self, camera: str, duration_s: float | None, actor: str) -> dict[str, Any]:
        return self.engine.hold(camera, duration_s, actor)

    def release(self, camera: str, actor: str) -> dict[str, Any]:
        return self.engine.release(camera, actor)

    def reload(self) -> dict[str, Any]:
        return self.engine.reload()


class MeteredEngine(Target):
    """A rig's engine with its metrics, as the API serves them."""

    def __init__(self, engine: Engine) -> None:
        super().__init__(engine)
        self._metrics = EngineMetrics(engine)

    def metrics(self) -> tuple[bytes, str]:
        return self._metrics.render()


@pytest.fixture
def walked() -> Rig:
    r = rig(WALK)
    r.run_until(at(10, 1))
    return r


@pytest.fixture
def served(walked: Rig) -> Iterator[ControlServer]:
    server = ControlServer(MeteredEngine(walked.engine), "127.0.0.1", 0, token="s3cret")
    server.start()
    yield server
    server.stop()


def get(server: ControlServer, path: str, token: str | None) -> http.client.HTTPResponse:
    conn = http.client.HTTPConnection(*server.address, timeout=5)
    conn.request("GET", path, headers={"Authorization": f"Bearer {token}"} if token else {})
    return conn.getresponse()


def test_the_endpoint_serves_the_text_format_over_a_socket(
    walked: Rig, served: ControlServer
) -> None:
    resp = get(served, "/metrics", "s3cret")
    assert resp.status == 200
    assert resp.getheader("Content-Type") == CONTENT_TYPE_LATEST
    got = scrape_text(resp.read().decode())
    assert sum(by(got, "bbv_bus_frames_sent_total", "lane").values()) == len(walked.received())


def test_the_endpoint_needs_the_token_as_the_rest_of_the_api(served: ControlServer) -> None:
    for token in (None, "wrong"):
        resp = get(served, "/metrics", token)
        assert resp.status == 401, token
        assert resp.getheader("Content-Type") == "application/json"
        assert b"API token" in resp.read()


def test_a_target_without_metrics_answers_404(walked: Rig) -> None:
    server = ControlServer(Target(walked.engine), "127.0.0.1", 0)
    server.start()
    try:
        resp = get(server, "/metrics", None)
        assert (resp.status, resp.read()) == (404, b'{"error": "this engine serves no metrics"}\n')
    finally:
        server.stop()


def documented() -> dict[str, tuple[str, set[str]]]:
    """name -> (type, labels) from the table of docs/metrics.md."""
    rows = re.findall(r"^\| `(bbv_\w+)` \| (\w+) \| ([^|]*) \|", DOC.read_text(), re.MULTILINE)
    return {name: (kind, set(re.findall(r"`(\w+)`", labels))) for name, kind, labels in rows}


PIR = """\
alarms:
  pir: {on: {event: pir}, cameras: [quay], goto: 3, hold: 1m}
"""


def test_every_documented_metric_is_exposed_and_every_exposed_one_documented() -> None:
    r = rig(WALK, PIR)
    metrics = EngineMetrics(r.engine)
    metrics.add(MqttCollector(MqttCounts(), "mqtt://127.0.0.1:1883"))  # as bbv run adds it
    r.run_until(at(10, 1))  # a wash has been on: every family has samples
    docs = documented()
    assert len(docs) >= 14
    kinds = {}
    for family in text_string_to_metric_families(metrics.render()[0].decode()):
        name = family.name + "_total" if family.type == "counter" else family.name
        labels = {k for s in family.samples for k in s.labels if k != "le"}
        assert family.samples, f"{name} has no samples here: the test cannot check its labels"
        kinds[name] = (family.type, labels)
    assert sorted(kinds) == sorted(docs), "docs/metrics.md and /metrics name the same metrics"
    for name, (kind, labels) in kinds.items():
        assert docs[name] == (kind, labels), name
