"""``bbv run`` behind the CLI: wire the database, leases, engine, API and signals together.

Order matters and is the fail-safe order. The relays the journal shows ON go OFF
first, each under its line's lease, before anything else is imported or loaded
(:mod:`scheduler.engine.earlyoff`; not for a standby). Then: open the database (its
schema upgraded on first use), load the definitions, take every bus's lease (keeping
those the OFFs went out under; or wait for it with ``--standby``, then give the engine
it replaces the takeover grace to fence), note each bus's line for the next start's
first OFFs, bind the control API, start the engine (relays OFF, stops, then what
should run now), and wait for SIGTERM / SIGINT / ``--duration``. Stopping runs the
same list backwards: the engine's shutdown frames (stops, OFFs, home presets) leave
before the buses close, then the API stops, the records are flushed and the leases
released.
"""

from __future__ import annotations

import logging
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

from scheduler.clock import SystemClock

if TYPE_CHECKING:
    from scheduler.bus.lease import Lease
    from scheduler.engine.earlyoff import EarlyLeases
    from scheduler.engine.runtime import Engine
    from scheduler.integrations.mqtt import MqttBridge
    from scheduler.store import Journal
    from scheduler.tour.model import Bus, Site

log = logging.getLogger("scheduler.engine")

EXIT_OK, EXIT_TAKEN_OVER = 0, 3
_REFRESH_S = 0.5


@dataclass
class RunOptions:
    config: str | None = None
    db: str | None = None
    tours: list[str] = field(default_factory=list)
    #: run the example site on its simulated line (asked for: never a fallback)
    demo: bool = False
    standby: bool = False
    api: str | None = None
    api_token: str | None = None
    live: bool = False
    duration_s: float | None = None
    misfire_grace_s: float = 300.0
    poll_s: float = 5.0
    home_on_stop: bool = True
    verbose: bool = False


Render = Callable[[dict[str, Any]], list[Any]]


class _LogStream(logging.StreamHandler):  # type: ignore[type-arg]
    """Log lines to stdout that never trouble the engine when stdout goes away.

    A closed pipe (``bbv run | head``, a restarted journald) makes every write fail;
    the default handler then prints a traceback per log line to stderr. The engine
    must go on driving the line whatever happens to its logs, so it drops them.
    """

    def handleError(self, record: logging.LogRecord) -> None:
        if isinstance(sys.exc_info()[1], OSError):
            return
        super().handleError(record)


def _setup_logging(console: Any, verbose: bool) -> logging.Handler:
    if console is not None:
        from rich.logging import RichHandler

        handler: logging.Handler = RichHandler(
            console=console, show_path=False, markup=False, rich_tracebacks=False
        )
        handler.setFormatter(logging.Formatter("%(message)s", datefmt="%H:%M:%S"))
    else:
        handler = _LogStream(sys.stdout)
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger("scheduler")
    root.addHandler(handler)
    root.setLevel(logging.DEBUG if verbose else logging.INFO)
    # APScheduler's own warnings (a job skipped while its last run still waits) in the
    # engine's format, not as bare lines through logging's last resort.
    aps = logging.getLogger("apscheduler")
    aps.addHandler(handler)
    aps.setLevel(logging.WARNING)
    return handler


@contextmanager
def _signals(stop: threading.Event) -> Iterator[list[str]]:
    got: list[str] = []

    def handle(signum: int, _frame: FrameType | None) -> None:
        got.append(signal.Signals(signum).name)
        stop.set()

    if threading.current_thread() is not threading.main_thread():
        yield got
        return
    previous = {s: signal.signal(s, handle) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield got
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


class _Held(logging.Handler):
    """Log records kept until the engine's handler is set up."""

    def __init__(self) -> None:
        super().__init__()
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)


def _switch_off_first(
    options: RunOptions, clock: SystemClock
) -> tuple[EarlyLeases, list[logging.LogRecord]]:
    """The journal's relays OFF before anything else loads (:mod:`scheduler.engine.earlyoff`);
    the leases they went out under, and what was logged meanwhile."""
    from scheduler.engine.earlyoff import EarlyLeases, resolve_url, switch_off

    if options.standby:
        # A standby drives nothing before it holds the lease and the grace has passed.
        return EarlyLeases(), []
    import platformdirs

    scheduler_log = logging.getLogger("scheduler")
    held = _Held()
    scheduler_log.addHandler(held)
    level = scheduler_log.level
    scheduler_log.setLevel(logging.DEBUG if options.verbose else logging.INFO)
    try:
        early = switch_off(
            resolve_url(options.db),
            data_dir=Path(platformdirs.user_data_dir("bbv-scheduler")),
            clock=clock,
        )
    finally:
        scheduler_log.removeHandler(held)
        scheduler_log.setLevel(level)
    return early, held.records


def run_engine(options: RunOptions, render: Render | None = None) -> int:
    """Run until a signal, ``duration_s`` or a take-over; the exit code."""
    from scheduler.engine.controlargs import parse_hostport, require_token

    # A bad API address is a usage error: say so before touching the database or a bus.
    api_at = None
    if options.api is not None:
        api_at = parse_hostport(options.api)
        require_token(api_at[0], options.api_token)
    clock = SystemClock()
    # The OFFs go out first, and only then is the rest imported and the site loaded:
    # imports and loading were most of the time a relay left ON by a crash stayed on.
    early, early_records = _switch_off_first(options, clock)

    import platformdirs

    from scheduler.bus.lease import open_lease, takeover_grace, wait_for
    from scheduler.engine.control import ControlServer
    from scheduler.engine.recorder import RecordedJournal, Recorder, Records
    from scheduler.engine.runtime import Engine, EngineOptions
    from scheduler.engine.sources import (
        DefinitionSource,
        FileSource,
        SiteOverride,
        StoreSource,
        example_dir,
    )
    from scheduler.errors import NoDatabaseError, NotFoundError
    from scheduler.store import Journal, TourRepository, open_database
    from scheduler.store.db import redact, resolve_url

    console = None
    if options.live:
        from rich.console import Console

        console = Console()
    levels = {name: logging.getLogger(name).level for name in ("scheduler", "apscheduler")}
    handler = _setup_logging(console, options.verbose)
    for record in early_records:
        handler.handle(record)
    stop = threading.Event()
    cleanups: list[Callable[[], None]] = [early.release]
    exit_code = EXIT_OK
    engine_id = EngineOptions().engine_id
    try:
        # Only files given on the command line make a database worth creating for the
        # engine's records: a URL with nothing behind it is a typo, or the wrong user.
        given = bool(options.tours or options.demo)
        url = resolve_url(options.db, create=given)
        try:
            db = open_database(url, create=given)
        except NoDatabaseError as err:
            raise NoDatabaseError(f"{err}; or try the example site with `bbv run --demo`") from None
        cleanups.append(db.close)
        repo = TourRepository(db)
        store = Journal(db)
        source: DefinitionSource
        if options.demo:
            example = example_dir()
            log.info("the example site in %s, on its simulated line", example)
            source = FileSource([example])
        elif options.tours:
            files = FileSource(options.tours)
            source = SiteOverride(options.config, files) if options.config else files
        elif options.config:
            source = SiteOverride(options.config, StoreSource(repo, redact(url)))
        else:
            source = StoreSource(repo, redact(url))
            if not source.has_site():
                raise NotFoundError(
                    f"no site stored in {redact(url)}: store one with `bbv tour apply DIR "
                    "--db URL` (`bbv init DIR` writes a first one), or try the example site "
                    "with `bbv run --demo`"
                )
        loaded = source.load()
        bundle = loaded.bundle
        data_dir = Path(platformdirs.user_data_dir("bbv-scheduler"))
        leases = {}
        # The leases the OFFs went out under are kept for the same buses on the same
        # lines; the others go first, so that this engine can take their lines anew.
        early.keep([bus.port for bus in bundle.site.buses.values()])
        for name, bus in bundle.site.buses.items():
            lease = early.take(bus.port) or open_lease(
                url,
                site=bundle.site.name,
                bus=name,
                port=bus.port,
                data_dir=data_dir,
                standby=options.standby,
                clock=clock,
            )
            if options.standby:
                log.info("standby: waiting for the lease of bus %s (%s)", name, bus.port)
                with _signals(stop):
                    if not wait_for(lease, stop, clock):
                        return EXIT_OK
                log.info("standby: lease of bus %s taken: this engine drives it now", name)
            else:
                lease.acquire()
            leases[name] = lease
            cleanups.append(lease.release)
        grace = takeover_grace(leases.values()) if options.standby else 0.0
        if grace:
            # The engine that held the bus may still be running, cut off from the
            # database only: give it the time to notice and fence before we drive.
            log.info(
                "standby: driving in %g s, once an engine cut off from the database has fenced",
                grace,
            )
            with _signals(stop):
                if clock.wait(stop, grace):
                    return EXIT_OK
        if options.standby:
            loaded = source.load()  # what was read before the wait may be stale by now
        _note_lines(store, bundle.site.name, bundle.site.buses, leases, engine_id)
        # The probe is a cheap read that tells the recorder when the database is back.
        recorder = Recorder(clock, probe=store.open_entries)
        recorder.start()
        cleanups.append(recorder.stop)
        records = Records(store, recorder, engine=engine_id)

        more_faults: list[Callable[[], str | None]] = []

        def faults() -> list[str]:
            return [line for check in more_faults if (line := check())] + db_faults()

        def db_faults() -> list[str]:
            stalled = recorder.stalled_s()
            if recorder.fault is None and stalled is not None:
                # A frozen server raises nothing: the write in hand is what shows it.
                return [
                    f"database: not answering for {stalled:.0f} s "
                    f"({recorder.backlog} record(s) waiting; relay ONs are not sent meanwhile)"
                ]
            if recorder.fault is None:
                return []
            since = (
                recorder.fault_since.isoformat(timespec="seconds") if recorder.fault_since else "?"
            )
            return [
                f"database: {recorder.fault} (since {since}; {recorder.backlog} record(s) waiting)"
            ]

        def lease_for(name: str, bus: Bus) -> Lease:
            # A bus that a site change moves to a new line, or a bus new in the site.
            lease = open_lease(
                url,
                site=bundle.site.name,
                bus=name,
                port=bus.port,
                data_dir=data_dir,
                standby=False,
                clock=clock,
            )
            lease.acquire()
            cleanups.append(lease.release)
            _note_lines(store, bundle.site.name, {name: bus}, {name: lease}, engine_id)
            return lease

        engine = Engine(
            source,
            clock=clock,
            journal=RecordedJournal(store, recorder),
            records=records,
            options=EngineOptions(
                misfire_grace_s=options.misfire_grace_s,
                poll_s=options.poll_s,
                home_on_stop=options.home_on_stop,
            ),
            leases=leases,
            lease_for=lease_for,
            faults=faults,
        )
        taken: list[str] = []

        def halt(why: str) -> None:
            taken.append(why)
            stop.set()

        engine.on_halt = halt
        bridge = _mqtt_bridge(engine, bundle.site)
        if bridge is not None:
            more_faults.append(bridge.fault)
            engine.links["mqtt"] = bridge.link
        server = None
        if api_at is not None:
            server = ControlServer(engine, *api_at, token=options.api_token)
            server.start()
            cleanups.append(server.stop)
        with _signals(stop) as got:
            engine.start(loaded=loaded)
            if server is not None:
                log.info("control API on %s", server.url)
            try:
                if bridge is not None:
                    bridge.start()
                _wait(engine, stop, options, console, render)
            finally:
                why = "taken over" if taken else (got[0] if got else "duration over")
                log.info("stopping (%s)", why)
                if bridge is not None:
                    bridge.stop()  # offline first: no command arrives while the engine stops
                engine.stop(reason=why)
        if taken:
            exit_code = EXIT_TAKEN_OVER
    finally:
        for cleanup in reversed(cleanups):
            try:
                cleanup()
            except Exception:
                log.exception("cleanup failed")
        for name, level in levels.items():
            # As found: an in-process caller (a test, a script) keeps its own levels.
            logging.getLogger(name).removeHandler(handler)
            logging.getLogger(name).setLevel(level)
    return exit_code


def _mqtt_bridge(engine: Engine, site: Site) -> MqttBridge | None:
    """The site's MQTT bridge, its credentials and TLS files checked; None without an
    ``mqtt`` section (and then paho is never imported)."""
    config = site.mqtt
    if config is None:
        return None
    from scheduler.engine.metrics import MqttCollector
    from scheduler.integrations.mqtt import MqttBridge

    bridge = MqttBridge(config, engine, clock=engine.clock, site=site)
    engine.metric_set().add(MqttCollector(bridge.counts, config.broker))
    return bridge


def _note_lines(
    store: Journal,
    site: str,
    buses: Mapping[str, Bus],
    leases: Mapping[str, Lease],
    engine: str,
) -> None:
    """Note the line of every bus this engine holds, for the next start's first OFFs."""
    from scheduler.bus.place import BusPlace
    from scheduler.errors import BbvError

    try:
        for name in leases:
            bus = buses[name]
            store.record_line(
                BusPlace.of(site, name, bus.port),
                port=bus.port,
                baud=bus.baud,
                format=bus.format,
                gap_s=bus.gap.total_seconds(),
                address_gap_s=bus.address_gap.total_seconds(),
                engine=engine,
            )
    except BbvError as err:
        log.warning(
            "the buses' lines are not noted (%s): after a crash, relays left ON go OFF "
            "only once the site is loaded",
            err,
        )


def _wait(
    engine: Any,
    stop: threading.Event,
    options: RunOptions,
    console: Any,
    render: Render | None,
) -> None:
    clock = engine.clock
    deadline = None if options.duration_s is None else clock.monotonic() + options.duration_s

    def remaining() -> float | None:
        return None if deadline is None else deadline - clock.monotonic()

    if console is None or render is None:
        while not stop.is_set():
            left = remaining()
            if left is not None and left <= 0:
                return
            stop.wait(1.0 if left is None else min(1.0, left))
        return
    from rich.console import Group
    from rich.live import Live

    with Live(Group(*render(engine.status())), console=console, refresh_per_second=4) as live:
        while not stop.is_set():
            left = remaining()
            if left is not None and left <= 0:
                return
            stop.wait(_REFRESH_S if left is None else min(_REFRESH_S, left))
            live.update(Group(*render(engine.status())))
