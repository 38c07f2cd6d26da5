"""Problems found in tour files, and the one-line messages people read.

A :class:`Problem` names a path inside the files' shared tree (``("tours", "night",
"steps", 2, "dwell")``) and says what is wrong; :func:`format_problems` turns it into
``file:line:column: tours.night.steps[2].dwell: message`` using the marks the loader
kept, or ``tours.night.steps[2].dwell: message`` for definitions that came from a
store. Pydantic's errors are translated here, so every field reads the same.
"""

from __future__ import annotations

import re
import types
import typing
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from pydantic import BaseModel
from pydantic import ValidationError as PydanticValidationError

from scheduler.tour.fields import shown, suggest
from scheduler.tour.model import STEP_VERBS, Mark, Origin

__all__ = ["Path", "Problem", "format_path", "format_problems", "from_pydantic"]

Path = tuple[str | int, ...]


@dataclass(frozen=True)
class Problem:
    """One thing wrong, at ``path``; ``at_key`` points at the key rather than its value."""

    path: Path
    message: str
    at_key: bool = False


def format_path(path: Path) -> str:
    """``("tours", "night", "steps", 2)`` -> ``tours.night.steps[2]``."""
    text = ""
    for part in path:
        if isinstance(part, int):
            text += f"[{part}]"
        else:
            text += ("." if text else "") + part
    return text or "(top level)"


def _origin_of(path: Path, origins: Mapping[tuple[str, str], Origin]) -> Origin | None:
    if not path:
        return None
    if path[0] == "site":
        return origins.get(("site", ""))
    if len(path) >= 2 and isinstance(path[1], str):
        return origins.get((str(path[0]), path[1]))
    return None


def locate(problem: Problem, origins: Mapping[tuple[str, str], Origin]) -> tuple[str, Mark] | None:
    """The file and mark of a problem: the deepest part of its path the file has."""
    origin = _origin_of(problem.path, origins)
    if origin is None:
        return None
    if problem.at_key and problem.path in origin.keys:
        return origin.file, origin.keys[problem.path]
    for cut in range(len(problem.path), -1, -1):
        mark = origin.values.get(problem.path[:cut])
        if mark is not None:
            return origin.file, mark
    return None


def format_problems(
    problems: Iterable[Problem],
    origins: Mapping[tuple[str, str], Origin],
    *,
    file_problems: Iterable[tuple[str, Mark | None, str]] = (),
) -> list[str]:
    """One line per problem, sorted by file, line and column (unplaced ones last)."""
    rows: list[tuple[tuple[int, str, int, int], str]] = []
    for file, mark, message in file_problems:
        where = f"{file}:{mark.line}:{mark.column}" if mark else file
        rows.append(
            ((0, file, mark.line if mark else 0, mark.column if mark else 0), f"{where}: {message}")
        )
    for problem in problems:
        place = locate(problem, origins)
        text = f"{format_path(problem.path)}: {problem.message}"
        if place is None:
            rows.append(((1, "", 0, 0), text))
        else:
            file, mark = place
            rows.append(
                ((0, file, mark.line, mark.column), f"{file}:{mark.line}:{mark.column}: {text}")
            )
    rows.sort(key=lambda row: row[0])
    seen: set[str] = set()
    out: list[str] = []
    for _, line in rows:
        if line not in seen:
            seen.add(line)
            out.append(line)
    return out


# --- pydantic errors -> problems ----------------------------------------------------


def from_pydantic(
    err: PydanticValidationError, raw: Any, prefix: Path, model: type[BaseModel]
) -> list[Problem]:
    """Problems for every error of ``err``, with paths into ``raw`` under ``prefix``."""
    problems: list[Problem] = []
    errors = err.errors(include_url=False)
    deeper = [tuple(e["loc"]) for e in errors]
    for error in errors:
        loc = tuple(error["loc"])
        path = _walk(raw, loc)
        kind = error["type"]
        if kind == "too_short" and any(len(o) > len(loc) and o[: len(loc)] == loc for o in deeper):
            continue  # a list whose items failed is not also "empty"
        if kind == "extra_forbidden":
            key = str(loc[-1])
            keys = _keys_at(model, loc[:-1])
            tip = suggest(key, keys) if keys else ""
            if not tip and keys:
                tip = f"; expected one of {', '.join(keys)}"
            problems.append(Problem((*prefix, *path), f"unknown key {key!r}{tip}", at_key=True))
            continue
        if kind == "missing":
            problems.append(Problem((*prefix, *path[:-1]), f"missing {str(loc[-1])!r}"))
            continue
        problems.append(Problem((*prefix, *path), _message(error)))
    return problems


def _walk(raw: Any, loc: Sequence[str | int]) -> Path:
    """Follow ``loc`` through ``raw``; parts that are not in the data (union tags,
    validator names, a missing key) are skipped."""
    path: list[str | int] = []
    node = raw
    after_steps = False
    for number, part in enumerate(loc):
        if after_steps and isinstance(part, str) and part in STEP_VERBS:
            after_steps = False
            continue  # the tag pydantic adds for the step's verb, not a key
        after_steps = False
        if number == len(loc) - 1 and isinstance(node, dict) and isinstance(part, str):
            # A field left out (its default failed a rule) is named by its key ("for",
            # not the attribute "for_"); its mark is the mapping's, one level up.
            path.append(part[:-1] if part.endswith("_") and part[:-1] not in node else part)
            break
        if isinstance(node, dict) and isinstance(part, str) and part in node:
            node = node[part]
            path.append(part)
        elif isinstance(node, list) and isinstance(part, int) and 0 <= part < len(node):
            after_steps = len(path) > 0 and path[-1] == "steps"
            node = node[part]
            path.append(part)
    return tuple(path)


_PLAIN = {
    "int_type": "must be a whole number",
    "int_parsing": "must be a whole number",
    "int_from_float": "must be a whole number",
    "float_type": "must be a number",
    "float_parsing": "must be a number",
    "string_type": "must be text",
    "bool_type": "must be true or false",
    "bool_parsing": "must be true or false",
    "dict_type": "must be a mapping (key: value)",
    "model_type": "must be a mapping (key: value)",
    "model_attributes_type": "must be a mapping (key: value)",
    "tuple_type": "must be a list",
    "list_type": "must be a list",
    "date_type": "must be a date such as 2026-12-25",
    "date_parsing": "must be a date such as 2026-12-25",
    "date_from_datetime_parsing": "must be a date such as 2026-12-25",
}


def _message(error: Any) -> str:
    kind, msg, ctx = error["type"], str(error["msg"]), error.get("ctx") or {}
    value = error.get("input")
    if kind == "bbv":
        return msg
    if kind == "value_error":
        return re.sub(r"^Value error, ", "", msg)
    if kind in _PLAIN:
        return f"{_PLAIN[kind]}, got {shown(value)}"
    if kind == "too_short":
        return "must not be empty"
    if kind in ("greater_than_equal", "greater_than"):
        word = "at least" if kind == "greater_than_equal" else "more than"
        return f"must be {word} {_number(ctx.get('ge', ctx.get('gt')))}, got {shown(value)}"
    if kind in ("less_than_equal", "less_than"):
        word = "at most" if kind == "less_than_equal" else "less than"
        return f"must be {word} {_number(ctx.get('le', ctx.get('lt')))}, got {shown(value)}"
    if kind == "string_too_short":
        return "must not be empty"
    if kind == "literal_error":
        choices = re.findall(r"'([^']*)'", str(ctx.get("expected", "")))
        tip = suggest(str(value), choices) if isinstance(value, str) else ""
        return f"must be one of {', '.join(choices)}, got {shown(value)}{tip}"
    if kind in ("union_tag_invalid", "union_tag_not_found"):
        return f"type must be {ctx.get('expected_tags', 'maintenance or relay')!s}"
    return msg[0].lower() + msg[1:] if msg else kind


def _number(value: object) -> str:
    if isinstance(value, float) and value.is_integer():
        return str(int(value))
    return str(value)


def _strip(tp: Any) -> Any:
    while typing.get_origin(tp) is typing.Annotated:
        tp = typing.get_args(tp)[0]
    return tp


def _members(tp: Any) -> list[Any]:
    origin = typing.get_origin(tp)
    if origin is typing.Union or origin is types.UnionType:
        return list(typing.get_args(tp))
    return [tp]


def _keys_at(model: type[BaseModel], loc: Sequence[str | int]) -> list[str]:
    """The keys a mapping at ``loc`` (a pydantic location) may have, for suggestions."""
    tp: Any = model
    for part in loc:
        tp = _strip(tp)
        union = _members(tp)
        if len(union) > 1:
            tp = _pick(union, part)
            if tp is None:
                return []
            if isinstance(part, str) and _is_tag(union, part):
                continue
            tp = _strip(tp)
        if isinstance(tp, type) and issubclass(tp, BaseModel):
            field = next(
                (f for name, f in tp.model_fields.items() if part in (name, f.alias)), None
            )
            if field is None:
                return []
            tp = field.annotation
            continue
        origin = typing.get_origin(tp)
        args = typing.get_args(tp)
        if origin in (dict, Mapping) and args:
            tp = args[1]
        elif origin in (tuple, list) and args:
            tp = args[0]
        else:
            return []
    tp = _strip(tp)
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return [f.alias or name for name, f in tp.model_fields.items() if name != "type"]
    return []


def _tag_of(member: Any) -> str | None:
    if typing.get_origin(member) is typing.Annotated:
        for meta in typing.get_args(member)[1:]:
            tag = getattr(meta, "tag", None)
            if isinstance(tag, str):
                return tag
    stripped = _strip(member)
    if isinstance(stripped, type) and issubclass(stripped, BaseModel):
        field = stripped.model_fields.get("type")
        if field is not None and isinstance(field.default, str):
            return field.default
    return None


def _is_tag(union: list[Any], part: str | int) -> bool:
    return any(_tag_of(m) == part for m in union)


def _pick(union: list[Any], part: str | int) -> Any:
    for member in union:
        if _tag_of(member) == part:
            return member
    models = [m for m in union if isinstance(_strip(m), type) and issubclass(_strip(m), BaseModel)]
    return models[0] if len(models) == 1 else None
