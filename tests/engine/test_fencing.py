"""The fence rules as a table: a lease check's answer and the bus's fence -> an action."""

from __future__ import annotations

import pytest

from scheduler.bus.lease import LeaseState
from scheduler.engine.fencing import LeaseAction, lease_action


@pytest.mark.parametrize(
    ("state", "fenced", "action", "why"),
    [
        (LeaseState.LOST, False, LeaseAction.HALT, "another engine drives the line"),
        (LeaseState.LOST, True, LeaseAction.HALT, "fenced or not: it is theirs now"),
        (LeaseState.HELD, False, LeaseAction.NOTE, "still ours: drive on"),
        (LeaseState.HELD, True, LeaseAction.LIFT, "ours again: reopen and resume"),
        (LeaseState.CONTESTED, False, LeaseAction.FENCE, "a standby may take the bus"),
        (LeaseState.CONTESTED, True, LeaseAction.STAY, "fenced until the lease checks"),
        (LeaseState.UNCERTAIN, False, LeaseAction.NOTE, "no standby: drive on"),
        (LeaseState.UNCERTAIN, True, LeaseAction.STAY, "a fence lifts only on HELD"),
    ],
)
def test_lease_action(state: LeaseState, fenced: bool, action: LeaseAction, why: str) -> None:
    assert lease_action(state, fenced=fenced) is action, why
