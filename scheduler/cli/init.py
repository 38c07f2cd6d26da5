"""``bbv init DIR``: a commented starting site an operator edits into their own.

It owns the starting files (:data:`STARTER_FILES`): a site with one simulated bus and
two cameras, and one tour, which ``bbv tour validate DIR`` accepts as written. It never
overwrites a file: if any of them exists, nothing is written.
"""

from __future__ import annotations

import argparse
import re
import shlex
from pathlib import Path

from scheduler.errors import UsageError

_SITE = """\
# The site: its clock, its buses and the cameras on them. Edit it, then
#   bbv tour validate {dir_arg}
# says what is wrong, with file:line:column, before anything reaches a camera.
site:
  name: {name}
  timezone: {timezone}            # an IANA zone: schedules and sun events are in it
  # Where the site is, for dawn, dusk, sunrise and sunset in schedules.
  location: {{latitude: 51.5072, longitude: -0.1276}}
  defaults:
    resume_after: 2m          # manual control lapses after 2 minutes without a command
    transit: 3s               # time a preset move takes, unless a camera says otherwise
    relay_limits: {{wash: 10s, wiper: 1m, lights: 18h}}   # no relay stays on longer
  buses:
    main:
      # sim://main is a line of simulated receivers inside the engine, to try things
      # out. A real site names its port: /dev/ttyUSB0, /dev/serial/by-id/..., or
      # socket://10.0.0.20:4001 for a serial device server.
      port: sim://main
      baud: 9600
      format: 8N1
      address_gap: 80ms       # receivers want a breath between frames to one address
  cameras:
    # address is the receiver's DIP-switch address (1-96); home is the preset a camera
    # goes to when a tour ends or the engine stops.
    entrance:
      address: 1
      home: 1
      description: main entrance
    yard:
      address: 2
      home: 1
      transit: 4s             # a slower head: give its preset moves longer
      description: yard and loading bay
"""

_TOURS = """\
# Tours: preset walks on the site's calendar. Add more tours here or in more files of
# this directory; `bbv tour preview {dir_arg} --from now --for 1h` shows what they send.
tours:
  daytime-walk:
    description: both cameras walk three presets from 08:00 to 18:00, Monday to Friday
    cameras: [entrance, yard]
    schedule: {{window: {{from: "08:00", to: "18:00"}}, days: mon-fri}}
    priority: 10
    stagger: 5s               # the second camera starts 5 s after the first
    dwell: 15s                # time at each preset, unless a step says otherwise
    steps:
      - goto: 2
      - goto: 3
        dwell: 30s
      - move: left            # pan for 3 s at speed 0x18, then a stop is sent
        speed: 0x18
        for: 3s
      - goto: 4
"""

#: the files ``bbv init`` writes, in order, with their templates
STARTER_FILES: dict[str, str] = {"site.yaml": _SITE, "tours.yaml": _TOURS}

_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")
_FALLBACK_NAME = "my-site"

_EPILOG = """\
Writes DIR/site.yaml (one bus on sim://main, two cameras) and DIR/tours.yaml (one
tour), with comments. DIR is created if missing; an existing site.yaml or
tours.yaml there is never overwritten (nothing is written, exit status 1).

examples:
  bbv init mysite
  bbv init /etc/bbv/site --name harbour-yard --timezone Europe/London
"""


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "init",
        help="write a commented starting site to a directory",
        description="Write a starting site and tour that validate as written, to edit.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("dir", metavar="DIR", help="directory to write into (created if missing)")
    p.add_argument(
        "--name", help="the site's name (default: DIR's name if it is one, else my-site)"
    )
    p.add_argument("--timezone", default="UTC", help="the site's IANA time zone (default UTC)")
    p.set_defaults(handler=_init)


def _init(args: argparse.Namespace) -> int:
    directory = Path(args.dir)
    name = args.name if args.name is not None else _name_of(directory)
    if not _NAME_RE.fullmatch(name):
        raise UsageError(
            f"--name {name!r}: a name is 1-64 letters, digits, '_', '.' or '-', "
            "starting with a letter or digit"
        )
    _check_zone(args.timezone)
    written = write_site(directory, name=name, timezone=args.timezone, dir_arg=args.dir)
    shown = shlex.quote(args.dir)
    print(f"wrote {', '.join(str(path) for path in written)}")
    steps = (
        (f"bbv tour validate {shown}", "check it; edit it and check again"),
        (f"bbv tour apply {shown}", "store it in the database"),
        ("bbv run", "run the engine on it (Ctrl-C stops it)"),
    )
    width = max(len(command) for command, _ in steps)
    print("next:")
    for command, why in steps:
        print(f"  {command:<{width}}  # {why}")
    return 0


def write_site(directory: Path, *, name: str, timezone: str, dir_arg: str) -> list[Path]:
    """Write the starting files into ``directory``; refuse if any of them exists."""
    if directory.exists() and not directory.is_dir():
        raise UsageError(f"{directory} exists and is not a directory")
    targets = [directory / file for file in STARTER_FILES]
    existing = [str(path) for path in targets if path.exists()]
    if existing:
        raise UsageError(
            f"{', '.join(existing)} already exist{'s' * (len(existing) == 1)}; "
            "bbv init overwrites nothing: give a new or empty directory"
        )
    fields = {"name": name, "timezone": timezone, "dir_arg": shlex.quote(dir_arg)}
    try:
        directory.mkdir(parents=True, exist_ok=True)
        for path, template in zip(targets, STARTER_FILES.values(), strict=True):
            # "x": a file that appeared since the check above is still not overwritten.
            with path.open("x", encoding="utf-8") as out:
                out.write(template.format(**fields))
    except OSError as err:
        raise UsageError(f"cannot write {err.filename or directory}: {err.strerror}") from err
    return targets


def _name_of(directory: Path) -> str:
    base = directory.resolve().name
    return base if _NAME_RE.fullmatch(base) else _FALLBACK_NAME


def _check_zone(zone: str) -> None:
    from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

    try:
        ZoneInfo(zone)
    except (ZoneInfoNotFoundError, ValueError) as err:
        raise UsageError(
            f"--timezone {zone!r} is not a known time zone (an IANA name such as "
            "Europe/London, or UTC)"
        ) from err
