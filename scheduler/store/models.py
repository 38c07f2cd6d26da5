"""The database schema: SQLAlchemy 2 typed ORM classes, one per table.

::

    definitions ──< (kind, name) >── definition_revisions    every revision, kept forever
        │ kind = 'site'
        └─< sites ─< buses ─< cameras                          derived from the site document

    runs · audit_log · relay_journal · engine_leases          written by the engine
    bus_lines                                                 the line each bus was driven on

One database may hold the records of several sites, two of them with a bus of the same
name: ``relay_journal`` and ``bus_lines`` are keyed by site and line
(:class:`scheduler.bus.place.BusPlace`), and ``runs`` name their site.

``definitions`` holds what a site runs now (sites, tours and jobs, each with its full
JSON document and an optimistic ``revision``). ``definition_revisions`` is keyed by
(kind, name, revision) rather than by a foreign key, so the history of a deleted tour
survives and a re-created one continues its numbering. The engine's tables name
cameras by name, bus and address instead of referencing ``cameras``: a record of what
happened must not change or vanish when the site is re-applied.

Constraint names follow ``NAMING`` so Alembic migrations can address them on every
backend. The migrations in ``migrations/versions`` must agree with these classes; a
test compares them.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import (
    Boolean,
    CheckConstraint,
    Float,
    ForeignKey,
    Index,
    Integer,
    MetaData,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

from scheduler.store.columns import JSONDocument, UTCDateTime

NAMING = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}

KINDS = ("site", "tour", "job", "relay", "alarm")
ACTIONS = ("create", "change", "enable", "disable", "delete", "rollback")
OUTCOMES = ("completed", "preempted", "stopped", "failed", "interrupted", "skipped")

NAME = 200  # longest tour, camera or bus name a person would type
WHO = 200  # user@host, engine ids
LINE = 500  # a port URL, or its line key


def _one_of(column: str, values: tuple[str, ...]) -> str:
    quoted = ", ".join(f"'{value}'" for value in values)
    return f"{column} IN ({quoted})"


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING)


class DefinitionRow(Base):
    """A site, tour or job as it stands now."""

    __tablename__ = "definitions"
    __table_args__ = (
        UniqueConstraint("kind", "name"),
        CheckConstraint(_one_of("kind", KINDS), name="kind"),
        CheckConstraint("revision >= 1", name="revision"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    kind: Mapped[str] = mapped_column(String(8))
    name: Mapped[str] = mapped_column(String(NAME))
    document: Mapped[dict[str, Any]] = mapped_column(JSONDocument)
    cameras: Mapped[list[str]] = mapped_column(JSONDocument)
    schedule: Mapped[str] = mapped_column(Text)
    enabled: Mapped[bool] = mapped_column(Boolean)
    revision: Mapped[int] = mapped_column(Integer)
    changed_by: Mapped[str] = mapped_column(String(WHO))
    changed_at: Mapped[datetime] = mapped_column(UTCDateTime)


class RevisionRow(Base):
    """One revision of a definition: what it was, who made it, when and how."""

    __tablename__ = "definition_revisions"
    __table_args__ = (
        UniqueConstraint("kind", "name", "revision"),
        CheckConstraint(_one_of("kind", KINDS), name="kind"),
        CheckConstraint(_one_of("action", ACTIONS), name="action"),
        CheckConstraint("revision >= 1", name="revision"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    kind: Mapped[str] = mapped_column(String(8))
    name: Mapped[str] = mapped_column(String(NAME))
    revision: Mapped[int] = mapped_column(Integer)
    action: Mapped[str] = mapped_column(String(16))
    document: Mapped[dict[str, Any]] = mapped_column(JSONDocument)
    cameras: Mapped[list[str]] = mapped_column(JSONDocument)
    schedule: Mapped[str] = mapped_column(Text)
    enabled: Mapped[bool] = mapped_column(Boolean)
    changed_by: Mapped[str] = mapped_column(String(WHO))
    changed_at: Mapped[datetime] = mapped_column(UTCDateTime)
    note: Mapped[str | None] = mapped_column(Text)


class SiteRow(Base):
    """A site, derived from its definition each time the site document is applied."""

    __tablename__ = "sites"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    definition_id: Mapped[int] = mapped_column(
        ForeignKey("definitions.id", ondelete="CASCADE"), unique=True
    )
    name: Mapped[str] = mapped_column(String(NAME), unique=True)
    timezone: Mapped[str | None] = mapped_column(String(64))
    latitude: Mapped[float | None] = mapped_column(Float)
    longitude: Mapped[float | None] = mapped_column(Float)

    buses: Mapped[list[BusRow]] = relationship(
        back_populates="site", cascade="all, delete-orphan", passive_deletes=True
    )


class BusRow(Base):
    """One RS422 line of a site."""

    __tablename__ = "buses"
    __table_args__ = (UniqueConstraint("site_id", "name"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    site_id: Mapped[int] = mapped_column(ForeignKey("sites.id", ondelete="CASCADE"))
    name: Mapped[str] = mapped_column(String(NAME))
    port: Mapped[str | None] = mapped_column(String(500))
    document: Mapped[dict[str, Any]] = mapped_column(JSONDocument)

    site: Mapped[SiteRow] = relationship(back_populates="buses")
    cameras: Mapped[list[CameraRow]] = relationship(
        back_populates="bus", cascade="all, delete-orphan", passive_deletes=True
    )


class CameraRow(Base):
    """One receiver on a bus; addresses are 1-96 as a person sees them."""

    __tablename__ = "cameras"
    __table_args__ = (
        UniqueConstraint("bus_id", "address"),
        UniqueConstraint("site_id", "name"),
        CheckConstraint("address BETWEEN 1 AND 96", name="address"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    site_id: Mapped[int] = mapped_column(ForeignKey("sites.id", ondelete="CASCADE"))
    bus_id: Mapped[int] = mapped_column(ForeignKey("buses.id", ondelete="CASCADE"))
    name: Mapped[str] = mapped_column(String(NAME))
    address: Mapped[int] = mapped_column(Integer)
    document: Mapped[dict[str, Any]] = mapped_column(JSONDocument)

    bus: Mapped[BusRow] = relationship(back_populates="cameras")
    site: Mapped[SiteRow] = relationship()


class RunRow(Base):
    """A tour or job that ran (or is running) on one camera of a site (``site`` is
    ``''`` in a run recorded before it was noted, see migration 0004)."""

    __tablename__ = "runs"
    __table_args__ = (
        CheckConstraint(_one_of("kind", KINDS), name="kind"),
        CheckConstraint(_one_of("outcome", OUTCOMES), name="outcome"),
        Index("ix_runs_name_started_at", "name", "started_at"),
        Index("ix_runs_camera_started_at", "camera", "started_at"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    site: Mapped[str] = mapped_column(String(NAME))
    kind: Mapped[str] = mapped_column(String(8))
    name: Mapped[str] = mapped_column(String(NAME))
    revision: Mapped[int | None] = mapped_column(Integer)
    camera: Mapped[str] = mapped_column(String(NAME))
    bus: Mapped[str | None] = mapped_column(String(NAME))
    address: Mapped[int | None] = mapped_column(Integer)
    engine: Mapped[str | None] = mapped_column(String(WHO))
    started_at: Mapped[datetime] = mapped_column(UTCDateTime)
    ended_at: Mapped[datetime | None] = mapped_column(UTCDateTime, index=True)
    outcome: Mapped[str | None] = mapped_column(String(16))
    detail: Mapped[str | None] = mapped_column(Text)


class AuditRow(Base):
    """A manual command or override, who gave it and when."""

    __tablename__ = "audit_log"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    at: Mapped[datetime] = mapped_column(UTCDateTime, index=True)
    actor: Mapped[str] = mapped_column(String(WHO))
    source: Mapped[str] = mapped_column(String(16))
    action: Mapped[str] = mapped_column(String(200))
    camera: Mapped[str | None] = mapped_column(String(NAME))
    detail: Mapped[dict[str, Any] | None] = mapped_column(JSONDocument)


class RelayRow(Base):
    """An aux relay switched on: written before the ON frame is sent, closed at OFF.

    Keyed like the wire knows it: the site, its line (the port in the one spelling of
    :func:`scheduler.bus.lease.line_key`, as the line's lease is keyed), address 1-96
    and aux 1-8; at most one open entry per key. ``bus`` names the bus for people.
    One database may hold several sites, each with a bus ``main`` on a line of its
    own: an engine reads and closes the entries of its own site and lines only.
    ``site`` or ``line`` is ``''`` in an entry written before they were noted (see
    migration 0004). ``expected_off_by`` is when the watchdog will switch it off at
    the latest.
    """

    __tablename__ = "relay_journal"
    __table_args__ = (
        CheckConstraint("address BETWEEN 1 AND 96", name="address"),
        CheckConstraint("aux BETWEEN 1 AND 8", name="aux"),
        Index("ix_relay_journal_line_off_at", "line", "off_at"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    site: Mapped[str] = mapped_column(String(NAME))
    line: Mapped[str] = mapped_column(String(LINE))
    bus: Mapped[str] = mapped_column(String(NAME))
    address: Mapped[int] = mapped_column(Integer)
    aux: Mapped[int] = mapped_column(Integer)
    camera: Mapped[str | None] = mapped_column(String(NAME))
    tag: Mapped[str] = mapped_column(String(NAME))
    on_since: Mapped[datetime] = mapped_column(UTCDateTime)
    expected_off_by: Mapped[datetime | None] = mapped_column(UTCDateTime)
    off_at: Mapped[datetime | None] = mapped_column(UTCDateTime)
    off_reason: Mapped[str | None] = mapped_column(String(200))


class LeaseRow(Base):
    """Which engine drives a bus, and until when its heartbeat vouches for it."""

    __tablename__ = "engine_leases"

    bus: Mapped[str] = mapped_column(String(NAME), primary_key=True)
    holder: Mapped[str] = mapped_column(String(WHO))
    acquired_at: Mapped[datetime] = mapped_column(UTCDateTime)
    heartbeat_at: Mapped[datetime] = mapped_column(UTCDateTime)
    expires_at: Mapped[datetime] = mapped_column(UTCDateTime)


class BusLineRow(Base):
    """The line a site's bus was last driven on: its port and framing, as the engine
    that took the line's lease had them, and the host that engine ran on.

    Keyed by site and line, as the relay journal is: a new process reads it with the
    journal's open entries to switch those relays OFF before it has loaded its site
    (``scheduler.engine.earlyoff``), on the lines noted by this host only. Rows of
    buses no longer driven stay: a relay the journal still shows ON on one is switched
    OFF on that line at every start.
    """

    __tablename__ = "bus_lines"

    site: Mapped[str] = mapped_column(String(NAME), primary_key=True)
    line: Mapped[str] = mapped_column(String(LINE), primary_key=True)
    bus: Mapped[str] = mapped_column(String(NAME))
    port: Mapped[str] = mapped_column(String(LINE))
    baud: Mapped[int] = mapped_column(Integer)
    format: Mapped[str] = mapped_column(String(8))
    gap_s: Mapped[float] = mapped_column(Float)
    address_gap_s: Mapped[float] = mapped_column(Float)
    engine: Mapped[str] = mapped_column(String(WHO))
    host: Mapped[str] = mapped_column(String(WHO))
    since: Mapped[datetime] = mapped_column(UTCDateTime)
