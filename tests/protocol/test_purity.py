"""The pure modules import no I/O, time, threading, database or HTTP code.

Checked by reading their source with ``ast`` (importing them would prove nothing:
the import itself would run the code under test). Imports of other ``scheduler``
modules are followed, so purity cannot leak in one module removed. Imports under
``if TYPE_CHECKING:`` are for the type checker only and are not followed.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = ROOT / "scheduler"

FORBIDDEN = {
    "serial",
    "time",
    "threading",
    "socket",
    "sqlalchemy",
    "http",
    # The same things by other roads.
    "_thread",
    "asyncio",
    "selectors",
    "select",
    "subprocess",
    "multiprocessing",
    "sqlite3",
    "psycopg",
    "alembic",
    "urllib",
    "requests",
    "httpx",
    "importlib",
}
# Reading the wall clock through datetime is reading time too.
CLOCK_READS = {"now", "utcnow", "today"}

PURE_MODULES = [
    *sorted(f"scheduler.protocol.{p.stem}" for p in (PACKAGE / "protocol").glob("*.py")),
    "scheduler.bus.pacing",
    "scheduler.bus.lanes",
    "scheduler.tour.calendar",
    "scheduler.tour.compiler",
    "scheduler.tour.checks",
    "scheduler.engine.ownership",
    "scheduler.engine.alarms",
]


def source_of(module: str) -> Path | None:
    base = ROOT.joinpath(*module.split("."))
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _runtime_nodes(tree: ast.AST) -> list[ast.AST]:
    """Every node except those under ``if TYPE_CHECKING:``."""
    out: list[ast.AST] = []
    stack = [tree]
    while stack:
        node = stack.pop()
        out.append(node)
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            stack.extend(node.orelse)
            continue
        stack.extend(ast.iter_child_nodes(node))
    return out


def imports_of(path: Path) -> list[tuple[int, str]]:
    """(line, module) for each runtime import statement, relative ones resolved."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    inside = path.is_relative_to(ROOT)
    package = ".".join(path.relative_to(ROOT).with_suffix("").parts[:-1]) if inside else ""
    found: list[tuple[int, str]] = []
    for node in _runtime_nodes(tree):
        if isinstance(node, ast.Import):
            found.extend((node.lineno, alias.name) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1])
                name = f"{base}.{node.module}" if node.module else base
            else:
                name = node.module or ""
            found.append((node.lineno, name))
            # "from scheduler import clock" names a module, not an attribute.
            found.extend((node.lineno, f"{name}.{alias.name}") for alias in node.names)
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Name)
            and node.func.id == "__import__"
        ):
            found.append((node.lineno, "importlib"))
    return found


def clock_reads_of(path: Path) -> list[int]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    lines = []
    for node in _runtime_nodes(tree):
        if (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute)
            and node.func.attr in CLOCK_READS
            and isinstance(node.func.value, ast.Name | ast.Attribute)
            and (getattr(node.func.value, "id", None) or getattr(node.func.value, "attr", ""))
            in ("datetime", "date")
        ):
            lines.append(node.lineno)
    return lines


def violations(module: str) -> list[str]:
    """Every forbidden import reachable from ``module`` through scheduler modules."""
    problems: list[str] = []
    seen: set[str] = set()
    todo: list[tuple[str, tuple[str, ...]]] = [(module, (module,))]
    while todo:
        current, chain = todo.pop()
        if current in seen:
            continue
        seen.add(current)
        path = source_of(current)
        if path is None:
            continue
        where = " -> ".join(chain)
        for line in clock_reads_of(path):
            problems.append(f"{where} ({path.name}:{line}) reads the wall clock")
        for line, name in imports_of(path):
            top = name.split(".")[0]
            if top in FORBIDDEN:
                problems.append(f"{where} ({path.name}:{line}) imports {name}")
            elif top == "scheduler" and source_of(name) is not None:
                todo.append((name, (*chain, name)))
    return problems


@pytest.mark.parametrize("module", PURE_MODULES)
def test_pure_module_imports_no_io(module: str) -> None:
    assert source_of(module) is not None, f"{module} is listed as pure but is not there"
    assert violations(module) == []


def test_the_checker_catches_what_it_is_for(tmp_path: Path) -> None:
    # The check itself must be able to fail, or the test above proves nothing.
    sample = tmp_path / "sample.py"
    sample.write_text(
        "import os\n"
        "from time import monotonic\n"
        "import serial.tools\n"
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n"
        "    import threading\n"
        "x = __import__('socket')\n"
        "import datetime\n"
        "y = datetime.datetime.now()\n",
        encoding="utf-8",
    )
    names = {name.split(".")[0] for _, name in imports_of(sample)}
    assert {"time", "serial", "importlib"} <= names
    assert "threading" not in names
    assert clock_reads_of(sample) == [9]
