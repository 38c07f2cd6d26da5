"""The reader tour files had before PyYAML, kept as the reference the reader is checked on.

It is ``scheduler.tour.yamlsource`` as it was with ruamel.yaml's round-trip loader
(22 s for 5,000 tours): ``test_yaml_reader`` reads the same texts with both and
expects the same values, marks and messages, except where a row there says why not.
Not used outside the tests.
"""

from __future__ import annotations

import datetime as _dt
import re
from dataclasses import dataclass, field
from typing import Any

from ruamel.yaml import YAML
from ruamel.yaml.comments import CommentedMap, CommentedSeq
from ruamel.yaml.constructor import DuplicateKeyError
from ruamel.yaml.error import MarkedYAMLError, YAMLError

from scheduler.tour.model import Mark

__all__ = ["MAX_ALIAS_VALUES", "Parsed", "YamlSyntaxError", "parse_yaml"]

Path = tuple[str | int, ...]
#: Values that aliases may add to a document, beyond those written out. Each value
#: becomes a plain object and a mark, so a bomb of nested aliases would take minutes
#: and gigabytes; no site needs more than a few thousand.
MAX_ALIAS_VALUES = 1_000_000
_DUPLICATE = re.compile(r'found duplicate key "(.*?)" with value')
# What YAML reads as a date (or the date of a timestamp).
_DATE = re.compile(
    r"(?<![\w.-])(\d{4})-(\d\d?)-(\d\d?)(?:(?:[Tt]|[ \t]+)(\d\d?):(\d\d):(\d\d))?(?!\d)"
)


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
    except DuplicateKeyError as err:
        mark = err.problem_mark
        found = _DUPLICATE.search(str(err.problem or ""))
        key = found.group(1) if found else "?"
        # ruamel's message repeats both values whole; the mark is what helps.
        raise YamlSyntaxError(
            f"duplicate key {key!r}: each key may appear once in a mapping",
            Mark(mark.line + 1, mark.column + 1) if mark is not None else None,
        ) from err
    except MarkedYAMLError as err:
        mark = err.problem_mark or err.context_mark
        where = Mark(mark.line + 1, mark.column + 1) if mark is not None else None
        what = " ".join(str(p) for p in (err.context, err.problem) if p) or "invalid YAML"
        raise YamlSyntaxError(what.replace("\n", " "), where) from err
    except YAMLError as err:
        raise YamlSyntaxError(str(err).splitlines()[0], None) from err
    except RecursionError as err:
        raise YamlSyntaxError("nested too deeply to read", None) from err
    except ValueError as err:
        # ruamel builds dates as it reads (2026-02-30 -> ValueError), without a mark.
        raise _bad_date(text, err) from err
    root = _mark_of(node) or Mark(1, 1)
    try:
        _refuse_alias_bombs(node, root)
        parsed = Parsed(data=None)
        parsed.values[()] = root
        parsed.data = _plain(node, (), parsed)
    except RecursionError as err:
        raise YamlSyntaxError("nested too deeply to read", None) from err
    return parsed


def _bad_date(text: str, err: ValueError) -> YamlSyntaxError:
    """The first date or timestamp that is not in the calendar, with its mark."""
    for number, line in enumerate(text.splitlines(), start=1):
        for found in _DATE.finditer(line):
            year, month, day, hour, minute, second = (int(p or 0) for p in found.groups())
            try:
                _dt.datetime(year, month, day, hour, minute, second)
            except ValueError as why:
                return YamlSyntaxError(
                    f"{found.group(0)!r} is not a date or time: {why}",
                    Mark(number, found.start() + 1),
                )
    return YamlSyntaxError(f"cannot read a value: {err}", None)


def _refuse_alias_bombs(root: object, where: Mark) -> None:
    """YamlSyntaxError if aliases add more than MAX_ALIAS_VALUES values.

    The round-trip loader hands an alias back as the very container of its anchor, so
    each container is sized once (by identity) and a repeat visit is an alias use.
    """
    sizes: dict[int, int] = {}
    worst: list[tuple[int, Mark]] = []
    written = 0  # values as they stand in the text: each container's own entries once

    def size(node: object, at: Mark) -> int:
        nonlocal written
        if not isinstance(node, (CommentedMap, CommentedSeq)):
            return 1
        known = sizes.get(id(node))
        if known is not None:
            worst.append((known, at))
            return known
        sizes[id(node)] = 1  # a container that holds itself counts once
        total = 1
        children: list[tuple[object, Mark]] = []
        if isinstance(node, CommentedMap):
            total += len(node)
            for key in node:
                children.append((node[key], _entry_marks(node, key)[1]))
        else:
            for index, item in enumerate(node):
                line, col = node.lc.item(index)
                children.append((item, Mark(line + 1, col + 1)))
        written += total
        for child, where_child in children:
            if not isinstance(child, (CommentedMap, CommentedSeq)):
                written += 1
            total += size(child, where_child)
        sizes[id(node)] = total
        return total

    expanded = size(root, where)
    if expanded - written > MAX_ALIAS_VALUES:
        at = max(worst, key=lambda item: item[0])[1] if worst else where
        raise YamlSyntaxError(
            f"aliases expand to {expanded:,} values, more than {MAX_ALIAS_VALUES:,} beyond "
            "those written out; write the repeated parts out or use fewer aliases",
            at,
        )


def _entry_marks(node: CommentedMap, key: object) -> tuple[Mark, Mark]:
    """Where ``key`` and its value are written: in ``node``, or in the map that a merge
    key (``<<: *defaults``) brought it from; the map's own place if neither says."""
    holder = _holder(node, key, set())
    if holder is None:
        fallback = _mark_of(node) or Mark(1, 1)
        return fallback, fallback
    key_line, key_col, value_line, value_col = holder.lc.data[key]
    return Mark(key_line + 1, key_col + 1), Mark(value_line + 1, value_col + 1)


def _holder(node: CommentedMap, key: object, seen: set[int]) -> CommentedMap | None:
    if key in node.lc.data:
        return node
    seen.add(id(node))
    for merged in getattr(node, "merge", ()):
        # ruamel keeps (position, map) pairs or, in newer releases, the maps themselves.
        source = merged[1] if isinstance(merged, tuple) else merged
        if isinstance(source, CommentedMap) and id(source) not in seen:
            found = _holder(source, key, seen)
            if found is not None:
                return found
    return None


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
            out.keys[here], out.values[here] = _entry_marks(node, key)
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
