"""The engine's lines: one unit per bus (arbiter, guard, lease), kept through port
losses, lease fences and site changes.

:class:`Lines` owns the units and their state machine: which are *fenced* (their lease
could not be checked while a standby waited, or a site change is being carried out:
stops and OFFs sent, the port closed), and which are being *moved* to a new line by a
site change (the old port closed, the lease moved when the port is another, the unit
opened again on the new line). The rules that pick an action from a lease check are
the pure table of :mod:`scheduler.engine.fencing`.

It knows nothing of who drives each camera. When a bus must stop driving it asks its
:class:`Driver` (the engine) to take the bus's cameras under safety control, and when
the bus drives again to hand them back; everything here runs under the engine's lock
except what may wait on a database or the network (lease checks and takeovers).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import Protocol

from scheduler.bus.lanes import Lane
from scheduler.bus.lease import Lease, LeaseState
from scheduler.clock import Clock
from scheduler.engine.buses import BusUnit, make_safe
from scheduler.engine.fencing import LeaseAction, lease_action
from scheduler.engine.topology import BusChanges
from scheduler.errors import BbvError, EngineError
from scheduler.protocol import AuxOff, Command, Stop
from scheduler.tour.model import Bus, Site

log = logging.getLogger(__name__)

#: a fenced bus's port closes once its safety frames left, or after this at the latest
FENCE_DRAIN_S = 1.0
_FENCE_TAG = "fence"
#: a bus reopening for a site change whose new line or port refused: tried again after
_MOVE_RETRY_S = 5.0


class Driver(Protocol):
    """What the lines ask of the engine about the cameras on a bus (lock held)."""

    def take_for_safety(self, bus: str, now: float) -> None:
        """Put every camera of ``bus`` under safety control: runners paused, manual ended."""

    def hand_back(self, bus: str, cameras: set[str], now: float) -> None:
        """End safety control of ``cameras`` (and of ``bus``'s cameras); runners go on."""

    def port_back(self, bus: str, now: float) -> None:
        """``bus``'s port returned after a loss: put back what it dropped meanwhile."""

    def halt(self, message: str) -> None:
        """Another engine took a bus over: the engine must stop at once."""


OpenUnit = Callable[[str, Site | None], BusUnit]


@dataclass
class _Move:
    """A bus stopped on its old line for a site change, to reopen on the new one."""

    removed: bool  # gone from the site: close it, let its lease go
    new_line: bool  # another port: its lease moves to the new line
    cameras: set[str]  # under safety control meanwhile (its old cameras and new ones)
    retry_at: float = 0.0  # the new line's lease or port refused: not before


class Lines:
    """The units of every bus of one engine (see the module docstring)."""

    def __init__(
        self,
        *,
        site: Callable[[], Site],
        open_unit: OpenUnit,
        clock: Clock,
        lock: threading.RLock,
        driver: Driver,
        lease_for: Callable[[str, Bus], Lease] | None = None,
    ) -> None:
        self._site = site
        self._open_unit = open_unit
        self._clock = clock
        self._lock = lock
        self._driver = driver
        #: ``lease_for(bus, config)``: the lease of a bus's new line, taken (live changes)
        self._lease_for = lease_for
        self.units: dict[str, BusUnit] = {}
        #: fenced buses: when their port closes at the latest
        self.fenced: dict[str, float] = {}
        #: buses being reopened for a site change (fenced meanwhile): what to do next
        self.moves: dict[str, _Move] = {}
        #: the bus another engine took over (the engine halts; nothing more is sent)
        self.lost: str | None = None

    def __iter__(self) -> Iterator[BusUnit]:
        return iter(list(self.units.values()))

    def silent(self, name: str) -> bool:
        """Whether nothing more may be sent on bus ``name`` (taken over, or fenced)."""
        return name == self.lost or name in self.fenced

    # --- opening --------------------------------------------------------------------

    def open_all(self, leases: Mapping[str, Lease]) -> None:
        """Open every bus of the site, each with its lease; all or none."""
        try:
            for name in self._site().buses:
                unit = self._open_unit(name, None)
                unit.lease = leases.get(name)
                self.units[name] = unit
        except BaseException:
            for unit in self.units.values():
                unit.arbiter.close(drain=False)
            self.units.clear()
            raise

    def make_safe(self) -> None:
        """Journaled relays OFF first, then a stop to every camera."""
        for unit in self.units.values():
            make_safe(unit, self._site())

    def can_move(self) -> bool:
        """Whether a site change can move a leased bus to a new line here."""
        return self._lease_for is not None or not any(u.lease for u in self.units.values())

    def open_added(self, site: Site, lines: BusChanges) -> dict[str, BusUnit]:
        """The buses new in ``site``, their leases taken and ports open (no lock held);
        if one cannot be had, what was opened is closed again and the error raised."""
        opened: dict[str, BusUnit] = {}
        name = ""
        try:
            for name in sorted(lines.added):
                lease = self._take_lease(name, site.buses[name])
                try:
                    unit = self._open_unit(name, site)
                except BaseException:
                    if lease is not None:
                        lease.release()
                    raise
                unit.lease = lease
                opened[name] = unit
        except BbvError as err:
            for unit in opened.values():
                _close_unit(unit)
            raise EngineError(f"bus {name} ({site.buses[name].port}) not opened: {err}") from err
        return opened

    def install(self, added: Mapping[str, BusUnit]) -> None:
        """Take buses opened by :meth:`open_added` (lock held), made safe at once."""
        for name, unit in added.items():
            self.units[name] = unit
            make_safe(unit, self._site())

    def _take_lease(self, name: str, bus: Bus) -> Lease | None:
        return None if self._lease_for is None else self._lease_for(name, bus)

    # --- the port -------------------------------------------------------------------

    def port_checks(self, now: float) -> None:
        """Tell the driver of each bus whose port came back since the last look."""
        for unit in self.units.values():
            if unit.port_back:
                unit.port_back = False
                self._driver.port_back(unit.name, now)

    # --- leases ---------------------------------------------------------------------

    def check_leases(self, running: Callable[[], bool]) -> None:
        """Every second: is each bus's lease still ours? Stop at once if one was lost.

        CONTESTED (the database is out of reach and a standby was waiting for the bus)
        fences the bus: this engine may have lost only its own link, and the standby
        will drive the line once it has the lease. UNCERTAIN (no standby) drives on.
        """
        for name, lease in [(n, u.lease) for n, u in self.units.items()]:
            if lease is None or name in self.moves:
                continue  # a bus being reopened for a site change: not the lease's to lift
            unit = self.units[name]
            unit.lease_check_since = self._clock.monotonic()
            try:
                state = lease.check()  # not under the lock: it may wait on the network
            finally:
                unit.lease_check_since = None
            with self._lock:
                if not running():
                    return
                # The unit, not one read before the check: lifting a fence replaces it.
                if self._lease_checked(self.units[name], state):
                    return

    def _lease_checked(self, unit: BusUnit, state: LeaseState) -> bool:
        """Act on one bus's lease state (lock held); True if the engine must halt."""
        was = unit.lease_state
        action = lease_action(state, fenced=unit.name in self.fenced)
        if action is LeaseAction.HALT:
            unit.lease_state = state.value
            self.lost = unit.name
            message = f"bus {unit.name} ({unit.port}) was taken over by another engine"
            log.error("%s: stopping without sending anything more", message)
            self._driver.halt(message)
            return True
        if action is LeaseAction.LIFT:
            self.lift(unit)
        elif action is LeaseAction.FENCE:
            self.fence(unit)
        elif action is LeaseAction.NOTE:
            unit.lease_state = state.value
            if was != state.value and state is LeaseState.HELD:
                log.info("bus %s: lease checked again: still this engine's", unit.name)
            elif was != state.value:
                log.warning(
                    "bus %s: cannot check its lease (the database is unreachable): "
                    "driving on while it is away",
                    unit.name,
                )
        return False

    # --- fences ---------------------------------------------------------------------

    def fence(self, unit: BusUnit, *, why: str | None = None) -> None:
        """Stop driving ``unit``'s line until it is lifted (lock held).

        Every camera of the bus goes under safety control (the driver pauses its
        runners and ends manual control), moving cameras get a stop and relays this
        engine has on an OFF; then the port is closed (:meth:`close_fenced`), so a
        serial device server that takes one client at a time lets a standby in.
        """
        now = self._clock.monotonic()
        unit.lease_state = "fenced"
        unit.fenced = True
        self.fenced[unit.name] = now + FENCE_DRAIN_S
        self._driver.take_for_safety(unit.name, now)
        for address in unit.addresses:
            wire = unit.guard.wire(address)
            commands: list[Command] = [Stop()] if wire.moving else []
            commands += [AuxOff(aux) for aux in sorted(wire.relays_on)]
            for command in commands:
                unit.guard.submit(address, command, lane=Lane.SAFETY, tag=_FENCE_TAG)
        if why is None:
            log.warning(
                "bus %s: cannot check its lease and a standby was waiting for the bus: it "
                "may drive the line now; fenced: moving cameras stopped, relays OFF, runners "
                "paused, and the port closes until the lease is this engine's again",
                unit.name,
            )
        else:
            log.warning(
                "bus %s: %s: moving cameras stopped, relays OFF and the port %s closes; the "
                "bus then opens again as the site now says",
                unit.name,
                why,
                unit.port,
            )

    def close_fenced(self, now: float) -> float | None:
        """Close a fenced bus's port once its safety frames left; when to look again."""
        again: float | None = None
        for name, deadline in self.fenced.items():
            unit = self.units[name]
            if unit.arbiter.closed:
                continue
            if unit.arbiter.stats().queued and now < deadline:
                again = now + unit.arbiter.slot if again is None else again
                continue
            unit.arbiter.close(drain=True, timeout=FENCE_DRAIN_S)
            log.info("bus %s: fenced: port %s closed", name, unit.port)
        return again

    def lift(self, unit: BusUnit, *, lease: Lease | None = None) -> bool:
        """Reopen a fenced bus's port (the lease is ours again, or a site change is
        carried out: ``lease`` then is the new line's), make it safe, hand its cameras
        back (lock held). False if the port would not open (tried again later)."""
        name = unit.name
        if not unit.arbiter.closed:
            unit.arbiter.close(drain=True, timeout=FENCE_DRAIN_S)
        try:
            fresh = self._open_unit(name, None)
        except (BbvError, OSError) as err:
            fault = f"port {self._site().buses[name].port} not reopened: {err}; retrying"
            if fault != unit.fault:
                log.error("bus %s: %s", name, fault)
            unit.fault = fault
            return False
        if unit.watchdog is not None:
            unit.watchdog.stop()
        fresh.counts = unit.counts  # the metrics' counters go on across the reopening
        fresh.lease = lease or unit.lease
        fresh.lease_state = LeaseState.HELD.value
        self.units[name] = fresh
        del self.fenced[name]
        # A standby may have driven the line meanwhile: what it left on goes OFF first.
        make_safe(fresh, self._site())
        move = self.moves.pop(name, None)
        if move is None:
            log.info("bus %s: lease checked again: still this engine's; port reopened", name)
        else:
            log.info("bus %s: open on %s as the site now says; resuming", name, fresh.port)
        self._driver.hand_back(name, move.cameras if move else set(), self._clock.monotonic())
        return True

    # --- site changes ---------------------------------------------------------------

    def begin_move(self, name: str, *, removed: bool, new_line: bool, cameras: set[str]) -> None:
        """Note that fenced bus ``name`` is to open on its new line (or go) (lock held)."""
        self.moves[name] = _Move(removed=removed, new_line=new_line, cameras=cameras)

    def advance_moves(self) -> None:
        """Carry site changes on: a bus whose old port has closed gets its new line's
        lease (no lock held: it may ask the database) and opens there, or is dropped."""
        with self._lock:
            ready = [
                (name, move)
                for name, move in self.moves.items()
                if self.units[name].arbiter.closed and self._clock.monotonic() >= move.retry_at
            ]
        for name, move in ready:
            unit = self.units[name]
            lease: Lease | None = None
            if (move.removed or move.new_line) and unit.lease is not None:
                unit.lease.release()
                unit.lease = None
            if not move.removed and move.new_line:
                try:
                    lease = self._take_lease(name, self._site().buses[name])
                except BbvError as err:
                    fault = f"new line not taken: {err}; the bus stays stopped, retrying"
                    if fault != unit.fault:
                        log.error("bus %s: %s", name, fault)
                    unit.fault = fault
                    move.retry_at = self._clock.monotonic() + _MOVE_RETRY_S
                    continue
            with self._lock:
                if move.removed:
                    self._drop(name, move)
                elif not self.lift(unit, lease=lease):
                    move.retry_at = self._clock.monotonic() + _MOVE_RETRY_S
                    if lease is not None:
                        self.units[name].lease = lease  # kept: the port is retried

    def _drop(self, name: str, move: _Move) -> None:
        """A bus gone from the site, its port closed: forget it (lock held)."""
        unit = self.units.pop(name)
        if unit.watchdog is not None:
            unit.watchdog.stop()
        del self.fenced[name]
        del self.moves[name]
        self._driver.hand_back(name, move.cameras, self._clock.monotonic())
        log.info("bus %s: gone from the site; port %s closed", name, unit.port)


def _close_unit(unit: BusUnit) -> None:
    unit.arbiter.close(drain=False)
    if unit.watchdog is not None:
        unit.watchdog.stop()
    if unit.lease is not None:
        unit.lease.release()
