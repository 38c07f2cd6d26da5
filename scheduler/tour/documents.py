"""A bundle as stored documents, and documents back to YAML a person can edit.

:func:`definitions` gives one :class:`Definition` per site, tour and job: the
document is ``model_dump(mode="json", by_alias=True)`` (the keys people write, such as
``for`` and ``from``), which :func:`scheduler.tour.loader.bundle_from_documents`
validates again. :func:`to_yaml` writes a bundle or definitions as YAML that
``load_paths`` reads back to the same models (export, edit, apply), leaving out
values equal to their defaults so the result stays short.
"""

from __future__ import annotations

import io
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

from scheduler.tour.model import (
    Alarm,
    Bundle,
    Definition,
    MaintenanceJob,
    RelayJob,
    Routine,
    Site,
    Tour,
    definition_kind,
    section_of,
)

if TYPE_CHECKING:
    from ruamel.yaml.comments import CommentedMap

__all__ = ["definitions", "document_of", "to_yaml"]

# Short mappings read best on one line: {from: dusk, to: dawn}.
_FLOW_KEYS = frozenset(
    {"schedule", "location", "window", "dates", "aux", "relay_limits", "on", "goto"}
)
_HEX_KEYS = frozenset({"speed", "pan_speed", "tilt_speed"})
# Keys in the order people read them; the steps come last, after the options.
_ORDER = (
    "name",
    "description",
    "timezone",
    "location",
    "defaults",
    "buses",
    "on",
    "cameras",
    "aux",
    "schedule",
    "for",
    "priority",
    "repeat",
    "direction",
    "random",
    "dwell",
    "jitter",
    "stagger",
    "end",
    "seed",
    "goto",
    "hold",
    "while",
    "retrigger",
    "rank",
    "steps",
)
# Words YAML 1.1 readers take for booleans: an MQTT payload "ON" must stay text.
_YAML11_BOOLS = frozenset({"y", "n", "yes", "no", "on", "off", "true", "false"})
_RANK = {key: i for i, key in enumerate(_ORDER)}
_ROUTINE = "<routine>"


def document_of(model: Site | Routine | Alarm) -> dict[str, Any]:
    """The JSON-able document a store keeps for a site, tour, job or alarm."""
    return model.model_dump(mode="json", by_alias=True)


def definitions(bundle: Bundle) -> list[Definition]:
    """The site, then tours, then jobs and relay schedules, then alarms."""
    site = bundle.site
    out = [
        Definition(
            kind="site",
            name=site.name,
            document=document_of(site),
            cameras=list(site.cameras),
            schedule="",
        )
    ]
    for routine in bundle.routines():
        out.append(
            Definition(
                kind=definition_kind(routine),
                name=routine.name,
                document=document_of(routine),
                cameras=bundle.cameras_of(routine),
                schedule=routine.schedule.describe(),
            )
        )
    for alarm in bundle.alarms.values():
        out.append(
            Definition(
                kind="alarm",
                name=alarm.name,
                document=document_of(alarm),
                cameras=bundle.cameras_of(alarm),
                schedule=alarm.describe(),
            )
        )
    return out


def to_yaml(source: Bundle | Iterable[Definition]) -> str:
    """YAML text that :func:`scheduler.tour.loader.load_paths` reads back the same.

    Definitions are validated first (ValidationError as for files).
    """
    # ruamel.yaml is imported by what writes YAML alone: reading and checking files
    # has no use for it (0.012 s of every bbv tour command's start, -X importtime).
    from ruamel.yaml import YAML
    from ruamel.yaml.comments import CommentedMap

    if isinstance(source, Bundle):
        bundle = source
    else:
        from scheduler.tour.loader import bundle_from_documents

        bundle = bundle_from_documents(list(source))
    root = CommentedMap()
    root["site"] = _site_yaml(bundle.site)
    for section in ("tours", "jobs", "relays"):
        items = [r for r in bundle.routines() if section_of(r) == section]
        if items:
            root[section] = CommentedMap((r.name, _routine_yaml(r)) for r in items)
    if bundle.alarms:
        root["alarms"] = CommentedMap((a.name, _routine_yaml(a)) for a in bundle.alarms.values())
    yaml = YAML(typ="rt")
    yaml.default_flow_style = False
    yaml.width = 100
    yaml.indent(mapping=2, sequence=4, offset=2)
    out = io.StringIO()
    yaml.dump(root, out)
    return out.getvalue()


def _site_yaml(site: Site) -> CommentedMap:
    from ruamel.yaml.comments import CommentedMap

    doc = site.model_dump(mode="json", by_alias=True, exclude_defaults=True)
    if len(site.buses) == 1:
        # The loader fills in the only bus; writing it on every camera is noise.
        for camera in doc.get("cameras", {}).values():
            camera.pop("bus", None)
    node = _node(doc, "site")
    assert isinstance(node, CommentedMap)
    return node


def _routine_yaml(routine: Tour | MaintenanceJob | RelayJob | Alarm) -> CommentedMap:
    from ruamel.yaml.comments import CommentedMap

    doc = routine.model_dump(mode="json", by_alias=True, exclude_defaults=True)
    doc.pop("name", None)
    doc.pop("type", None)
    if isinstance(routine, Alarm):
        doc["on"] = routine.on.model_dump(mode="json", by_alias=True, exclude_defaults=True)
    elif "schedule" in doc:
        doc["schedule"] = routine.schedule.model_dump(
            mode="json", by_alias=True, exclude_defaults=True
        )
    node = _node(doc, _ROUTINE)
    assert isinstance(node, CommentedMap)
    return node


def _node(value: Any, key: str) -> Any:
    from ruamel.yaml.comments import CommentedMap, CommentedSeq
    from ruamel.yaml.scalarint import HexCapsInt
    from ruamel.yaml.scalarstring import DoubleQuotedScalarString

    if isinstance(value, dict):
        ordered = key in (_ROUTINE, "site")
        keys = sorted(value, key=lambda k: _RANK.get(k, len(_RANK))) if ordered else value
        node = CommentedMap((k, _node(value[k], k)) for k in keys)
        if key in _FLOW_KEYS:
            node.fa.set_flow_style()
        return node
    if isinstance(value, list):
        seq = CommentedSeq(_node(v, "[]") for v in value)
        if all(not isinstance(v, dict | list) for v in value):
            seq.fa.set_flow_style()
        return seq
    if key in _HEX_KEYS and isinstance(value, int) and not isinstance(value, bool):
        return HexCapsInt(value, width=2)
    if isinstance(value, str) and (
        any(c in value for c in ":*#") or value.lower() in _YAML11_BOOLS
    ):
        # 22:00 and cron fields are text in YAML 1.2, but quoted they read the same
        # to every YAML reader (1.1 reads 22:00 as a number).
        return DoubleQuotedScalarString(value)
    return value
