"""YAML text -> plain Python data, with the line and column of every key and value.

PyYAML composes the text into nodes, each with its start mark; this module gives
them their values and records, for each path (``("tours", "night", "steps", 2,
"dwell")``), where its key and its value are written. libyaml composes (through
PyYAML's C parser) when it is there: 5,000 tours (50,000 lines) took 22 s to read
with ruamel.yaml's round-trip loader, and take 0.9 s of CPU with libyaml, 6 s with
PyYAML's Python parser. That parser reads a text when libyaml is missing or refuses
it, so it is the one that says what a syntax error is; on texts both accept they
give the same nodes (the tests read each of theirs with both).

Values follow YAML 1.2 as ruamel.yaml reads it (:data:`RESOLVERS`): ``22:00`` and
``yes`` are text, ``0x20`` is 32, ``0o17`` is 15, ``017`` is 17, ``1_000`` is 1000
(underscores are dropped from numbers); a ``%YAML 1.1`` directive asks for the 1.1
rules (``yes`` is true, ``017`` is 15, ``1:30`` is 90). Tags that a tour file has
no use for (``!!binary``, ``!!set``, ``!custom``) are refused where written.

Text that only a parser could love is refused with a mark, never a hang or a
traceback: nesting deeper than Python's stack, aliases that would expand to
millions of values (``a: &a [x, x]``, ``b: &b [*a, *a]``, ... doubles with every
line) and dates that are not in the calendar (``2026-02-30``). Merge keys
(``<<: *defaults``) work, and a value they bring in is marked where it is written.
"""

from __future__ import annotations

import datetime as _dt
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import yaml
from yaml.composer import Composer
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode
from yaml.parser import Parser
from yaml.reader import Reader
from yaml.scanner import Scanner

from scheduler.tour.collector import collector_paused
from scheduler.tour.model import Mark

__all__ = ["MAX_ALIAS_VALUES", "RESOLVERS", "Parsed", "YamlSyntaxError", "parse_yaml"]

Path = tuple[str | int, ...]
#: Values that aliases may add to a document, beyond those written out. Each value
#: becomes a plain object and a mark, so a bomb of nested aliases would take minutes
#: and gigabytes; no site needs more than a few thousand.
MAX_ALIAS_VALUES = 1_000_000
# What YAML reads as a date (or the date of a timestamp).
_DATE = re.compile(
    r"(?<![\w.-])(\d{4})-(\d\d?)-(\d\d?)(?:(?:[Tt]|[ \t]+)(\d\d?):(\d\d):(\d\d))?(?!\d)"
)
_DIRECTIVE = re.compile(r"^%YAML", re.MULTILINE)

_Y = "tag:yaml.org,2002:"
_STR, _INT, _FLOAT, _BOOL, _NULL = f"{_Y}str", f"{_Y}int", f"{_Y}float", f"{_Y}bool", f"{_Y}null"
_TIMESTAMP, _MERGE, _VALUE = f"{_Y}timestamp", f"{_Y}merge", f"{_Y}value"
_SEQ, _MAP = f"{_Y}seq", f"{_Y}map"
# The tag a plain scalar written without one gets while composing; ``_Reader.tag``
# replaces it by what the text says (not a tag a document can spell: no handle).
_PLAIN = "?plain"

# fmt: off
#: ``(versions, tag, pattern, first characters)``: ruamel.yaml's implicit resolvers
#: (ruamel/yaml/resolver.py), tried in this order among those whose first
#: characters include the scalar's. ``=`` is text here (ruamel leaves it a tagged
#: object, which no field accepts).
RESOLVERS: tuple[tuple[tuple[tuple[int, int], ...], str, re.Pattern[str], str], ...] = (
    (((1, 2),), _BOOL, re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"), "tTfF"),
    (((1, 1),), _BOOL, re.compile(
        r"""^(?:y|Y|yes|Yes|YES|n|N|no|No|NO
        |true|True|TRUE|false|False|FALSE
        |on|On|ON|off|Off|OFF)$""", re.X), "yYnNtTfFoO"),
    (((1, 2),), _FLOAT, re.compile(
        r"""^(?:
         [-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |[-+]?\.[0-9_]+(?:[eE][-+][0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""", re.X), "-+0123456789."),
    (((1, 1),), _FLOAT, re.compile(
        r"""^(?:
         [-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+][0-9]+)?
        |[-+]?[0-9][0-9_]*(?::[0-5]?[0-9])+\.[0-9_]*
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""", re.X), "-+0123456789."),
    (((1, 2),), _INT, re.compile(
        r"""^(?:[-+]?0b[0-1_]+
        |[-+]?0o?[0-7_]+
        |[-+]?[0-9_]+
        |[-+]?0x[0-9a-fA-F_]+)$""", re.X), "-+0123456789"),
    (((1, 1),), _INT, re.compile(
        r"""^(?:[-+]?0b[0-1_]+
        |[-+]?0?[0-7_]+
        |[-+]?(?:0|[1-9][0-9_]*)
        |[-+]?0x[0-9a-fA-F_]+
        |[-+]?[1-9][0-9_]*(?::[0-5]?[0-9])+)$""", re.X), "-+0123456789"),
    (((1, 2), (1, 1)), _MERGE, re.compile(r"^(?:<<)$"), "<"),
    (((1, 2), (1, 1)), _NULL, re.compile(r"^(?:~|null|Null|NULL|)$"), "~nN"),
    (((1, 2), (1, 1)), _TIMESTAMP, re.compile(
        r"""^(?:[0-9][0-9][0-9][0-9]-[0-9][0-9]-[0-9][0-9]
        |[0-9][0-9][0-9][0-9] -[0-9][0-9]? -[0-9][0-9]?
        (?:[Tt]|[ \t]+)[0-9][0-9]?
        :[0-9][0-9] :[0-9][0-9] (?:\.[0-9]*)?
        (?:[ \t]*(?:Z|[-+][0-9][0-9]?(?::[0-9][0-9])?))?)$""", re.X), "0123456789"),
)
# fmt: on
_TABLES: dict[tuple[int, int], dict[str, list[tuple[str, re.Pattern[str]]]]] = {}
for _versions, _tag, _pattern, _first in RESOLVERS:
    for _version in _versions:
        for _char in _first:
            _TABLES.setdefault(_version, {}).setdefault(_char, []).append((_tag, _pattern))
# What a timestamp's text holds (ruamel/yaml/util.py: timestamp_regexp).
_TIMESTAMP_PARTS = re.compile(
    r"""^(?P<year>[0-9][0-9][0-9][0-9])
       -(?P<month>[0-9][0-9]?)
       -(?P<day>[0-9][0-9]?)
       (?:((?P<t>[Tt])|[ \t]+)
       (?P<hour>[0-9][0-9]?)
       :(?P<minute>[0-9][0-9])
       :(?P<second>[0-9][0-9])
       (?:\.(?P<fraction>[0-9]*))?
        (?:[ \t]*(?P<tz>Z|(?P<tz_sign>[-+])(?P<tz_hour>[0-9][0-9]?)
       (?::(?P<tz_minute>[0-9][0-9]))?))?)?$""",
    re.X,
)
_BOOLS = {"true": True, "false": False, "yes": True, "no": False, "on": True, "off": False}
_BOOLS |= {"y": True, "n": False}
_UNREAD = object()
_KIND = {ScalarNode: "scalar", SequenceNode: "sequence", MappingNode: "mapping"}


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


# --- composing: text -> nodes -------------------------------------------------------


class _Untagged:
    """The resolver a composer calls: every node keeps the tag it is written with,
    and a plain scalar without one is left for ``_Reader.tag`` (the YAML version is
    known only once the document has started)."""

    def descend_resolver(self, current_node: Node | None, current_index: object) -> None:
        pass

    def ascend_resolver(self) -> None:
        pass

    def resolve(self, kind: type[Node], value: object, implicit: tuple[bool, bool]) -> str:
        if kind is ScalarNode:
            return _PLAIN if implicit[0] else _STR
        return _SEQ if kind is SequenceNode else _MAP


class _PythonComposer(Reader, Scanner, Parser, Composer, _Untagged):
    def __init__(self, text: str) -> None:
        Reader.__init__(self, text)
        Scanner.__init__(self)
        Parser.__init__(self)
        Composer.__init__(self)

    def compose_node(self, parent: Node | None, index: int) -> Node | None:
        # YAML 1.2 lets an anchor be defined again (an alias names the latest);
        # PyYAML refuses that, ruamel.yaml and so this reader allow it.
        if self.check_event(yaml.NodeEvent) and not self.check_event(yaml.AliasEvent):
            event: yaml.NodeEvent = self.peek_event()  # type: ignore[no-untyped-call]
            self.anchors.pop(event.anchor, None)
        return super().compose_node(parent, index)


def _compose_python(text: str) -> tuple[Node | None, tuple[int, int]]:
    composer = _PythonComposer(text)
    try:
        node = composer.get_single_node()
        version = composer.yaml_version or (1, 2)
    finally:
        composer.dispose()
    if version not in _TABLES:
        version = (1, 2)
    return node, version


_compose_c: Callable[[str], Node | None] | None = None
if yaml.__with_libyaml__:
    from yaml._yaml import CParser

    class _CComposer(CParser, _Untagged):
        pass

    def _compose_libyaml(text: str) -> Node | None:
        composer = _CComposer(text)
        try:
            return composer.get_single_node()
        finally:
            composer.dispose()

    _compose_c = _compose_libyaml


def _compose(text: str) -> tuple[Node | None, tuple[int, int]]:
    # A %YAML directive may ask for 1.1 rules, which only the Python parser reports;
    # any text libyaml refuses is read again so that PyYAML's parser, the one that
    # decides, says what is wrong (libyaml also refuses an anchor defined twice).
    if _compose_c is not None and not _DIRECTIVE.search(text):
        try:
            return _compose_c(text), (1, 2)
        except yaml.YAMLError:
            pass
    return _compose_python(text)


# --- nodes -> plain data and marks --------------------------------------------------


def parse_yaml(text: str) -> Parsed:
    """Parse one document; YamlSyntaxError with a mark for text that is not YAML."""
    with collector_paused():
        return _parse(text)


def _parse(text: str) -> Parsed:
    try:
        node, version = _compose(text)
        if node is None:
            return Parsed(data=None, values={(): Mark(1, 1)})
        reader = _Reader(version)
        root = _mark(node)
        if "&" in text:  # no anchor, no alias
            reader.refuse_alias_bombs(node, root)
        parsed = Parsed(data=None)
        parsed.values[()] = root
        parsed.data = reader.plain(node, (), parsed)
        return parsed
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark or err.context_mark
        where = Mark(mark.line + 1, mark.column + 1) if mark is not None else None
        what = " ".join(str(p) for p in (err.context, err.problem) if p) or "invalid YAML"
        raise YamlSyntaxError(what.replace("\n", " "), where) from err
    except yaml.YAMLError as err:
        raise YamlSyntaxError(str(err).splitlines()[0], None) from err
    except RecursionError as err:
        raise YamlSyntaxError("nested too deeply to read", None) from err
    except ValueError as err:
        # A date or time that YAML's pattern lets through but the calendar has not
        # (2026-02-30), or a !!bool that is neither.
        raise _bad_date(text, err) from err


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


def _mark(node: Node) -> Mark:
    return Mark(node.start_mark.line + 1, node.start_mark.column + 1)


def _refused(context: str | None, problem: str, node: Node) -> yaml.MarkedYAMLError:
    return yaml.MarkedYAMLError(context, None, problem, node.start_mark)


# One entry of a mapping: (key as read, key's mark, value's mark, value's node).
_Entry = tuple[Any, Mark, Mark, Node]


class _Reader:
    """Values for the nodes of one document (each mapping's entries worked out once,
    so an alias costs a lookup)."""

    def __init__(self, version: tuple[int, int]) -> None:
        self.version = version
        self.table = _TABLES[version]
        self.entries: dict[int, list[_Entry]] = {}
        self.inside: set[int] = set()  # the collections around the one being read
        self.visited: set[int] = set()  # sequences whose mappings are worked out
        self.scalars: dict[tuple[str, str], Any] = {}

    def tag(self, node: ScalarNode) -> str:
        if node.tag != _PLAIN:
            return str(node.tag)
        value = node.value
        if not value:
            return _NULL
        for tag, pattern in self.table.get(value[0], ()):
            if pattern.match(value):
                return tag
        return _STR

    def scalar(self, node: ScalarNode) -> Any:
        # Read once for each tag and text: 5,000 tours hold 160,000 scalars but
        # fewer than 300 different ones (keys, presets, dwells).
        known = self.scalars.get((node.tag, node.value), _UNREAD)
        if known is _UNREAD:
            known = self.scalars[(node.tag, node.value)] = self.construct(node)
        return known

    def construct(self, node: ScalarNode) -> Any:
        tag = self.tag(node)
        value: str = node.value
        if tag in (_STR, _MERGE, _VALUE, _PLAIN):
            return value
        if tag == _NULL:
            return None
        if tag == _BOOL:
            try:
                return _BOOLS[value.lower()]
            except KeyError:
                raise ValueError(f"{value!r} is not true or false") from None
        if tag in (_INT, _FLOAT):
            try:
                return self.integer(value) if tag == _INT else self.real(value)
            except ValueError:
                # The patterns let through texts with no digits (+_, 0b_, ._).
                raise _refused(None, f"cannot read {value!r} as a number", node) from None
        if tag == _TIMESTAMP:
            return _timestamp(value, node)
        raise _refused(None, f"tag {tag} is not one a tour file can use; remove it", node)

    def integer(self, text: str) -> int:
        # As ruamel.yaml's RoundTripConstructor.construct_yaml_int.
        digits = text.replace("_", "")
        sign = -1 if digits[:1] == "-" else 1
        if digits[:1] in ("+", "-"):
            digits = digits[1:]
        if digits.startswith("0b"):
            return sign * int(digits[2:], 2)
        if digits.startswith("0x"):
            return sign * int(digits[2:], 16)
        if digits.startswith("0o"):
            return sign * int(digits[2:], 8)
        if self.version != (1, 2) and len(digits) > 1 and digits[0] == "0":
            return sign * int(digits, 8)
        if self.version != (1, 2) and ":" in digits:
            total = 0
            for part in digits.split(":"):
                total = total * 60 + int(part)
            return sign * total
        return sign * int(digits)

    def real(self, text: str) -> float:
        # As ruamel.yaml's RoundTripConstructor.construct_yaml_float.
        digits = text.replace("_", "").lower()
        sign = -1.0 if digits[:1] == "-" else 1.0
        if digits[:1] in ("+", "-"):
            digits = digits[1:]
        if digits == ".inf":
            return sign * float("inf")
        if digits == ".nan":
            return float("nan")
        if self.version != (1, 2) and ":" in digits:
            total = 0.0
            for part in digits.split(":"):
                total = total * 60 + float(part)
            return sign * total
        return sign * float(digits)

    def key(self, node: Node) -> Any:
        if type(node) is ScalarNode:
            return self.scalar(node)
        if node.tag not in (_MAP, _SEQ):
            self.check_collection(node)
        if type(node) is SequenceNode:
            return tuple(self.key(item) for item in node.value)
        # A mapping as a key: its keys and values as read, as a hashable value.
        return tuple((self.key(k), self.key(v)) for k, v in node.value)

    def mapping(self, node: MappingNode) -> list[_Entry]:
        """The entries of ``node``: its own, then those merge keys bring in that it
        does not have (the first map named wins), each marked where it is written."""
        known = self.entries.get(id(node))
        if known is not None:
            return known
        if node.tag != _MAP:
            self.check_collection(node)
        own: dict[Any, _Entry] = {}
        merged: list[_Entry] = []
        self.entries[id(node)] = []  # a map that merges itself brings nothing more
        # In ruamel.yaml's order, so that of two mistakes the same one is reported:
        # the merges first, then each key after what its value holds.
        merges = [
            (k, v)
            for k, v in node.value
            if (k.value == "<<" and k.tag == _PLAIN) or (k.tag == _MERGE and type(k) is ScalarNode)
        ]
        for index, (key_node, value_node) in enumerate(merges):
            if index:
                raise _Duplicate("<<", key_node)
            merged = self.merged(node, value_node)
        scalar = self.scalar
        for key_node, value_node in node.value:
            if merges and any(key_node is k for k, _ in merges):
                continue
            key = scalar(key_node) if type(key_node) is ScalarNode else self.key(key_node)
            if type(value_node) is not ScalarNode:
                self.visit(value_node)
            if key in own:
                raise _Duplicate(key, key_node)
            own[key] = (key, _mark(key_node), _mark(value_node), value_node)
        entries = list(own.values())
        for entry in merged:
            if entry[0] not in own:
                own[entry[0]] = entry
                entries.append(entry)
        self.entries[id(node)] = entries
        return entries

    def visit(self, node: Node) -> None:
        """Work out the entries of every mapping inside ``node``."""
        if type(node) is MappingNode:
            self.mapping(node)
        elif type(node) is SequenceNode and id(node) not in self.visited:
            self.visited.add(id(node))
            for item in node.value:
                if type(item) is not ScalarNode:
                    self.visit(item)

    def merged(self, node: MappingNode, value: Node) -> list[_Entry]:
        if isinstance(value, MappingNode):
            return self.mapping(value)
        if not isinstance(value, SequenceNode):
            raise _refused(
                "while constructing a mapping",
                "expected a mapping or list of mappings for merging, "
                f"but found {_KIND[type(value)]}",
                value,
            )
        out: list[_Entry] = []
        for item in value.value:
            if not isinstance(item, MappingNode):
                raise _refused(
                    "while constructing a mapping",
                    f"expected a mapping for merging, but found {_KIND[type(item)]}",
                    item,
                )
            out.extend(self.mapping(item))
        return out

    def check_collection(self, node: Node) -> None:
        tag, kind = str(node.tag), _KIND[type(node)]
        if tag in (_STR, _INT, _FLOAT, _BOOL, _NULL, _TIMESTAMP):
            raise _refused(None, f"expected a scalar node, but found {kind}", node)
        if tag == _MAP and type(node) is not MappingNode:
            raise _refused(None, f"expected a mapping node, but found {kind}", node)
        if tag == _SEQ and type(node) is not SequenceNode:
            raise _refused(None, f"expected a sequence node, but found {kind}", node)
        if tag in (f"{_Y}set", f"{_Y}omap", f"{_Y}pairs"):
            raise _refused(None, f"tag {tag} is not one a tour file can use; remove it", node)

    def refuse_alias_bombs(self, root: Node, where: Mark) -> None:
        """YamlSyntaxError if aliases add more than MAX_ALIAS_VALUES values.

        An alias is the very node of its anchor, so each collection is sized once
        (by identity) and a repeat visit is an alias use.
        """
        sizes: dict[int, int] = {}
        worst: list[tuple[int, Mark]] = []
        written = 0  # values as they stand in the text: each collection's entries once

        def size(node: Node, at: Mark) -> int:
            nonlocal written
            if isinstance(node, ScalarNode):
                return 1
            known = sizes.get(id(node))
            if known is not None:
                worst.append((known, at))
                return known
            sizes[id(node)] = 1  # a collection that holds itself counts once
            if isinstance(node, MappingNode):
                children = [(entry[3], entry[2]) for entry in self.mapping(node)]
            else:
                children = [(item, _mark(item)) for item in node.value]
            total = 1 + (len(children) if isinstance(node, MappingNode) else 0)
            written += total
            for child, where_child in children:
                if isinstance(child, ScalarNode):
                    written += 1
                total += size(child, where_child)
            sizes[id(node)] = total
            return total

        expanded = size(root, where)
        if expanded - written > MAX_ALIAS_VALUES:
            at = max(worst, key=lambda item: item[0])[1] if worst else where
            raise YamlSyntaxError(
                f"aliases expand to {expanded:,} values, more than {MAX_ALIAS_VALUES:,} "
                "beyond those written out; write the repeated parts out or use fewer aliases",
                at,
            )

    def plain(self, node: Node, path: Path, out: Parsed) -> Any:
        if type(node) is ScalarNode:
            return self.scalar(node)
        if id(node) in self.inside:
            raise YamlSyntaxError(
                "this collection holds an alias of itself (or of one around it), which never ends",
                out.values[path],
            )
        self.inside.add(id(node))
        keys, values, scalar = out.keys, out.values, self.scalar
        if type(node) is MappingNode:
            result: dict[str, Any] = {}
            for key, key_mark, value_mark, value in self.mapping(node):
                name = key if type(key) is str else str(key)
                here = (*path, name)
                keys[here] = key_mark
                values[here] = value_mark
                if type(value) is ScalarNode:
                    result[name] = scalar(value)
                else:
                    result[name] = self.plain(value, here, out)
            self.inside.discard(id(node))
            return result
        if node.tag != _SEQ:
            self.check_collection(node)
        items: list[Any] = []
        for index, item in enumerate(node.value):
            here = (*path, index)
            values[here] = _mark(item)
            items.append(scalar(item) if type(item) is ScalarNode else self.plain(item, here, out))
        self.inside.discard(id(node))
        return items


class _Duplicate(yaml.MarkedYAMLError):
    def __init__(self, key: Any, node: Node) -> None:
        text = key if isinstance(key, str) else str(key)
        super().__init__(
            None,
            None,
            f"duplicate key {text!r}: each key may appear once in a mapping",
            node.start_mark,
        )


def _timestamp(text: str, node: Node) -> _dt.date | _dt.datetime:
    # As ruamel.yaml's create_timestamp (ruamel/yaml/util.py), rounding included.
    found = _TIMESTAMP_PARTS.match(text)
    if found is None:
        raise _refused(None, f'failed to construct timestamp from "{text}"', node)
    parts = found.groupdict()
    year, month, day = int(parts["year"]), int(parts["month"]), int(parts["day"])
    if parts["hour"] is None:
        return _dt.date(year, month, day)
    fraction, carry = 0, False
    if parts["fraction"]:
        digits: str = parts["fraction"]
        fraction = int(digits[:6].ljust(6, "0"))
        if len(digits) > 6 and int(digits[6]) > 4:
            fraction += 1
        if fraction > 999_999:
            fraction, carry = 0, True
    tzinfo: _dt.tzinfo | None = None
    if parts["tz_sign"]:
        offset = _dt.timedelta(hours=int(parts["tz_hour"]), minutes=int(parts["tz_minute"] or 0))
        tzinfo = _dt.timezone(-offset if parts["tz_sign"] == "-" else offset, name=parts["tz"])
    elif parts["tz"] == "Z":
        tzinfo = _dt.timezone(_dt.timedelta(0), name="Z")
    stamp = _dt.datetime(
        year,
        month,
        day,
        int(parts["hour"]),
        int(parts["minute"]),
        int(parts["second"]),
        fraction,
        tzinfo,
    )
    return stamp + _dt.timedelta(seconds=1) if carry else stamp
