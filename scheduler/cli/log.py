"""``bbv log``: what the engine recorded in the database, for people and scripts.

Three journals, newest first: ``runs`` (which tour or job ran on which camera, from
when to when, how it ended), ``audit`` (every manual command and override, who sent it)
and ``relays`` (every relay ON the engine journaled, and when and why it went OFF).
Times print in the site's zone with its abbreviation, the date only where it is not
today (``--utc``: in UTC); ``--json`` prints one JSON object per line.

What a client wrote (an actor above all) may hold control characters, stored before
the API refused them: lines print them escaped (``\\n``, ``\\x1b``), so an entry is one
line and drives no terminal. JSON lines escape them by JSON's own rules.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from datetime import datetime, timedelta, tzinfo
from typing import TYPE_CHECKING, Any, Protocol

from scheduler.cli.output import display_zone, emit, emit_json, format_time, warn
from scheduler.cli.store import DB_HELP, site_zone
from scheduler.errors import UsageError
from scheduler.tour.duration import parse_duration

if TYPE_CHECKING:
    from scheduler.store import Journal
    from scheduler.store.records import AuditEntry, RelayRecord, RunRecord

_EPILOG = """\
examples:
  bbv log                              the last 50 runs of tours and jobs
  bbv log audit --since 1d             manual commands of the last day, who sent them
  bbv log relays --camera quay         the relay journal of one camera
  bbv log relays --open                relays the journal shows ON now
  bbv log relays --site north          one site's relays, of a database several share
  bbv log runs --json --limit 500 | jq 'select(.outcome != "completed")'
  bbv log audit -f                     the last 10 manual commands, then each new one
                                       as it lands (Ctrl-C ends it, exit 130)

With --follow the last entries print oldest first, then every new entry as the
engine records it, and a run or relay entry again when it ends or goes OFF (JSON
lines: the same id again, its end filled in). The database is read every
second.
"""

# How often --follow reads the database, and how many of the newest entries one read
# takes: a second is what a person watching needs, and an engine records far fewer
# than 500 entries a second (a 96-camera site starts at most 96 runs at once).
FOLLOW_INTERVAL_S = 1.0
FOLLOW_BATCH = 500

_MOST = timedelta(days=366)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "log",
        help="runs, manual commands and relay switching the engine recorded",
        description="Print what the engine recorded in the database, newest first.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "journal",
        nargs="?",
        choices=("runs", "audit", "relays"),
        default="runs",
        help="which record (default: runs)",
    )
    p.add_argument(
        "--site",
        metavar="NAME",
        help="only this site's runs or relays (one database may hold several sites; those "
        "recorded before they named their site are listed too)",
    )
    p.add_argument("--camera", metavar="NAME", help="only this camera")
    p.add_argument("--since", metavar="DURATION", help="only the last DURATION (2h, 1d, 30m)")
    p.add_argument("--open", action="store_true", help="runs still running, relays still ON")
    p.add_argument(
        "--limit", metavar="N", help="at most N entries (50; with --follow, 10 to start with)"
    )
    p.add_argument(
        "-f",
        "--follow",
        action="store_true",
        help="then print new entries as they are recorded, until Ctrl-C",
    )
    p.add_argument("--json", action="store_true", help="print JSON lines")
    p.add_argument("--utc", action="store_true", help="times in UTC, not the site's zone")
    p.add_argument("--db", metavar="URL", help=DB_HELP)
    p.set_defaults(handler=_log)


def _limit(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if not 1 <= value <= 100_000:
        raise UsageError(f"--limit must be 1-100000, got {text!r}")
    return value


def _since(text: str | None, now: datetime) -> datetime | None:
    if text is None:
        return None
    return now - parse_duration(text, "--since", positive=True, most=_MOST)


def _log(args: argparse.Namespace) -> int:
    from scheduler.clock import SystemClock
    from scheduler.store import Journal, TourRepository, open_database

    limit = _limit(args.limit or ("10" if args.follow else "50"))
    clock = SystemClock()
    now = clock.now()
    since = _since(args.since, now)
    if args.open and args.journal == "audit":
        raise UsageError("--open goes with runs or relays: the audit log has nothing open")
    if args.site is not None and args.journal == "audit":
        raise UsageError("--site goes with runs or relays: the audit log names no site")
    if args.open and args.follow:
        raise UsageError("--open and --follow: --open lists what is open now; follow without it")
    db = open_database(args.db, create=False)
    try:
        zone = display_zone(site_zone(TourRepository(db).definitions()), args.utc)
        journal = Journal(db)
        entries = _READERS[args.journal](journal, args, since, limit)
        if args.follow:
            follow(journal, args, entries[::-1], zone=zone, clock=clock)
            return 0
    finally:
        db.close()
    if args.json:
        for entry in entries:
            emit_json(entry.model_dump(mode="json"))
    elif not entries:
        emit(f"no {args.journal} recorded{' that match' if _filtered(args) else ' yet'}")
    else:
        at = _times(zone, now)
        for entry in entries:
            emit(_printable(_LINES[args.journal](entry, at)))
    return 0


class FollowClock(Protocol):
    """What --follow needs of ``scheduler.clock.Clock``: the time, and a pause."""

    def now(self) -> datetime: ...

    def sleep(self, seconds: float) -> None: ...


def follow(
    journal: Journal,
    args: argparse.Namespace,
    backlog: Sequence[Any],
    *,
    zone: tzinfo,
    clock: FollowClock,
    interval: float = FOLLOW_INTERVAL_S,
    max_polls: int | None = None,
) -> None:
    """Print ``backlog`` (oldest first), then each entry recorded after it, reading the
    newest :data:`FOLLOW_BATCH` every ``interval`` seconds of ``clock``; an entry seen
    open (a run running, a relay ON) prints again once it ends. Runs until Ctrl-C (a
    KeyboardInterrupt, which ``main`` makes exit 130), or ``max_polls`` reads."""
    last = 0
    watched: set[int] = set()

    def show(entry: Any) -> None:
        if args.json:
            emit_json(entry.model_dump(mode="json"))
        else:
            emit(_printable(_LINES[args.journal](entry, _times(zone, clock.now()))))
        if _is_open(entry):
            watched.add(entry.id)
        else:
            watched.discard(entry.id)

    for entry in backlog:
        show(entry)
        last = max(last, entry.id)
    _flush()
    polls = 0
    while max_polls is None or polls < max_polls:
        clock.sleep(interval)
        polls += 1
        newest = _READERS[args.journal](journal, args, None, FOLLOW_BATCH)
        fresh = sorted((e for e in newest if e.id > last), key=lambda e: e.id)
        ended = sorted(
            (e for e in newest if e.id in watched and not _is_open(e)), key=lambda e: e.id
        )
        if len(fresh) == FOLLOW_BATCH and last:
            warn(f"bbv: more than {FOLLOW_BATCH} entries in one read; older ones not shown")
        for entry in [*ended, *fresh]:
            show(entry)
        if fresh:
            last = fresh[-1].id
        _flush()


def _is_open(entry: Any) -> bool:
    return getattr(entry, "ended_at", 0) is None or getattr(entry, "off_at", 0) is None


def _flush() -> None:
    # A pipe (`bbv log -f | grep`) sees each entry when it lands, not at exit.
    sys.stdout.flush()


def _printable(text: str) -> str:
    """``text`` with every character that is not printable as its escape (``\\x1b``)."""
    if text.isprintable():
        return text
    return "".join(ch if ch.isprintable() else ch.encode("unicode_escape").decode() for ch in text)


def _filtered(args: argparse.Namespace) -> bool:
    return bool(args.site or args.camera or args.since or args.open)


_Since = datetime | None


def _runs(journal: Journal, args: argparse.Namespace, since: _Since, limit: int) -> list[Any]:
    return journal.runs(
        site=args.site, camera=args.camera, since=since, open_only=args.open, limit=limit
    )


def _audit(journal: Journal, args: argparse.Namespace, since: _Since, limit: int) -> list[Any]:
    return journal.audit_log(camera=args.camera, since=since, limit=limit)


def _relays(journal: Journal, args: argparse.Namespace, since: _Since, limit: int) -> list[Any]:
    return journal.relay_history(
        site=args.site, camera=args.camera, since=since, open_only=args.open, limit=limit
    )


_READERS: dict[str, Callable[[Journal, argparse.Namespace, _Since, int], list[Any]]] = {
    "runs": _runs,
    "audit": _audit,
    "relays": _relays,
}


_At = Callable[[datetime | None], str]


def _times(zone: tzinfo, now: datetime) -> _At:
    """How the lines write a time: :func:`format_time` to the second, "-" for none."""

    def at(instant: datetime | None) -> str:
        return "-" if instant is None else format_time(instant, zone, now=now, precision="seconds")

    return at


def _run_line(run: RunRecord, at: _At) -> str:
    ended = "running" if run.ended_at is None else f"until {at(run.ended_at)}"
    outcome = f" {run.outcome}" if run.outcome else ""
    detail = f" ({run.detail})" if run.detail else ""
    revision = f" rev {run.revision}" if run.revision is not None else ""
    return (
        f"{at(run.started_at)}  {run.kind} {run.name}{revision} on {run.camera}  "
        f"{ended}{outcome}{detail}"
    )


def _audit_line(entry: AuditEntry, at: _At) -> str:
    camera = f"{entry.camera}  " if entry.camera else ""
    return f"{at(entry.at)}  {camera}{entry.action}  by {entry.actor} ({entry.source})"


def _relay_line(entry: RelayRecord, at: _At) -> str:
    who = entry.camera or f"{entry.bus}:{entry.address}"
    off = (
        "still ON"
        if entry.off_at is None
        else f"OFF {at(entry.off_at)} ({entry.off_reason or 'off'})"
    )
    return f"{at(entry.since)}  {who} aux {entry.aux} ON ({entry.tag})  {off}"


_LINES: dict[str, Callable[[Any, _At], str]] = {
    "runs": _run_line,
    "audit": _audit_line,
    "relays": _relay_line,
}
