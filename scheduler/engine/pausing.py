"""The site-wide pause: cameras taken from their tours and jobs, and given back.

``bbv pause [--for D] [CAMERAS]`` claims each camera at the pause rank (over tours and
jobs, under alarms, manual control and safety) until the pause ends or
``bbv resume``; the runners it preempts pause, and go on at their next step when it
ends. With ``defaults.on_pause: home`` a camera the pause now drives goes to its home
preset (the loader makes sure every camera has one). :class:`Pauses` runs under the
engine's lock and reaches ownership, the buses and the records through
:class:`PauseEngine`, the few things it needs of the engine.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

from scheduler.bus.lanes import Lane
from scheduler.engine.ownership import Rank
from scheduler.protocol import GotoPreset

if TYPE_CHECKING:
    from datetime import datetime

    from scheduler.clock import Clock
    from scheduler.engine.buses import BusUnit
    from scheduler.engine.ownership import Handover, Ownership
    from scheduler.engine.recorder import Records
    from scheduler.tour.model import Site

#: a pause's claims are held by ``pause``
PAUSE = "pause"


class PauseEngine(Protocol):
    """What a pause needs of the engine (the runtime's Engine is one)."""

    clock: Clock
    ownership: Ownership
    records: Records

    @property
    def site(self) -> Site: ...

    def unit_of(self, camera: str) -> BusUnit: ...

    def apply(self, change: Handover, now: float) -> None: ...

    def wall_of(self, mono: float, now: float) -> datetime: ...


class Pauses:
    """Pausing and resuming cameras, for one engine."""

    def __init__(self, engine: PauseEngine) -> None:
        self._engine = engine

    def pause(
        self,
        names: list[str],
        now: float,
        until: float | None,
        *,
        every: bool,
        for_s: float | None,
        actor: str,
    ) -> None:
        """Claim ``names`` (``every``: the whole site) from ``now`` until ``until``
        (monotonic; None: until resumed), sending home the cameras the pause now drives
        if the site says."""
        engine = self._engine
        homes = engine.site.defaults.on_pause == "home"
        for name in names:
            change = engine.ownership.claim(name, Rank.PAUSE, PAUSE, now, until=until)
            if change is not None:
                engine.apply(change, now)
            owner = engine.ownership.owner(name)
            camera = engine.site.cameras[name]
            if homes and owner is not None and owner.holder == PAUSE and camera.home:
                engine.unit_of(name).guard.submit(
                    camera.address, GotoPreset(camera.home), lane=Lane.MANUAL, tag=PAUSE
                )
        engine.records.audit(
            actor=actor,
            action="pause",
            camera=None if every else ",".join(names),
            detail={"for_s": for_s},
            at=engine.clock.now(),
        )

    def resume(self, names: list[str], *, every: bool, actor: str) -> list[str]:
        """End the pause of ``names``: the cameras that were paused."""
        engine = self._engine
        now = engine.clock.monotonic()
        resumed = []
        for name in names:
            if engine.ownership.claim_of(name, PAUSE) is None:
                continue
            resumed.append(name)
            change = engine.ownership.release(name, PAUSE)
            if change is not None:
                engine.apply(change, now)
        engine.records.audit(
            actor=actor,
            action="resume",
            camera=None if every else ",".join(names),
            detail=None,
            at=engine.clock.now(),
        )
        return resumed

    def paused(self) -> dict[str, str | None]:
        """Paused cameras and when their pause ends (ISO; None: until resumed)."""
        engine = self._engine
        now = engine.clock.monotonic()
        out: dict[str, str | None] = {}
        for name in engine.site.cameras:
            claim = engine.ownership.claim_of(name, PAUSE)
            if claim is not None:
                out[name] = (
                    None if claim.until is None else engine.wall_of(claim.until, now).isoformat()
                )
        return out
