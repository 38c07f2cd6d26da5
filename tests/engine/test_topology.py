"""Which buses a site change reopens: a table of site edits and what each touches."""

from __future__ import annotations

import pytest

from scheduler.engine.topology import BusChanges, bus_changes
from scheduler.tour.loader import load_texts
from scheduler.tour.model import Site

SITE = """\
site:
  name: s
  timezone: UTC
  location: {latitude: 51.5, longitude: 0.0}
  buses:
    main: {port: "socket://10.0.0.5:4001"}
    yard: {port: "sim://yard"}
  cameras:
    gate: {address: 1, bus: main, home: 1}
    quay: {address: 2, bus: main}
    shed: {address: 1, bus: yard}
"""


def site_of(text: str) -> Site:
    return load_texts({"site.yaml": text}).site


@pytest.mark.parametrize(
    ("edit", "want"),
    [
        ((), BusChanges()),  # nothing: no bus is touched
        (("home: 1}", "home: 4}"), BusChanges()),  # a home preset is read live
        (
            ('"socket://10.0.0.5:4001"', '"socket://10.0.0.6:4001"'),
            BusChanges(changed=frozenset({"main"}), moved=frozenset({"main"})),
        ),  # a new device server: the lease moves with the line
        (
            ('port: "socket://10.0.0.5:4001"}', 'port: "socket://10.0.0.5:4001", baud: 4800}'),
            BusChanges(changed=frozenset({"main"})),
        ),  # another speed on the same port: reopened, the lease stays
        (
            ("quay: {address: 2, bus: main}", "quay: {address: 3, bus: main}"),
            BusChanges(changed=frozenset({"main"})),
        ),  # an address changed: the arbiter knows its addresses
        (
            ("quay: {address: 2, bus: main}", "quay: {address: 2, bus: yard}"),
            BusChanges(changed=frozenset({"main", "yard"})),
        ),  # a camera moved between buses: both reopened
        (
            (
                '    yard: {port: "sim://yard"}\n',
                '    yard: {port: "sim://yard"}\n    dock: {port: "sim://dock"}\n',
            ),
            BusChanges(added=frozenset({"dock"})),
        ),  # a new bus with no camera yet
    ],
)
def test_bus_changes(edit: tuple[str, str] | tuple[()], want: BusChanges) -> None:
    new = SITE.replace(*edit) if edit else SITE
    assert new != SITE or not edit, "the edit applies"
    assert bus_changes(site_of(SITE), site_of(new)) == want


def test_a_removed_bus_is_named_and_described() -> None:
    new = SITE.replace('    yard: {port: "sim://yard"}\n', "").replace(
        "shed: {address: 1, bus: yard}", "shed: {address: 3, bus: main}"
    )
    changes = bus_changes(site_of(SITE), site_of(new))
    assert changes.removed == {"yard"} and changes.changed == {"main"}
    assert changes.describe() == "bus yard removed, bus main changed"
