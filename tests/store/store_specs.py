"""Definitions built by hand, shaped like the tour loader's documents."""

from __future__ import annotations

from scheduler.store.records import Spec


def tour(name: str, *cameras: str, dwell: str = "10s", **extra: object) -> Spec:
    """A tour definition built by hand, shaped like the loader's documents."""
    document = {
        "name": name,
        "cameras": list(cameras),
        "schedule": {"window": {"from": "22:00", "to": "06:00"}},
        "steps": [{"goto": 1, "dwell": dwell}, {"goto": 2, "dwell": dwell}],
        **extra,
    }
    return Spec("tour", name, document, list(cameras), "22:00-06:00")


def site(name: str = "harbour", cameras: dict[str, int] | None = None) -> Spec:
    """A site definition with one bus and cameras at the given addresses."""
    cams = cameras if cameras is not None else {"gate": 1, "quay": 2}
    document = {
        "name": name,
        "timezone": "Europe/London",
        "location": {"latitude": 51.5, "longitude": -0.12, "elevation": None},
        "buses": {"main": {"port": "sim://main", "baud": 9600}},
        "cameras": {cam: {"address": address, "bus": "main"} for cam, address in cams.items()},
    }
    return Spec("site", name, document, list(cams), "")
