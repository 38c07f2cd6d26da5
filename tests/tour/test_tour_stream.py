"""A streamed plan is the whole plan: the same rows, whatever the chunks."""

from __future__ import annotations

from datetime import timedelta

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_tour_compiler import SITE, T0, tours, window
from test_tour_spacing import GAPPED, PLAIN

from scheduler.errors import TourError
from scheduler.tour.calendar import Occurrence
from scheduler.tour.compiler import compile_occurrence
from scheduler.tour.model import RelayJob, Site, Tour
from scheduler.tour.stream import StreamTooDense, drain, stream_occurrence, streams

PROPERTY = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def same_as_whole(site: Site, routine: Tour | RelayJob, occ: Occurrence, horizon_s: float) -> None:
    whole = compile_occurrence(site, routine, occ)
    stream = stream_occurrence(site, routine, occ, horizon_s=horizon_s)
    header = stream.plan
    assert header.command_table == whole.command_table
    assert (header.camera_names, header.end_labels) == (whole.camera_names, whole.end_labels)
    assert (header.duration_s, header.seed, header.start) == (
        whole.duration_s,
        whole.seed,
        whole.start,
    )
    rows = drain(stream)
    for index, name in enumerate(whole.camera_names):
        events = [e for e in whole.events if e[1] == index]
        spans = [s for s in whole.span_rows if s[2] == index]
        got = rows.get(name, ([], []))
        assert got == (events, spans), f"camera {name}, horizon {horizon_s} s"


@PROPERTY
@given(tours(), st.sampled_from([PLAIN, GAPPED]), st.sampled_from([0.5, 7.0, 60.0, 600.0]))
def test_a_stream_yields_the_whole_plans_rows(
    case: tuple[Tour, Occurrence], site: Site, horizon_s: float
) -> None:
    routine, occurrence = case
    try:
        same_as_whole(site, routine, occurrence, horizon_s)
    except StreamTooDense:
        # Steps this short against the spacing may pile up past what the stream holds
        # back; it says so rather than hand out other rows, and the engine compiles
        # such a routine whole. One the engine streams never gets here.
        assert not streams(site, routine)


def test_a_long_window_comes_in_chunks_of_the_horizon() -> None:
    tour = Tour.model_validate(
        {
            "name": "t",
            "cameras": ["gate"],
            "schedule": {"window": {"from": "22:00", "to": "06:00"}},
            "dwell": "10s",
            "steps": [{"goto": 2}, {"goto": 3}],
        }
    )
    occ = window(8 * 3600)
    chunks = list(stream_occurrence(SITE, tour, occ, horizon_s=600).cameras["gate"])
    # 8 h of 12 s steps (10 s dwell, 2 s transit) in 10-minute chunks.
    assert 45 <= len(chunks) <= 50
    assert max(len(events) for events, _ in chunks) <= 2 * 600 // 12 + 2
    same_as_whole(SITE, tour, occ, 600)


def test_a_relay_hold_streams_as_one_chunk() -> None:
    job = RelayJob.model_validate(
        {
            "name": "lights",
            "cameras": ["dock"],
            "aux": "lights",
            "schedule": {"window": {"from": "dusk", "to": "dawn"}},
        }
    )
    occ = window(10 * 3600)
    (chunk,) = list(stream_occurrence(SITE, job, occ).cameras["dock"])
    assert len(chunk[0]) == 2
    same_as_whole(SITE, job, occ, 600)


def test_a_job_without_a_window_does_not_stream() -> None:
    tour = Tour.model_validate(
        {
            "name": "t",
            "cameras": ["gate"],
            "schedule": {"at": "03:00"},
            "repeat": 1,
            "steps": [{"goto": 2}],
        }
    )
    with pytest.raises(TourError, match="only a window occurrence streams"):
        stream_occurrence(SITE, tour, Occurrence(T0 + timedelta(hours=3)))


@pytest.mark.parametrize(
    ("step", "streamed", "why"),
    [
        ({"goto": 2, "dwell": "10s"}, True, "a preset walk"),
        ({"move": "left", "for": "1s"}, True, "a move of many spacings"),
        ({"move": "left", "for": "300ms"}, False, "under three spacings (180 ms) on this bus"),
        ({"wait": "200ms"}, False, "a short wait between steps"),
        ({"goto": 2, "dwell": "1s"}, True, "a short dwell, still many spacings"),
    ],
)
def test_what_streams(step: dict[str, object], streamed: bool, why: str) -> None:
    tour = Tour.model_validate(
        {
            "name": "t",
            "cameras": ["gate"],
            "schedule": {"window": {"from": "22:00", "to": "06:00"}},
            "steps": [{"goto": 3, "dwell": "5s"}, step],
        }
    )
    assert streams(GAPPED, tour) is streamed, why


def test_a_relay_hold_is_compiled_whole() -> None:
    job = RelayJob.model_validate(
        {
            "name": "lights",
            "cameras": ["dock"],
            "aux": "lights",
            "schedule": {"window": {"from": "dusk", "to": "dawn"}},
        }
    )
    assert not streams(SITE, job)


@PROPERTY
@given(tours(), st.sampled_from([PLAIN, GAPPED]), st.floats(0.0, 1.0), st.sampled_from([1.0, 60.0]))
def test_a_stream_that_skips_gives_the_whole_plans_rows_from_where_it_starts(
    case: tuple[Tour, Occurrence], site: Site, where: float, horizon_s: float
) -> None:
    routine, occurrence = case
    if not streams(site, routine):
        return
    assert occurrence.end is not None
    skip_to = where * (occurrence.end - occurrence.start).total_seconds()
    whole = compile_occurrence(site, routine, occurrence)
    stream = stream_occurrence(site, routine, occurrence, horizon_s=horizon_s, skip_to_s=skip_to)
    rows = drain(stream)
    for index, name in enumerate(whole.camera_names):
        events = [e for e in whole.events if e[1] == index]
        spans = [s for s in whole.span_rows if s[2] == index]
        got_events, got_spans = rows.get(name, ([], []))
        # A suffix of the whole plan's rows and spans...
        assert got_events == events[len(events) - len(got_events) :]
        assert got_spans == spans[len(spans) - len(got_spans) :]
        # ...holding at least everything from the skip point on.
        assert len(got_events) >= sum(1 for e in events if e[0] >= skip_to * 1000)
        assert len(got_spans) >= sum(1 for s in spans if s[1] > skip_to * 1000)


def test_a_preset_walk_joined_mid_night_builds_nothing_before_the_join() -> None:
    tour = Tour.model_validate(
        {
            "name": "t",
            "cameras": ["gate", "yard"],
            "schedule": {"window": {"from": "22:00", "to": "06:00"}},
            "dwell": "10s",
            "steps": [{"goto": 2}, {"goto": 3}],
        }
    )
    occ = window(8 * 3600)
    rows = drain(stream_occurrence(SITE, tour, occ, skip_to_s=4 * 3600))
    for events, _ in rows.values():
        assert events[0][0] >= 4 * 3600 * 1000 - 2 * 600 * 1000, "at most a chunk or two before"
    same_as_whole(SITE, tour, occ, 600)
