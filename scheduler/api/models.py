"""The API's bodies and answers as pydantic models: what ``/openapi.json`` publishes.

Bodies are validated by these models, with the API's own one-line reasons: each
field's validator is the function that checks it (a camera, a command's words, a
duration in the one grammar, an actor), and raises :class:`ControlError` rather than
``ValueError``, so that pydantic passes the reason on untouched instead of wrapping
it. :func:`parse_body` turns what pydantic itself reports (a missing field) into the
same kind of line.

Answers are documented, not re-validated: the engine's answers are dicts whose keys
vary by command (a report position adds ``position``, a reload ``changed``), so the
answer models name the common fields and allow the others.
"""

from __future__ import annotations

import json
from typing import Annotated, Any, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, PlainValidator, ValidationError

from scheduler.engine.control import MAX_ACTOR
from scheduler.engine.controlargs import parse_seconds
from scheduler.errors import BbvError, ControlError

MAX_EVENT_NAME = 64
ACTOR_RULE = (
    f"actor must be printable text of at most {MAX_ACTOR} characters, no control "
    'characters, such as "ops@desk"'
)


def _camera(value: object) -> str:
    if isinstance(value, int) and not isinstance(value, bool):
        return str(value)
    if not isinstance(value, str) or not value.strip():
        raise ControlError("camera is required: a camera name or an address 1-96")
    return value.strip()


def _cameras(value: object) -> list[str] | None:
    """A list of names or addresses; absent (or null): every camera."""
    if value is None:
        return None
    if (
        not isinstance(value, list)
        or not value
        or not all(isinstance(c, str | int) and not isinstance(c, bool) for c in value)
    ):
        raise ControlError("cameras must be a list of camera names or addresses (or left out: all)")
    return [str(c) for c in value]


def _words(value: object) -> list[str]:
    if isinstance(value, str):
        return value.split()
    if isinstance(value, list) and all(isinstance(w, str) for w in value):
        return list(value)
    raise ControlError('command must be text such as "move left" or a list of words')


def _seconds(value: object) -> float | None:
    if value is None:
        return None
    try:
        return parse_seconds(value)
    except BbvError as err:
        raise ControlError(str(err)) from err


def _state(value: object) -> Literal["on", "off"]:
    if value == "on":
        return "on"
    if value == "off":
        return "off"
    raise ControlError(f'state must be "on" or "off" (or left out: on), got {value!r}')


def _actor(value: object) -> str | None:
    """Who sends it (None: the client did not say). It goes to the audit log and to the
    terminal of whoever reads it: a newline would forge a line, an escape sequence
    would drive that terminal."""
    if value is None or (isinstance(value, str) and not value.strip()):
        return None
    if not isinstance(value, str) or len(value.strip()) > MAX_ACTOR or not value.isprintable():
        raise ControlError(ACTOR_RULE)
    return value.strip()


Camera = Annotated[
    str,
    PlainValidator(_camera, json_schema_input_type=str | int),
    Field(description="a camera name or an address 1-96"),
]
Cameras = Annotated[
    list[str] | None,
    PlainValidator(_cameras, json_schema_input_type=list[str | int] | None),
    Field(description="camera names or addresses; left out: every camera"),
]
Words = Annotated[
    list[str],
    PlainValidator(_words, json_schema_input_type=str | list[str]),
    Field(description='the words of `bbv control`: "move left speed=0x20", "goto 7"...'),
]
Seconds = Annotated[
    float | None,
    PlainValidator(_seconds, json_schema_input_type=str | None),
    Field(alias="for", description="a duration such as 10s, 1m30s, 500ms (at most 7d)"),
]
State = Annotated[
    Literal["on", "off"],
    PlainValidator(_state, json_schema_input_type=Literal["on", "off"]),
    Field(description="on (the default) or off"),
]
Actor = Annotated[
    str | None,
    PlainValidator(_actor, json_schema_input_type=str | None),
    Field(description=f"who asks, for the audit log: printable, at most {MAX_ACTOR} characters"),
]


class Body(BaseModel):
    """What every command body may carry besides its own fields."""

    model_config = ConfigDict(extra="ignore", populate_by_name=True)

    actor: Actor = None


class ControlBody(Body):
    camera: Camera
    command: Words
    for_: Seconds = None


class HoldBody(Body):
    camera: Camera
    for_: Seconds = None


class ReleaseBody(Body):
    camera: Camera


class ReloadBody(Body):
    pass


class PauseBody(Body):
    cameras: Cameras = None
    for_: Seconds = None


class ResumeBody(Body):
    cameras: Cameras = None


class EventBody(Body):
    state: State = "on"


class SwitchBody(Body):
    pass


class LoginBody(BaseModel):
    model_config = ConfigDict(extra="ignore")

    token: str = Field(description="the API token the engine was started with")


# --- answers ------------------------------------------------------------------------------


class _Open(BaseModel):
    """An answer whose other keys depend on the engine and the command."""

    model_config = ConfigDict(extra="allow")


class ErrorAnswer(BaseModel):
    error: str = Field(description="one line: what was refused and why")


class CommandAnswer(_Open):
    camera: str | None = None
    message: str | None = None


class CamerasAnswer(_Open):
    cameras: list[str] = Field(default_factory=list)
    message: str | None = None


class ReloadAnswer(_Open):
    message: str | None = None


class EventAnswer(_Open):
    message: str | None = None


class SwitchAnswer(_Open):
    kind: str | None = None
    name: str | None = None
    enabled: bool | None = None
    revision: int | None = None
    changed: bool | None = None
    message: str | None = None


class StatusAnswer(_Open):
    """The engine, its cameras and buses (docs/api.md describes every field)."""

    cameras: list[dict[str, Any]] = Field(default_factory=list)
    buses: list[dict[str, Any]] = Field(default_factory=list)


class OkAnswer(BaseModel):
    ok: bool


class LogAnswer(BaseModel):
    entries: list[dict[str, Any]]


M = TypeVar("M", bound=BaseModel)


def parse_body(model: type[M], raw: bytes) -> M:
    """A JSON object validated by ``model``; every refusal a :class:`ControlError`."""
    data: object = {}
    if raw:  # none at all is {}; blanks are not JSON
        try:
            data = json.loads(raw)
        except (UnicodeDecodeError, ValueError) as err:
            raise ControlError(f"request body is not JSON: {err}") from err
    if not isinstance(data, dict):
        raise ControlError("request body must be a JSON object")
    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise ControlError(_reason(model, err)) from err


def _reason(model: type[BaseModel], err: ValidationError) -> str:
    first = err.errors()[0]
    name = ".".join(str(part) for part in first["loc"]) or "body"
    if first["type"] == "missing":
        info = model.model_fields.get(name)
        hint = info.description if info is not None else None
        return f"{name} is required" + (f": {hint}" if hint else "")
    return f"{name}: {first['msg']}"
