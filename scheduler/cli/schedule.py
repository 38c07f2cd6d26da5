"""``bbv schedule``: the next occurrences of every tour and job, cron-style.

Reads the enabled site, tours and jobs of the database (``--db URL``, else ``$BBV_DB``,
else the SQLite file in the user's data directory, as the other store commands do);
or, given PATHs, site and tour files (through :mod:`scheduler.tour.loader`) or, to try
a schedule out, a file of bare named schedules::

    site: {timezone: Europe/London, latitude: 51.5, longitude: -0.12}
    schedules:
      night: {window: {from: "22:00", to: "06:00"}, days: mon-fri}
      wash: {cron: "0 3 * * *"}

and prints every routine's next occurrences in time order, in the site's time zone.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from datetime import UTC, date, datetime, time, timedelta
from pathlib import Path
from typing import Any

from pydantic import ValidationError as PydanticValidationError

from scheduler.cli.output import display_zone, emit, emit_json, format_time, warn
from scheduler.cli.store import DB_HELP
from scheduler.errors import NotFoundError, TourError, UsageError, ValidationError
from scheduler.tour.calendar import Occurrence, horizon, local_instant, next_occurrences
from scheduler.tour.loader import bundle_from_documents, load_paths
from scheduler.tour.model import Bundle, section_of
from scheduler.tour.schedule import FIRST_YEAR, LAST_YEAR, Place, Schedule

_EPILOG = """\
examples:
  bbv schedule                               the next 5 of every enabled tour and job
                                             in the database, from now
  bbv schedule --db postgresql+psycopg://bbv@db1/site --from 2026-12-24 --count 3
  bbv schedule tours/                        the same for files, before `bbv tour apply`
  bbv schedule tours/ --from 2026-12-24 --count 3
  bbv schedule tours/ --from "2026-03-29 00:30" --json
  bbv schedule try.yaml                      a file of bare schedules (see below)

WHEN is "now", a date (2026-12-24: midnight in the site's time zone), a local time
(2026-12-24T22:00 or "2026-12-24 22:00", in the site's zone) or an instant with an
offset (2026-12-24T22:00Z, 2026-12-24T22:00+01:00).

A window still open at WHEN is listed first, marked "open". Times are in the site's
time zone with its abbreviation, so the autumn repeat hour's two 01:30s read BST and
GMT (--utc: in UTC).

to try a schedule without a site, write a file such as:
  site: {timezone: Europe/London, latitude: 51.5, longitude: -0.12}
  schedules:
    night: {window: {from: "22:00", to: "06:00"}, days: mon-fri}
    lights: {window: {from: dusk+15m, to: dawn}}
    wash: {cron: "0 3 * * *", except: [2026-12-25]}
"""

MAX_COUNT = 1000


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``bbv schedule`` to ``sub``."""
    p = sub.add_parser(
        "schedule",
        help="list the next occurrences of every tour and job",
        description=(
            "List the next occurrences of every enabled tour and job in the database, "
            "or of every one in PATH (files or directories), in time order, in the "
            "site's time zone."
        ),
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "paths",
        nargs="*",
        metavar="PATH",
        help="site and tour files or directories (default: read the database)",
    )
    p.add_argument("--db", metavar="URL", help=f"without PATH, read this {DB_HELP}")
    p.add_argument(
        "--from",
        dest="from_",
        default="now",
        metavar="WHEN",
        help='start here (default "now"); see below',
    )
    p.add_argument(
        "--count", default="5", metavar="N", help="occurrences per tour or job (default 5)"
    )
    p.add_argument("--json", action="store_true", help="print JSON lines")
    p.add_argument("--utc", action="store_true", help="times in UTC, not the site's zone")
    p.set_defaults(handler=_schedule)


@dataclass(frozen=True)
class Entry:
    """A named schedule: a tour, job or relay (``kind``) or a bare one (``schedule``)."""

    name: str
    kind: str
    schedule: Schedule


# --- reading files ----------------------------------------------------------------------


def _files(paths: Sequence[str]) -> list[Path]:
    out: list[Path] = []
    for text in paths:
        path = Path(text)
        if path.is_dir():
            out.extend(sorted(p for p in path.rglob("*") if p.suffix in {".yaml", ".yml"}))
        elif path.exists():
            out.append(path)
        else:
            raise UsageError(f"{text}: no such file or directory")
    if not out:
        raise UsageError(f"no .yaml or .yml files in {', '.join(paths)}")
    return out


def _read(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise TourError(f"{path}: cannot read: {err}") from err


def _bare_schedules(files: list[Path]) -> tuple[Place, list[Entry]] | None:
    """The entries of files of bare schedules; None unless every file is one."""
    from scheduler.tour.yamlsource import YamlSyntaxError, parse_yaml

    parsed: list[tuple[Path, Any]] = []
    for path in files:
        try:
            doc = parse_yaml(_read(path))
        except YamlSyntaxError as err:
            where = f":{err.mark.line}:{err.mark.column}" if err.mark else ""
            raise ValidationError([f"{path}{where}: {err.message}"]) from err
        if not isinstance(doc.data, dict) or "schedules" not in doc.data:
            return None
        parsed.append((path, doc))
    problems: list[str] = []
    places: list[Place] = []
    entries: list[Entry] = []
    for path, doc in parsed:
        data = doc.data
        for key in data:
            if key not in {"site", "schedules"}:
                problems.append(f"{path}: {key}: unknown key; a schedules file has site, schedules")
        if "site" in data:
            try:
                places.append(Place.model_validate(data["site"]))
            except PydanticValidationError as err:
                problems.extend(_located(path, doc, ("site",), err))
        schedules = data["schedules"]
        if not isinstance(schedules, dict):
            problems.append(f"{path}: schedules: give a mapping of name: schedule")
            continue
        for name, raw in schedules.items():
            try:
                entries.append(Entry(str(name), "schedule", Schedule.model_validate(raw)))
            except PydanticValidationError as err:
                problems.extend(_located(path, doc, ("schedules", name), err))
    if len(places) != 1 and not problems:
        problems.append(
            f"{' '.join(map(str, files))}: give exactly one site: (found {len(places)})"
        )
    if problems:
        raise ValidationError(problems)
    return places[0], entries


def _located(
    path: Path, doc: Any, base: tuple[Any, ...], err: PydanticValidationError
) -> list[str]:
    out = []
    for error in err.errors():
        loc = (*base, *error["loc"])
        mark = None
        for cut in range(len(loc), 0, -1):  # the deepest part that the file has a mark for
            mark = doc.values.get(loc[:cut]) or doc.keys.get(loc[:cut])
            if mark is not None:
                break
        where = f":{mark.line}:{mark.column}" if mark is not None else ""
        field = ".".join(str(p) for p in loc)
        message = str(error["msg"]).removeprefix("Value error, ")
        out.append(f"{path}{where}: {field}: {message}")
    return out


def _bundle_entries(bundle: Bundle) -> tuple[Place, list[Entry]]:
    """The site's place and a named schedule per routine (``tour``, ``job``, ``relay``)."""
    entries = [
        Entry(routine.name, section_of(routine).rstrip("s"), routine.schedule)
        for routine in bundle.routines()
    ]
    return bundle.site.place, entries


def load_entries(paths: Sequence[str]) -> tuple[Place, list[Entry]]:
    """The site's place and every named schedule in ``paths``."""
    files = _files(paths)
    bare = _bare_schedules(files)
    # Schema and reference checks only: a schedule listing needs no calendar checks.
    return bare if bare is not None else _bundle_entries(load_paths(list(paths)))


def stored_entries(url: str | None) -> tuple[Place, list[Entry], str]:
    """The place and named schedules of the enabled definitions in the database at
    ``url`` (None: the default), and the database as shown to people.

    They are validated again as the engine does (schema and references); a database
    with no site is a NotFoundError that says how to store one.
    """
    from scheduler.store import TourRepository, open_database

    db = open_database(url, create=False)
    try:
        infos = TourRepository(db).enabled_definitions()
        where = db.display_url
    finally:
        db.close()
    if not any(info.kind == "site" for info in infos):
        raise NotFoundError(
            f"{where} holds no site yet: apply one with `bbv tour apply tours/`, "
            "or give PATHs to read files"
        )
    bundle = bundle_from_documents([(info.kind, info.document) for info in infos])
    place, entries = _bundle_entries(bundle)
    return place, entries, where


# --- arguments --------------------------------------------------------------------------


def parse_when(
    text: str, place: Place, now: datetime | None = None, *, option: str = "--from"
) -> datetime:
    """``--from`` text -> an aware instant; naive dates and times are in the site's zone."""
    cleaned = text.strip()
    if cleaned.lower() == "now":
        if now is None:
            from scheduler.clock import SystemClock

            now = SystemClock().now()
        return now.astimezone(UTC)
    try:
        if len(cleaned) == 10:
            value = datetime.combine(date.fromisoformat(cleaned), time(0))
        else:
            value = datetime.fromisoformat(cleaned)
    except ValueError:
        raise UsageError(
            f"{option} {text!r}: give now, a date (2026-12-24), a local time "
            "(2026-12-24T22:00) or an instant (2026-12-24T22:00Z)"
        ) from None
    if not FIRST_YEAR <= value.year <= LAST_YEAR:
        raise UsageError(f"{option} {text!r}: give a time in {FIRST_YEAR}-{LAST_YEAR}")
    if value.tzinfo is None:
        return local_instant(value, place.zone)
    return value.astimezone(UTC)


def parse_count(text: str) -> int:
    try:
        count = int(text)
    except ValueError:
        count = 0
    if not 1 <= count <= MAX_COUNT:
        raise UsageError(f"--count must be 1-{MAX_COUNT}, got {text!r}")
    return count


# --- output -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Row:
    entry: Entry
    occurrence: Occurrence
    open: bool  # a window already open at --from


def _rows(entries: Iterable[Entry], place: Place, start: datetime, count: int) -> list[Row]:
    rows = [
        Row(entry, occ, occ.start < start)
        for entry in entries
        for occ in next_occurrences(entry.schedule, place, start, count)
    ]
    return sorted(rows, key=lambda r: (r.occurrence.start, r.entry.name))


@dataclass(frozen=True)
class Times:
    """How the listing writes a time: :func:`format_time` in ``zone`` (the site's, or
    UTC), HH:MM or HH:MM:SS where there are seconds (sun times have them)."""

    zone: Any
    now: datetime

    def at(self, instant: datetime) -> str:
        return format_time(instant, self.zone, now=self.now)

    def until(self, end: datetime, start: datetime) -> str:
        """A window's end: dated only past the day after its start (a night window's
        end on the next morning goes without saying)."""
        local_end, local_start = end.astimezone(self.zone), start.astimezone(self.zone)
        dated = local_end.date() > local_start.date() + timedelta(days=1)
        return format_time(end, self.zone, now=start if dated else end)


def _what(row: Row, times: Times) -> str:
    occ = row.occurrence
    if occ.end is None:
        return f"{row.entry.kind}, fires ({row.entry.schedule.describe()})"
    until = times.until(occ.end, occ.start)
    opened = ", open" if row.open else ""
    return f"{row.entry.kind}, window until {until}{opened}"


def _row_json(row: Row, place: Place) -> dict[str, Any]:
    occ = row.occurrence
    zone = place.zone
    return {
        "name": row.entry.name,
        "kind": row.entry.kind,
        "type": "window" if occ.end is not None else "trigger",
        "start": occ.start.astimezone(zone).isoformat(),
        "end": None if occ.end is None else occ.end.astimezone(zone).isoformat(),
        "start_utc": occ.start.isoformat().replace("+00:00", "Z"),
        "end_utc": None if occ.end is None else occ.end.isoformat().replace("+00:00", "Z"),
        "timezone": place.timezone,
        "open": row.open,
        "schedule": row.entry.schedule.describe(),
    }


def _print_table(rows: list[Row], times: Times, start: datetime) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"from {times.at(start)}", title_justify="left")
    for column in ("when", "name", "what"):
        table.add_column(column, no_wrap=True)
    for row in rows:
        table.add_row(times.at(row.occurrence.start), row.entry.name, _what(row, times))
    Console(file=sys.stdout, soft_wrap=False).print(table)


def _print_lines(rows: list[Row], times: Times) -> None:
    whens = [times.at(r.occurrence.start) for r in rows]
    left = max(map(len, whens), default=0)
    width = max((len(r.entry.name) for r in rows), default=0)
    for when, row in zip(whens, rows, strict=True):
        emit(f"{when:<{left}}  {row.entry.name:<{width}}  {_what(row, times)}")


def _schedule(args: argparse.Namespace) -> int:
    count = parse_count(args.count)
    if args.paths and args.db is not None:
        raise UsageError("--db reads the database; give it without PATH, or PATH without --db")
    stored = None
    try:
        if args.paths:
            place, entries = load_entries(args.paths)
        else:
            place, entries, stored = stored_entries(args.db)
    except ValidationError as err:
        for problem in err.problems[:-1]:  # every problem, the last one by main()
            warn(f"bbv: error: {problem}")
        raise ValidationError(err.problems[-1:]) from err
    if stored is not None and not entries:
        emit(f"{stored}: no enabled tours or jobs (bbv tour apply PATH..., bbv tour enable NAME)")
        return 0
    start = parse_when(args.from_, place)
    rows = _rows(entries, place, start, count)
    quiet = [e for e in entries if all(r.entry is not e for r in rows)]
    if args.json:
        for row in rows:
            emit_json(_row_json(row, place))
        for entry in quiet:
            emit_json({"name": entry.name, "kind": entry.kind, "type": None, "start": None})
        return 0
    from scheduler.clock import SystemClock

    times = Times(display_zone(place.zone, args.utc), SystemClock().now())
    if sys.stdout.isatty():
        _print_table(rows, times, start)
    else:
        _print_lines(rows, times)
    for entry in quiet:
        days = horizon(entry.schedule).days
        emit(f"{entry.name}: no occurrence in the {days} days from --from")
    return 0
