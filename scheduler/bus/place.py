"""Where a bus's relays are: its site and its line, as the relay journal keys them.

One database may hold several sites, and two of them may each have a bus called
``main`` on a line of its own. A relay is a place on a wire (line, address, aux), so
the journal keys its entries, and ``bus_lines`` its rows, by the line in the one
spelling its lease is keyed by (:func:`scheduler.bus.lease.line_key`), symlinks left
as the site names them (``/dev/ttyUSB0`` may be another adapter after a reboot, and an
entry must not follow the number to another line), and by the site whose engine wrote
them: an engine reads and closes its own site's entries on its own lines, never
another's, even when another site's line has the same spelling (two site networks
each with a device server at ``192.168.1.50:4001``, one database). The bus's name is
kept for people.
"""

from __future__ import annotations

from dataclasses import dataclass

from scheduler.bus.lease import line_key

__all__ = ["BusPlace"]


@dataclass(frozen=True, slots=True, order=True)
class BusPlace:
    """A site's bus on its line (``line``: its port's
    :func:`~scheduler.bus.lease.line_key`, symlinks not resolved)."""

    site: str
    line: str
    bus: str

    @classmethod
    def of(cls, site: str, bus: str, port: str) -> BusPlace:
        """The place of bus ``bus`` of site ``site``, driven on ``port``."""
        return cls(site, line_key(port, resolve=False), bus)

    def __str__(self) -> str:
        return f"{self.bus} ({self.line}) of site {self.site}"
