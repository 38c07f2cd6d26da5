"""What the store hands out and takes in: plain values, never ORM rows.

:class:`DefinitionLike` is the shape of ``scheduler.tour.model.Definition`` that the
repository relies on (a validated site, tour or job with its JSON document);
:class:`Spec` is a concrete one for documents that come back out of the database.
Everything returned is a frozen pydantic model, so ``model_dump(mode="json")`` is the
``--json`` output.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime
from typing import Any, Literal, Protocol

from pydantic import BaseModel, ConfigDict

Kind = Literal["site", "tour", "job", "relay", "alarm"]
Action = Literal["create", "change", "enable", "disable", "delete", "rollback"]


class DefinitionLike(Protocol):
    """A validated site, tour or job, as the loader produces it."""

    @property
    def kind(self) -> str: ...

    @property
    def name(self) -> str: ...

    @property
    def document(self) -> dict[str, Any]: ...

    @property
    def cameras(self) -> list[str]: ...

    @property
    def schedule(self) -> str: ...

    @property
    def enabled(self) -> bool: ...


@dataclass(frozen=True)
class Spec:
    """A definition built from stored values (or by hand)."""

    kind: str
    name: str
    document: dict[str, Any]
    cameras: list[str] = field(default_factory=list)
    schedule: str = ""
    enabled: bool = True


class _Record(BaseModel):
    model_config = ConfigDict(frozen=True)


class DefinitionInfo(_Record):
    """A site, tour or job as it stands in the database."""

    kind: Kind
    name: str
    revision: int
    enabled: bool
    cameras: list[str]
    schedule: str
    changed_by: str
    changed_at: datetime
    document: dict[str, Any]
    next_run: datetime | None = None


class RevisionInfo(_Record):
    """One entry of a definition's history; ``diff`` is against the revision before."""

    kind: Kind
    name: str
    revision: int
    action: Action
    enabled: bool
    changed_by: str
    changed_at: datetime
    note: str | None
    diff: list[str]
    document: dict[str, Any]


class Change(_Record):
    """One definition an apply creates, changes or prunes."""

    kind: Kind
    name: str
    revision: int
    diff: list[str] = []


class ApplyReport(_Record):
    """What an apply did (or, with ``dry_run``, would do)."""

    dry_run: bool
    created: list[Change] = []
    changed: list[Change] = []
    unchanged: list[Change] = []
    pruned: list[Change] = []

    @property
    def writes(self) -> int:
        return len(self.created) + len(self.changed) + len(self.pruned)


class RunRecord(_Record):
    """A tour or job that ran on one camera; ``ended_at`` is None while it runs."""

    id: int
    kind: Kind
    name: str
    revision: int | None
    site: str
    camera: str
    bus: str | None
    address: int | None
    engine: str | None
    started_at: datetime
    ended_at: datetime | None
    outcome: str | None
    detail: str | None


class AuditEntry(_Record):
    """A manual command or override."""

    id: int
    at: datetime
    actor: str
    source: str
    action: str
    camera: str | None
    detail: dict[str, Any] | None


class RelayRecord(_Record):
    """A relay the journal shows ON (or showed, once ``off_at`` is set).

    ``site`` and ``line`` are ``''`` in an entry written before they were noted."""

    id: int
    site: str
    line: str
    bus: str
    address: int
    aux: int
    camera: str | None
    tag: str
    since: datetime
    expected_off_by: datetime | None
    off_at: datetime | None
    off_reason: str | None


class LeaseRecord(_Record):
    """Which engine holds a bus, and until when its heartbeat vouches for it."""

    bus: str
    holder: str
    acquired_at: datetime
    heartbeat_at: datetime
    expires_at: datetime


class CameraInfo(_Record):
    """A camera of the stored site, with the bus it hangs on."""

    site: str
    name: str
    bus: str
    port: str | None
    address: int
    document: dict[str, Any]
