"""PURE: how a site's lines changed between two versions of it, bus by bus.

A bus's arbiter is built for its line (port, framing, spacing) and knows the
addresses on it, so a change to any of these is taken by stopping the bus on the
old line and opening it again on the new one; everything else of a camera (presets,
outputs, limits) is read live and needs nothing. :func:`bus_changes` says which
buses that concerns; the engine carries it out (``Engine.reload``).
"""

from __future__ import annotations

from dataclasses import dataclass

from scheduler.tour.model import Site


@dataclass(frozen=True)
class BusChanges:
    """Buses new in the site, gone from it, and kept but changed (line or addresses)."""

    added: frozenset[str] = frozenset()
    removed: frozenset[str] = frozenset()
    changed: frozenset[str] = frozenset()
    #: of the changed ones, those whose port is another (their lease moves with them)
    moved: frozenset[str] = frozenset()

    @property
    def touched(self) -> frozenset[str]:
        return self.added | self.removed | self.changed

    def __bool__(self) -> bool:
        return bool(self.touched)

    def describe(self) -> str:
        parts = [
            *(f"bus {n} added" for n in sorted(self.added)),
            *(f"bus {n} removed" for n in sorted(self.removed)),
            *(
                f"bus {n} {'moved to another port' if n in self.moved else 'changed'}"
                for n in sorted(self.changed)
            ),
        ]
        return ", ".join(parts)


def _on_bus(site: Site, bus: str) -> dict[str, int]:
    return {name: cam.address for name, cam in site.cameras.items() if cam.bus == bus}


def bus_changes(old: Site, new: Site) -> BusChanges:
    """Which buses must be reopened to go from ``old`` to ``new``."""
    kept = old.buses.keys() & new.buses.keys()
    changed = frozenset(
        name
        for name in kept
        if old.buses[name] != new.buses[name] or _on_bus(old, name) != _on_bus(new, name)
    )
    return BusChanges(
        added=frozenset(new.buses.keys() - old.buses.keys()),
        removed=frozenset(old.buses.keys() - new.buses.keys()),
        changed=changed,
        moved=frozenset(n for n in changed if old.buses[n].port != new.buses[n].port),
    )
