"""What the engine writes as it works: runs, the audit log, the relay journal, leases,
and the line each bus is driven on.

Every method is its own committed transaction, so a record exists on disk before the
method returns: the engine journals a relay ON *before* it sends the frame, and a
``kill -9`` one instant later still leaves the entry for the next start to switch off.

The relay methods (:meth:`Journal.record_on`, :meth:`Journal.record_off`,
:meth:`Journal.open_entries`) follow ``scheduler.engine.safety.RelayJournal``: entries
are keyed by the bus's place (:class:`~scheduler.bus.place.BusPlace`: its site and
line, not its name, which two sites of one database may share), address 1-96 and aux
1-8, and a key has at most one open entry. An entry written before the site and line
were noted (``''``, see migration 0004) is of any site on its line, or, its line not
known either, of the bus of its name, as every entry was then.
"""

from __future__ import annotations

import socket
from collections.abc import Sequence
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import ColumnElement, and_, delete, insert, or_, select, update
from sqlalchemy import exc as sa_exc

from scheduler.bus.place import BusPlace
from scheduler.clock import Clock, SystemClock
from scheduler.store.db import Database
from scheduler.store.models import OUTCOMES, AuditRow, BusLineRow, LeaseRow, RelayRow, RunRow
from scheduler.store.records import AuditEntry, LeaseRecord, RelayRecord, RunRecord


class Journal:
    """The engine's records in one database."""

    def __init__(self, db: Database, *, clock: Clock | None = None) -> None:
        self._db = db
        self._clock: Clock = clock or SystemClock()

    # --- runs --------------------------------------------------------------------------

    def start_run(
        self,
        *,
        site: str,
        kind: str,
        name: str,
        camera: str,
        revision: int | None = None,
        bus: str | None = None,
        address: int | None = None,
        engine: str | None = None,
        at: datetime | None = None,
    ) -> int:
        """Record that a tour or job started on a camera of ``site``; returns the run's id."""
        values = {
            "site": site,
            "kind": kind,
            "name": name,
            "revision": revision,
            "camera": camera,
            "bus": bus,
            "address": address,
            "engine": engine,
            "started_at": at or self._clock.now(),
        }
        with self._db.transaction(write=True) as session:
            return int(
                session.execute(insert(RunRow).values(**values).returning(RunRow.id)).scalar_one()
            )

    def end_run(
        self, run_id: int, *, outcome: str, detail: str | None = None, at: datetime | None = None
    ) -> None:
        """Record how a run ended (one of ``OUTCOMES``); a run ends once."""
        if outcome not in OUTCOMES:
            raise ValueError(f"outcome must be one of {', '.join(OUTCOMES)}, got {outcome!r}")
        with self._db.transaction(write=True) as session:
            session.execute(
                update(RunRow)
                .where(RunRow.id == run_id, RunRow.ended_at.is_(None))
                .values(ended_at=at or self._clock.now(), outcome=outcome, detail=detail)
            )

    def close_open_runs(
        self,
        *,
        site: str,
        buses: Sequence[str] | None = None,
        outcome: str = "interrupted",
        detail: str = "the engine stopped while it ran",
        at: datetime | None = None,
    ) -> int:
        """End every run of ``site`` still open (on ``buses``), after a crash; returns
        how many. Another site's runs on buses of the same names are its own; a run
        recorded before runs named their site is of any site."""
        query = update(RunRow).where(
            RunRow.ended_at.is_(None), or_(RunRow.site == site, RunRow.site == "")
        )
        if buses is not None:
            query = query.where(RunRow.bus.in_(list(buses)))
        with self._db.transaction(write=True) as session:
            result: Any = session.execute(
                query.values(ended_at=at or self._clock.now(), outcome=outcome, detail=detail)
            )
            return int(result.rowcount)

    def runs(
        self,
        *,
        site: str | None = None,
        name: str | None = None,
        camera: str | None = None,
        since: datetime | None = None,
        open_only: bool = False,
        limit: int = 100,
    ) -> list[RunRecord]:
        """Runs (of ``site``, or recorded before runs named their site), newest first."""
        query = select(RunRow).order_by(RunRow.started_at.desc(), RunRow.id.desc()).limit(limit)
        if site is not None:
            query = query.where(or_(RunRow.site == site, RunRow.site == ""))
        if name is not None:
            query = query.where(RunRow.name == name)
        if camera is not None:
            query = query.where(RunRow.camera == camera)
        if since is not None:
            query = query.where(RunRow.started_at >= since)
        if open_only:
            query = query.where(RunRow.ended_at.is_(None))
        with self._db.transaction() as session:
            return [_run(row) for row in session.scalars(query)]

    # --- audit log ---------------------------------------------------------------------

    def audit(
        self,
        *,
        actor: str,
        action: str,
        source: str = "cli",
        camera: str | None = None,
        detail: dict[str, Any] | None = None,
        at: datetime | None = None,
    ) -> int:
        """Record a manual command or override; returns the entry's id."""
        values = {
            "at": at or self._clock.now(),
            "actor": actor,
            "source": source,
            "action": action,
            "camera": camera,
            "detail": detail,
        }
        with self._db.transaction(write=True) as session:
            return int(
                session.execute(
                    insert(AuditRow).values(**values).returning(AuditRow.id)
                ).scalar_one()
            )

    def audit_log(
        self, *, camera: str | None = None, since: datetime | None = None, limit: int = 100
    ) -> list[AuditEntry]:
        """Audit entries, newest first."""
        query = select(AuditRow).order_by(AuditRow.at.desc(), AuditRow.id.desc()).limit(limit)
        if camera is not None:
            query = query.where(AuditRow.camera == camera)
        if since is not None:
            query = query.where(AuditRow.at >= since)
        with self._db.transaction() as session:
            return [
                AuditEntry(
                    id=row.id,
                    at=row.at,
                    actor=row.actor,
                    source=row.source,
                    action=row.action,
                    camera=row.camera,
                    detail=row.detail,
                )
                for row in session.scalars(query)
            ]

    # --- relay journal -----------------------------------------------------------------

    def record_on(
        self,
        place: BusPlace,
        address: int,
        aux: int,
        *,
        since: datetime,
        tag: str,
        camera: str | None = None,
        expected_off_by: datetime | None = None,
    ) -> None:
        """Note a relay about to be switched ON; an entry already open is kept as it is."""
        with self._db.transaction(write=True) as session:
            if session.scalar(_open_entry(place, address, aux)) is not None:
                return
            session.execute(
                insert(RelayRow).values(
                    site=place.site,
                    line=place.line,
                    bus=place.bus,
                    address=address,
                    aux=aux,
                    camera=camera,
                    tag=tag,
                    on_since=since,
                    expected_off_by=expected_off_by,
                )
            )

    def record_off(
        self, place: BusPlace, address: int, aux: int, *, at: datetime, reason: str = "off"
    ) -> None:
        """Note that a relay's OFF has been sent (closes its open entry, if any)."""
        with self._db.transaction(write=True) as session:
            session.execute(
                update(RelayRow)
                .where(
                    _of(place),
                    RelayRow.address == address,
                    RelayRow.aux == aux,
                    RelayRow.off_at.is_(None),
                )
                .values(off_at=at, off_reason=reason)
                .execution_options(synchronize_session=False)
            )

    def open_entries(self, place: BusPlace | None = None) -> list[RelayRecord]:
        """Relays recorded ON and not yet OFF (at ``place``: its site's, on its line),
        by site, line, address and aux."""
        query = (
            select(RelayRow)
            .where(RelayRow.off_at.is_(None))
            .order_by(RelayRow.site, RelayRow.line, RelayRow.address, RelayRow.aux, RelayRow.id)
        )
        if place is not None:
            query = query.where(_of(place))
        with self._db.transaction() as session:
            return [_relay(row) for row in session.scalars(query)]

    def relay_history(
        self,
        *,
        site: str | None = None,
        bus: str | None = None,
        camera: str | None = None,
        since: datetime | None = None,
        open_only: bool = False,
        limit: int = 100,
    ) -> list[RelayRecord]:
        """Journal entries (of ``site``, or written before entries named their site),
        open or closed, newest first."""
        query = select(RelayRow).order_by(RelayRow.on_since.desc(), RelayRow.id.desc())
        if site is not None:
            query = query.where(or_(RelayRow.site == site, RelayRow.site == ""))
        if bus is not None:
            query = query.where(RelayRow.bus == bus)
        if camera is not None:
            query = query.where(RelayRow.camera == camera)
        if since is not None:
            query = query.where(RelayRow.on_since >= since)
        if open_only:
            query = query.where(RelayRow.off_at.is_(None))
        with self._db.transaction() as session:
            return [_relay(row) for row in session.scalars(query.limit(limit))]

    # --- bus lines ---------------------------------------------------------------------

    def record_line(
        self,
        place: BusPlace,
        *,
        port: str,
        baud: int,
        format: str,
        gap_s: float,
        address_gap_s: float,
        engine: str,
        host: str | None = None,
        at: datetime | None = None,
    ) -> None:
        """Note the line a site's bus is driven on (``port``, of ``place``'s line), by
        an engine on ``host`` (this host unless given), replacing what an earlier engine
        of the site noted for that line.

        Written once the bus's lease is held and before any relay on it goes ON, so a
        relay the journal shows ON was switched on over the line noted here.
        """
        values = {
            "bus": place.bus,
            "port": port,
            "baud": baud,
            "format": format,
            "gap_s": gap_s,
            "address_gap_s": address_gap_s,
            "engine": engine,
            "host": socket.gethostname() if host is None else host,
            "since": at or self._clock.now(),
        }
        with self._db.transaction(write=True) as session:
            session.execute(
                delete(BusLineRow).where(
                    BusLineRow.site == place.site, BusLineRow.line == place.line
                )
            )
            session.execute(insert(BusLineRow).values(site=place.site, line=place.line, **values))

    # --- leases ------------------------------------------------------------------------

    def acquire_lease(self, bus: str, holder: str, *, ttl: float) -> LeaseRecord | None:
        """Take or renew the lease on ``bus`` for ``ttl`` seconds; None if another holds it.

        A lease whose holder stopped renewing it lapses at ``expires_at`` and may be
        taken over. (Mutual exclusion on the line itself is ``scheduler.bus.lease``; this
        table says who drives which bus, for status and for hosts that cannot see locks.)
        """
        now = self._clock.now()
        expires = now + timedelta(seconds=ttl)
        with self._db.transaction(write=True) as session:
            row = session.get(LeaseRow, bus)
            if row is None:
                try:
                    with session.begin_nested():
                        session.execute(
                            insert(LeaseRow).values(
                                bus=bus,
                                holder=holder,
                                acquired_at=now,
                                heartbeat_at=now,
                                expires_at=expires,
                            )
                        )
                except sa_exc.IntegrityError:
                    return None
                return LeaseRecord(
                    bus=bus, holder=holder, acquired_at=now, heartbeat_at=now, expires_at=expires
                )
            if row.holder != holder and row.expires_at > now:
                return None
            acquired = row.acquired_at if row.holder == holder else now
            result: Any = session.execute(
                update(LeaseRow)
                .where(
                    LeaseRow.bus == bus,
                    LeaseRow.holder == row.holder,
                    LeaseRow.expires_at == row.expires_at,
                )
                .values(holder=holder, acquired_at=acquired, heartbeat_at=now, expires_at=expires)
                .execution_options(synchronize_session=False)
            )
            if result.rowcount != 1:
                return None
            return LeaseRecord(
                bus=bus, holder=holder, acquired_at=acquired, heartbeat_at=now, expires_at=expires
            )

    def renew_lease(self, bus: str, holder: str, *, ttl: float) -> bool:
        """Extend a lease ``holder`` still holds; False if it lapsed to someone else."""
        now = self._clock.now()
        with self._db.transaction(write=True) as session:
            result: Any = session.execute(
                update(LeaseRow)
                .where(LeaseRow.bus == bus, LeaseRow.holder == holder)
                .values(heartbeat_at=now, expires_at=now + timedelta(seconds=ttl))
            )
            return bool(result.rowcount == 1)

    def release_lease(self, bus: str, holder: str) -> None:
        with self._db.transaction(write=True) as session:
            session.execute(delete(LeaseRow).where(LeaseRow.bus == bus, LeaseRow.holder == holder))

    def leases(self) -> list[LeaseRecord]:
        with self._db.transaction() as session:
            return [
                LeaseRecord(
                    bus=row.bus,
                    holder=row.holder,
                    acquired_at=row.acquired_at,
                    heartbeat_at=row.heartbeat_at,
                    expires_at=row.expires_at,
                )
                for row in session.scalars(select(LeaseRow).order_by(LeaseRow.bus))
            ]


def _of(place: BusPlace) -> ColumnElement[bool]:
    """The entries of ``place``: its site's on its line; of an entry written before
    these were noted (``''``), what was known then decides (see the module docstring)."""
    return and_(
        or_(RelayRow.site == place.site, RelayRow.site == ""),
        or_(
            RelayRow.line == place.line,
            and_(RelayRow.line == "", RelayRow.bus == place.bus),
        ),
    )


def _open_entry(place: BusPlace, address: int, aux: int) -> Any:
    return select(RelayRow.id).where(
        _of(place),
        RelayRow.address == address,
        RelayRow.aux == aux,
        RelayRow.off_at.is_(None),
    )


def _run(row: RunRow) -> RunRecord:
    return RunRecord.model_validate(
        {
            "id": row.id,
            "site": row.site,
            "kind": row.kind,
            "name": row.name,
            "revision": row.revision,
            "camera": row.camera,
            "bus": row.bus,
            "address": row.address,
            "engine": row.engine,
            "started_at": row.started_at,
            "ended_at": row.ended_at,
            "outcome": row.outcome,
            "detail": row.detail,
        }
    )


def _relay(row: RelayRow) -> RelayRecord:
    return RelayRecord(
        id=row.id,
        site=row.site,
        line=row.line,
        bus=row.bus,
        address=row.address,
        aux=row.aux,
        camera=row.camera,
        tag=row.tag,
        since=row.on_since,
        expected_off_by=row.expected_off_by,
        off_at=row.off_at,
        off_reason=row.off_reason,
    )
