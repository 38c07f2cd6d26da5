"""YAML text -> plain Python data, with the line and column of every key and value.

ruamel.yaml's round-trip loader keeps marks on its own containers; models want plain
dicts, lists and scalars. This module converts one to the other and records, for each
path (``("tours", "night", "steps", 2, "dwell")``), where its key and its value are.
YAML 1.2 rules apply: ``22:00`` is text, ``0x20`` is 32, ``yes`` is text.
"""

from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass, field
from typing import Any

from ruamel.yaml import YAML
from ruamel.yaml.comments import CommentedMap, CommentedSeq
from ruamel.yaml.error import MarkedYAMLError, YAMLError

from scheduler.tour.model import Mark

__all__ = ["Parsed", "YamlSyntaxError", "parse_yaml"]

Path = tuple[str | int, ...]


class YamlSyntaxError(Exception):
    """Text that is not YAML; ``mark`` is where the parser gave up (if it said)."""

    def __init__(self, message: str, mark: Mark | None) -> None:
        super().__init__(message)
        self.message, self.mark = message, mark


@dataclass
class Parsed:
    data: Any
    values: dict[Path, Mark] = field(default_factory=dict)
    keys: dict[Path, Mark] = field(default_factory=dict)


def parse_yaml(text: str) -> Parsed:
    """Parse one document; YamlSyntaxError with a mark for text that is not YAML."""
    yaml = YAML(typ="rt")
    try:
        node = yaml.load(text)
    except MarkedYAMLError as err:
        mark = err.problem_mark or err.context_mark
        where = Mark(mark.line + 1, mark.column + 1) if mark is not None else None
        what = " ".join(str(p) for p in (err.context, err.problem) if p) or "invalid YAML"
        raise YamlSyntaxError(what.replace("\n", " "), where) from err
    except YAMLError as err:
        raise YamlSyntaxError(str(err).splitlines()[0], None) from err
    parsed = Parsed(data=None)
    parsed.values[()] = _mark_of(node) or Mark(1, 1)
    parsed.data = _plain(node, (), parsed)
    return parsed


def _mark_of(node: object) -> Mark | None:
    lc = getattr(node, "lc", None)
    if lc is None or lc.line is None:
        return None
    return Mark(lc.line + 1, lc.col + 1)


def _plain(node: object, path: Path, out: Parsed) -> Any:
    if isinstance(node, CommentedMap):
        result: dict[str, Any] = {}
        for key in node:
            name = key if isinstance(key, str) else str(key)
            here = (*path, name)
            key_line, key_col = node.lc.key(key)
            value_line, value_col = node.lc.value(key)
            out.keys[here] = Mark(key_line + 1, key_col + 1)
            out.values[here] = Mark(value_line + 1, value_col + 1)
            result[name] = _plain(node[key], here, out)
        return result
    if isinstance(node, CommentedSeq):
        items: list[Any] = []
        for index, item in enumerate(node):
            line, col = node.lc.item(index)
            out.values[(*path, index)] = Mark(line + 1, col + 1)
            items.append(_plain(item, (*path, index), out))
        return items
    return _scalar(node)


def _scalar(node: object) -> Any:
    # ruamel returns its own subclasses (HexInt, ScalarFloat, DoubleQuotedScalarString,
    # TimeStamp); strict validators want the builtin types.
    if node is None or isinstance(node, bool):
        return node
    if isinstance(node, int):
        return int(node)
    if isinstance(node, float):
        return float(node)
    if isinstance(node, str):
        return str(node)
    if isinstance(node, _dt.datetime):
        return _dt.datetime(*node.timetuple()[:6], node.microsecond, tzinfo=node.tzinfo)
    if isinstance(node, _dt.date):
        return _dt.date(node.year, node.month, node.day)
    return node
