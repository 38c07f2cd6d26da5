"""PURE: a short, readable diff of two JSON documents, one line per changed field.

::

    ~ steps[1].dwell: "10s" -> "15s"
    + steps[3]: {"preset": 4, "dwell": "20s"}
    - jitter: "2s"

Paths use ``.key`` and ``[index]``; list items are matched by content first
(``difflib``), so inserting a step shows one ``+`` rather than every later step as
changed. Values compare as canonical JSON, so ``1``, ``1.0`` and ``true`` differ.
"""

from __future__ import annotations

import difflib
import json
from collections.abc import Iterator
from typing import Any

VALUE_WIDTH = 60


def canonical(value: Any) -> str:
    """The JSON text two equal documents share (keys sorted, no spaces)."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=False)


def same(a: Any, b: Any) -> bool:
    return canonical(a) == canonical(b)


def render(value: Any, width: int = VALUE_WIDTH) -> str:
    text = json.dumps(value, sort_keys=True, ensure_ascii=False)
    return text if len(text) <= width else text[: width - 3] + "..."


def diff_documents(old: Any, new: Any, *, limit: int = 8) -> list[str]:
    """At most ``limit`` lines (the last says how many more there were)."""
    lines = list(_walk(old, new, ""))
    if len(lines) > limit:
        hidden = len(lines) - (limit - 1)
        lines = [*lines[: limit - 1], f"... and {hidden} more"]
    return lines


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _walk(old: Any, new: Any, path: str) -> Iterator[str]:
    if same(old, new):
        return
    if isinstance(old, dict) and isinstance(new, dict):
        for key in new:
            where = _join(path, str(key))
            if key not in old:
                yield f"+ {where}: {render(new[key])}"
            else:
                yield from _walk(old[key], new[key], where)
        for key in old:
            if key not in new:
                yield f"- {_join(path, str(key))}: {render(old[key])}"
    elif isinstance(old, list) and isinstance(new, list):
        yield from _walk_list(old, new, path)
    else:
        yield f"~ {path or '(document)'}: {render(old)} -> {render(new)}"


def _walk_list(old: list[Any], new: list[Any], path: str) -> Iterator[str]:
    matcher = difflib.SequenceMatcher(
        a=[canonical(item) for item in old], b=[canonical(item) for item in new], autojunk=False
    )
    for op, a0, a1, b0, b1 in matcher.get_opcodes():
        if op == "equal":
            continue
        if op == "replace" and a1 - a0 == b1 - b0:
            for offset in range(a1 - a0):
                yield from _walk(old[a0 + offset], new[b0 + offset], f"{path}[{b0 + offset}]")
            continue
        for index in range(a0, a1):
            yield f"- {path}[{index}]: {render(old[index])}"
        for index in range(b0, b1):
            yield f"+ {path}[{index}]: {render(new[index])}"
