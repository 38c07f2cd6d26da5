"""What the operator console reads of the engine beyond its status: the day's timeline
picture (``GET /timeline.svg``) and the newest journal entries (``GET /log``).

Both are worked out off the engine's lock: the engine hands over its loaded bundle (or
its journal) under the lock; the database is read on the caller's thread, and the
picture drawn in another process, so a slow picture or a slow database never holds up
a frame.

The timeline is what ``bbv tour preview --svg`` draws for one local day of the site
(midnight to midnight in its zone: 23 or 25 hours on a DST day), with a "now" line
when the day is today. A picture takes seconds for a large site, so it is drawn in a
process of its own (:mod:`scheduler.engine.drawing`) and kept (:class:`Drawings`: the
last few, by definitions and day): a request adds the now line to the kept picture,
and a console asks again every minute.

The log is the audit log, the relay journal and the runs as ``bbv log`` reads them,
newest first, one JSON object per entry::

    {"kind": "audit", "id", "at", "camera", "actor", "source", "action", "detail"}
    {"kind": "relay", "id", "at", "camera", "bus", "address", "aux", "output", "tag",
     "expected_off_by", "off_at", "off_reason"}
    {"kind": "run", "id", "at", "camera", "run", "name", "revision", "bus", "address",
     "ended_at", "outcome", "detail"}

``at`` is when the command was given, when the relay went ON, or when the run (``run``:
tour or job) started. Instants are ISO 8601. The same entries, as the engine records
them, are in its live feed (:mod:`scheduler.engine.feed`).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Sequence
from datetime import date, datetime
from typing import Any

from scheduler.engine.drawing import day_span, draw_apart, draw_day
from scheduler.engine.feed import LogReader, audit_entry, iso, relay_entry, run_entry
from scheduler.errors import UsageError
from scheduler.tour.model import Bundle, Site
from scheduler.tour.svg import with_now_line

__all__ = [
    "KINDS",
    "MAX_LIMIT",
    "Drawings",
    "LogReader",
    "audit_entry",
    "day_span",
    "draw_apart",
    "draw_day",
    "drawings",
    "log_entries",
    "relay_entry",
    "timeline_svg",
]

#: the journals ``GET /log`` reads (``kind``); none given: all, merged by time
KINDS = ("audit", "relay", "run")
#: the most entries one ``GET /log`` answers
MAX_LIMIT = 1000


class Drawings:
    """The last ``keep`` day pictures drawn, by definitions (the bundle itself, which
    an entry holds) and day, each drawn by ``draw`` (:func:`draw_apart`; tests and
    benches may draw in process). One picture is drawn at a time: two consoles
    opening at once wait for one drawing rather than make two."""

    def __init__(self, keep: int = 4, *, draw: Callable[[Bundle, date], str] = draw_apart) -> None:
        self._keep = keep
        self._draw = draw
        self._lock = threading.Lock()
        self._drawn: OrderedDict[tuple[int, date], tuple[Bundle, str]] = OrderedDict()
        self.drawn = 0  # how many pictures were drawn (not found kept)

    def day(self, bundle: Bundle, day: date) -> str:
        """The picture of ``day`` for ``bundle``, without a now line."""
        key = (id(bundle), day)
        with self._lock:
            found = self._drawn.get(key)
            if found is not None and found[0] is bundle:
                self._drawn.move_to_end(key)
                return found[1]
            svg = self._draw(bundle, day)
            self.drawn += 1
            self._drawn[key] = (bundle, svg)
            while len(self._drawn) > self._keep:
                self._drawn.popitem(last=False)
            return svg


#: the drawings of every engine of this process (an entry holds its own bundle)
drawings = Drawings()


def timeline_svg(
    bundle: Bundle, day: date | None, now: datetime, *, kept: Drawings | None = None
) -> str:
    """The SVG of every tour and job of ``bundle`` over the local day ``day`` (None:
    today at ``now``), with a now line when ``now`` falls in it; drawn once per
    definitions and day (in ``kept``, by default :data:`drawings`)."""
    site = bundle.site
    if day is None:
        day = now.astimezone(site.zone).date()
    svg = (kept or drawings).day(bundle, day)
    start, end = day_span(day, site)
    return with_now_line(svg, now, start=start, end=end, zone=site.zone, rows=len(site.cameras))


def log_entries(
    reader: LogReader | None,
    *,
    limit: int,
    camera: str | None = None,
    kind: str | None = None,
    site: Site | None = None,
    remembered: Sequence[dict[str, Any]] = (),
) -> list[dict[str, Any]]:
    """The newest ``limit`` entries of the journal ``kind`` (None: audit, relays and
    runs merged), of ``camera`` only if given, newest first. ``site`` names the relay
    outputs and picks its runs; with no ``reader`` (an engine without a database) the
    audit entries are the ``remembered`` ones (the engine's last thousand) and there
    are no relays or runs.
    """
    if not 1 <= limit <= MAX_LIMIT:
        raise UsageError(f"limit must be 1-{MAX_LIMIT}, got {limit}")
    if kind is not None and kind not in KINDS:
        raise UsageError(f"kind must be one of {', '.join(KINDS)}, got {kind!r}")
    out: list[dict[str, Any]] = []
    if kind in (None, "audit"):
        if reader is None:
            out.extend(_remembered(remembered, camera, limit))
        else:
            out.extend(_audit(e) for e in reader.audit_log(camera=camera, limit=limit))
    if kind in (None, "relay") and reader is not None:
        # One database may keep several sites: this site's relays only.
        of_site = None if site is None else site.name
        history = reader.relay_history(site=of_site, camera=camera, limit=limit)
        out.extend(_relay(e, site) for e in history)
    if kind in (None, "run") and reader is not None:
        where = None if site is None else site.name
        out.extend(_run(e) for e in reader.runs(site=where, camera=camera, limit=limit))
    # ISO 8601 in UTC with the same precision sorts as text; the id breaks ties.
    out.sort(key=lambda e: (e["at"], e["kind"], e["id"]), reverse=True)
    return out[:limit]


def _audit(entry: Any) -> dict[str, Any]:
    return audit_entry(
        id=entry.id,
        at=entry.at,
        camera=entry.camera,
        actor=entry.actor,
        source=entry.source,
        action=entry.action,
        detail=entry.detail,
    )


def _relay(entry: Any, site: Site | None) -> dict[str, Any]:
    cam = None if site is None or entry.camera is None else site.cameras.get(entry.camera)
    return relay_entry(
        id=entry.id,
        since=entry.since,
        camera=entry.camera,
        bus=entry.bus,
        address=entry.address,
        aux=entry.aux,
        output=None if cam is None else cam.aux_name(entry.aux),
        tag=entry.tag,
        expected_off_by=entry.expected_off_by,
        off_at=entry.off_at,
        off_reason=entry.off_reason,
    )


def _run(entry: Any) -> dict[str, Any]:
    return run_entry(
        id=entry.id,
        started_at=entry.started_at,
        camera=entry.camera,
        run=entry.kind,
        name=entry.name,
        revision=entry.revision,
        bus=entry.bus,
        address=entry.address,
        ended_at=entry.ended_at,
        outcome=entry.outcome,
        detail=entry.detail,
    )


def _remembered(
    entries: Sequence[dict[str, Any]], camera: str | None, limit: int
) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    for index in range(len(entries) - 1, -1, -1):
        entry = entries[index]
        if camera is not None and entry.get("camera") != camera:
            continue
        out.append(
            {
                "kind": "audit",
                "id": index + 1,
                "at": iso(entry.get("at")),
                "camera": entry.get("camera"),
                "actor": entry.get("actor"),
                "source": "api",
                "action": entry.get("action"),
                "detail": entry.get("detail"),
            }
        )
        if len(out) == limit:
            break
    return out
