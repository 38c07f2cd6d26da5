"""The JSON Schema of tour files as they are written, for editors; ``bbv tour schema``.

pydantic's own schema of the models describes validated Python values: durations as
ISO 8601 (``PT10S``), presets as bare integers, ``aux`` as a mapping only, every
routine with a ``name`` field. A YAML language server checking a file as it is typed
needs the text instead: durations with units (``10s``, ``1m30s``, ``250ms``), presets
as 1-32 or a name, the one-key step mappings, a camera list or ``all``, ``days:
mon-fri``. :func:`file_schema` builds that from the models, swapping the schema of
each value type of :mod:`scheduler.tour.fields` and :mod:`scheduler.tour.schedule` for
one of its written forms, and adds the rules between keys that a schema can say (one
trigger per schedule, ``for`` only on a relay with a trigger, ``repeat forever`` only
with a window). The loader stays the judge: references (cameras, presets, outputs),
the calendar and the bus load are beyond a schema, and it says so for each file.

Words the validators read in any case (``HOME``, ``Dusk``) are matched in any case;
their lower-case spelling is also listed as an ``enum`` so editors offer it.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterator, Mapping
from datetime import timedelta
from typing import TYPE_CHECKING, Any, get_args

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field
from pydantic.json_schema import GenerateJsonSchema, JsonSchemaValue
from pydantic_core import core_schema

from scheduler.protocol import ADDRESS_MAX, ADDRESS_MIN
from scheduler.protocol.commands import (
    AUX_MAX,
    AUX_MIN,
    PAN_SPEED_MAX,
    PRESET_MAX,
    PRESET_MIN,
    TILT_SPEED_MAX,
    ZOOM_SPEED_MAX,
)
from scheduler.tour import fields, schedule
from scheduler.tour.fields import DIRECTIONS, END_WORDS, PRESET_NAMES, format_duration
from scheduler.tour.model import (
    DEFAULT_AUX,
    Alarm,
    AlarmSource,
    MaintenanceJob,
    Payload,
    RelayJob,
    Site,
    Topic,
    Tour,
)

if TYPE_CHECKING:
    from pydantic._internal._core_utils import CoreSchemaOrField

__all__ = ["SCHEMA_DIALECT", "TourFile", "file_schema"]

SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"


class TourFile(BaseModel):
    """What one tour file may hold at its top: the schema's root.

    The loader reads the sections itself (each definition is checked apart, so one
    file reports every mistake); this model only names them for the schema.
    """

    model_config = ConfigDict(extra="forbid", title="bbv tour file")

    site: Site | None = Field(default=None, description="the site; exactly one, in any file")
    tours: dict[fields.Name, Tour] = Field(
        default_factory=dict, description="camera tours, by name: run while their window is open"
    )
    jobs: dict[fields.Name, MaintenanceJob] = Field(
        default_factory=dict, description="maintenance jobs, by name: once per trigger, then back"
    )
    relays: dict[fields.Name, RelayJob] = Field(
        default_factory=dict, description="aux outputs held on through a window, by name"
    )
    alarms: dict[fields.Name, Alarm] = Field(
        default_factory=dict, description="presets on events (MQTT or POST /events/NAME), by name"
    )


# --- written forms of the value types -------------------------------------------------


def _anycase(word: str) -> str:
    """A pattern for ``word`` in any case: ``dusk`` -> ``[dD][uU][sS][kK]``."""
    return "".join(f"[{c.lower()}{c.upper()}]" if c.isalpha() else c for c in word)


def _words(words: tuple[str, ...] | list[str]) -> str:
    return "(?:" + "|".join(_anycase(w) for w in words) + ")"


def _written_words(words: tuple[str, ...] | list[str]) -> list[JsonSchemaValue]:
    """The words as an enum (for completion) and in any case, padded as ``strip()`` allows."""
    return [
        {"enum": list(words)},
        {"type": "string", "pattern": rf"^\s*{_words(words)}\s*$"},
    ]


def _integer(lo: int, hi: int, **extra: Any) -> JsonSchemaValue:
    return {"type": "integer", "minimum": lo, "maximum": hi, **extra}


# scheduler.tour.duration: units d, h, m, s (up to 3 decimals), ms, in that order, in any
# case; spaces are dropped first, so they may stand between the parts.
_SP = " *"
_DURATION_BODY = (
    rf"(?:\d+{_SP}[dD]{_SP})?(?:\d+{_SP}[hH]{_SP})?(?:\d+{_SP}[mM](?![sS]){_SP})?"
    rf"(?:\d+(?:\.\d{{1,3}})?{_SP}[sS]{_SP})?(?:\d+{_SP}[mM][sS]{_SP})?"
)
_DURATION = rf"^\s*(?!\s*$){_DURATION_BODY}\s*$"
# A duration made of nothing but zeros: 0s, 0m, 0.000s, 0ms.
_ZERO = r"^[0.\sdDhHmMsS]*$"
_NAME = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$"
_CLOCK = r"(?:[01]?\d|2[0-3]):[0-5]\d(?::[0-5]\d)?"
_SUN = _words([e.value for e in schedule.SunEvent])
_TIME = rf"^\s*(?:{_CLOCK}|{_SUN}(?:\s*[+-]\s*(?!\s*$){_DURATION_BODY})?)\s*$"
_FULL_DAYS = ("monday", "tuesday", "wednesday", "thursday", "friday", "saturday", "sunday")
_DAY = _words([d.value for d in schedule.Weekday] + list(_FULL_DAYS))
_DAYS_ITEM = rf"{_DAY}(?:-{_DAY})?"
_DIRECTION = _words(list(DIRECTIONS))
# int(text, 0): decimal, or 0x / 0o / 0b with digits of that base.
_WHOLE_NUMBER_TEXT = r"^\s*(?:0[xX][0-9a-fA-F]+|0[oO][0-7]+|0[bB][01]+|[1-9]\d*|0+)\s*$"

DURATION: JsonSchemaValue = {
    "type": "string",
    "pattern": _DURATION,
    "description": "a duration with units d, h, m, s, ms in that order, at most 7d",
    "examples": ["500ms", "10s", "1m30s", "2h"],
}
POSITIVE_DURATION: JsonSchemaValue = {**DURATION, "not": {"pattern": _ZERO}}
NAME: JsonSchemaValue = {
    "type": "string",
    "pattern": _NAME,
    "description": "1-64 letters, digits, '-', '_' or '.', starting with a letter or digit",
}
PRESET = _integer(PRESET_MIN, PRESET_MAX, description="a preset 1-32")
TIME_OF_DAY: JsonSchemaValue = {
    "type": "string",
    "pattern": _TIME,
    "description": "HH:MM or HH:MM:SS, or sunrise, sunset, dawn, dusk with an offset (dusk+15m)",
    "examples": ["22:00", "06:30:15", "dusk", "dusk+15m", "dawn-10m"],
}


def _speed(most: int, what: str) -> JsonSchemaValue:
    return {
        "anyOf": [
            _integer(0, most),
            {"type": "string", "pattern": _WHOLE_NUMBER_TEXT},
        ],
        "description": f"{what} 0-{most} (0x00-0x{most:02X}); 0x20 is as good as 32",
        "examples": [0x20],
    }


def _validator(alias: object) -> Callable[..., Any]:
    """The function of the ``BeforeValidator`` an ``Annotated`` type alias carries."""
    for meta in get_args(alias)[1:]:
        if isinstance(meta, BeforeValidator):
            return meta.func
    raise TypeError(f"{alias!r} has no BeforeValidator")


# Each value type is known by its validator: the function is the type's identity in
# pydantic's core schema, wherever the type is used (a field, a list item, a dict key).
_WRITTEN: dict[Callable[..., Any], JsonSchemaValue] = {
    _validator(fields.Duration): DURATION,
    _validator(fields.PositiveDuration): POSITIVE_DURATION,
    _validator(fields.Name): NAME,
    _validator(fields.AddressField): _integer(ADDRESS_MIN, ADDRESS_MAX, description="1-96"),
    _validator(fields.Preset): PRESET,
    _validator(fields.PresetRef): {"anyOf": [PRESET, *_written_words(PRESET_NAMES)]},
    _validator(fields.EndPosition): {"anyOf": [PRESET, *_written_words(END_WORDS)]},
    _validator(fields.PanSpeed): _speed(PAN_SPEED_MAX, "pan speed"),
    _validator(fields.TiltSpeed): _speed(TILT_SPEED_MAX, "tilt speed"),
    _validator(fields.Speed): _speed(TILT_SPEED_MAX, "pan and tilt speed"),
    _validator(fields.ZoomSpeed): _integer(0, ZOOM_SPEED_MAX, description="zoom lens speed 0-3"),
    _validator(fields.AuxNumber): _integer(AUX_MIN, AUX_MAX, description="an aux output 1-8"),
    _validator(fields.AuxRef): {
        "anyOf": [
            _integer(AUX_MIN, AUX_MAX),
            {"type": "string", "pattern": rf"^\s*{_NAME[1:-1]}\s*$"},
        ],
        "description": "an output 1-8, or its name on the camera (lights, wiper, wash, ...)",
        "examples": ["lights", "wiper", "wash", 4],
    },
    _validator(fields.Priority): _integer(0, fields.PRIORITY_MAX, description="0-99"),
    _validator(fields.PatrolNumber): _integer(1, 2, description="the receiver's patrol 1 or 2"),
    _validator(fields.CameraSet): {
        "anyOf": [
            {"const": "all"},
            NAME,
            {"type": "array", "items": NAME, "minItems": 1, "uniqueItems": True},
        ],
        "description": "a camera name, a list of names, or all",
    },
    _validator(fields.RepeatField): {
        "anyOf": [
            *_written_words(("forever", "once")),
            {"type": "integer", "minimum": 1},
            POSITIVE_DURATION,
        ],
        "description": "forever, once, a number of rounds (3) or a duration (20m)",
    },
    _validator(fields.Directions): {
        "anyOf": [
            {"enum": list(DIRECTIONS)},
            {
                "type": "string",
                "pattern": rf"^[,\s]*{_DIRECTION}(?:[,\s]+{_DIRECTION})*[,\s]*$",
            },
            {
                "type": "array",
                "items": {"type": "string", "pattern": rf"^{_DIRECTION}$"},
                "minItems": 1,
            },
        ],
        "description": "one or more of " + ", ".join(DIRECTIONS) + " (one per axis)",
    },
    schedule.parse_day_time: TIME_OF_DAY,
    _validator(Topic): {
        "type": "string",
        "minLength": 1,
        # + and # stand alone in their level; # only as the last one; no NUL.
        "pattern": r"^(?:\+|#$|[^+#\x00/]*)(?:/(?:\+|#$|[^+#\x00/]*))*$",
        "description": "an MQTT topic filter: levels split by /, + a whole level, # the last",
        "examples": ["site/alarms/gate-pir", "site/alarms/+/state"],
    },
    _validator(Payload): {
        "type": ["string", "number", "boolean"],
        "description": "the payload as text (quote ON and OFF for YAML 1.1 readers)",
        "examples": ["ON", "OFF"],
    },
}
_FUNCTION_SCHEMAS = ("function-before", "function-after", "function-plain", "function-wrap")


class _WrittenSchema(GenerateJsonSchema):
    """pydantic's generator, with each value type described as it is written."""

    def generate_inner(self, schema: CoreSchemaOrField) -> JsonSchemaValue:
        core: Mapping[str, Any] = schema
        if core.get("type") in _FUNCTION_SCHEMAS:
            function = core.get("function", {}).get("function")
            written = _WRITTEN.get(function) if callable(function) else None
            if written is not None:
                return copy.deepcopy(written)
        return super().generate_inner(schema)

    def dict_schema(self, schema: core_schema.DictSchema) -> JsonSchemaValue:
        out = super().dict_schema(schema)
        # pydantic turns a key pattern into patternProperties, which lets keys that do
        # not match through unchecked; propertyNames refuses them.
        patterns = out.pop("patternProperties", None)
        if patterns:
            ((pattern, values),) = patterns.items()
            out["propertyNames"] = {"pattern": pattern}
            out["additionalProperties"] = values
        return out

    def encode_default(self, dft: Any) -> Any:
        if isinstance(dft, timedelta):
            return format_duration(dft)
        return super().encode_default(dft)


# --- rules between keys -----------------------------------------------------------------

_TRIGGER: JsonSchemaValue = {"anyOf": [{"required": [key]} for key in ("cron", "every", "at")]}
_ON_TRIGGER: JsonSchemaValue = {"required": ["schedule"], "properties": {"schedule": _TRIGGER}}
_FOREVER: JsonSchemaValue = {"type": "string", "pattern": rf"^\s*{_anycase('forever')}\s*$"}


def _days() -> JsonSchemaValue:
    return {
        "anyOf": [
            {
                "type": "string",
                "pattern": rf"^[,\s]*{_DAYS_ITEM}(?:[,\s]+{_DAYS_ITEM})*[,\s]*$",
                "examples": ["mon-fri", "sat,sun"],
            },
            {
                "type": "array",
                "items": {"type": "string", "pattern": rf"^\s*{_DAYS_ITEM}\s*$"},
                "minItems": 1,
            },
        ],
        "description": "weekdays: mon-fri, [mon, wed, fri], sat,sun (full names too)",
    }


def _patch_schedule(defs: dict[str, Any]) -> None:
    props = defs["Schedule"]["properties"]
    clock = {"type": "string", "pattern": rf"^\s*{_CLOCK}\s*$", "examples": ["00:05"]}
    props["anchor"] = {**clock, "description": "the clock time every counts from (00:00)"}
    props["at"] = {
        "anyOf": [TIME_OF_DAY, {"type": "array", "items": TIME_OF_DAY, "minItems": 1}],
        "description": "one time of day or a list of them",
    }
    props["days"] = _days()
    props["every"] = {
        **POSITIVE_DURATION,
        "description": "1s-24h, from anchor or the window's start",
        "examples": ["90s", "15m", "1h"],
    }
    defs["Schedule"]["allOf"] = [
        {"anyOf": [{"required": ["window"]}, *_TRIGGER["anyOf"]]},
        {
            "not": {
                "anyOf": [
                    {"required": ["cron", "every"]},
                    {"required": ["cron", "at"]},
                    {"required": ["every", "at"]},
                ]
            }
        },
        {"if": {"required": ["anchor"]}, "then": {"required": ["every"]}},
    ]
    defs.pop("Weekday", None)


def _patch_routines(defs: dict[str, Any]) -> None:
    for model in (Tour, MaintenanceJob, RelayJob):
        body = defs[model.__name__]
        # The name is the key above the definition; writing it again is refused.
        del body["properties"]["name"]
        body["required"] = [key for key in body["required"] if key != "name"]
    random_forward = {
        "if": {"required": ["random"], "properties": {"random": {"const": True}}},
        "then": {"properties": {"direction": {"const": "forward"}}},
    }
    defs[Tour.__name__]["allOf"] = [
        # repeat is forever unless given, and forever needs a window to end it.
        {"if": _ON_TRIGGER, "then": {"required": ["repeat"]}},
        {"if": _ON_TRIGGER, "then": {"properties": {"repeat": {"not": _FOREVER}}}},
        random_forward,
    ]
    defs[MaintenanceJob.__name__]["allOf"] = [
        {"if": _ON_TRIGGER, "then": {"properties": {"repeat": {"not": _FOREVER}}}},
        random_forward,
    ]
    defs[RelayJob.__name__]["allOf"] = [
        {"if": _ON_TRIGGER, "then": {"required": ["for"]}, "else": {"not": {"required": ["for"]}}}
    ]


def _patch_alarms(defs: dict[str, Any]) -> None:
    body = defs[Alarm.__name__]
    del body["properties"]["name"]
    body["required"] = [key for key in body["required"] if key != "name"]
    body["anyOf"] = [{"required": ["hold"]}, {"required": ["while"]}]
    source = defs[AlarmSource.__name__]
    source["oneOf"] = [{"required": ["mqtt"]}, {"required": ["event"]}]
    source["allOf"] = [
        {
            "if": {"required": ["event"]},
            "then": {"not": {"anyOf": [{"required": ["payload"]}, {"required": ["off"]}]}},
        }
    ]


def _patch_site(defs: dict[str, Any]) -> None:
    camera = defs["Camera"]["properties"]
    names = list(DEFAULT_AUX)
    camera["aux"] = {
        "anyOf": [
            {
                "type": "object",
                "propertyNames": {"pattern": _NAME},
                "additionalProperties": _integer(AUX_MIN, AUX_MAX),
            },
            {"type": "array", "items": {"enum": names}, "uniqueItems": True},
        ],
        "description": "output names: {floodlight: 4}, or a list of "
        + ", ".join(names)
        + " (default all three, as the spec numbers them)",
    }
    defs["Bus"]["properties"]["format"]["pattern"] = r"^\s*[5-8]\s*[NEOMSneoms]\s*(?:1|1\.5|2)\s*$"
    defs["MoveStep"]["not"] = {
        "anyOf": [{"required": ["speed", "pan_speed"]}, {"required": ["speed", "tilt_speed"]}]
    }


def _refs(value: object) -> Iterator[str]:
    if isinstance(value, Mapping):
        for key, item in value.items():
            if key == "$ref" and isinstance(item, str):
                yield item.rsplit("/", 1)[-1]
            else:
                yield from _refs(item)
    elif isinstance(value, list):
        for item in value:
            yield from _refs(item)


def file_schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) that one tour file's YAML matches."""
    schema = TourFile.model_json_schema(by_alias=True, schema_generator=_WrittenSchema)
    defs: dict[str, Any] = schema["$defs"]
    _patch_site(defs)
    _patch_schedule(defs)
    _patch_routines(defs)
    _patch_alarms(defs)
    # A site is a mapping or absent: `site:` with nothing after it is refused.
    schema["properties"]["site"] = {
        "$ref": "#/$defs/Site",
        "description": schema["properties"]["site"]["description"],
    }
    used = set(_refs(schema))
    schema["$defs"] = {name: body for name, body in sorted(defs.items()) if name in used}
    return {"$schema": SCHEMA_DIALECT, **schema}
