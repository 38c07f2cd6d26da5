"""``bbv db`` and the database commands of ``bbv tour`` (apply, list, show, history, ...).

Every command takes ``--db URL``; without it ``$BBV_DB``, else a SQLite file in the
user's data directory. The tour commands create the schema in an empty database and
refuse one whose schema is older or newer than this bbv (``bbv db upgrade`` moves an
older one forward).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from datetime import datetime, tzinfo
from typing import TYPE_CHECKING, Any
from zoneinfo import ZoneInfo

from scheduler.cli.output import display_zone, emit, emit_json, format_time
from scheduler.errors import UsageError

if TYPE_CHECKING:
    from scheduler.store import TourRepository

    _SubParsers = argparse._SubParsersAction[argparse.ArgumentParser]
_KINDS = ("site", "tour", "job", "relay", "alarm")

# `bbv tour apply --exit-code`: something was (or would be) written. Not 2, which is
# argparse's usage error: a script must tell "changed" from "mistyped".
EXIT_CHANGED = 3

DB_HELP = (
    "database URL: sqlite:///PATH or postgresql+psycopg://USER@HOST:PORT/DB "
    "(default: $BBV_DB, else bbv.sqlite in the user data directory)"
)


def _db_options() -> argparse.ArgumentParser:
    parent = argparse.ArgumentParser(add_help=False)
    parent.add_argument("--db", metavar="URL", help=DB_HELP)
    return parent


def _utc_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--utc", action="store_true", help="times in UTC, not the site's zone")


def _kind_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--kind",
        choices=_KINDS,
        help="which one, when a site, tour, job, relay or alarm share NAME",
    )


def _add(
    sub: _SubParsers, name: str, summary: str, epilog: str, handler: Any
) -> argparse.ArgumentParser:
    parser = sub.add_parser(
        name,
        help=summary,
        description=summary[0].upper() + summary[1:] + ".",
        epilog=epilog,
        parents=[_db_options()],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.set_defaults(handler=handler)
    return parser


# --- bbv db ----------------------------------------------------------------------------


def register(sub: _SubParsers) -> None:
    """Add ``bbv db`` to ``sub``."""
    db = sub.add_parser(
        "db",
        help="create, inspect and migrate the database",
        description=(
            "The database holds the site, tours and jobs, their history, runs, the audit "
            "log and the relay journal. Any bbv command creates the schema in an empty "
            "database; these commands show and move its schema version."
        ),
    )
    dsub = db.add_subparsers(dest="db_command", metavar="SUBCOMMAND", required=True)
    current = _add(
        dsub,
        "current",
        "show the database URL and its schema revision",
        "examples:\n  bbv db current\n"
        "  bbv db current --db postgresql+psycopg://bbv@db1/site --json",
        _db_current,
    )
    current.add_argument("--json", action="store_true", help="one JSON object")
    upgrade = _add(
        dsub,
        "upgrade",
        "migrate the schema up (to the newest revision this bbv knows)",
        "Run it once after installing a newer bbv, with the engines stopped or updated.\n\n"
        "examples:\n  bbv db upgrade\n  bbv db upgrade --db sqlite:///srv/bbv/site.sqlite",
        _db_upgrade,
    )
    upgrade.add_argument("revision", nargs="?", default="head", help="target (default: head)")
    upgrade.add_argument("--json", action="store_true", help="one JSON object")
    downgrade = _add(
        dsub,
        "downgrade",
        "migrate the schema down (drops what later revisions added, data included)",
        "examples:\n  bbv db downgrade -1 --yes      one revision down\n"
        "  bbv db downgrade base --yes    remove every table bbv made",
        _db_downgrade,
    )
    downgrade.add_argument("revision", help="a revision id, -1 (one down) or base (empty)")
    downgrade.add_argument("--yes", action="store_true", help="confirm that data may be lost")
    downgrade.add_argument("--json", action="store_true", help="one JSON object")


def _db_current(args: argparse.Namespace) -> int:
    from scheduler.store import Database, resolve_url, schema
    from scheduler.store.db import sqlite_file

    url = resolve_url(args.db, create=False)
    path = sqlite_file(url)
    if path is not None and not path.is_file():
        # Asking must not make one: say so without touching the file system.
        head = schema.HEAD_REVISION
        if args.json:
            emit_json({"url": url, "current": None, "head": head, "status": "no database"})
        else:
            emit(f"{url}: no database there (nothing stored yet; head {head})")
        return 0
    with Database(url) as db:
        found = schema.state(db)
    if args.json:
        emit_json(
            {"url": found.url, "current": found.current, "head": found.head, "status": found.status}
        )
    else:
        emit(f"{found.url}: revision {found.current or 'none'} ({found.status}; head {found.head})")
    return 0


def _db_upgrade(args: argparse.Namespace) -> int:
    from scheduler.store import Database, resolve_url, schema

    with Database(resolve_url(args.db)) as db:
        before, after = schema.upgrade(db, args.revision)
        where = db.display_url
    if args.json:
        emit_json(_migrated(where, before, after))
    elif before == after:
        emit(f"{where}: already at revision {after}")
    else:
        emit(f"{where}: upgraded from revision {before or 'none'} to {after}")
    return 0


def _db_downgrade(args: argparse.Namespace) -> int:
    from scheduler.errors import StoreError
    from scheduler.store import Database, resolve_url, schema

    if not args.yes:
        raise StoreError("a downgrade drops tables and the data in them; add --yes to go ahead")
    with Database(resolve_url(args.db)) as db:
        before, after = schema.downgrade(db, args.revision)
        where = db.display_url
    if args.json:
        emit_json(_migrated(where, before, after))
    elif before == after:
        emit(f"{where}: already at revision {after}")
    else:
        emit(f"{where}: downgraded from revision {before} to {after or 'none (empty)'}")
    return 0


def _migrated(url: str, before: str | None, after: str | None) -> dict[str, Any]:
    return {"url": url, "before": before, "after": after, "changed": before != after}


# --- bbv tour ... ----------------------------------------------------------------------


def register_tour_commands(tsub: _SubParsers) -> None:
    """Add ``apply``, ``list``, ``show``, ... to the ``bbv tour`` group."""
    apply = _add(
        tsub,
        "apply",
        "validate tour files, then store all of them in one transaction (or none)",
        "Every file is checked first, together with what the database already holds; any\n"
        "problem means nothing is written. Without a site file among PATHs, the site in the\n"
        "database is used. Definitions keep their enabled/disabled switch across applies.\n\n"
        "examples:\n"
        "  bbv tour apply tours/                 apply every .yaml below tours/\n"
        "  bbv tour apply tours/ --dry-run       show what would change, write nothing\n"
        "  bbv tour apply tours/ --prune         also delete what the files no longer hold\n"
        "  bbv tour apply new-tour.yaml          add a tour to the site already stored\n"
        "  bbv tour apply tours/ --dry-run --exit-code\n"
        f"                                        exit {EXIT_CHANGED} if anything would change\n\n"
        "exit codes: 0 applied, or nothing to do; 1 problems found and nothing applied,\n"
        f"or a database error; 2 usage. With --exit-code: {EXIT_CHANGED} when something was\n"
        "created, changed or pruned (with --dry-run: would be), 0 only when nothing was.\n"
        "--json prints one line per definition, its action created, changed, unchanged\n"
        "or pruned.",
        _apply,
    )
    apply.add_argument("paths", nargs="+", metavar="PATH", help="files or directories")
    apply.add_argument("--dry-run", action="store_true", help="report only; write nothing")
    apply.add_argument("--prune", action="store_true", help="delete definitions not in PATHs")
    apply.add_argument("--json", action="store_true", help="one JSON line per definition")
    apply.add_argument(
        "--exit-code",
        action="store_true",
        help=f"exit {EXIT_CHANGED} when anything was (with --dry-run: would be) created, "
        "changed or pruned, 0 when there was nothing to do",
    )

    listing = _add(
        tsub,
        "list",
        "list stored sites, tours and jobs with their schedule and next run",
        "examples:\n  bbv tour list\n  bbv tour list --kind job\n  bbv tour list --json | jq .name",
        _list,
    )
    listing.add_argument("--kind", choices=_KINDS, help="only this kind")
    listing.add_argument("--json", action="store_true", help="one JSON line per definition")
    _utc_option(listing)

    show = _add(
        tsub,
        "show",
        "show one stored definition and its document",
        "examples:\n  bbv tour show night-perimeter\n  bbv tour show harbour --kind site --json",
        _show,
    )
    show.add_argument("name", metavar="NAME")
    _kind_option(show)
    show.add_argument("--json", action="store_true", help="one JSON object")
    _utc_option(show)

    for verb, summary, handler in (
        ("enable", "let a tour or job run again", _enable),
        ("disable", "stop a tour or job from running (kept, and kept disabled by apply)", _disable),
    ):
        examples = (
            f"examples:\n  bbv tour {verb} night-perimeter\n"
            f"  bbv tour {verb} night-perimeter --api 127.0.0.1:7457   through the running engine"
        )
        parser = _add(tsub, verb, summary, examples, handler)
        parser.add_argument("name", metavar="NAME")
        _kind_option(parser)
        parser.add_argument("--json", action="store_true", help="one JSON object")
        parser.add_argument(
            "--api",
            metavar="HOST:PORT",
            help="through the engine's control API: it writes its database and reloads at "
            "once (without: the database here, which an engine reads at its next poll)",
        )
        parser.add_argument(
            "--api-token", metavar="TOKEN", help="API token (default $BBV_API_TOKEN)"
        )

    remove = _add(
        tsub,
        "delete",
        "delete a stored definition (its history stays; rollback restores it)",
        "example:\n  bbv tour delete old-tour",
        _delete,
    )
    remove.add_argument("name", metavar="NAME")
    _kind_option(remove)
    remove.add_argument("--json", action="store_true", help="one JSON object")

    history = _add(
        tsub,
        "history",
        "list every revision of a definition: who, when, what changed",
        "examples:\n  bbv tour history night-perimeter\n  bbv tour history night-perimeter --json",
        _history,
    )
    history.add_argument("name", metavar="NAME")
    _kind_option(history)
    history.add_argument("--json", action="store_true", help="one JSON line per revision")
    _utc_option(history)

    rollback = _add(
        tsub,
        "rollback",
        "make an earlier revision current again (recorded as a new revision)",
        "examples:\n  bbv tour history night-perimeter\n  bbv tour rollback night-perimeter --to 2",
        _rollback,
    )
    rollback.add_argument("name", metavar="NAME")
    rollback.add_argument("--to", type=int, required=True, metavar="REV", help="revision number")
    _kind_option(rollback)
    rollback.add_argument("--json", action="store_true", help="one JSON object")

    export = _add(
        tsub,
        "export",
        "print stored definitions as YAML that `bbv tour apply` takes back unchanged",
        "Exporting one NAME includes the site it runs on, so the file applies on its own.\n\n"
        "examples:\n  bbv tour export > backup.yaml\n"
        "  bbv tour export night-perimeter > night.yaml",
        _export,
    )
    export.add_argument("name", metavar="NAME", nargs="?", help="one definition (default: all)")
    _kind_option(export)


@contextmanager
def _repository(args: argparse.Namespace, *, create: bool = False) -> Iterator[TourRepository]:
    """The repository at ``--db``; only a command that stores (``create``) makes one.

    A dry run against a URL with nothing behind it compares with an empty database
    held in memory: what it prints is what a first apply there would create.
    """
    from scheduler.errors import NoDatabaseError
    from scheduler.store import TourRepository, open_database

    try:
        db = open_database(args.db, create=create)
    except NoDatabaseError:
        if not getattr(args, "dry_run", False):
            raise
        db = open_database("sqlite://")
    try:
        yield TourRepository(db)
    finally:
        db.close()


def _who() -> str:
    """Who makes a change: ``user@host``."""
    # Imported here: every bbv tour command loads this module to list its commands.
    import getpass
    import socket

    try:
        user = getpass.getuser()
    except (KeyError, OSError):
        user = "unknown"
    return f"{user}@{socket.gethostname()}"


def _problems(problems: Sequence[str], what: str) -> int:
    for problem in problems:
        sys.stderr.write(problem + "\n")
    count = len(problems)
    sys.stderr.write(f"bbv: error: {count} problem{'s' * (count != 1)}; {what}\n")
    return 1


def _apply(args: argparse.Namespace) -> int:
    from scheduler.clock import SystemClock
    from scheduler.errors import ValidationError
    from scheduler.tour.loader import load_paths

    try:
        bundle = load_paths(
            args.paths, now=SystemClock().now(), site_fallback=lambda: _stored_site(args)
        )
    except ValidationError as err:
        return _problems(err.problems, "nothing applied")
    with _repository(args, create=not args.dry_run) as repo:
        try:
            report = repo.apply(
                bundle.definitions(),
                changed_by=_who(),
                dry_run=args.dry_run,
                prune=args.prune,
                calendar_checked=True,
            )
        except ValidationError as err:
            return _problems(err.problems, "nothing applied")
    groups = (
        ("created", report.created),
        ("changed", report.changed),
        ("unchanged", report.unchanged),
        ("pruned", report.pruned),
    )
    width = max((len(c.name) for _, changes in groups for c in changes), default=0)
    for action, changes in groups:
        for change in changes:
            if args.json:
                emit_json({"action": action, "dry_run": report.dry_run, **change.model_dump()})
                continue
            revision = {
                "created": f"revision {change.revision}",
                "changed": f"revision {change.revision - 1} -> {change.revision}",
                "unchanged": f"revision {change.revision}",
                "pruned": f"deleted as revision {change.revision}",
            }[action]
            emit(f"{action:<10} {change.kind:<5} {change.name:<{width}}  {revision}")
            for line in change.diff:
                emit(f"{'':<17}{line}")
    if not args.json:
        counts = ", ".join(f"{len(changes)} {action}" for action, changes in groups)
        tail = "dry run: nothing written" if report.dry_run else "applied"
        emit(f"{tail}: {counts}")
    return EXIT_CHANGED if args.exit_code and report.writes else 0


def _stored_site(args: argparse.Namespace) -> tuple[str, str] | None:
    """The database's site as YAML, for files that hold only tours and jobs."""
    from scheduler.errors import NoDatabaseError

    try:
        with _repository(args) as repo:
            sites = repo.definitions(kind="site")
            if not sites:
                return None
            site = sites[0].name
            return f"(site {site} in the database)", repo.export(site, kind="site")
    except NoDatabaseError:
        return None  # nothing stored there yet: the files must bring their site


def _now() -> datetime:
    from scheduler.clock import SystemClock

    return SystemClock().now()


def site_zone(infos: Sequence[Any]) -> ZoneInfo:
    """The site's time zone among stored definitions (UTC if none is stored)."""
    for info in infos:
        if info.kind == "site":
            try:
                return ZoneInfo(str(info.document.get("timezone")))
            except (ValueError, KeyError):
                break
    return ZoneInfo("UTC")


def _when(instant: datetime | None, zone: tzinfo, now: datetime) -> str:
    """A next run in the site's zone; a window already open says since when.

    This is the schedule alone: whether an engine runs the tour now (none may be
    alive) is for ``bbv status`` to say, so an open window is not called a run."""
    if instant is None:
        return "-"
    when = format_time(instant, zone, now=now, precision="minutes")
    return f"window open since {when}" if instant <= now else when


def _list(args: argparse.Namespace) -> int:
    with _repository(args) as repo:
        everything = repo.definitions(with_next_run=True)
    infos = [i for i in everything if args.kind is None or i.kind == args.kind]
    if args.json:
        for info in infos:
            emit_json(info.model_dump(mode="json", exclude={"document"}))
        return 0
    if not infos:
        emit("nothing stored yet: bbv tour apply PATH...")
        return 0
    from rich.console import Console
    from rich.table import Table

    zone, now = display_zone(site_zone(everything), args.utc), _now()
    table = Table(box=None, pad_edge=False, header_style="bold")
    for column in ("NAME", "KIND", "CAMERAS", "SCHEDULE", "NEXT RUN", "ENABLED", "REV"):
        table.add_column(column, justify="right" if column == "REV" else "left")
    for info in infos:
        cameras = f"{len(info.cameras)} cameras" if info.kind == "site" else ", ".join(info.cameras)
        table.add_row(
            info.name,
            info.kind,
            cameras,
            info.schedule or "-",
            _when(info.next_run, zone, now) if info.enabled else "-",
            "yes" if info.enabled else "no",
            str(info.revision),
        )
    Console(file=sys.stdout, width=max(Console().width, 120)).print(table)
    return 0


def _show(args: argparse.Namespace) -> int:
    with _repository(args) as repo:
        info = repo.show(args.name, kind=args.kind)
        zone = display_zone(site_zone(repo.definitions()), args.utc)
        written = None if args.json else _as_written(repo, info)
    if args.json:
        emit_json(info.model_dump(mode="json"))
        return 0
    now = _now()
    state = "enabled" if info.enabled else "disabled"
    emit(f"{info.kind} {info.name}: revision {info.revision}, {state}")
    emit(f"  cameras:  {', '.join(info.cameras) or '-'}")
    if info.kind != "site":
        emit(f"  schedule: {info.schedule or '-'}")
        emit(f"  next run: {_when(info.next_run, zone, now) if info.enabled else '-'}")
    changed = format_time(info.changed_at, zone, now=now, precision="seconds")
    emit(f"  changed:  {changed} by {info.changed_by}")
    emit("  document:")
    for line in (written or _yaml(_set_fields(info.document))).splitlines():
        emit(f"    {line}")
    return 0


def _as_written(repo: TourRepository, info: Any) -> str | None:
    """The definition as ``export`` writes it (as in a file: short, in the files' order
    and notation), or None when the stored set no longer exports."""
    import io

    from ruamel.yaml import YAML

    from scheduler.errors import BbvError

    try:
        text = repo.export(info.name, kind=info.kind)
    except BbvError:
        return None
    yaml = YAML(typ="rt")
    yaml.preserve_quotes = True
    yaml.width = 100
    yaml.indent(mapping=2, sequence=4, offset=2)
    data = yaml.load(text)
    if info.kind == "site":
        part = {"site": data["site"]}
    else:
        sections = [
            s for s in ("tours", "jobs", "relays", "alarms") if info.name in data.get(s, {})
        ]
        if not sections:
            return None
        part = {sections[0]: {info.name: data[sections[0]][info.name]}}
    out = io.StringIO()
    yaml.dump(part, out)
    return out.getvalue()


def _set_fields(value: Any) -> Any:
    """``value`` without its unset fields (null, empty lists and maps), to be read;
    ``--json`` and ``export`` keep the document whole."""
    if isinstance(value, dict):
        kept = {key: _set_fields(item) for key, item in value.items()}
        return {key: item for key, item in kept.items() if item not in (None, [], {})}
    if isinstance(value, list):
        return [_set_fields(item) for item in value]
    return value


def _yaml(document: dict[str, Any]) -> str:
    import io

    from ruamel.yaml import YAML

    yaml = YAML(typ="safe", pure=True)
    yaml.default_flow_style = False
    out = io.StringIO()
    yaml.dump(document, out)
    return out.getvalue()


def _set_enabled(args: argparse.Namespace, enabled: bool) -> int:
    if getattr(args, "api", None):
        return _set_enabled_live(args, enabled)
    with _repository(args) as repo:
        before = repo.show(args.name, kind=args.kind)
        after = repo.set_enabled(args.name, enabled, changed_by=_who(), kind=args.kind)
    word = "enabled" if enabled else "disabled"
    if args.json:
        emit_json(
            {
                "action": "enable" if enabled else "disable",
                "kind": after.kind,
                "name": after.name,
                "enabled": after.enabled,
                "revision": after.revision,
                "changed": after.revision != before.revision,
            }
        )
    elif after.revision == before.revision:
        emit(f"{after.kind} {after.name} was already {word} (revision {after.revision})")
    else:
        emit(f"{word} {after.kind} {after.name} (revision {after.revision})")
    return 0


def _set_enabled_live(args: argparse.Namespace, enabled: bool) -> int:
    """The switch through a running engine (``POST /tours/NAME/enable|disable``)."""
    from scheduler.cli.engine import client_of

    if args.kind is not None:
        raise UsageError("--kind is for the database; the engine finds the name itself")
    answer = client_of(args).set_enabled(args.name, enabled)
    if args.json:
        emit_json({"action": "enable" if enabled else "disable", **answer})
    else:
        emit(str(answer.get("message", "")))
    return 0


def _enable(args: argparse.Namespace) -> int:
    return _set_enabled(args, True)


def _disable(args: argparse.Namespace) -> int:
    return _set_enabled(args, False)


def _delete(args: argparse.Namespace) -> int:
    with _repository(args) as repo:
        change = repo.delete(args.name, changed_by=_who(), kind=args.kind)
    if args.json:
        emit_json({"action": "delete", "changed": True, **change.model_dump(mode="json")})
        return 0
    emit(
        f"deleted {change.kind} {change.name} as revision {change.revision}; "
        f"`bbv tour rollback {change.name} --to {change.revision - 1}` restores it"
    )
    return 0


def _history(args: argparse.Namespace) -> int:
    with _repository(args) as repo:
        revisions = repo.history(args.name, kind=args.kind)
        zone = display_zone(site_zone(repo.definitions()), args.utc)
    now = _now()
    for revision in revisions:
        if args.json:
            emit_json(revision.model_dump(mode="json", exclude={"document"}))
            continue
        when = format_time(revision.changed_at, zone, now=now, precision="seconds")
        note = f"  ({revision.note})" if revision.note else ""
        emit(f"{revision.revision:>4}  {revision.action:<8} {when}  {revision.changed_by}{note}")
        for line in revision.diff:
            emit(f"{'':<6}{line}")
    return 0


def _rollback(args: argparse.Namespace) -> int:
    with _repository(args) as repo:
        before = repo.history(args.name, kind=args.kind)[-1]
        change = repo.rollback(args.name, args.to, changed_by=_who(), kind=args.kind)
    changed = change.revision != before.revision or before.action == "delete"
    if args.json:
        emit_json(
            {
                "action": "rollback",
                "to": args.to,
                "changed": changed,
                **change.model_dump(mode="json"),
            }
        )
        return 0
    if not changed:
        emit(f"{change.kind} {change.name} is already as revision {args.to} was")
        return 0
    emit(
        f"rolled {change.kind} {change.name} back to revision {args.to}: now revision "
        f"{change.revision}"
    )
    for line in change.diff:
        emit(f"  {line}")
    return 0


def _export(args: argparse.Namespace) -> int:
    with _repository(args) as repo:
        text = repo.export(args.name, kind=args.kind)
        disabled = [
            i.name
            for i in repo.definitions()
            if not i.enabled and (args.name is None or i.name == args.name)
        ]
    if disabled:
        # Files carry no enabled switch; say so, since applying elsewhere enables them.
        sys.stdout.write(f"# disabled in the database: {', '.join(disabled)}\n")
    sys.stdout.write(text)
    return 0
