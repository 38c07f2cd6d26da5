"""The relay journal, each change also given to the log feed as it is recorded.

:func:`fed` wraps the engine's relay journal: an ON goes to the feed once written
(a deferred journal's callback without error; an unjournaled ON once queued), an OFF
once handed to the journal, as the updated entry of its ON (``off_at``,
``off_reason``). An OFF of a relay not known ON (no ON seen, none open in the journal
when read) changes no journal entry and is not fed either. Feeding never stands in
the way of the journal: a failure to feed is logged, and the relay goes on as it would.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Sequence
from datetime import datetime
from typing import Any

from scheduler.bus.place import BusPlace
from scheduler.engine.feed import LogFeed, iso, relay_entry
from scheduler.engine.safety import DeferredJournal, OnEntry, OpenRelay, RelayJournal

log = logging.getLogger(__name__)

#: the name of a camera's aux output (None: unknown)
AuxName = Callable[[str | None, int], str | None]
_Key = tuple[BusPlace, int, int]


class FedJournal:
    """A :class:`RelayJournal` that also feeds its changes."""

    def __init__(self, journal: RelayJournal, feed: LogFeed, aux_name: AuxName) -> None:
        self._journal = journal
        self._feed = feed
        self._aux_name = aux_name
        self._lock = threading.Lock()
        self._on: dict[_Key, dict[str, Any]] = {}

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
        entry = OnEntry(place, address, aux, since, tag, camera, expected_off_by)
        entry.write_to(self._journal)
        self._fed_on(entry)

    def record_off(
        self, place: BusPlace, address: int, aux: int, *, at: datetime, reason: str = "off"
    ) -> None:
        self._journal.record_off(place, address, aux, at=at, reason=reason)
        with self._lock:
            on = self._on.pop((place, address, aux), None)
        if on is not None:
            self._add({**on, "off_at": iso(at), "off_reason": reason})

    def open_entries(self, place: BusPlace | None = None) -> Sequence[OpenRelay]:
        entries = self._journal.open_entries(place)
        try:
            self._remember(entries)
        except Exception:
            log.exception("could not feed the relays the journal shows ON")
        return entries

    def _remember(self, entries: Sequence[OpenRelay]) -> None:
        """Relays left ON by an engine before: fed when their OFF is."""
        for e in entries:
            known = BusPlace(e.site, e.line, e.bus)
            key = (known, e.address, e.aux)
            shaped = self._shape(OnEntry(known, e.address, e.aux, e.since, e.tag, e.camera))
            with self._lock:
                self._on.setdefault(key, shaped)

    def _shape(self, entry: OnEntry) -> dict[str, Any]:
        return relay_entry(
            id=None,
            since=entry.since,
            camera=entry.camera,
            bus=entry.place.bus,
            address=entry.address,
            aux=entry.aux,
            output=self._aux_name(entry.camera, entry.aux),
            tag=entry.tag,
            expected_off_by=entry.expected_off_by,
            off_at=None,
            off_reason=None,
        )

    def _fed_on(self, entry: OnEntry) -> None:
        try:
            shaped = self._shape(entry)
        except Exception:
            log.exception("could not feed %s", entry.what)
            return
        key = (entry.place, entry.address, entry.aux)
        with self._lock:
            if key in self._on:
                return  # the journal keeps an open entry as it is; so does the feed
            self._on[key] = shaped
        self._add(shaped)

    def _add(self, shaped: dict[str, Any]) -> None:
        try:
            self._feed.add(shaped)
        except Exception:
            log.exception("could not feed a relay change")


class FedDeferredJournal(FedJournal):
    """A :class:`~scheduler.engine.safety.DeferredJournal` that also feeds its changes."""

    def __init__(self, journal: DeferredJournal, feed: LogFeed, aux_name: AuxName) -> None:
        super().__init__(journal, feed, aux_name)
        self._deferred = journal

    def record_on_then(
        self,
        entry: OnEntry,
        *,
        deadline: float,
        then: Callable[[BaseException | None], None],
    ) -> None:
        def written(error: BaseException | None) -> None:
            if error is None:
                self._fed_on(entry)
            then(error)

        self._deferred.record_on_then(entry, deadline=deadline, then=written)

    def record_on_later(self, entry: OnEntry) -> None:
        self._deferred.record_on_later(entry)
        self._fed_on(entry)


def fed(journal: RelayJournal, feed: LogFeed, aux_name: AuxName) -> FedJournal:
    """``journal`` feeding ``feed``, deferred if it is."""
    if isinstance(journal, DeferredJournal):
        return FedDeferredJournal(journal, feed, aux_name)
    return FedJournal(journal, feed, aux_name)
