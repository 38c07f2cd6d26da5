"""The tour modules beside the calendar read no clock and do no I/O of their own.

Checked on the source with ``ast``: no import of time, threading, serial, sockets,
databases or HTTP, and no call that reads the wall clock. (The loader reads files;
it is the one edge here and is not listed.)
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[2] / "scheduler" / "tour"
PURE = [
    "model",
    "fields",
    "compiler",
    "checks",
    "timeline",
    "resume",
    "svg",
    "problems",
    "duration",
    "documents",
    "cron",
    "aptrigger",
]
FORBIDDEN = {
    "time",
    "threading",
    "serial",
    "socket",
    "sqlalchemy",
    "http",
    "urllib",
    "subprocess",
    "asyncio",
    "sqlite3",
    "psycopg",
    "os",
    "pathlib",
}
CLOCK = {"now", "utcnow", "today", "time", "monotonic"}


@pytest.mark.parametrize("name", PURE)
def test_module_is_pure(name: str) -> None:
    tree = ast.parse((PACKAGE / f"{name}.py").read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots = {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            roots = {node.module.split(".")[0]}
        else:
            roots = set()
        assert not roots & FORBIDDEN, f"{name} imports {roots & FORBIDDEN}"
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
            assert node.func.attr not in CLOCK, f"{name} calls .{node.func.attr}()"
