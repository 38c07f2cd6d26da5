"""``bbv run``, ``bbv control`` and ``bbv status``: the engine from the command line.

``run`` starts the engine in the foreground; ``control`` and ``status`` talk to a
running engine through its control API (``--api HOST:PORT``, default
127.0.0.1:7457, or ``$BBV_API``; a token from ``--api-token`` or ``$BBV_API_TOKEN``).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import TYPE_CHECKING, Any, Literal

from scheduler.cli.output import display_zone, emit, emit_json, format_time

# Not the control module itself: `bbv run` switches relays off before it imports the
# HTTP server and client (see scheduler.engine.controlargs).
from scheduler.engine.controlargs import (
    API_ENV,
    DEFAULT_HOST,
    DEFAULT_PORT,
    TOKEN_ENV,
    parse_hostport,
    parse_seconds,
)

if TYPE_CHECKING:
    from scheduler.engine.control import ControlClient

_API_HELP = f"engine API address HOST:PORT (default ${API_ENV} or {DEFAULT_HOST}:{DEFAULT_PORT})"

_CONTROL_EPILOG = """\
examples:
  bbv control gate move left --speed 0x20 --for 3s   pan left for 3 s, then stop
  bbv control gate move left up                      latched until `stop` (or the lapse)
  bbv control gate goto 4
  bbv control 7 aux wiper on --for 10s               camera by address works too
  bbv control gate wash on --for 5s
  bbv control gate stop
  bbv control gate hold --for 10m                    keep tours off the camera for 10 min
  bbv control gate hold                              ... until `release`
  bbv control gate release                           hand the camera back to its tour

A manual command takes the camera from its tour or maintenance job; the session
lapses after the site's resume-after timeout with no commands, and the tour resumes
at its next step. Every command is audited. Command words: see `bbv frame --help`.
"""


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``run``, ``control``, ``status``, ``pause``, ``resume`` and ``event`` to ``sub``."""
    _register_run(sub)
    _register_pause(sub)
    _register_event(sub)

    p = sub.add_parser(
        "control",
        help="drive a camera by hand through the running engine",
        description=(
            "Send a manual command to CAMERA (a name or an address 1-96) through the running "
            "engine's control API, or hold/release the camera."
        ),
        epilog=_CONTROL_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("camera", help="camera name or address 1-96")
    p.add_argument(
        "words", nargs="+", metavar="ACTION", help="move/goto/aux/stop/... words, hold or release"
    )
    p.add_argument(
        "--speed",
        help="speed for move, as its speed= word: pan 0x00-0x40, tilt 0x00-0x3F "
        "(0x40 pans at full speed; with tilt moving it is refused)",
    )
    p.add_argument(
        "--for",
        dest="duration",
        metavar="DURATION",
        help="how long (10s, 1m30s, 500ms): a move then stops, an aux ON then goes OFF, "
        "a hold ends",
    )
    _api_options(p)
    p.add_argument("--json", action="store_true", help="print the engine's answer as JSON")
    p.set_defaults(handler=_control)

    p = sub.add_parser(
        "status",
        help="what the running engine is doing",
        description=(
            "Per camera: owner, tour and step, next step, relays, last frame. Per bus: "
            "frames/s, utilisation, queue, lateness, drops, port state."
        ),
        epilog=(
            "Columns that do not fit the terminal are cut with an ellipsis or left out\n"
            "(a line under the table names them); --json has everything.\n\n"
            "examples:\n  bbv status\n  bbv status --utc\n"
            "  bbv status --json | jq '.cameras[] | .owner'"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _api_options(p)
    p.add_argument("--json", action="store_true", help="print the status as one JSON object")
    p.add_argument("--utc", action="store_true", help="times in UTC, not the site's zone")
    p.set_defaults(handler=_status)


def _api_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--api", metavar="HOST:PORT", help=_API_HELP)
    p.add_argument("--api-token", metavar="TOKEN", help=f"API token (default ${TOKEN_ENV})")


def client_of(args: argparse.Namespace) -> ControlClient:
    from scheduler.engine.control import ControlClient

    host, port = parse_hostport(api_address(args))
    return ControlClient(host, port, token=api_token(args), actor=_actor())


def api_address(args: argparse.Namespace) -> str:
    """The control API's address for every command: the flag, then ``$BBV_API``."""
    return str(args.api or os.environ.get(API_ENV) or f"{DEFAULT_HOST}:{DEFAULT_PORT}")


def api_token(args: argparse.Namespace) -> str | None:
    """The API token for every command: the flag, then ``$BBV_API_TOKEN``."""
    return args.api_token or os.environ.get(TOKEN_ENV) or None


def _actor() -> str:
    import getpass
    import socket

    try:
        user = getpass.getuser()
    except (KeyError, OSError):
        user = "unknown"
    return f"{user}@{socket.gethostname()}"


def _control(args: argparse.Namespace) -> int:
    client = client_of(args)
    seconds = None if args.duration is None else parse_seconds(args.duration, "--for")
    verb = args.words[0].lower()
    reply: dict[str, Any]
    if verb in ("hold", "release"):
        if len(args.words) > 1:
            from scheduler.errors import ControlError

            raise ControlError(f"{verb} takes no words, got {' '.join(args.words[1:])!r}")
        reply = client.hold(args.camera, seconds) if verb == "hold" else client.release(args.camera)
    else:
        words = list(args.words)
        if args.speed is not None:
            words.append(f"speed={args.speed}")
        reply = client.control(args.camera, words, seconds)
    if args.json:
        emit_json(reply)
    else:
        emit(str(reply.get("message") or reply))
    return 0


def _register_pause(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "pause",
        help="take cameras from their tours and jobs for a while (all by default)",
        description=(
            "Pause tours and jobs on CAMERAs (every camera when none is named) through the "
            "running engine: they stop where they are, or go home when the site's "
            "defaults.on_pause says so. Manual control and safety still drive them."
        ),
        epilog=(
            "examples:\n"
            "  bbv pause --for 30m            every camera, for half an hour\n"
            "  bbv pause gate quay            until `bbv resume`\n"
            "  bbv resume                     every paused camera goes back to its tour"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("cameras", nargs="*", metavar="CAMERA", help="camera names or addresses")
    p.add_argument(
        "--for", dest="duration", metavar="DURATION", help="e.g. 30m (default: until resumed)"
    )
    _api_options(p)
    p.add_argument("--json", action="store_true", help="print the engine's answer as JSON")
    p.set_defaults(handler=_pause)
    p = sub.add_parser(
        "resume",
        help="end a pause: tours and jobs go on at their next step",
        description="Resume tours and jobs on paused CAMERAs (every paused camera by default).",
    )
    p.add_argument("cameras", nargs="*", metavar="CAMERA", help="camera names or addresses")
    _api_options(p)
    p.add_argument("--json", action="store_true", help="print the engine's answer as JSON")
    p.set_defaults(handler=_resume)


_EVENT_EPILOG = """\
NAME is an alarm's own name or the event: of its on: (an alarm fired from MQTT is
fired by its name too). An event fires every enabled alarm it names: each takes its
cameras to their presets, over tours, jobs and pauses (and over manual control if
the site ranks it above-manual), until its hold: ends or, for while: active, until
the event goes off. A repeat while an alarm is on extends it, restarts it or is
ignored, as its retrigger: says. Every start, extension and end is in `bbv log audit`.

examples:
  bbv event gate-pir                the PIR saw someone
  bbv event gate-pir --off          it sees nobody now (ends a while: active alarm)
  bbv event fuel-door --api yard-pc:7457 --api-token $TOKEN
  curl -X POST -d '{"state": "off"}' http://127.0.0.1:7457/events/gate-pir
"""


def _register_event(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "event",
        help="fire an event: the alarms it names take their cameras to their presets",
        description=(
            "Send an event (on, or off with --off) to the running engine through its control "
            "API, as the site's panels and sensors do over MQTT or POST /events/NAME."
        ),
        epilog=_EVENT_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("name", metavar="NAME", help="the event: an alarm's name or its on.event")
    p.add_argument(
        "--off", action="store_true", help="the event is over (ends while: active alarms)"
    )
    _api_options(p)
    p.add_argument("--json", action="store_true", help="print the engine's answer as JSON")
    p.set_defaults(handler=_event)


def _event(args: argparse.Namespace) -> int:
    reply = client_of(args).event(args.name, active=not args.off)
    emit_json(reply) if args.json else emit(str(reply.get("message") or reply))
    return 0


def _pause(args: argparse.Namespace) -> int:
    seconds = None if args.duration is None else parse_seconds(args.duration, "--for")
    reply = client_of(args).pause(args.cameras or None, seconds)
    emit_json(reply) if args.json else emit(str(reply.get("message") or reply))
    return 0


def _resume(args: argparse.Namespace) -> int:
    reply = client_of(args).resume(args.cameras or None)
    emit_json(reply) if args.json else emit(str(reply.get("message") or reply))
    return 0


def _status(args: argparse.Namespace) -> int:
    status = client_of(args).status()
    if args.json:
        emit_json(status)
        return 0
    from rich.console import Console

    # Piped output gets a wide table, not an 80-column one, unless $COLUMNS says.
    wide = sys.stdout.isatty() or os.environ.get("COLUMNS", "").isdigit()
    console = Console(file=sys.stdout, width=None if wide else 160)
    for renderable in status_tables(status, utc=args.utc):
        console.print(renderable)
    return 0


# --- rendering (shared with the live view of `bbv run`) -------------------------------


def _zone(status: dict[str, Any]) -> Any:
    from zoneinfo import ZoneInfo

    try:
        return ZoneInfo(str(status.get("engine", {}).get("timezone")))
    except (ValueError, KeyError):
        return None


def _instant(value: object) -> datetime | None:
    if not isinstance(value, str) or not value:
        return None
    try:
        return datetime.fromisoformat(value)
    except ValueError:
        return None


def _fmt_ms(value: object) -> str:
    # Two decimals: the scheduled lane's lateness is a fraction of a millisecond.
    return f"{value:.2f}" if isinstance(value, int | float) else "-"


@dataclass(frozen=True)
class FitColumn:
    """A column of a :class:`FittedTable`.

    ``drop`` orders what goes when the width is short: 0 never, higher first.
    ``shrink``: the cells may be cut with an ellipsis, down to ``least`` cells or the
    header's width, whichever is more (names and times are never cut: a cut name or
    time reads as another one).
    """

    header: str
    drop: int = 0
    shrink: bool = False
    least: int = 0
    justify: Literal["left", "right"] = "left"


class FittedTable:
    """A table that fits the width it is drawn at, decided at each drawing (so the
    live view follows a resized terminal).

    Every column gets its cells' width when that fits. Short of it, the cells of
    ``shrink`` columns are cut with an ellipsis, widest first, never below the
    header; still short, columns are left out, highest ``drop`` first, and a line
    under the table names them. A kept column is never narrower than its header.
    """

    def __init__(
        self, columns: Sequence[FitColumn], rows: Sequence[Sequence[str]], title: str = ""
    ) -> None:
        self.columns = list(columns)
        self.rows = [list(row) for row in rows]
        self.title = title

    def widths(self, width: int) -> dict[int, int]:
        """The kept columns (by index) and their widths, for ``width`` cells."""
        from rich.cells import cell_len

        def natural(i: int) -> int:
            lines = [*self.columns[i].header.splitlines(), *(row[i] for row in self.rows)]
            return max(map(cell_len, lines))

        def least(i: int) -> int:
            column = self.columns[i]
            if not column.shrink:
                return natural(i)
            header = max(map(cell_len, column.header.splitlines()))
            return min(natural(i), max(header, column.least))

        kept = list(range(len(self.columns)))
        while _overhead(len(kept)) + sum(map(least, kept)) > width:
            droppable = [i for i in kept if self.columns[i].drop > 0]
            if not droppable:
                break
            kept.remove(max(droppable, key=lambda i: (self.columns[i].drop, i)))
        out = {i: natural(i) for i in kept}
        excess = _overhead(len(kept)) + sum(out.values()) - width
        while excess > 0:
            cuttable = [i for i in kept if out[i] > least(i)]
            if not cuttable:
                break
            widest = max(cuttable, key=lambda i: (out[i] - least(i), i))
            out[widest] -= 1
            excess -= 1
        return out

    def table(self, width: int) -> Any:
        from rich import box
        from rich.table import Table

        widths = self.widths(width)
        hidden = [
            c.header.replace("\n", " ") for i, c in enumerate(self.columns) if i not in widths
        ]
        caption = (
            f"not shown at this width: {', '.join(hidden)} (a wider terminal, or --json)"
            if hidden
            else None
        )
        table = Table(
            title=self.title or None,
            title_justify="left",
            caption=caption,
            caption_justify="left",
            box=box.SIMPLE_HEAD,
            show_edge=False,
            pad_edge=False,
        )
        for i, width_ in widths.items():
            column = self.columns[i]
            table.add_column(
                column.header,
                width=width_,
                no_wrap=True,
                overflow="ellipsis",
                justify=column.justify,
            )
        for row in self.rows:
            table.add_row(*(row[i] for i in widths))
        return table

    def __rich_console__(self, console: Any, options: Any) -> Iterator[Any]:
        yield self.table(options.max_width)


def _overhead(columns: int) -> int:
    """Cells a FittedTable adds to its columns' widths: a divider and two pads
    between columns, none at the edges (``box.SIMPLE_HEAD``, no edge, no edge pad)."""
    return max(0, 3 * columns - 3)


_CAMERA_COLUMNS = (
    FitColumn("camera"),
    FitColumn("addr"),
    FitColumn("owner", drop=1),
    FitColumn("tour/job", drop=1, shrink=True, least=12),
    # What is switched ON outlasts the step in importance: relays go after the step.
    FitColumn("step", drop=3, shrink=True, least=12),
    FitColumn("next", drop=4),
    FitColumn("relays", drop=2, shrink=True, least=6),
    FitColumn("last frame", drop=5, shrink=True, least=16),
)

# Lateness of the tours' and jobs' frames: what their timing depends on (the all-lanes
# figure counts the start-up burst of stops; it is in --json).
_BUS_COLUMNS = (
    FitColumn("bus"),
    FitColumn("port", drop=1, shrink=True, least=16),
    FitColumn("state"),
    FitColumn("pacing", drop=3),
    FitColumn("frames/s", drop=1, justify="right"),
    FitColumn("util", drop=1, justify="right"),
    FitColumn("queue", drop=2, justify="right"),
    FitColumn("sched late\np50/p99 ms", drop=2),
    FitColumn("drops", justify="right"),
)


def status_tables(status: dict[str, Any], *, utc: bool = False) -> list[Any]:
    """Renderables for a status dict: the cameras, then the buses, then any faults;
    each table fits the width it is drawn at. Times are in the site's zone (``utc``:
    in UTC), today's as of the engine's own clock."""
    zone = display_zone(_zone(status), utc)
    engine = status.get("engine", {})
    now = _instant(engine.get("now")) or datetime.now(UTC)

    def at(value: object) -> str:
        instant = _instant(value)
        if instant is None:
            return "-" if not value else str(value)
        return format_time(instant, zone, now=now, precision="seconds")

    cameras = status.get("cameras", [])
    several = len({c.get("bus") for c in cameras}) > 1
    title = (
        f"{engine.get('site', '?')} · engine {engine.get('state', '?')} · {at(engine.get('now'))}"
    )
    rows = []
    for cam in cameras:
        last = cam.get("last_frame") or {}
        step = cam.get("step_text") or "-"
        if cam.get("step"):
            step = f"{cam['step']}: {step}"
        address = f"{cam.get('bus')}:{cam.get('address')}" if several else str(cam.get("address"))
        rows.append(
            [
                str(cam.get("camera", "")),
                address,
                str(cam.get("owner") or "idle"),
                str(cam.get("run") or "-"),
                step,
                at(cam.get("next_step_at")),
                ", ".join(cam.get("relays") or []) or "-",
                f"{at(last.get('at'))} {last.get('command', '')}" if last else "-",
            ]
        )
    bus_rows = []
    for bus in status.get("buses", []):
        util = bus.get("utilisation")
        bus_rows.append(
            [
                str(bus.get("bus", "")),
                str(bus.get("port", "")),
                str(bus.get("port_state", "")),
                str(bus.get("pacing") or "-"),
                f"{bus.get('frames_per_s', 0):.1f}",
                f"{util * 100:.0f}%" if isinstance(util, int | float) else "-",
                str(bus.get("queue", "-")),
                f"{_fmt_ms(bus.get('scheduled_lateness_p50_ms'))} / "
                f"{_fmt_ms(bus.get('scheduled_lateness_p99_ms'))}",
                str(bus.get("drops", "-")),
            ]
        )
    out: list[Any] = [
        FittedTable(_CAMERA_COLUMNS, rows, title=title),
        "",
        FittedTable(_BUS_COLUMNS, bus_rows),
    ]
    for name, link in sorted((status.get("links") or {}).items()):
        state, broker = link.get("state", "?"), link.get("broker", "?")
        to = "to" if state == "connected" else "from"
        out.append(f"{name}: {state} {to} {broker} since {at(link.get('since'))}")
    faults: list[str] = status.get("faults") or []
    out.extend(f"fault: {fault}" for fault in faults)
    return out


# --- bbv run ----------------------------------------------------------------------------

EXIT_TAKEN_OVER = 3

_RUN_EPILOG = f"""\
examples:
  bbv run                                   the site in the database; with none there, the
                                            example site (tours/) on a simulated line
  bbv run --tours tours/ --duration 1m      run from files for a minute, then stop
  bbv run --db postgresql+psycopg://bbv@db/site --standby
                                            wait for the active engine to die, then take over
  bbv run --api 0.0.0.0:7457 --api-token $TOKEN
                                            control API reachable from the network

With --standby (PostgreSQL), the engine waits for the bus lease, then drives 3 s after
taking it; an active engine cut off from the database while a standby waits fences its
bus (stops, OFFs, port closed) until it can check its lease again.

Definitions come from the database (`bbv tour apply`), or from --tours DIR; a change
is picked up within --poll (default 5s), or at once with `POST /reload`. At
start the engine switches off every relay the journal shows on, stops every camera,
and joins what the calendar says should be running now at the right step.

SIGTERM or SIGINT stops it cleanly: every moving camera gets a stop, every relay an
OFF, and cameras go to their home preset. Logs go to stdout; on a terminal a live
table shows what each camera does (--no-live for plain log lines).

exit codes: 0 stopped cleanly; 1 error (a bad option value, config, port, database, or
another engine holds the bus); 2 usage (an unknown option, a missing value);
{EXIT_TAKEN_OVER} another engine took the bus over while this one ran.
"""


def _register_run(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "run",
        help="run the engine in the foreground",
        description=(
            "Run the automation engine: trigger tours and jobs from the calendar, pace their "
            "frames onto each bus, take manual commands on the control API."
        ),
        epilog=_RUN_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--config", metavar="SITE.yaml", help="site file (buses, cameras, defaults)")
    p.add_argument("--db", metavar="URL", help="database URL (default $BBV_DB or a SQLite file)")
    p.add_argument(
        "--demo",
        action="store_true",
        help="run the example site on its simulated line (a database with no site is refused)",
    )
    p.add_argument(
        "--tours",
        metavar="DIR",
        action="append",
        help="run the tours and jobs in these files or directories instead of the database's",
    )
    p.add_argument(
        "--standby",
        action="store_true",
        help="if another engine drives the bus, wait and take over when it stops or is cut off",
    )
    p.add_argument(
        "--api",
        metavar="HOST:PORT",
        help=f"control API address (default ${API_ENV} or {DEFAULT_HOST}:{DEFAULT_PORT}; "
        "port 0: any free)",
    )
    p.add_argument("--api-token", metavar="TOKEN", help=f"API token (default ${TOKEN_ENV})")
    p.add_argument("--no-api", action="store_true", help="serve no control API")
    p.add_argument("--no-live", action="store_true", help="plain log lines, no live table")
    p.add_argument(
        "--duration", metavar="DURATION", help="stop by itself after DURATION (e.g. 90s, 10m)"
    )
    p.add_argument(
        "--misfire-grace",
        metavar="DURATION",
        default="5m",
        help="a missed maintenance job runs once if missed by less than this (default 5m)",
    )
    p.add_argument(
        "--poll",
        metavar="DURATION",
        default="5s",
        help="how often to look for changed tours (5s)",
    )
    p.add_argument("--no-home", action="store_true", help="do not send cameras home on stop")
    p.add_argument(
        "-v",
        "--verbose",
        action="store_true",
        help="log every frame sent, one DEBUG line each (and the engine's other DEBUG lines)",
    )
    p.set_defaults(handler=_run)


def _run(args: argparse.Namespace) -> int:
    from scheduler.engine.daemon import RunOptions, run_engine

    options = RunOptions(
        config=args.config,
        db=args.db,
        tours=list(args.tours or []),
        demo=args.demo,
        standby=args.standby,
        api=None if args.no_api else api_address(args),
        api_token=api_token(args),
        live=not args.no_live and sys.stdout.isatty(),
        duration_s=None if args.duration is None else parse_seconds(args.duration, "--duration"),
        misfire_grace_s=parse_seconds(args.misfire_grace, "--misfire-grace"),
        poll_s=parse_seconds(args.poll, "--poll"),
        home_on_stop=not args.no_home,
        verbose=args.verbose,
    )
    return run_engine(options, render=status_tables)
