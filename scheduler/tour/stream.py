"""PURE: a window's plan a stretch at a time, per camera, instead of all at once.

:func:`~scheduler.tour.compiler.compile_occurrence` builds the whole of an occurrence:
for a dusk-to-dawn window of 96 cameras at a short dwell that is millions of rows and
seconds of work. :func:`stream_occurrence` gives the same rows (the tests check them
against the whole compile, for many horizons) without holding them: its ``plan`` is
the occurrence's header (the command table, labels, seed, duration; no rows), and each
camera's iterator yields ``(events, span_rows)`` chunks of about ``horizon_s`` of
steps, in time order. What a stream keeps is its camera's timeline state and the
last two chunks (held back until the close, which may pull a cut step's commands
back), so memory does not grow with the window's length.

Only window occurrences stream: a job without a window is as long as its steps, and
is compiled whole, and so is a relay hold (two rows a camera). So is a routine whose
steps are so short against the bus's address spacing that pushed commands could pile
up over many steps (:func:`streams`): pulling its cut step back from the close might
then move commands of a chunk already handed out. With every step at least
:data:`STEP_SPACINGS` spacings long, a push is absorbed within the step it falls in,
and what the close pulls back lies in the last two chunks.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

from scheduler.errors import TourError
from scheduler.tour.calendar import Occurrence
from scheduler.tour.compiler import (
    Event,
    FrameSchedule,
    SpanRow,
    StreamTooDense,
    _camera_rng,
    _CameraPlan,
    _Rows,
    _schedule,
    _setup,
    _widest_spacing,
    resolve_cameras,
)
from scheduler.tour.model import (
    AutopanStep,
    AuxStep,
    GotoStep,
    LightsStep,
    MoveStep,
    PatrolStep,
    RelayJob,
    Routine,
    Site,
    WaitStep,
    WashStep,
    WiperStep,
)

__all__ = [
    "DEFAULT_HORIZON_S",
    "Chunk",
    "PlanStream",
    "StreamTooDense",
    "drain",
    "stream_occurrence",
    "streams",
]

#: how much of a camera's plan one chunk covers (a few hundred rows at short dwells)
DEFAULT_HORIZON_S = 600.0

Chunk = tuple[list[Event], list[SpanRow]]

#: the least length of every step, in address spacings, for a routine to stream
STEP_SPACINGS = 3


def streams(site: Site, routine: Routine) -> bool:
    """Whether a window occurrence of ``routine`` streams (see the module docstring)."""
    if isinstance(routine, RelayJob):
        # Two rows a camera, and a resume puts the ON back: nothing to gain, and the
        # runner needs the ON row whenever the port comes back.
        return False
    widest = max(_widest_spacing(site, name) for name in resolve_cameras(site, routine))
    for step in routine.steps:
        match step:
            case GotoStep():
                # The transit only lengthens a step: leaving it out errs on the safe side.
                dwell = step.dwell if step.dwell is not None else routine.dwell
                shortest = dwell - routine.jitter
            case WaitStep():
                shortest = step.wait
            case PatrolStep() | MoveStep():
                shortest = step.for_
            case AutopanStep():
                shortest = step.autopan
            case WashStep() | WiperStep() | LightsStep() | AuxStep():
                shortest = step.duration
            case _:  # pragma: no cover - the union is closed
                return False
        if shortest < STEP_SPACINGS * widest:
            return False
    return True


@dataclass(frozen=True)
class PlanStream:
    """An occurrence's header and, per camera with a turn, an iterator of its chunks."""

    plan: FrameSchedule
    cameras: dict[str, Iterator[Chunk]]


def stream_occurrence(
    site: Site,
    routine: Routine,
    occurrence: Occurrence,
    *,
    seed: int | None = None,
    horizon_s: float = DEFAULT_HORIZON_S,
    skip_to_s: float | None = None,
) -> PlanStream:
    """The plan of ``routine`` for one window occurrence, a chunk at a time.

    ``skip_to_s`` (seconds from the start): chunks wholly before it may be left out
    (a join in the middle of the window needs nothing before it); every row from the
    first chunk given on is the whole compile's."""
    if occurrence.end is None:
        raise TourError(f"{routine.name}: only a window occurrence streams; compile a job whole")
    seed, window, names, stagger = _setup(site, routine, occurrence, seed)
    assert window is not None
    horizon = max(1, round(horizon_s * 1000))
    rows = _Rows({})
    cameras: dict[str, Iterator[Chunk]] = {}
    end_labels: list[str] = []
    for index, name in enumerate(names):
        lead = index * stagger
        plan = _CameraPlan(site, routine, name, index, rows)
        # Everything that adds to the command table happens here, camera by camera
        # as the whole compile does it, so the table (and every row's index into it)
        # is the same and is complete before the first chunk.
        if lead < window:
            if isinstance(routine, RelayJob):
                cameras[name] = plan.relay_chunks(routine, lead, window)
            else:
                plan.prepared_steps(routine)
                end = plan._end(routine)
                rng = _camera_rng(seed, name, routine)
                skip = None if skip_to_s is None else round(skip_to_s * 1000)
                cameras[name] = plan.step_chunks(
                    routine, lead, window, rng, end=end, horizon=horizon, skip_to=skip
                )
        end_labels.append(plan.end_label)
    header = _schedule(
        site,
        routine,
        occurrence,
        seed=seed,
        names=names,
        duration_ms=window,
        end_labels=end_labels,
        rows=rows,
        per_camera=None,
    )
    return PlanStream(header, cameras)


def drain(stream: PlanStream) -> dict[str, Chunk]:
    """Every camera's rows of a stream, whole (for tests and small plans)."""
    out: dict[str, Chunk] = {}
    for name, chunks in stream.cameras.items():
        events: list[Event] = []
        spans: list[SpanRow] = []
        for chunk_events, chunk_spans in chunks:
            events.extend(chunk_events)
            spans.extend(chunk_spans)
        out[name] = (events, spans)
    return out
