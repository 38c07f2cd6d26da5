"""Fixtures shared by every test package: a fake clock and the database URLs."""

from __future__ import annotations

import os
from datetime import UTC, datetime

import pytest

from scheduler.testing import FakeClock


@pytest.fixture
def clock() -> FakeClock:
    """A fake clock at 2026-01-01 00:00 UTC that moves only when told."""
    return FakeClock(datetime(2026, 1, 1, tzinfo=UTC))


@pytest.fixture
def autojump_clock() -> FakeClock:
    """A fake clock whose waits jump straight to their deadline."""
    return FakeClock(datetime(2026, 1, 1, tzinfo=UTC), autojump=True)


def pg_url() -> str | None:
    """The PostgreSQL URL for contract tests (``BBV_TEST_PG_URL``), if any."""
    return os.environ.get("BBV_TEST_PG_URL") or None
