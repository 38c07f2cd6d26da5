"""The repository of sites, tours and jobs: apply, list, history, rollback, export.

Every change is all or nothing, in three steps:

1. read a snapshot of every stored definition (a read transaction);
2. work out the result and re-validate the *whole* resulting set with the tour loader,
   holding no lock (a tour applied alone must still fit the stored site; deleting a
   site that tours use is refused);
3. one short write transaction: take the writers' lock (SQLite's write lock via
   ``BEGIN IMMEDIATE``, an advisory lock on PostgreSQL), check that no definition's
   ``revision`` moved since the snapshot, and write, each row by compare-and-set
   (``UPDATE ... WHERE id = :id AND revision = :expected``, row count checked).

So concurrent writers lose nothing: of two applies at once, either the second starts
after the first committed and lands on top of it, or it fails with a
:class:`ConflictError` naming the definition that moved. Nothing is ever overwritten
unseen, every revision stays in ``definition_revisions``, and the engine's relay
journal never waits behind a validation.
"""

from __future__ import annotations

import difflib
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime
from typing import Any, cast

from sqlalchemy import delete, func, insert, select, text, update
from sqlalchemy import exc as sa_exc
from sqlalchemy.orm import Session

from scheduler.clock import Clock, SystemClock
from scheduler.errors import ConflictError, NotFoundError, StoreError, ValidationError
from scheduler.store.db import Database
from scheduler.store.diff import diff_documents, same
from scheduler.store.models import DefinitionRow, RevisionRow
from scheduler.store.records import (
    ApplyReport,
    CameraInfo,
    Change,
    DefinitionInfo,
    DefinitionLike,
    Kind,
    RevisionInfo,
    Spec,
)
from scheduler.store.sites import cameras as site_cameras
from scheduler.store.sites import sync_site

#: Re-validates a complete set of stored documents; returns them as definitions (cameras
#: and schedule line worked out afresh) or raises ValidationError. Given ``now``, the
#: calendar checks (overlaps, relay on-times, bus load) run too.
Validator = Callable[
    [Sequence[tuple[str, dict[str, Any]]], datetime | None], Sequence[DefinitionLike]
]
#: Adds the next run to each definition of a complete set (None where it never runs).
NextRuns = Callable[[Sequence[DefinitionInfo], datetime], Sequence[DefinitionInfo]]
#: YAML for a set of definitions that includes their site.
Exporter = Callable[[Sequence[DefinitionInfo]], str]

_Key = tuple[str, str]
KIND_ORDER = {"site": 0, "tour": 1, "job": 2, "relay": 3, "alarm": 4}
# Any fixed 64-bit number, distinct from the migration lock (migrations/env.py).
WRITERS_LOCK = 0x6262_765F_6465_6673


def loader_validator(
    documents: Sequence[tuple[str, dict[str, Any]]], now: datetime | None
) -> Sequence[DefinitionLike]:
    """The tour loader's own checks, run on stored documents."""
    from scheduler.store.tourdocs import validate

    return validate(documents, now)


def loader_next_runs(infos: Sequence[DefinitionInfo], now: datetime) -> Sequence[DefinitionInfo]:
    """Next runs from the tour calendar."""
    from scheduler.store.tourdocs import with_next_runs

    return with_next_runs(infos, now)


def loader_exporter(infos: Sequence[DefinitionInfo]) -> str:
    """YAML from the tour package's writer."""
    from scheduler.store.tourdocs import export_yaml

    return export_yaml(infos)


@dataclass(frozen=True)
class _Current:
    """A definition row as read at the start of a transaction."""

    id: int
    revision: int
    spec: Spec
    changed_by: str
    changed_at: datetime


class TourRepository:
    """Sites, tours and jobs in one database; each change is committed whole or not at all."""

    def __init__(
        self,
        db: Database,
        *,
        clock: Clock | None = None,
        validator: Validator | None = loader_validator,
        next_runs: NextRuns | None = loader_next_runs,
        exporter: Exporter = loader_exporter,
    ) -> None:
        self._db = db
        self._clock: Clock = clock or SystemClock()
        self._validator = validator
        self._next_runs = next_runs
        self._exporter = exporter

    # --- reading -------------------------------------------------------------------

    def definitions(
        self, *, kind: str | None = None, with_next_run: bool = False
    ) -> list[DefinitionInfo]:
        """Every definition (of ``kind``), sites first, then tours, then jobs, by name."""
        with self._db.transaction() as session:
            infos = [_info(row) for row in _rows(session)]
        if with_next_run and self._next_runs is not None:
            infos = list(self._next_runs(infos, self._clock.now()))
        picked = [info for info in infos if kind is None or info.kind == kind]
        return sorted(picked, key=lambda info: (KIND_ORDER[info.kind], info.name))

    def show(self, name: str, *, kind: str | None = None) -> DefinitionInfo:
        with self._db.transaction() as session:
            key = _resolve(session, name, kind)
            row = session.scalars(_select_key(key)).one()
            info = _info(row)
        if self._next_runs is not None:
            everything = self.definitions(with_next_run=True)
            info = next((i for i in everything if (i.kind, i.name) == key), info)
        return info

    def export(self, name: str | None = None, *, kind: str | None = None) -> str:
        """YAML of everything, or of one definition with the site it runs on.

        Either way the text applies back (``bbv tour apply``) without a change.
        """
        infos = self.definitions()
        if name is not None:
            with self._db.transaction() as session:
                key = _resolve(session, name, kind)
            infos = [i for i in infos if i.kind == "site" or (i.kind, i.name) == key]
        if not infos:
            raise NotFoundError("the database holds no site, tours or jobs yet; nothing to export")
        return self._exporter(infos)

    def enabled_definitions(self) -> list[DefinitionInfo]:
        """Sites and the enabled tours and jobs: what an engine should run."""
        return [info for info in self.definitions() if info.enabled]

    def cameras(self) -> list[CameraInfo]:
        """Every camera of the stored site(s), with its bus, by bus and address."""
        with self._db.transaction() as session:
            return site_cameras(session)

    def generation(self) -> int:
        """A number that grows with every committed change (poll it to notice applies).

        History rows are never deleted, so their count only grows; a maximum id would
        not do, as PostgreSQL sequences may commit out of order.
        """
        with self._db.transaction() as session:
            return int(session.scalar(select(func.count(RevisionRow.id))) or 0)

    def history(self, name: str, *, kind: str | None = None) -> list[RevisionInfo]:
        """Every revision of a definition, oldest first, deleted ones included."""
        with self._db.transaction() as session:
            key = _resolve(session, name, kind, include_history=True)
            rows = session.scalars(
                select(RevisionRow)
                .where(RevisionRow.kind == key[0], RevisionRow.name == key[1])
                .order_by(RevisionRow.revision)
            ).all()
            revisions: list[RevisionInfo] = []
            previous: dict[str, Any] | None = None
            for row in rows:
                fresh = previous is None or row.action == "delete"
                diff = [] if fresh else diff_documents(previous, row.document)
                revisions.append(_revision_info(row, diff))
                previous = None if row.action == "delete" else row.document
        return revisions

    # --- writing -------------------------------------------------------------------

    def apply(
        self,
        definitions: Iterable[DefinitionLike],
        *,
        changed_by: str,
        dry_run: bool = False,
        prune: bool = False,
        calendar_checked: bool = False,
    ) -> ApplyReport:
        """Make the database hold ``definitions``: all of them in one transaction, or none.

        With ``prune``, definitions not among them are deleted. With ``dry_run`` the
        report says what would happen and nothing is written. ``calendar_checked`` says
        the definitions already passed the calendar checks together (``load_paths`` with
        ``now``): when they are the whole result those are not repeated.
        """
        wanted = _unique(definitions)
        with self._db.transaction() as session:
            current = _read_current(session)
            fresh = {key: _next_revision(session, key) for key in wanted if key not in current}
        final: dict[_Key, DefinitionLike] = {key: now.spec for key, now in current.items()}
        created: list[DefinitionLike] = []
        changed: list[tuple[_Current, DefinitionLike]] = []
        unchanged: list[_Current] = []
        for key, given in wanted.items():
            found = current.get(key)
            definition = given if found is None else _keep_enabled(given, found.spec.enabled)
            if found is None:
                created.append(definition)
            elif _same_definition(found.spec, definition):
                unchanged.append(found)
            else:
                changed.append((found, definition))
            final[key] = definition
        pruned = [now for key, now in current.items() if prune and key not in wanted]
        for now in pruned:
            del final[(now.spec.kind, now.spec.name)]
        sites = sorted(name for kind, name in final if kind == "site")
        new_sites = [d.name for d in created if d.kind == "site"]
        if len(sites) > 1 and new_sites:
            stored = [name for name in sites if name not in new_sites]
            raise ValidationError(
                [
                    f"site {', '.join(new_sites)}: the database holds site {', '.join(stored)}, "
                    "and one database serves one site; apply with --prune to replace it, "
                    "or use the stored site's name"
                ]
            )
        if created or changed or pruned:
            whole = calendar_checked and final.keys() == wanted.keys()
            final = self._validated(final, calendar=not whole)
        if (created or changed or pruned) and not dry_run:
            with self._writing(current, changed_by) as writer:
                for definition in created:
                    fresh[_key(definition)] = writer.insert(final[_key(definition)], "create")
                for now, definition in changed:
                    writer.update(now, final[_key(definition)], "change")
                for now in pruned:
                    writer.delete(now)
        return ApplyReport(
            dry_run=dry_run,
            created=[_change(d, fresh[_key(d)]) for d in created],
            changed=[
                _change(d, now.revision + 1, diff_documents(now.spec.document, d.document))
                for now, d in changed
            ],
            unchanged=[_change(now.spec, now.revision) for now in unchanged],
            pruned=[_change(now.spec, now.revision + 1) for now in pruned],
        )

    def set_enabled(
        self, name: str, enabled: bool, *, changed_by: str, kind: str | None = None
    ) -> DefinitionInfo:
        """Enable or disable a tour or job (a new revision; no-op if already so)."""
        with self._db.transaction() as session:
            key = _resolve(session, name, kind)
            current = _read_current(session)
        if key[0] == "site":
            raise StoreError(f"site {name} cannot be disabled; disable its tours and jobs")
        now = current[key]
        if now.spec.enabled != enabled:
            spec = now.spec
            toggled = Spec(
                spec.kind,
                spec.name,
                _with_enabled(spec.document, enabled),
                spec.cameras,
                spec.schedule,
                enabled,
            )
            # The loader never sees the switch: unless the document carries it, the set
            # of documents is unchanged and so is the verdict on it.
            moved = toggled.document is not spec.document
            final = self._validated({**_specs(current), key: toggled}) if moved else {key: toggled}
            with self._writing(current, changed_by) as writer:
                writer.update(now, final[key], "enable" if enabled else "disable")
        return self._one(key)

    def delete(self, name: str, *, changed_by: str, kind: str | None = None) -> Change:
        """Delete a definition; its history stays (and :meth:`rollback` can restore it)."""
        with self._db.transaction() as session:
            key = _resolve(session, name, kind)
            current = _read_current(session)
        remaining = _specs(current)
        del remaining[key]
        if key[0] == "site":
            users = sorted(other for kind, other in remaining if kind != "site")
            if users:
                shown = ", ".join(users[:5]) + (", ..." if len(users) > 5 else "")
                raise ValidationError(
                    [
                        f"site {name} cannot be deleted while {len(users)} definitions "
                        f"use it ({shown}); delete them first"
                    ]
                )
            # Nothing left that needs a site, so nothing to validate.
        else:
            # Taking a definition away cannot add an overlap or load: references only.
            self._validated(remaining, calendar=False)
        with self._writing(current, changed_by) as writer:
            writer.delete(current[key])
        return _change(current[key].spec, current[key].revision + 1)

    def rollback(
        self, name: str, to_revision: int, *, changed_by: str, kind: str | None = None
    ) -> Change:
        """Make revision ``to_revision`` current again (document and enabled switch), as a
        new revision.

        Works for a deleted definition too (it comes back). Returns the new revision,
        or the current one unchanged if it already equals ``to_revision``.
        """
        with self._db.transaction() as session:
            key = _resolve(session, name, kind, include_history=True)
            spec = _revision_spec(session, key, to_revision)
            current = _read_current(session)
        now = current.get(key)
        if now is not None and _same_definition(now.spec, spec):
            return _change(now.spec, now.revision)
        final = self._validated({**_specs(current), key: spec})
        note = f"rolled back to revision {to_revision}"
        with self._writing(current, changed_by) as writer:
            if now is None:
                return _change(spec, writer.insert(final[key], "rollback", note))
            writer.update(now, final[key], "rollback", note)
        return _change(spec, now.revision + 1, diff_documents(now.spec.document, spec.document))

    # --- internals ---------------------------------------------------------------------

    @contextmanager
    def _writing(self, snapshot: dict[_Key, _Current], changed_by: str) -> Iterator[_Writer]:
        """A short write transaction that goes ahead only if nothing moved since ``snapshot``.

        The plan was made, and validated as a whole, from ``snapshot`` with no lock held
        (validation takes a while; the engine's relay journal must not wait behind it).
        Here the writers' lock is taken (SQLite's write lock; an advisory lock on
        PostgreSQL), every revision is compared with the snapshot, and a definition that
        moved meanwhile is a ConflictError naming it.
        """
        with self._db.transaction(write=True) as session:
            if self._db.backend == "postgresql":
                session.execute(text("SELECT pg_advisory_xact_lock(:key)"), {"key": WRITERS_LOCK})
            seen = {key: now.revision for key, now in snapshot.items()}
            found = {
                (kind, name): revision
                for kind, name, revision in session.execute(
                    select(DefinitionRow.kind, DefinitionRow.name, DefinitionRow.revision)
                )
            }
            if found != seen:
                moved = sorted(k for k in found.keys() | seen.keys() if found.get(k) != seen.get(k))
                kind, name = moved[0]
                verb = "created" if (kind, name) not in seen else "changed"
                raise _conflict(kind, name, "deleted" if (kind, name) not in found else verb)
            yield _Writer(session, self._clock.now(), changed_by)

    def _one(self, key: _Key) -> DefinitionInfo:
        with self._db.transaction() as session:
            return _info(session.scalars(_select_key(key)).one())

    def _validated(
        self, final: dict[_Key, DefinitionLike], *, calendar: bool = True
    ) -> dict[_Key, DefinitionLike]:
        """The resulting set, re-validated as a whole; definitions as the validator made them."""
        if self._validator is None:
            return final
        ordered = sorted(final.values(), key=lambda d: (KIND_ORDER.get(d.kind, 9), d.name))
        now = self._clock.now() if calendar else None
        checked = self._validator([(d.kind, d.document) for d in ordered], now)
        result = dict(final)
        for fresh in checked:
            given = result.get(_key(fresh))
            if given is not None:
                # Cameras and the schedule line as the code now sees them; the document
                # and the enabled flag as given.
                result[_key(fresh)] = Spec(
                    given.kind,
                    given.name,
                    given.document,
                    list(fresh.cameras),
                    fresh.schedule,
                    given.enabled,
                )
        return result


@dataclass(frozen=True)
class _Writer:
    """The writes of one transaction: compare-and-set on revision, history alongside."""

    session: Session
    at: datetime
    changed_by: str

    def insert(self, definition: DefinitionLike, action: str, note: str | None = None) -> int:
        """Create a definition; its revision continues its history's numbering."""
        revision = _next_revision(self.session, _key(definition))
        values = _values(definition, revision, self.at, self.changed_by)
        try:
            new_id = self.session.execute(
                insert(DefinitionRow).values(**values).returning(DefinitionRow.id)
            ).scalar_one()
            self._history(definition, revision, action, note)
        except sa_exc.IntegrityError as err:
            raise _conflict(definition.kind, definition.name, "created") from err
        if definition.kind == "site":
            sync_site(self.session, new_id, definition)
        return revision

    def update(
        self, now: _Current, definition: DefinitionLike, action: str, note: str | None = None
    ) -> None:
        revision = now.revision + 1
        result = self.session.execute(
            update(DefinitionRow)
            .where(DefinitionRow.id == now.id, DefinitionRow.revision == now.revision)
            .values(**_values(definition, revision, self.at, self.changed_by))
            .execution_options(synchronize_session=False)
        )
        if _rowcount(result) != 1:
            raise _conflict(now.spec.kind, now.spec.name, "changed")
        self._history(definition, revision, action, note)
        if definition.kind == "site":
            sync_site(self.session, now.id, definition)

    def delete(self, now: _Current) -> None:
        result = self.session.execute(
            delete(DefinitionRow)
            .where(DefinitionRow.id == now.id, DefinitionRow.revision == now.revision)
            .execution_options(synchronize_session=False)
        )
        if _rowcount(result) != 1:
            raise _conflict(now.spec.kind, now.spec.name, "changed")
        self._history(now.spec, now.revision + 1, "delete", None)

    def _history(
        self, definition: DefinitionLike, revision: int, action: str, note: str | None
    ) -> None:
        values = _values(definition, revision, self.at, self.changed_by)
        try:
            self.session.execute(insert(RevisionRow).values(**values, action=action, note=note))
        except sa_exc.IntegrityError as err:
            raise _conflict(definition.kind, definition.name, "changed") from err


# --- helpers ---------------------------------------------------------------------------


def _key(definition: DefinitionLike) -> _Key:
    return (definition.kind, definition.name)


def _unique(definitions: Iterable[DefinitionLike]) -> dict[_Key, DefinitionLike]:
    wanted: dict[_Key, DefinitionLike] = {}
    problems: list[str] = []
    for definition in definitions:
        if definition.kind not in KIND_ORDER:
            problems.append(f"{definition.name}: unknown kind {definition.kind!r}")
        elif _key(definition) in wanted:
            problems.append(f"{definition.kind} {definition.name} is defined twice")
        wanted[_key(definition)] = definition
    if problems:
        raise ValidationError(problems)
    return wanted


def _same_definition(a: DefinitionLike, b: DefinitionLike) -> bool:
    return a.enabled == b.enabled and same(a.document, b.document)


def _keep_enabled(definition: DefinitionLike, enabled: bool) -> DefinitionLike:
    """Enabling is the operator's switch, kept across applies, unless the file says."""
    if "enabled" in definition.document or definition.enabled == enabled:
        return definition
    return Spec(
        definition.kind,
        definition.name,
        definition.document,
        list(definition.cameras),
        definition.schedule,
        enabled,
    )


def _with_enabled(document: dict[str, Any], enabled: bool) -> dict[str, Any]:
    # Where the document itself says whether it is enabled, it must agree, so that an
    # export of a disabled tour applies back as disabled.
    return {**document, "enabled": enabled} if "enabled" in document else document


def _rows(session: Session) -> Sequence[DefinitionRow]:
    return session.scalars(select(DefinitionRow)).all()


def _select_key(key: _Key) -> Any:
    return select(DefinitionRow).where(DefinitionRow.kind == key[0], DefinitionRow.name == key[1])


def _read_current(session: Session) -> dict[_Key, _Current]:
    return {
        (row.kind, row.name): _Current(
            row.id,
            row.revision,
            Spec(row.kind, row.name, row.document, list(row.cameras), row.schedule, row.enabled),
            row.changed_by,
            row.changed_at,
        )
        for row in _rows(session)
    }


def _specs(current: dict[_Key, _Current]) -> dict[_Key, DefinitionLike]:
    return {key: now.spec for key, now in current.items()}


def _revision_spec(session: Session, key: _Key, revision: int) -> Spec:
    """What revision ``revision`` of ``key`` held, or a NotFoundError naming those there are."""
    target = session.scalars(
        select(RevisionRow).where(
            RevisionRow.kind == key[0],
            RevisionRow.name == key[1],
            RevisionRow.revision == revision,
        )
    ).one_or_none()
    if target is None:
        known = session.scalars(
            select(RevisionRow.revision)
            .where(RevisionRow.kind == key[0], RevisionRow.name == key[1])
            .order_by(RevisionRow.revision)
        ).all()
        raise NotFoundError(
            f"{key[0]} {key[1]} has no revision {revision} (it has {_ranges(list(known))})"
        )
    if target.action == "delete":
        raise NotFoundError(
            f"revision {revision} of {key[0]} {key[1]} is its deletion; "
            f"roll back to revision {revision - 1} to restore it"
        )
    return Spec(
        target.kind,
        target.name,
        target.document,
        list(target.cameras),
        target.schedule,
        target.enabled,
    )


def _resolve(
    session: Session, name: str, kind: str | None, *, include_history: bool = False
) -> _Key:
    """The one (kind, name) that ``name`` means, or a NotFoundError that suggests."""
    source: Any = RevisionRow if include_history else DefinitionRow
    query = select(source.kind, source.name).distinct()
    matches = {(k, n) for k, n in session.execute(query.where(source.name == name))}
    if kind is not None:
        matches = {m for m in matches if m[0] == kind}
    if len(matches) == 1:
        return matches.pop()
    what = kind or "tour, job or site"
    if len(matches) > 1:
        kinds = " and a ".join(sorted(m[0] for m in matches))
        raise NotFoundError(f"{name!r} names a {kinds}; say which with --kind")
    if not include_history:
        gone = session.execute(
            select(RevisionRow.kind, RevisionRow.revision, RevisionRow.action)
            .where(RevisionRow.name == name)
            .order_by(RevisionRow.revision.desc())
        ).first()
        if gone is not None and (kind is None or gone.kind == kind) and gone.action == "delete":
            raise NotFoundError(
                f"{gone.kind} {name} was deleted (revision {gone.revision}); "
                f"`bbv tour history {name}` lists what it was, "
                f"`bbv tour rollback {name} --to {gone.revision - 1}` restores it"
            )
    names = sorted({n for _, n in session.execute(query)})
    close = difflib.get_close_matches(name, names, n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    raise NotFoundError(f"no {what} named {name!r}{hint}")


def _next_revision(session: Session, key: _Key) -> int:
    last = session.scalar(
        select(func.max(RevisionRow.revision)).where(
            RevisionRow.kind == key[0], RevisionRow.name == key[1]
        )
    )
    return int(last or 0) + 1


def _values(
    definition: DefinitionLike, revision: int, at: datetime, changed_by: str
) -> dict[str, Any]:
    return {
        "kind": definition.kind,
        "name": definition.name,
        "document": definition.document,
        "cameras": list(definition.cameras),
        "schedule": definition.schedule,
        "enabled": definition.enabled,
        "revision": revision,
        "changed_by": changed_by,
        "changed_at": at,
    }


def _rowcount(result: Any) -> int:
    return int(result.rowcount)


def _conflict(kind: str, name: str, verb: str) -> ConflictError:
    return ConflictError(
        f"{kind} {name} was {verb} by another writer at the same time; nothing was "
        "written: check `bbv tour history` and apply again"
    )


def _change(definition: DefinitionLike, revision: int, diff: list[str] | None = None) -> Change:
    return Change(
        kind=cast(Kind, definition.kind), name=definition.name, revision=revision, diff=diff or []
    )


def _info(row: DefinitionRow) -> DefinitionInfo:
    return DefinitionInfo(
        kind=cast(Kind, row.kind),
        name=row.name,
        revision=row.revision,
        enabled=row.enabled,
        cameras=list(row.cameras),
        schedule=row.schedule,
        changed_by=row.changed_by,
        changed_at=row.changed_at,
        document=row.document,
    )


def _revision_info(row: RevisionRow, diff: list[str]) -> RevisionInfo:
    return RevisionInfo.model_validate(
        {
            "kind": row.kind,
            "name": row.name,
            "revision": row.revision,
            "action": row.action,
            "enabled": row.enabled,
            "changed_by": row.changed_by,
            "changed_at": row.changed_at,
            "note": row.note,
            "diff": diff,
            "document": row.document,
        }
    )


def _ranges(numbers: list[int]) -> str:
    """``[1, 2, 3, 5]`` -> ``"revisions 1-3, 5"``."""
    if not numbers:
        return "no revisions"
    spans: list[str] = []
    start = prev = numbers[0]
    for number in [*numbers[1:], None]:
        if number is not None and number == prev + 1:
            prev = number
            continue
        spans.append(str(start) if start == prev else f"{start}-{prev}")
        if number is not None:
            start = prev = number
    return "revisions " + ", ".join(spans)
