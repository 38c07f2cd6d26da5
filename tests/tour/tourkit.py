"""A small site and helpers shared by the tour tests (not a test module)."""

from __future__ import annotations

import json
from collections.abc import Mapping
from datetime import UTC, datetime
from typing import Any

import pytest

from scheduler.errors import ValidationError
from scheduler.tour.loader import load_texts
from scheduler.tour.model import Bundle

# A Monday in winter (GMT): dusk about 16:40, dawn about 07:30 at this latitude.
NOW = datetime(2026, 1, 5, 12, 0, tzinfo=UTC)

SITE = """\
site:
  name: test-site
  timezone: Europe/London
  location: {latitude: 51.5, longitude: -0.12}
  buses:
    main: {port: "loop://"}
  cameras:
    gate: {address: 1, home: 1, wash_preset: 9}
    yard: {address: 2, home: 2, transit: 1s}
    dock: {address: 3, aux: [lights, wiper]}
"""

NIGHT = {"window": {"from": "22:00", "to": "06:00"}}


def tours_text(tours: Mapping[str, Any], section: str = "tours") -> str:
    """YAML text (JSON is YAML) with one section of definitions."""
    return json.dumps({section: dict(tours)}, indent=2)


def load(files: Mapping[str, str], *, now: datetime | None = None) -> Bundle:
    return load_texts({"site.yaml": SITE, **files}, now=now)


def problems(files: Mapping[str, str], *, now: datetime | None = None) -> list[str]:
    """Every problem line; fails the test if the files are valid."""
    with pytest.raises(ValidationError) as caught:
        load(files, now=now)
    return caught.value.problems


def without_place(line: str) -> str:
    """``file:line:col: path: message`` -> ``path: message``."""
    parts = line.split(": ", 1)
    head = parts[0].split(":")
    if len(parts) == 2 and len(head) == 3 and head[1].isdigit() and head[2].isdigit():
        return parts[1]
    return line
