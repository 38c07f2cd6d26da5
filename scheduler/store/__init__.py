"""Persistence: SQLAlchemy models, Alembic migrations, the repository of tours.

The public surface, re-exported here::

    open_database(url=None) -> Database      schema created in an empty database
    TourRepository(db)                       apply / definitions / show / history / ...
    Journal(db)                              runs, audit log, relay journal, leases

Modules: ``models`` (tables), ``db`` (URLs, engines, transactions, Alembic config),
``schema`` (migration state), ``repo`` (definitions), ``journal`` (the engine's
records), ``sites`` (the derived site tree), ``diff`` (pure document diff),
``records`` (the values handed out).
"""

from scheduler.store.db import Database, default_url, resolve_url
from scheduler.store.journal import Journal
from scheduler.store.records import (
    ApplyReport,
    AuditEntry,
    CameraInfo,
    Change,
    DefinitionInfo,
    DefinitionLike,
    LeaseRecord,
    RelayRecord,
    RevisionInfo,
    RunRecord,
    Spec,
)
from scheduler.store.repo import TourRepository
from scheduler.store.schema import SchemaState, ensure_schema, open_database

__all__ = [
    "ApplyReport",
    "AuditEntry",
    "CameraInfo",
    "Change",
    "Database",
    "DefinitionInfo",
    "DefinitionLike",
    "Journal",
    "LeaseRecord",
    "RelayRecord",
    "RevisionInfo",
    "RunRecord",
    "SchemaState",
    "Spec",
    "TourRepository",
    "default_url",
    "ensure_schema",
    "open_database",
    "resolve_url",
]
