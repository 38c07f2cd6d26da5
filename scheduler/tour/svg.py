"""PURE: a picture of a bundle's plan, one row per camera, as a self-contained SVG.

Each row shows what drives the camera (a band per tour or job run, split into its
steps when they are wide enough to see) and, below it, when its outputs are on
(lights, wash, wiper, others). Night (dusk to dawn) is shaded; hours are in the
site's time zone, so a DST day shows its 23 or 25 hours. Hovering a band shows the
routine, the step and its times. An event too short to see at the picture's scale
(a wash or a wipe in a 12-hour picture is a tenth of a pixel) is drawn at least
``MIN_EVENT_PX`` wide and marked by a tick across its row, drawn over the bands and
naming its kind. The legend lists only what the picture shows. :func:`with_now_line`
marks an instant inside the picture by a red line (``id="now"``) across every row, on a
picture drawn earlier (a drawing may be kept; now moves on). The root's ``data-``
attributes say where the time axis lies (its instants, the plot's x range, the rows'
y range, where the legend starts), for a viewer that zooms into the rows.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from datetime import UTC, datetime, timedelta, tzinfo
from html import escape

from scheduler.tour.calendar import occurrences
from scheduler.tour.compiler import FrameSchedule, StepSpan
from scheduler.tour.model import Bundle, RelayJob, Routine
from scheduler.tour.schedule import Schedule

__all__ = ["render_svg", "with_now_line"]

WIDTH = 1280
LABEL_W = 190
RIGHT_PAD = 24
TOP = 76
ROW_H = 38
_PALETTE = (
    "#2f6fdf",
    "#1f9d6b",
    "#d9534f",
    "#8e5bd6",
    "#e08a1e",
    "#1d8fb0",
    "#b5487f",
    "#5f7d1f",
    "#6b6f80",
    "#c0392b",
)
_OUTPUT_COLOURS = {
    "lights": "#f2c230",
    "floodlight": "#f2c230",
    "wash": "#3ab7e8",
    "wiper": "#7b61c9",
}
_OTHER_OUTPUT = "#e0803a"
_RELAY_VERBS = frozenset({"wash", "wiper", "lights", "aux", "relay"})
_TICK_MINUTES = (1, 5, 10, 15, 30, 60, 120, 180, 360, 720, 1440)
#: The narrowest band or output drawn, in pixels.
MIN_EVENT_PX = 4.0
# Narrower than this as timed, an event gets a tick too: 4 px is one 4 s wash in a
# 20-minute picture, and a 4 px mark inside a band of the same row is easy to miss.
_MARK_BELOW_PX = 6.0
_X = Callable[[datetime], float]


def render_svg(
    bundle: Bundle,
    schedules: Iterable[FrameSchedule],
    start: datetime,
    end: datetime,
    *,
    cameras: Sequence[str] | None = None,
) -> str:
    """The SVG text of ``schedules`` between ``start`` and ``end``."""
    site = bundle.site
    zone = site.zone
    names = list(cameras) if cameras is not None else list(site.cameras)
    plans = list(schedules)
    colour = {r.name: _PALETTE[i % len(_PALETTE)] for i, r in enumerate(bundle.routines())}
    x = _axis(start, end)
    row_of = {name: i for i, name in enumerate(names)}
    drawn = _Drawn()
    body: list[str] = []
    for plan in plans:
        body.extend(
            _plan(
                plan,
                row_of,
                colour=colour.get(plan.source, "#777777"),
                x=x,
                start=start,
                end=end,
                zone=zone,
                drawn=drawn,
            )
        )
    legend = _legend_items(colour, bundle, drawn)
    rows_h = ROW_H * len(names)
    legend_y = TOP + rows_h + 34
    height = legend_y + 26 * (1 + len(legend) // 6) + 10
    out: list[str] = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{WIDTH}" height="{height}" '
        f'viewBox="0 0 {WIDTH} {height}" font-family="system-ui, -apple-system, Segoe UI, '
        'Helvetica, Arial, sans-serif" font-size="12" '
        # Where the time axis lies, for a viewer that zooms the rows (the console).
        f'data-start="{start.astimezone(UTC).isoformat()}" '
        f'data-end="{end.astimezone(UTC).isoformat()}" data-plot-x0="{LABEL_W}" '
        f'data-plot-x1="{WIDTH - RIGHT_PAD}" data-rows-y0="{TOP}" '
        f'data-rows-y1="{TOP + rows_h}" data-legend-y="{legend_y - 20}">',
        "<style>"
        ".title{font-size:16px;font-weight:600;fill:#1b2330}"
        ".sub{fill:#5b6577}.cam{font-weight:600;fill:#1b2330}.hint{fill:#8a93a3;font-size:11px}"
        ".tick{stroke:#dfe3ea}.tick-label{fill:#5b6577;font-size:11px}"
        ".band{stroke:#ffffff;stroke-width:0.6}.band:hover,.relay:hover{opacity:0.75}"
        ".night{fill:#1b2a4a;opacity:0.07}.mark{stroke-width:1.5}"
        "</style>",
        f'<rect width="{WIDTH}" height="{height}" fill="#ffffff"/>',
        f'<text class="title" x="{LABEL_W}" y="26">{escape(site.name)}: plan for '
        f"{escape(_local(start, zone, '%a %d %b %Y %H:%M'))} to "
        f"{escape(_local(end, zone, '%a %d %b %Y %H:%M %Z'))}</text>",
        f'<text class="sub" x="{LABEL_W}" y="44">{len(plans)} runs of '
        f"{len({p.source for p in plans})} tours and jobs on {len(names)} cameras; "
        f"times in {escape(site.timezone)}</text>",
    ]
    out.extend(_night(bundle, start, end, x, rows_h))
    out.extend(_ticks(start, end, zone, x, rows_h))
    for name, index in row_of.items():
        y = TOP + index * ROW_H
        camera = site.cameras.get(name)
        detail = f"#{camera.address} on {camera.bus}" if camera else ""
        out.append(f'<text class="cam" x="12" y="{y + 16}">{escape(name)}</text>')
        out.append(f'<text class="hint" x="12" y="{y + 30}">{escape(detail)}</text>')
        out.append(
            f'<line x1="{LABEL_W}" y1="{y + ROW_H - 2}" x2="{WIDTH - RIGHT_PAD}" '
            f'y2="{y + ROW_H - 2}" stroke="#eef0f4"/>'
        )
    out.extend(body)
    out.extend(drawn.marks)  # last, so that no band covers them
    out.extend(_legend(legend, legend_y))
    out.append("</svg>")
    return "\n".join(out) + "\n"


class _Drawn:
    """What the rows show, for the legend, and the ticks that mark short events."""

    def __init__(self) -> None:
        self.sources: set[str] = set()
        self.outputs: set[str] = set()
        self.marks: list[str] = []

    def mark(self, x0: float, y: int, *, fill: str, kind: str, tip: str) -> None:
        self.marks.append(
            f'<line class="mark" data-kind="{escape(kind)}" x1="{x0:.1f}" y1="{y + 1}" '
            f'x2="{x0:.1f}" y2="{y + ROW_H - 4}" stroke="{fill}">'
            f"<title>{escape(tip)}</title></line>"
        )


def _local(instant: datetime, zone: tzinfo, fmt: str) -> str:
    return instant.astimezone(zone).strftime(fmt)


def _night(bundle: Bundle, start: datetime, end: datetime, x: _X, rows_h: int) -> list[str]:
    night = Schedule.model_validate({"window": {"from": "dusk", "to": "dawn"}})
    out: list[str] = []
    for window in occurrences(night, bundle.site.place, start, end):
        assert window.end is not None
        x0, x1 = x(window.start), x(window.end)
        if x1 > x0:
            out.append(
                f'<rect class="night" x="{x0:.1f}" y="{TOP - 6}" width="{x1 - x0:.1f}" '
                f'height="{rows_h + 6}"><title>dusk to dawn</title></rect>'
            )
    return out


def _ticks(start: datetime, end: datetime, zone: tzinfo, x: _X, rows_h: int) -> list[str]:
    minutes = (end - start).total_seconds() / 60
    step = next((m for m in _TICK_MINUTES if minutes / m <= 24), _TICK_MINUTES[-1])
    out: list[str] = []
    # Walk real minutes (or hours) in UTC and label them in local time, so DST days
    # come out right and a zone offset of half an hour still ticks on local hours.
    pace = timedelta(minutes=1) if step < 60 else timedelta(hours=1)
    cursor = start.astimezone(UTC).replace(second=0, microsecond=0)
    if step >= 60:
        cursor = cursor.replace(minute=0)
    while cursor < start:
        cursor += pace
    while cursor <= end:
        local = cursor.astimezone(zone)
        of_day = local.hour * 60 + local.minute
        wanted = of_day % step == 0 if step < 1440 else of_day == 0
        if wanted:
            px = x(cursor)
            label = local.strftime("%H:%M") if of_day else local.strftime("%a %d")
            out.append(
                f'<line class="tick" x1="{px:.1f}" y1="{TOP - 10}" x2="{px:.1f}" '
                f'y2="{TOP + rows_h}"/>'
            )
            out.append(
                f'<text class="tick-label" x="{px:.1f}" y="{TOP - 16}" '
                f'text-anchor="middle">{escape(label)}</text>'
            )
        cursor += pace
    return out


def _axis(start: datetime, end: datetime) -> _X:
    """Where an instant lies across the plot of ``start`` to ``end`` (clipped to it)."""
    seconds = max((end - start).total_seconds(), 1.0)
    plot_w = WIDTH - LABEL_W - RIGHT_PAD

    def x(instant: datetime) -> float:
        offset = (instant - start).total_seconds()
        return LABEL_W + max(0.0, min(seconds, offset)) / seconds * plot_w

    return x


def with_now_line(
    svg: str, now: datetime, *, start: datetime, end: datetime, zone: tzinfo, rows: int
) -> str:
    """``svg`` (a picture of ``start`` to ``end`` with ``rows`` rows, drawn by
    :func:`render_svg`) with a line at ``now`` across its rows, labelled in ``zone``;
    as it is when ``now`` is outside it."""
    if not start <= now <= end:
        return svg
    px = _axis(start, end)(now)
    label = escape(_local(now, zone, "now %H:%M"))
    line = (
        f'<g id="now" class="now" data-at="{escape(now.astimezone(UTC).isoformat())}">'
        f'<line x1="{px:.1f}" y1="{TOP - 8}" x2="{px:.1f}" y2="{TOP + ROW_H * rows}" '
        f'stroke="#e5322d" stroke-width="2"/>'
        f'<text x="{px + 4:.1f}" y="{TOP - 1}" fill="#e5322d" font-size="11" '
        f'font-weight="600">{label}</text></g>\n'
    )
    closing = svg.rindex("</svg>")
    return svg[:closing] + line + svg[closing:]


def _plan(
    plan: FrameSchedule,
    row_of: dict[str, int],
    *,
    colour: str,
    x: _X,
    start: datetime,
    end: datetime,
    zone: tzinfo,
    drawn: _Drawn,
) -> list[str]:
    out: list[str] = []
    by_camera: dict[str, list[StepSpan]] = {}
    for span in plan.spans:
        if span.camera in row_of:
            by_camera.setdefault(span.camera, []).append(span)
    for camera, spans in by_camera.items():
        y = TOP + row_of[camera] * ROW_H
        motion = [s for s in spans if s.verb not in _RELAY_VERBS and s.verb != "end"]
        relays = [s for s in spans if s.verb in _RELAY_VERBS]
        if motion or (spans and not relays):
            band = _motion(
                plan,
                motion or spans,
                colour=colour,
                x=x,
                y=y,
                start=start,
                end=end,
                zone=zone,
                drawn=drawn,
            )
            if band:
                drawn.sources.add(plan.source)
            out.extend(band)
        for span in relays:
            out.extend(_relay(plan, span, x=x, y=y, start=start, end=end, zone=zone, drawn=drawn))
    return out


def _at(plan: FrameSchedule, offset_s: float) -> datetime:
    return plan.start + timedelta(milliseconds=round(offset_s * 1000))


def _motion(
    plan: FrameSchedule,
    spans: list[StepSpan],
    *,
    colour: str,
    x: _X,
    y: int,
    start: datetime,
    end: datetime,
    zone: tzinfo,
    drawn: _Drawn,
) -> list[str]:
    first, last = _at(plan, spans[0].start_s), _at(plan, spans[-1].end_s)
    if not _in_view(first, last, start, end):
        return []
    x0, x1 = x(first), x(last)
    # Only the steps in view decide whether each can be drawn on its own.
    spans = [s for s in spans if _at(plan, s.end_s) >= start and _at(plan, s.start_s) <= end]
    widths = [x(_at(plan, s.end_s)) - x(_at(plan, s.start_s)) for s in spans]
    title = (
        f"{plan.source} ({plan.kind}): {_local(first, zone, '%H:%M:%S')} to "
        f"{_local(last, zone, '%H:%M:%S %Z')}, {len(spans)} steps"
    )
    if widths and min(widths) >= MIN_EVENT_PX:
        out = []
        for span, width in zip(spans, widths, strict=True):
            sx = x(_at(plan, span.start_s))
            shade = "0.95" if span.verb == "goto" else "0.7"
            tip = (
                f"{plan.source} step {span.step + 1}: {span.label} "
                f"({_local(_at(plan, span.start_s), zone, '%H:%M:%S')})"
            )
            out.append(
                f'<rect class="band" x="{sx:.1f}" y="{y + 4}" width="{max(width, 1.0):.1f}" '
                f'height="16" rx="2" fill="{colour}" fill-opacity="{shade}">'
                f"<title>{escape(tip)}</title></rect>"
            )
        return out
    if x1 - x0 < _MARK_BELOW_PX:
        drawn.mark(x0, y, fill=colour, kind=spans[0].verb if spans else plan.kind, tip=title)
    return [
        f'<rect class="band" x="{x0:.1f}" y="{y + 4}" width="{max(x1 - x0, MIN_EVENT_PX):.1f}" '
        f'height="16" rx="3" fill="{colour}" fill-opacity="0.9"{_true_width(x0, x1)}>'
        f"<title>{escape(title)}</title></rect>"
    ]


def _true_width(x0: float, x1: float) -> str:
    """For an event drawn wider than it lasts, its width as timed (``data-w``), so a
    viewer zooming in can draw it as it is."""
    return f' data-w="{x1 - x0:.4f}"' if x1 - x0 < MIN_EVENT_PX else ""


def _in_view(first: datetime, last: datetime, start: datetime, end: datetime) -> bool:
    """Whether ``[first, last]`` shows between ``start`` and ``end`` (a run that ends
    as the picture begins does not; one that takes no time at its start does)."""
    return first < end and (last > start or first == last == start)


def _output_name(span: StepSpan) -> str:
    word = span.label.split()[0] if span.label else "aux"
    return word


def _relay(
    plan: FrameSchedule,
    span: StepSpan,
    *,
    x: _X,
    y: int,
    start: datetime,
    end: datetime,
    zone: tzinfo,
    drawn: _Drawn,
) -> list[str]:
    on, off = _at(plan, span.start_s), _at(plan, span.end_s)
    if not _in_view(on, off, start, end):
        return []
    x0, x1 = x(on), x(off)
    name = _output_name(span)
    fill = _OUTPUT_COLOURS.get(name, _OTHER_OUTPUT)
    drawn.outputs.add(name if name in _OUTPUT_COLOURS else "")
    tip = (
        f"{plan.source}: {span.label}, {_local(on, zone, '%H:%M:%S')} to "
        f"{_local(off, zone, '%H:%M:%S %Z')}"
    )
    if x1 - x0 < _MARK_BELOW_PX:
        drawn.mark(x0, y, fill=fill, kind=span.label.partition(" on")[0], tip=tip)
    return [
        f'<rect class="relay" x="{x0:.1f}" y="{y + 24}" width="{max(x1 - x0, MIN_EVENT_PX):.1f}" '
        f'height="7" rx="2" fill="{fill}"{_true_width(x0, x1)}>'
        f"<title>{escape(tip)}</title></rect>"
    ]


def _drives(routine: Routine) -> bool:
    """Whether a routine shows as a band (it moves the head), not only as outputs."""
    if isinstance(routine, RelayJob):
        return False
    return any(step.verb not in _RELAY_VERBS for step in routine.steps)


def _legend_items(
    colour: dict[str, str], bundle: Bundle, drawn: _Drawn
) -> list[tuple[str, str, str]]:
    """``(name, fill, kind)`` of the bands and outputs drawn, in the bundle's order."""
    items: list[tuple[str, str, str]] = [
        (name, fill, bundle.routine(name).kind)
        for name, fill in colour.items()
        if name in drawn.sources and _drives(bundle.routine(name))
    ]
    items += [
        (name, fill, "output") for name, fill in _OUTPUT_COLOURS.items() if name in drawn.outputs
    ]
    if "" in drawn.outputs:
        items.append(("other output", _OTHER_OUTPUT, "output"))
    return items


def _legend(items: Sequence[tuple[str, str, str]], y: int) -> list[str]:
    out: list[str] = []
    for i, (name, fill, kind) in enumerate(items):
        col, row = i % 6, i // 6
        lx = LABEL_W + col * 175
        ly = y + row * 24
        out.append(f'<rect x="{lx}" y="{ly - 10}" width="14" height="12" rx="2" fill="{fill}"/>')
        out.append(
            f'<text class="legend" x="{lx + 20}" y="{ly}">{escape(name)} '
            f'<tspan class="hint">{escape(kind)}</tspan></text>'
        )
    return out
