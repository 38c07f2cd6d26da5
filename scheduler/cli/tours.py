"""``bbv tour``: the tour command group.

File commands (``validate``, ``preview``, ``schema``) are registered here; database
commands (``apply``, ``list``, ``show``, ...) by :mod:`scheduler.cli.store`.
"""

from __future__ import annotations

import argparse
import json
import sys
import textwrap
from collections.abc import Sequence
from datetime import datetime, timedelta, tzinfo
from pathlib import Path
from typing import Any, NamedTuple

from scheduler.cli import store
from scheduler.cli.output import display_zone, emit, emit_json, format_time
from scheduler.errors import UsageError, ValidationError
from scheduler.protocol import describe
from scheduler.tour.checks import DEFAULT_HORIZON, check_calendar
from scheduler.tour.collector import collector_paused
from scheduler.tour.compiler import END_STEP
from scheduler.tour.duration import DURATION_HELP, format_duration, parse_duration
from scheduler.tour.loader import load_paths
from scheduler.tour.model import Bundle
from scheduler.tour.problems import format_problems
from scheduler.tour.timeline import (
    BusLoad,
    CameraRuns,
    RelayTime,
    Row,
    arbitrate,
    bus_loads,
    camera_runs,
    plans,
    relay_times,
    rows,
)

MAX_PREVIEW = timedelta(days=31)
# A summary unless --list asks for each command: a 96-camera day is 465,000 lines, 9 s
# of formatting alone (cProfile), and 12 hours of the example site 10,000 that no one
# reads. The summary is kept to this many columns.
SUMMARY_WIDTH = 80
# A camera's runs of one tour or job are shown each up to this many, else as one span.
RUNS_LISTED = 3

_WHEN_HELP = (
    'WHEN is "now", a date (2026-12-24: midnight in the site\'s time zone), a local time '
    '(2026-12-24T22:00 or "2026-12-24 22:00", in the site\'s zone) or an instant with an '
    "offset (2026-12-24T22:00Z)."
)

_VALIDATE_EPILOG = f"""\
Checks YAML syntax, every field of the site, tours, jobs, relays and alarms, the
references between them (cameras, presets, aux outputs, relay limits), and over the next
--horizon from --at: overlapping tours at the same priority, relay on-times and the
load on each bus. Every problem is printed with file:line:column.

exit status: 0 valid, 1 problems found (all of them are printed).

examples:
  bbv tour validate tours/
  bbv tour validate tours/site.yaml tours/night.yaml --at 2026-12-21
  bbv tour validate tours/ --json

{_WHEN_HELP}
"""

_PREVIEW_EPILOG = f"""\
Prints, per camera, when each tour and job drives it (its first and last command in
the time shown, its runs, the commands sent and those held back while a higher one
drove the camera) and how long each output is on (in all, and the longest time on at
once); then, per bus, the frames it must carry: the mean, and the busiest second
against what its line carries (stops count twice: the engine sends each stop twice).
--list prints each command the engine would send instead, one per line: the time
(site time zone, milliseconds), the camera, the command, the tour or job and its
step. --json prints the summary as one JSON object; with --list, one per command.

examples:
  bbv tour preview tours/ --from 2026-01-05T16:00 --for 12h
  bbv tour preview tours/ --from 2026-01-05T16:00 --for 30m --list
  bbv tour preview tours/ --from 2026-01-06 --for 1d --camera gate --svg day.svg
  bbv tour preview tours/ --from now --for 2h --camera 3 --list --json | jq .command

{_WHEN_HELP} DURATION: {DURATION_HELP}.
"""

_SCHEMA_EPILOG = """\
Prints the JSON Schema (draft 2020-12) of a tour file: the site, tours, jobs, relays,
alarms and every step, as the YAML is written. An editor with a YAML language server checks
and completes a file that starts with

  # yaml-language-server: $schema=bbv-tours.schema.json

(the path is relative to the file). The schema knows keys, types and ranges; only
bbv tour validate checks references, the calendar and the bus load.

examples:
  bbv tour schema > bbv-tours.schema.json
"""


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    tour = sub.add_parser(
        "tour",
        help="validate, preview and manage tours",
        description="Validate and preview tour files; apply them to the database and manage them.",
    )
    tsub = tour.add_subparsers(dest="tour_command", metavar="SUBCOMMAND", required=True)
    register_file_commands(tsub)
    store.register_tour_commands(tsub)


def register_file_commands(tsub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """``tour validate`` and ``tour preview``."""
    p = tsub.add_parser(
        "validate",
        help="check tour files and print every problem",
        description="Check a site and its tours, jobs, relays and alarms (files or directories).",
        epilog=_VALIDATE_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("paths", nargs="+", metavar="PATH", help="YAML files or directories")
    p.add_argument("--at", default="now", metavar="WHEN", help="start of the calendar checks")
    p.add_argument(
        "--horizon",
        default=format_duration(DEFAULT_HORIZON),
        metavar="DURATION",
        help="how far ahead the calendar checks look (default 14d)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(handler=_validate)

    p = tsub.add_parser(
        "preview",
        help="print the compiled timeline of commands",
        description="Compile every tour and job between --from and --from + --for and print it.",
        epilog=_PREVIEW_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("paths", nargs="+", metavar="PATH", help="YAML files or directories")
    p.add_argument(
        "--from", dest="from_", default="now", metavar="WHEN", help="start (default now)"
    )
    p.add_argument(
        "--for", dest="duration", default="1h", metavar="DURATION", help="length (default 1h)"
    )
    p.add_argument(
        "--camera",
        action="append",
        metavar="N|NAME",
        help="only this camera (address 1-96, BUS:ADDRESS, or name); repeatable",
    )
    p.add_argument(
        "--json", action="store_true", help="print the summary as one JSON object (--list: lines)"
    )
    p.add_argument("--utc", action="store_true", help="times in UTC, not the site's zone")
    p.add_argument("--svg", metavar="FILE", help="also write a timeline picture to FILE")
    shape = p.add_mutually_exclusive_group()
    shape.add_argument("--list", action="store_true", help="print every command, one per line")
    shape.add_argument(
        "--summary",
        action="store_true",
        help="print what runs on each camera and the load on each bus (the default)",
    )
    p.set_defaults(handler=_preview)

    p = tsub.add_parser(
        "schema",
        help="print the JSON Schema of tour files, for editors",
        description="Print the JSON Schema that tour files match.",
        epilog=_SCHEMA_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.set_defaults(handler=_schema)


# --- arguments --------------------------------------------------------------------


def _now() -> datetime:
    from scheduler.clock import SystemClock

    return SystemClock().now()


def parse_when(text: str, option: str, bundle: Bundle) -> datetime:
    """``--from`` / ``--at`` text -> an aware UTC instant (naive: the site's zone)."""
    from scheduler.cli.schedule import parse_when as parse_in_place

    now = _now() if text.strip().lower() == "now" else None
    return parse_in_place(text, bundle.site.place, now, option=option)


def _duration(text: str, option: str, most: timedelta) -> timedelta:
    return parse_duration(text, option, positive=True, most=most)


def _cameras(bundle: Bundle, wanted: Sequence[str] | None) -> list[str] | None:
    if not wanted:
        return None
    site = bundle.site
    out: list[str] = []
    for text in wanted:
        if text in site.cameras:
            out.append(text)
            continue
        bus, _, number = text.rpartition(":")
        if number.isdigit():
            hits = [
                name
                for name, cam in site.cameras.items()
                if cam.address == int(number) and (not bus or cam.bus == bus)
            ]
            if len(hits) == 1:
                out.append(hits[0])
                continue
            if len(hits) > 1:
                raise UsageError(
                    f"--camera {text}: address {number} is on several buses; write BUS:{number}"
                )
        names = ", ".join(f"{name} ({cam.address})" for name, cam in site.cameras.items())
        raise UsageError(f"--camera {text!r}: no such camera; the site has {names}")
    return out


# --- loading -------------------------------------------------------------------------


def _report(lines: Sequence[str]) -> None:
    for line in lines:
        sys.stderr.write(line + "\n")
    count = len(lines)
    sys.stderr.write(f"bbv: error: {count} problem{'s' if count != 1 else ''} found\n")


# --- validate -------------------------------------------------------------------------


def _validate(args: argparse.Namespace) -> int:
    horizon = _duration(args.horizon, "--horizon", timedelta(days=366))
    where = " ".join(args.paths)
    try:
        bundle = load_paths(args.paths)
    except ValidationError as err:
        return _invalid(args, where, err.problems)
    now = parse_when(args.at, "--at", bundle)
    problems = format_problems(check_calendar(bundle, now, horizon=horizon), bundle.origins)
    if problems:
        return _invalid(args, where, problems)
    counts = {
        "sites": 1,
        "cameras": len(bundle.site.cameras),
        "tours": len(bundle.tours),
        "jobs": len(bundle.jobs),
        "alarms": len(bundle.alarms),
    }
    if args.json:
        emit_json({"paths": list(args.paths), "valid": True, **counts})
        return 0
    emit(
        f"{where}: 1 site, {_n(counts['cameras'], 'camera')}, {_n(counts['tours'], 'tour')}, "
        f"{_n(counts['jobs'], 'job')}"
        + (f", {_n(counts['alarms'], 'alarm')}" if counts["alarms"] else "")
        + ": valid"
    )
    return 0


def _n(count: int, word: str) -> str:
    return f"{count} {word}{'' if count == 1 else 's'}"


def _invalid(args: argparse.Namespace, where: str, problems: Sequence[str]) -> int:
    if args.json:
        emit_json({"paths": list(args.paths), "valid": False, "problems": list(problems)})
        return 1
    _report(problems)
    return 1


# --- schema ----------------------------------------------------------------------------


def _schema(args: argparse.Namespace) -> int:
    # Imported here: validate and preview have no use for it (5 ms under -X importtime).
    from scheduler.tour.fileschema import file_schema

    emit(json.dumps(file_schema(), indent=2))
    return 0


# --- preview ---------------------------------------------------------------------------


def _preview(args: argparse.Namespace) -> int:
    # Plans are rows of ints the cyclic collector need not scan; with it on, its passes
    # took 0.2 s of a 24-hour preview of 96 cameras (1.6 s against 1.4 s, three runs).
    with collector_paused():
        return _preview_with(args)


def _preview_with(args: argparse.Namespace) -> int:
    span = _duration(args.duration, "--for", MAX_PREVIEW)
    try:
        bundle = load_paths(args.paths)
    except ValidationError as err:
        _report(err.problems)
        return 1
    start = parse_when(args.from_, "--from", bundle)
    end = start + span
    cameras = _cameras(bundle, args.camera)
    problems = check_calendar(bundle, start, horizon=max(span, timedelta(days=1)))
    if problems:
        _report(format_problems(problems, bundle.origins))
        return 1
    everything = plans(bundle, start, end)
    compiled = everything
    if cameras is not None:
        wanted = set(cameras)
        compiled = [p for p in everything if wanted & set(p.cameras())]
    loads = bus_loads(bundle, everything, start, end)
    if args.svg:
        from scheduler.tour.svg import render_svg  # only a picture needs it

        _write_svg(Path(args.svg), render_svg(bundle, compiled, start, end, cameras=cameras))
    if not args.list:
        found = camera_runs(compiled, everything, start, end, cameras=cameras)
        relays = relay_times(bundle, everything, start, end, cameras=cameras)
        summary = _Summary((start, end), cameras or list(bundle.site.cameras), found, relays)
        return _preview_summary(args, bundle, summary, loads)
    selected, held = arbitrate(rows(compiled, start, end, cameras=cameras), everything)
    if args.json:
        for row in selected:
            emit_json(_row_json(bundle, row))
        for load in loads:
            emit_json(_load_json(load))
        emit_json({"type": "held", "commands": held})
        return 0
    shown = _shown(args, bundle)
    width = max((len(n) for n in (cameras or bundle.site.cameras)), default=4)
    for row in selected:
        emit(_row_text(shown, row, width))
    if not selected:
        emit(
            f"nothing runs from {shown.at(start)} to {shown.at(end)}"
            + (f" on {', '.join(cameras)}" if cameras else "")
        )
    _preview_footer(bundle, held, loads, shown)
    return 0


def _preview_footer(bundle: Bundle, held: int, loads: Sequence[BusLoad], shown: _Shown) -> None:
    """What a preview ends with: the commands held back, then each bus's load."""
    emit("")
    if held:
        emit(
            f"held back: {_n(held, 'command')} of tours and jobs while a higher one drove "
            "the camera (maintenance over tours, then priority)"
        )
    for load in loads:
        emit(_load_text(load, shown))


class _Summary(NamedTuple):
    """What a summary shows: the stretch, the cameras, what runs on them, their outputs."""

    span: tuple[datetime, datetime]
    cameras: Sequence[str]
    runs: Sequence[CameraRuns]
    relays: Sequence[RelayTime]

    def on(self, camera: str) -> tuple[list[CameraRuns], list[RelayTime]]:
        return (
            [r for r in self.runs if r.camera == camera],
            [r for r in self.relays if r.camera == camera],
        )


def _preview_summary(
    args: argparse.Namespace, bundle: Bundle, summary: _Summary, loads: Sequence[BusLoad]
) -> int:
    if args.json:
        emit_json(_summary_json(bundle, summary, loads))
        return 0
    shown = _shown(args, bundle)
    start, end = summary.span
    sent = sum(r.sent for r in summary.runs)
    held = sum(r.held for r in summary.runs)
    where = f" on {', '.join(summary.cameras)}" if args.camera else ""
    if not summary.runs:
        emit(f"nothing runs from {shown.at(start)} to {shown.at(end)}{where}")
    else:
        emit(f"{bundle.site.name}: {shown.at(start)} to {shown.at(end)}")
        back = f", {held:,} held back" if held else ""
        emit(f"{sent:,} commands{where}{back} (--list prints each one)")
    for camera in summary.cameras:
        emit("")
        for line in _camera_text(bundle, camera, *summary.on(camera), shown):
            emit(line)
    for load in loads:
        emit("")
        for line in _bus_text(bundle, load, shown):
            emit(line)
    if held:
        emit("")
        emit(
            textwrap.fill(
                f"held back: {_n(held, 'command')} of tours and jobs while a higher one "
                "drove the camera (maintenance over tours, then priority)",
                SUMMARY_WIDTH,
                subsequent_indent="  ",
            )
        )
    return 0


def _camera_text(
    bundle: Bundle,
    camera: str,
    runs: Sequence[CameraRuns],
    relays: Sequence[RelayTime],
    shown: _Shown,
) -> list[str]:
    site = bundle.site.cameras[camera]
    out = [f"{camera}  #{site.address} on {site.bus}"]
    if not runs:
        out.append("  nothing runs")
    names = [f"{r.source} {r.kind}" for r in runs]
    # The times take 50 columns when they carry dates; a longer name gets its own line.
    width = min(max(map(len, names), default=0), SUMMARY_WIDTH - 4 - 50)
    for name, found in zip(names, runs, strict=True):
        # A few runs each (a tour's evening and morning windows), else from the first
        # to the last (an hourly job's dozen runs).
        spans = found.spans if found.runs <= RUNS_LISTED else ((found.first, found.last),)
        if len(name) > width:
            out.append(f"  {name}")
        for i, (lo, hi) in enumerate(spans):
            first, last = shown.clock(lo), shown.clock(hi)
            when = f"at {first}" if first == last else f"{first} to {last}"
            out.append(f"  {name if i == 0 and len(name) <= width else '':<{width}}  {when}")
        back = f", {found.held:,} held back" if found.held else ""
        out.append(f"  {'':<{width}}  {_n(found.runs, 'run')}, {found.sent:,} sent{back}")
    labels = [f"{r.name} (aux {r.output})" for r in relays]
    width = max(map(len, labels), default=0)
    for label, relay in zip(labels, relays, strict=True):
        out.append(
            f"  {label:<{width}}  on {_seconds(relay.on_s)} in all, "
            f"{_n(relay.times, 'time')}, longest {_seconds(relay.longest_s)}"
        )
    return out


def _seconds(value: float) -> str:
    return format_duration(timedelta(seconds=value))


def _bus_text(bundle: Bundle, load: BusLoad, shown: _Shown) -> list[str]:
    bus = bundle.site.buses[load.bus]
    out = [
        f"bus {load.bus}: {bus.baud} {bus.format}, up to {load.window_capacity} frames/s",
        f"  {load.frames:,} frames, mean {load.mean_fps:.3f} frames/s",
    ]
    if load.peak_at is None:
        out.append("  busiest second: none (no frames)")
        return out
    share = 100 * load.peak_frames / load.window_capacity if load.window_capacity else 0.0
    out.append(
        f"  busiest second: {load.peak_frames} frames/s ({share:.0f}% of "
        f"{load.window_capacity}) at {shown.at(load.peak_at)}"
    )
    if load.over:
        out.append("  OVER CAPACITY: more frames in that second than the line carries")
    out.extend(
        textwrap.wrap(
            "frames of " + ", ".join(load.peak_sources),
            SUMMARY_WIDTH,
            initial_indent="    ",
            subsequent_indent="    ",
        )
    )
    return out


def _summary_json(bundle: Bundle, summary: _Summary, loads: Sequence[BusLoad]) -> dict[str, Any]:
    zone = bundle.site.zone
    start, end = summary.span

    def local(instant: datetime) -> str:
        return instant.astimezone(zone).isoformat(timespec="milliseconds")

    cameras: list[dict[str, Any]] = []
    for camera in summary.cameras:
        runs, relays = summary.on(camera)
        site = bundle.site.cameras[camera]
        cameras.append(
            {
                "camera": camera,
                "address": site.address,
                "bus": site.bus,
                "runs": [
                    {
                        "source": r.source,
                        "kind": r.kind,
                        "runs": r.runs,
                        "first": local(r.first),
                        "last": local(r.last),
                        "spans": [[local(lo), local(hi)] for lo, hi in r.spans],
                        "commands": r.sent,
                        "held": r.held,
                    }
                    for r in runs
                ],
                "outputs": [
                    {
                        "output": r.output,
                        "name": r.name,
                        "on_s": round(r.on_s, 3),
                        "longest_s": round(r.longest_s, 3),
                        "times": r.times,
                    }
                    for r in relays
                ],
            }
        )
    return {
        "site": bundle.site.name,
        "from": local(start),
        "to": local(end),
        "commands": sum(r.sent for r in summary.runs),
        "held": sum(r.held for r in summary.runs),
        "cameras": cameras,
        "buses": [
            {
                **{key: value for key, value in _load_json(load).items() if key != "type"},
                "peak_at": local(load.peak_at) if load.peak_at else None,
            }
            for load in loads
        ],
    }


def _write_svg(path: Path, text: str) -> None:
    try:
        path.write_text(text, encoding="utf-8")
    except OSError as err:
        reason = (err.strerror or str(err)).lower()
        raise UsageError(f"--svg {path}: cannot write: {reason}") from err


class _Shown(NamedTuple):
    """Where a preview's times are shown (the site's zone, or UTC) and what is today."""

    zone: tzinfo
    now: datetime

    def at(self, instant: datetime) -> str:
        return format_time(instant, self.zone, now=self.now, precision="ms")

    def clock(self, instant: datetime) -> str:
        """To the second: what a summary's runs need."""
        return format_time(instant, self.zone, now=self.now, precision="seconds")


def _shown(args: argparse.Namespace, bundle: Bundle) -> _Shown:
    return _Shown(display_zone(bundle.site.zone, args.utc), _now())


def _step_words(row: Row) -> str:
    tag = row.command.tag
    if tag.step == END_STEP:
        return tag.label
    rnd = f" (round {tag.round + 1})" if tag.round else ""
    return f"step {tag.step + 1}: {tag.label}{rnd}"


def _row_text(shown: _Shown, row: Row, width: int) -> str:
    command = row.command
    camera = f"{command.camera:<{width}} #{command.address:<2}"
    return (
        f"{shown.at(row.due)}  {camera}  {describe(command.command):<42}  "
        f"{row.plan.source}  {_step_words(row)}"
    )


def _row_json(bundle: Bundle, row: Row) -> dict[str, Any]:
    command = row.command
    local = row.due.astimezone(bundle.site.zone)
    return {
        "type": "command",
        "time": local.isoformat(timespec="milliseconds"),
        "utc": row.due.isoformat(timespec="milliseconds"),
        "camera": command.camera,
        "address": command.address,
        "bus": bundle.site.cameras[command.camera].bus,
        "command": describe(command.command),
        "lane": command.lane.name.lower(),
        "source": row.plan.source,
        "kind": row.plan.kind,
        "step": None if command.tag.step == END_STEP else command.tag.step + 1,
        "round": command.tag.round + 1,
        "label": command.tag.label,
    }


def _load_text(load: BusLoad, shown: _Shown) -> str:
    share = 100 * load.peak_frames / load.window_capacity if load.window_capacity else 0.0
    peak = (
        f"peak {load.peak_frames} frames/s at {shown.at(load.peak_at)}"
        if load.peak_at is not None
        else "peak 0 frames/s"
    )
    flag = "  OVER CAPACITY" if load.over else ""
    return (
        f"bus {load.bus}: {load.frames} frames, mean {load.mean_fps:.3f} frames/s, {peak} "
        f"({share:.0f}% of {load.window_capacity} frames/s){flag}"
    )


def _load_json(load: BusLoad) -> dict[str, Any]:
    return {
        "type": "bus",
        "bus": load.bus,
        "frames": load.frames,
        "seconds": load.seconds,
        "mean_fps": round(load.mean_fps, 6),
        "peak_fps": load.peak_fps,
        "peak_at": load.peak_at.isoformat(timespec="milliseconds") if load.peak_at else None,
        "peak_sources": list(load.peak_sources),
        "capacity_fps": load.window_capacity,
        "over": load.over,
    }
