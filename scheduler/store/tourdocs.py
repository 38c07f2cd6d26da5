"""Where the store meets the tour package: stored documents validated, scheduled, exported.

The repository keeps JSON documents and knows nothing of tours; these functions give
it the tour loader's judgement (:func:`validate`), the calendar's next run
(:func:`with_next_runs`) and YAML that ``bbv tour apply`` reads back (:func:`export_yaml`).
"""

from __future__ import annotations

from collections.abc import Sequence
from datetime import datetime
from typing import Any, cast

from scheduler.errors import ValidationError
from scheduler.store.records import DefinitionInfo, DefinitionLike
from scheduler.tour.calendar import next_occurrences
from scheduler.tour.documents import to_yaml
from scheduler.tour.loader import bundle_from_documents
from scheduler.tour.model import Bundle, DefinitionKind


def _bundle(documents: Sequence[tuple[str, dict[str, Any]]], now: datetime | None) -> Bundle:
    typed = [(cast(DefinitionKind, kind), document) for kind, document in documents]
    return bundle_from_documents(typed, now=now)


def validate(
    documents: Sequence[tuple[str, dict[str, Any]]], now: datetime | None
) -> Sequence[DefinitionLike]:
    """The loader's checks (schema, references; calendar from ``now``) on a whole set."""
    return _bundle(documents, now).definitions()


def with_next_runs(infos: Sequence[DefinitionInfo], now: datetime) -> Sequence[DefinitionInfo]:
    """Each enabled tour and job with its next run (a window still open: its start).

    A set that no longer validates gets no next runs rather than no listing at all.
    """
    try:
        bundle = _bundle([(info.kind, info.document) for info in infos], None)
    except ValidationError:
        return infos
    place = bundle.site.place
    out: list[DefinitionInfo] = []
    for info in infos:
        routine = None
        if info.kind != "site" and info.enabled:
            routine = bundle.tours.get(info.name) or bundle.jobs.get(info.name)
        if routine is None:
            out.append(info)
            continue
        upcoming = next_occurrences(routine.schedule, place, now, 1)
        out.append(info.model_copy(update={"next_run": upcoming[0].start if upcoming else None}))
    return out


def export_yaml(infos: Sequence[DefinitionInfo]) -> str:
    """YAML for ``infos`` (which must include their site) that applies back unchanged."""
    return to_yaml(_bundle([(info.kind, info.document) for info in infos], None))
