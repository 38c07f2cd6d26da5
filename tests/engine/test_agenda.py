"""The agenda: one live entry per runner, soonest first, superseded entries skipped."""

from __future__ import annotations

from dataclasses import dataclass

from scheduler.engine.agenda import Agenda


@dataclass(eq=False)
class Item:
    name: str
    agenda_seq: int = 0


def test_entries_come_soonest_first_and_only_when_due() -> None:
    agenda: Agenda[Item] = Agenda()
    a, b, c = Item("a"), Item("b"), Item("c")
    agenda.put(b, 2.0)
    agenda.put(a, 1.0)
    agenda.put(c, 5.0)
    assert [(at, i.name) for at, i in agenda.due(3.0)] == [(1.0, "a"), (2.0, "b")]
    assert agenda.next_at() == 5.0


def test_putting_again_supersedes_the_earlier_entry() -> None:
    agenda: Agenda[Item] = Agenda()
    a = Item("a")
    agenda.put(a, 1.0)
    agenda.put(a, 4.0)
    assert agenda.next_at() == 4.0, "the 1.0 entry is dead"
    assert [at for at, _ in agenda.due(10.0)] == [4.0]


def test_never_takes_an_item_off() -> None:
    agenda: Agenda[Item] = Agenda()
    a = Item("a")
    agenda.put(a, 1.0)
    agenda.put(a, None)
    assert agenda.next_at() is None
    assert list(agenda.due(10.0)) == []


def test_an_entry_put_while_taking_due_ones_comes_in_the_same_pass() -> None:
    # A runner fed and put on again for now is looked at again in the same tick.
    agenda: Agenda[Item] = Agenda()
    a, b = Item("a"), Item("b")
    agenda.put(a, 1.0)
    agenda.put(b, 3.0)
    seen = []
    for at, item in agenda.due(2.0):
        seen.append((at, item.name))
        if item is a and len(seen) == 1:
            agenda.put(a, 1.5)
    assert seen == [(1.0, "a"), (1.5, "a")]


def test_put_back_keeps_an_entry_live() -> None:
    agenda: Agenda[Item] = Agenda()
    a = Item("a")
    agenda.put(a, 3.0)
    taken = list(agenda.due(3.0))
    assert agenda.next_at() is None
    agenda.put_back(a, taken[0][0])
    assert agenda.next_at() == 3.0
