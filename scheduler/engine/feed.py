"""The engine's recent log entries in memory, numbered, for ``GET /live``.

Every audit entry, relay journal change and run start or end is added here as the
engine records it
(in the JSON shape of ``GET /log``, :mod:`scheduler.engine.console`, with ``id`` null
until the database has numbered the row, and ``seq``: its place in the feed). A live
stream asks for the entries after the last one it sent (:meth:`LogFeed.since`): no
database is read per page. The feed keeps the last :data:`KEEP` entries; a stream
that fell further behind learns that it missed some (:func:`missed`).

Sequence numbers start at the engine's start time in milliseconds times 1000, so that
they keep growing across restarts: a page that reconnects to a new engine sees a gap
(it missed what the old engine recorded after it left), never a number reused.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Sequence
from datetime import UTC, datetime
from typing import Any, Protocol

KEEP = 1000


class LogReader(Protocol):
    """What the log reads of the store's Journal (``scheduler.store.Journal`` is one)."""

    def audit_log(
        self, *, camera: str | None = None, since: datetime | None = None, limit: int = 100
    ) -> Sequence[Any]: ...

    def relay_history(
        self,
        *,
        site: str | None = None,
        camera: str | None = None,
        since: datetime | None = None,
        open_only: bool = False,
        limit: int = 100,
    ) -> Sequence[Any]: ...

    def runs(
        self,
        *,
        site: str | None = None,
        name: str | None = None,
        camera: str | None = None,
        since: datetime | None = None,
        open_only: bool = False,
        limit: int = 100,
    ) -> Sequence[Any]: ...


def iso(value: datetime | None) -> str | None:
    """An instant as the log gives it: ISO 8601 in UTC, to the millisecond."""
    if value is None:
        return None
    if value.tzinfo is None:  # SQLite gives back naive UTC
        value = value.replace(tzinfo=UTC)
    return value.astimezone(UTC).isoformat(timespec="milliseconds")


def audit_entry(
    *,
    id: int | None,
    at: datetime | None,
    camera: str | None,
    actor: str | None,
    source: str | None,
    action: str | None,
    detail: Any,
) -> dict[str, Any]:
    """One audit entry as ``GET /log`` and ``GET /live`` give it."""
    return {
        "kind": "audit",
        "id": id,
        "at": iso(at),
        "camera": camera,
        "actor": actor,
        "source": source,
        "action": action,
        "detail": detail,
    }


def relay_entry(
    *,
    id: int | None,
    since: datetime | None,
    camera: str | None,
    bus: str,
    address: int,
    aux: int,
    output: str | None,
    tag: str | None,
    expected_off_by: datetime | None,
    off_at: datetime | None,
    off_reason: str | None,
) -> dict[str, Any]:
    """One relay journal entry (an ON, and its OFF once sent) as ``GET /log`` and
    ``GET /live`` give it."""
    return {
        "kind": "relay",
        "id": id,
        "at": iso(since),
        "camera": camera,
        "bus": bus,
        "address": address,
        "aux": aux,
        "output": output,
        "tag": tag,
        "expected_off_by": iso(expected_off_by),
        "off_at": iso(off_at),
        "off_reason": off_reason,
    }


def run_entry(
    *,
    id: int | None,
    started_at: datetime | None,
    camera: str,
    run: str,
    name: str,
    revision: int | None,
    bus: str | None,
    address: int | None,
    ended_at: datetime | None,
    outcome: str | None,
    detail: str | None,
) -> dict[str, Any]:
    """One run of a tour or job (``run``) on a camera, as ``GET /log`` and ``GET /live``
    give it: ``ended_at`` null while it runs."""
    return {
        "kind": "run",
        "id": id,
        "at": iso(started_at),
        "camera": camera,
        "run": run,
        "name": name,
        "revision": revision,
        "bus": bus,
        "address": address,
        "ended_at": iso(ended_at),
        "outcome": outcome,
        "detail": detail,
    }


def first_seq(epoch_s: float) -> int:
    """The number before the first entry of a feed started at ``epoch_s`` (Unix time)."""
    return int(epoch_s * 1000) * 1000


class LogFeed:
    """The last ``keep`` entries, each numbered one above the one before (thread-safe)."""

    def __init__(self, *, start: int = 0, keep: int = KEEP) -> None:
        self._entries: deque[dict[str, Any]] = deque(maxlen=keep)
        self._last = start
        self._lock = threading.Lock()

    @property
    def last(self) -> int:
        """The number of the newest entry (the start if none yet)."""
        return self._last

    def add(self, entry: dict[str, Any]) -> int:
        """Keep ``entry`` (a copy, with its ``seq``); its number."""
        with self._lock:
            self._last += 1
            self._entries.append({**entry, "seq": self._last})
            return self._last

    def since(self, seq: int | None) -> tuple[list[dict[str, Any]], int]:
        """The entries after ``seq``, oldest first (None: none, only where the feed
        stands), and the newest number. A ``seq`` above the newest (another engine's)
        is taken as from the start."""
        with self._lock:
            last = self._last
            if seq is None:
                return [], last
            if seq > last:
                seq = -1
            return [e for e in self._entries if e["seq"] > seq], last


def missed(after: int | None, entries: Sequence[dict[str, Any]], last: int) -> bool:
    """Whether a reader that had every entry up to ``after`` lost some: the first one
    it is given now is not the next, or ``after`` is not of this feed."""
    if after is None:
        return False
    if after > last:
        return True
    first = entries[0]["seq"] if entries else last + 1
    return bool(first > after + 1)
