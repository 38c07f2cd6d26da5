"""The YAML reader: what scalars mean, and the same result as the reference reader.

``yaml_reference`` is the reader as it was on ruamel.yaml. Every tour file and bad
fixture, every row below and generated documents are read by both: values (with
their types), the mark of every key and value, or the message and mark of the
error must be the same. Where the reader does better on purpose, a row of
DEVIATIONS says what it gives and why (and that the reference still differs).
"""

from __future__ import annotations

import datetime as dt
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml_reference
from hypothesis import given, settings
from hypothesis import strategies as st

from scheduler.tour import yamlsource
from scheduler.tour.model import Mark
from scheduler.tour.yamlsource import YamlSyntaxError, parse_yaml

ROOT = Path(__file__).resolve().parents[2]
FILES = sorted((ROOT / "tours").glob("**/*.yaml")) + sorted(
    (Path(__file__).parent / "fixtures").glob("**/*.yaml")
)
UTC = dt.UTC
MINUS_5 = dt.timezone(dt.timedelta(hours=-5))

# (the value as written after "v: ", what it reads as, why)
RESOLUTION: list[tuple[str, Any, str]] = [
    ("22:00", "22:00", "YAML 1.2 has no base-60 numbers: a time of day stays text"),
    ("1:30", "1:30", "no base-60 numbers"),
    ("yes", "yes", "1.2: yes/no/on/off/y/n are text, not true/false"),
    ("No", "No", "1.2: yes/no/on/off/y/n are text"),
    ("on", "on", "1.2: yes/no/on/off/y/n are text"),
    ("off", "off", "1.2: yes/no/on/off/y/n are text"),
    ("y", "y", "1.2: yes/no/on/off/y/n are text"),
    ("true", True, "the booleans of 1.2"),
    ("True", True, "the booleans of 1.2"),
    ("FALSE", False, "the booleans of 1.2"),
    ("tRue", "tRue", "only three spellings of each boolean"),
    ("", None, "nothing after the colon is null"),
    ("~", None, "null"),
    ("Null", None, "null"),
    ("nUll", "nUll", "only three spellings of null"),
    ("0x20", 32, "hexadecimal"),
    ("0xAB", 171, "hexadecimal, capitals"),
    ("-0x1", -1, "a sign before hexadecimal"),
    ("0x", "0x", "no digits: text"),
    ("0o17", 15, "1.2 octal"),
    ("017", 17, "1.2 has no 0-prefixed octal: a leading zero is decimal"),
    ("08", 8, "a leading zero is decimal"),
    ("0b101", 5, "binary"),
    ("1_000", 1000, "ruamel.yaml drops underscores in numbers, in its 1.2 rules too"),
    ("1_", 1, "underscores dropped, even last"),
    ("_1", "_1", "a number starts with a digit, a sign or a dot"),
    ("+1", 1, "a plus sign"),
    ("20260101", 20260101, "digits alone are a number, not a date"),
    ("1.5", 1.5, "a decimal"),
    ("1.", 1.0, "a dot with nothing after it"),
    (".5", 0.5, "a dot with nothing before it"),
    ("1e5", 100000.0, "1.2 needs no dot before an exponent"),
    ("-1.5E-3", -0.0015, "an exponent, capital E"),
    ("1_0.5", 10.5, "underscores in a decimal"),
    ("1.5.5", "1.5.5", "two dots: text"),
    ("1e", "1e", "an exponent with no digits: text"),
    (".inf", math.inf, "infinity"),
    ("-.Inf", -math.inf, "minus infinity"),
    ("2026-12-25", dt.date(2026, 12, 25), "a date"),
    ("2026-1-1", "2026-1-1", "a date alone needs two-digit month and day"),
    ("2026-1-1 1:00:00", dt.datetime(2026, 1, 1, 1), "a timestamp may have one-digit parts"),
    ("2026-01-01 10:00:00", dt.datetime(2026, 1, 1, 10), "a timestamp without a zone"),
    (
        "2026-01-01T10:00:00.5Z",
        dt.datetime(2026, 1, 1, 10, 0, 0, 500_000, UTC),
        "T, a fraction and Z",
    ),
    ("2026-01-01 10:00:00 -05", dt.datetime(2026, 1, 1, 10, tzinfo=MINUS_5), "an offset"),
    ("'0x20'", "0x20", "quoted: always text"),
    ('"true"', "true", "quoted: always text"),
    ("! 12", 12, "the non-specific tag ! leaves a plain scalar to be read as usual"),
    ("!!int '3'", 3, "a core tag says what a quoted scalar is"),
    ("!!float 1", 1.0, "a core tag"),
    ("!!str 12", "12", "a core tag (ruamel.yaml gave a tagged object no field takes)"),
    ("<<", "<<", "a merge key only merges as a key (ruamel.yaml: a tagged object)"),
    ("=", "=", "YAML 1.1's value key is text (ruamel.yaml: a tagged object)"),
    ("café", "café", "text beyond ASCII"),
    ("|\n  x\n  y", "x\ny\n", "a literal block keeps its line breaks"),
    (">\n  x\n  y", "x y\n", "a folded block joins lines"),
]


@pytest.mark.parametrize(("written", "value", "why"), RESOLUTION, ids=[r[0] for r in RESOLUTION])
def test_what_a_scalar_reads_as(written: str, value: Any, why: str) -> None:
    got = parse_yaml(f"v: {written}\n").data["v"]
    assert _typed(got) == _typed(value), why


def test_a_yaml_11_directive_asks_for_the_11_rules() -> None:
    text = "%YAML 1.1\n---\nv: [yes, off, 017, 1:30, 0x1F, 08]\n"
    assert parse_yaml(text).data == {"v": [True, False, 15, 90, 31, "08"]}


# Rows of RESOLUTION the reference reads otherwise: as ruamel.yaml's own tagged
# objects, or (nothing after the colon) with the value marked on the next line.
_BETTER = {"!!str 12", "<<", "=", ""}

# Texts both readers must read the same, by what they try.
SNIPPETS: list[tuple[str, str]] = [
    ("a: 0x20\nb: 22:00\nc: yes\nd: 2026-12-25\ne:\n  - 1\n  - x: 2\n", "scalars and marks"),
    ("a: [1, -1, +1, 0, -0, 00, 0_1, 0b101, -0b1, 0x1f, 0xAB, -0o7, 1__]\n", "integers"),
    ("a: [1., .5, -.5, +.5, 1.5_0, 1.e2, .5e+3, .5e3, -1e5, 1e-5, 1.5e, .]\n", "floats"),
    ("a: [null, Null, ~, '', True, true, tRue, yes, no, on, off, y, n]\n", "null, booleans"),
    ("a: [.inf, -.Inf, +.INF, .NaN, .nan]\n", "infinities and not-a-number"),
    (
        "a: [2026-01-01 10:00:00+02:00, 2026-01-01t10:00:00.9999999, 2026-01-01T10:00:00+0530]\n",
        "timestamps: offsets, rounding",
    ),
    ("a: 2026-01-01 10:00:00.123456789 Z\n", "a long fraction and a spaced Z"),
    ("a: [2026-01-01, 2026-02-31]\n", "a date not in the calendar, after one that is"),
    ("a: 2026-13-01\n", "month 13"),
    ("%YAML 1.1\n---\na: [017, 1:30, 1:30.5, 0o17, on, n, 0x1F, 08, 190:20:30]\n", "YAML 1.1"),
    ("%YAML 1.2\n---\na: [yes, 017]\n", "an explicit 1.2"),
    ("a: &x 1\nb: &x 2\nc: *x\n", "an anchor defined again: the alias names the latest"),
    ("? [1, 2]\n: x\n", "a sequence as a key"),
    ("1: a\n0x1: b\n", "keys equal as numbers are duplicates"),
    ("1: a\ntrue: b\n", "true equals 1 as a key"),
    ("1: a\n1.0: b\n", "1.0 equals 1"),
    ("true: 1\n~: 2\n1.5: 3\n0x1F: 4\n2026-01-01: 5\n2026-01-01 10:00:00: 6\n", "key texts"),
    ("a: {b: 1, b: 2}\n", "a duplicate in a flow mapping"),
    ("tours:\n  a: {x: 1}\n  a: {x: 2}\n", "a duplicate name"),
    ("- &a {x: 1}\n- <<: *a\n  y: 2\n- <<: [*a, {x: 3, z: 4}]\n  w: 0\n", "merges"),
    ("- &a {x: 1, q: 2}\n- &b {x: 9, r: 3}\n- <<: [*b, *a]\n  x: 0\n", "the first merged wins"),
    ("a: &a {x: 1}\nb: {<<: *a, x: 2}\n", "a key of its own beats a merged one"),
    ('"<<": {a: 1}\n', "a quoted << is a key"),
    ("a: {<<: 1}\n", "merging a scalar"),
    ("a: {<<: [1]}\n", "merging a list of scalars"),
    ("a: {<<: [{b: 1}, x]}\n", "merging a list with a scalar in it"),
    ("a: |\n  x\n  y\nb: >\n  x\n  y\n\n  z\nc: |-\n  x\n", "block scalars"),
    ("a: 'it''s'\nb: \"\\t\\u00e9\\x41\"\nc: café\n", "quoting and escapes"),
    ('a: "multi\n  line"\n', "a quoted scalar over two lines"),
    ("\ufeffa: 1\n", "a byte-order mark"),
    ("a: [café, x]\nb: [\U0001f600\U0001f600, x]\nc: {ü: 1, é: 2}\n", "columns past non-ASCII"),
    ("ä: [x, y\n", "an error's mark past non-ASCII"),
    ("a: 1\r\nb: 2\r\n", "Windows line ends"),
    ("a: 1 # comment\n# c\nb: 2\n", "comments"),
    ("---\na: 1\n...\n", "document markers"),
    ("--- !!map\na: 1\n", "a tagged root"),
    ("a: [1, [2, [3, {x: y}]]]\n", "flow nesting"),
    ("- a\n- - b\n  - c\n- - d: e\n    f: g\n", "block nesting"),
    ("a:\n- b\n- c\n", "a sequence not indented under its key"),
    ('a: {b: c, d}\nb: [c: d, e]\nc: [a:b, c]\nd: {a:1}\ne: {"a":1}\n', "flow edge cases"),
    ("a: [1,2,]\nb: {c: 1,}\n", "trailing commas"),
    ("a: !foo {b: 1}\n", "a local tag on a mapping is let be"),
    ("a: !<tag:yaml.org,2002:str> 1\n", "a verbatim tag"),
    ("? a\n? b\n", "keys without values"),
    ("a: !!map [1]\n", "!!map on a sequence"),
    ("a: !!seq {a: 1}\n", "!!seq on a mapping"),
    ("a: !!int [1]\n", "a scalar tag on a sequence"),
    ("a: !!timestamp 2026-01-01\nb: !!null ''\nc: !!bool 'True'\n", "core tags"),
    ("a: !!timestamp x\n", "a timestamp tag on text that is none"),
    ("hello\n", "a scalar at the top"),
    ("- a\n", "a sequence at the top"),
    ("", "nothing"),
    ("# c\n\n", "a comment only"),
    ("--- 1\n--- 2\n", "two documents"),
    ("a: *nope\n", "an undefined alias"),
    ("a: [1, 2\n", "an unclosed flow sequence"),
    ("a: b: c\n", "a mapping in a plain scalar"),
    ("a:\n\t- b\n", "a tab for indentation"),
    ('a: "unterminated\n', "an unterminated double quote"),
    ("a: 'x\n", "an unterminated single quote"),
    ("{a: 1\n", "an unclosed flow mapping"),
    ("a: @x\n", "a reserved character"),
    ("a: `x\n", "a reserved character"),
    ("key: value\n  bad: indent\n", "bad indentation"),
    ("- a\nb: c\n", "a sequence then a mapping"),
    ("a: b\n- c\n", "a mapping then a sequence"),
    ("&a a: b\n", "an anchored key"),
    ("a: &a\nb: *a\n", "an anchor on an empty value"),
    ("a: -\n", "a lone dash is text"),
    ('a: "\\N\\_\\L\\P"\n', "YAML's own escapes"),
    ('a: "\\q"\n', "an unknown escape"),
    ("%TAG !e! tag:example.com,2000:\n---\na: 1\n", "a %TAG directive"),
    ("a: 1\n---\n", "a second, empty document"),
    ("a: %x\n", "a % in a value"),
    ("%FOO bar\n---\na: 1\n", "an unknown directive"),
    ("%YAML 2.0\n---\na: 1\n", "YAML 2.0"),
    ("a: [09, 0o8, 1:2, 1:60, 0b2, 1.5.5, 1e]\n", "near-numbers"),
    ("a: \x01\n", "a control character"),
    ('a: "\\L"\n', "a line separator escaped"),
    ("tours: " + "[" * 50 + "]" * 50 + "\n", "nesting 50 deep"),
    ("tours: " + "[" * 5000 + "]" * 5000 + "\n", "nesting deeper than the stack"),
]

# (text, what the reader gives, why it differs from the reference)
DEVIATIONS: list[tuple[str, tuple[Any, ...], str]] = [
    (
        "a:\nb: 2\n",
        ("ok", {"a": None, "b": 2}, {("a",): Mark(1, 3)}),
        "an empty value is marked after its colon, not where the next line starts",
    ),
    (
        "a: x\u0085y\n",
        ("error", "while scanning a simple key could not find expected ':'", Mark(3, 1)),
        "PyYAML reads NEL as a line break, as YAML 1.1 says (ruamel.yaml: as a space)",
    ),
    (
        "a: \u2028x\n",
        ("error", "while scanning a simple key could not find expected ':'", Mark(3, 1)),
        "PyYAML reads U+2028 as a line break, as YAML 1.1 says (ruamel.yaml: dropped)",
    ),
    (
        "a: 'x\u2029y'\nb: 1\n",
        ("ok", {"a": "x\u2029y", "b": 1}, {("b",): Mark(3, 4)}),
        "PyYAML counts U+2029 in quotes as a line for marks (ruamel.yaml does not)",
    ),
    (
        "a: !!int x\n",
        ("error", "cannot read 'x' as a number", Mark(1, 4)),
        "was 'cannot read a value: invalid literal for int() with base 10', unplaced",
    ),
    (
        "\n\nhello\n",
        ("ok", "hello", {(): Mark(3, 1)}),
        "a scalar at the top is marked where it is, not at 1:1",
    ),
    ("a: +_\n", ("error", "cannot read '+_' as a number", Mark(1, 4)), "was a traceback"),
    ("a: 0b_\n", ("error", "cannot read '0b_' as a number", Mark(1, 4)), "was a traceback"),
    ("a: ._\n", ("error", "cannot read '._' as a number", Mark(1, 4)), "was unplaced"),
    (
        "a: !!bool x\n",
        ("error", "cannot read a value: 'x' is not true or false", None),
        "was a traceback",
    ),
    (
        "a: &a {b: &b {c: 1}}\nd: {<<: *b, e: 2}\nf:\n  <<: *a\n",
        ("ok", {"a": {"b": {"c": 1}}, "d": {"e": 2, "c": 1}, "f": {"b": {"c": 1}}}, {}),
        "ruamel.yaml failed (TypeError) on a merge of a map anchored inside another",
    ),
    (
        "a: &a {x: 1}\nb: &b {<<: *a, y: 2}\nc: {<<: *b}\n",
        (
            "ok",
            {"a": {"x": 1}, "b": {"y": 2, "x": 1}, "c": {"y": 2, "x": 1}},
            {("c", "x"): Mark(1, 11)},
        ),
        "ruamel.yaml failed (TypeError) on a merge of a mapping that merges",
    ),
    (
        "%YAML 1.0\n---\na: yes\n",
        ("ok", {"a": "yes"}, {}),
        "ruamel.yaml failed (AssertionError) on a version it does not know",
    ),
    (
        "a: !!str\n",
        ("ok", {"a": ""}, {}),
        "ruamel.yaml gave a tagged object, which no field accepts",
    ),
    (
        "a: !foo x\n",
        ("error", "tag !foo is not one a tour file can use; remove it", Mark(1, 4)),
        "ruamel.yaml gave a tagged object: 'must be text, got TaggedScalar(...)'",
    ),
    (
        "a: !!python/object:os.system x\n",
        (
            "error",
            "tag tag:yaml.org,2002:python/object:os.system is not one a tour file can use; "
            "remove it",
            Mark(1, 4),
        ),
        "a tagged object",
    ),
    (
        "a: !!binary aGk=\n",
        (
            "error",
            "tag tag:yaml.org,2002:binary is not one a tour file can use; remove it",
            Mark(1, 4),
        ),
        "bytes, which a text field took as text",
    ),
    (
        "a: !!set {x}\n",
        (
            "error",
            "tag tag:yaml.org,2002:set is not one a tour file can use; remove it",
            Mark(1, 4),
        ),
        "a set, which no field takes",
    ),
    (
        "a: !!omap [x: 1]\n",
        (
            "error",
            "tag tag:yaml.org,2002:omap is not one a tour file can use; remove it",
            Mark(1, 4),
        ),
        "ruamel.yaml failed (TypeError)",
    ),
    (
        "a: !!str {a: 1}\n",
        ("error", "expected a scalar node, but found mapping", Mark(1, 4)),
        "ruamel.yaml let a text tag on a mapping be",
    ),
    (
        "a: &a [*a]\n",
        (
            "error",
            "this collection holds an alias of itself (or of one around it), which never ends",
            Mark(1, 4),
        ),
        "ruamel.yaml read a list that holds itself as [None]",
    ),
    (
        "<<: {a: 1}\n<<: {b: 2}\n",
        ("error", "duplicate key '<<': each key may appear once in a mapping", Mark(2, 1)),
        "ruamel.yaml's message named the key '?'",
    ),
    (
        "[a, b]]\n",
        ("error", "expected '<document start>', but found ']'", Mark(1, 7)),
        "PyYAML's wording: ruamel.yaml said (']',)",
    ),
    (
        'a: "\\x4"\n',
        (
            "error",
            "while scanning a double-quoted scalar expected escape sequence of 2 hexadecimal "
            "numbers, but found '\"'",
            Mark(1, 7),
        ),
        "PyYAML spells hexadecimal right",
    ),
    (
        "? {a: 1}\n: x\n",
        ("ok", {"(('a', 1),)": "x"}, {}),
        "a mapping as a key reads as pairs, not ruamel.yaml's ordereddict([...])",
    ),
]


def _typed(value: Any) -> Any:
    """``value`` with the type of every part spelled out (True is not 1, nan is nan)."""
    if isinstance(value, dict):
        return ("dict", [(k, _typed(v)) for k, v in value.items()])
    if isinstance(value, list):
        return ("list", [_typed(v) for v in value])
    if isinstance(value, float) and math.isnan(value):
        return ("float", "nan")
    if isinstance(value, dt.datetime):
        return ("datetime", value, value.tzinfo and value.utcoffset())
    return (type(value).__name__, value)


def _outcome(parse: Any, error: type[Exception], text: str) -> tuple[Any, ...]:
    try:
        parsed = parse(text)
    except error as err:
        return ("error", err.message, err.mark)  # type: ignore[attr-defined]
    except Exception as err:  # the reference fails on some texts (DEVIATIONS)
        return ("failed", type(err).__name__)
    return ("ok", _typed(parsed.data), parsed.values, parsed.keys)


def _both(text: str) -> tuple[tuple[Any, ...], tuple[Any, ...]]:
    new = _outcome(parse_yaml, YamlSyntaxError, text)
    old = _outcome(yaml_reference.parse_yaml, yaml_reference.YamlSyntaxError, text)
    return new, old


@pytest.mark.filterwarnings("ignore")  # ruamel.yaml warns of anchors defined again
@pytest.mark.parametrize("path", FILES, ids=[p.name for p in FILES])
def test_every_tour_file_reads_as_before(path: Path) -> None:
    new, old = _both(path.read_text(encoding="utf-8"))
    assert new == old


@pytest.mark.filterwarnings("ignore")
@pytest.mark.parametrize(("text", "why"), SNIPPETS, ids=[why for _, why in SNIPPETS])
def test_hard_texts_read_as_before(text: str, why: str) -> None:
    new, old = _both(text)
    assert new == old, why


@pytest.mark.filterwarnings("ignore")
@pytest.mark.parametrize(("written", "value", "why"), RESOLUTION, ids=[r[0] for r in RESOLUTION])
def test_scalars_read_as_before(written: str, value: Any, why: str) -> None:
    new, old = _both(f"v: {written}\n")
    if written in _BETTER:
        assert new != old, f"the reference now agrees: {why}"
    else:
        assert new == old, why


@pytest.mark.filterwarnings("ignore")
@pytest.mark.parametrize(("text", "expected", "why"), DEVIATIONS, ids=[d[2] for d in DEVIATIONS])
def test_where_the_reader_differs_on_purpose(
    text: str, expected: tuple[Any, ...], why: str
) -> None:
    new, old = _both(text)
    assert new != old, f"the reference now agrees: {why}"
    if expected[0] == "error":
        assert new == expected, why
        return
    assert new[:2] == ("ok", _typed(expected[1])), why
    for path, mark in expected[2].items():
        assert new[2][path] == mark, why


@pytest.mark.parametrize(("text", "why"), SNIPPETS, ids=[why for _, why in SNIPPETS])
def test_without_libyaml_the_same(text: str, why: str, monkeypatch: pytest.MonkeyPatch) -> None:
    fast = _outcome(parse_yaml, YamlSyntaxError, text)
    monkeypatch.setattr(yamlsource, "_compose_c", None)
    assert _outcome(parse_yaml, YamlSyntaxError, text) == fast, why


def test_libyaml_is_used_when_there() -> None:
    import yaml

    assert (yamlsource._compose_c is not None) == yaml.__with_libyaml__


# --- generated documents ------------------------------------------------------------

_SCALARS = [row[0] for row in RESOLUTION if "\n" not in row[0] and row[0] not in _BETTER] + [
    "x y",
    "cam-01",
    "'a: b'",
    '"#"',
    "a # comment",
]
_KEYS = ["a", "b", "cam-01", "22:00", "1", "yes", "true", "null", "2026-01-01", "1.5", '"q"']
_Tree = dict[str, "_Tree"] | list["_Tree"] | str


def _trees() -> st.SearchStrategy[_Tree]:
    leaves = st.sampled_from(_SCALARS)
    return st.recursive(
        leaves,
        lambda inner: (
            st.lists(inner, max_size=4) | st.dictionaries(st.sampled_from(_KEYS), inner, max_size=4)
        ),
        max_leaves=12,
    )


def _block(tree: _Tree, indent: int, flow: set[int]) -> Iterator[str]:
    """Lines of ``tree`` in block style; collections whose id is in ``flow`` (and all
    inside them) in flow style."""
    pad = " " * indent
    items = tree.items() if isinstance(tree, dict) else enumerate(tree)
    for key, value in items:
        lead = f"{pad}{key}:" if isinstance(tree, dict) else f"{pad}-"
        if isinstance(value, str) or id(value) in flow or not value:
            yield f"{lead} {_flow(value)}"
        else:
            yield lead
            yield from _block(value, indent + 2, flow)


def _flow(tree: _Tree) -> str:
    if isinstance(tree, dict):
        return "{" + ", ".join(f"{k}: {_flow(v)}" for k, v in tree.items()) + "}"
    if isinstance(tree, list):
        return "[" + ", ".join(_flow(v) for v in tree) + "]"
    return tree if tree != "" and "#" not in tree else repr(tree)


@pytest.mark.filterwarnings("ignore")
@settings(max_examples=300, deadline=None)
@given(tree=st.dictionaries(st.sampled_from(_KEYS), _trees(), min_size=1), data=st.data())
def test_generated_documents_read_as_before(tree: dict[str, _Tree], data: st.DataObject) -> None:
    collections: list[int] = []

    def walk(node: _Tree) -> None:
        if isinstance(node, dict | list):
            collections.append(id(node))
            for child in node.values() if isinstance(node, dict) else node:
                walk(child)

    for value in tree.values():
        walk(value)
    flow = (
        set(data.draw(st.lists(st.sampled_from(collections), unique=True)))
        if collections
        else set()
    )
    text = "\n".join(_block(tree, 0, flow)) + "\n"
    new, old = _both(text)
    assert new == old, text
