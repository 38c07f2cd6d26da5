"""PURE: what the engine does with a bus when its lease is checked (the fence rules).

A lease check answers HELD, UNCERTAIN (the lease store is out of reach and no standby
was waiting), CONTESTED (out of reach, and a standby was waiting: it may take the bus)
or LOST (another engine holds it). Together with whether the bus is fenced now, that
decides one :class:`LeaseAction`::

    state        not fenced          fenced
    LOST         HALT                HALT         another engine drives the line
    HELD         NOTE                LIFT         ours again: reopen, make safe, resume
    CONTESTED    FENCE               STAY         stop the bus until the lease is ours
    UNCERTAIN    NOTE                STAY         no standby: drive on while it is away

The engine carries the action out (:meth:`scheduler.engine.runtime.Engine.check_leases`).
"""

from __future__ import annotations

import enum

from scheduler.bus.lease import LeaseState

__all__ = ["LeaseAction", "lease_action"]


class LeaseAction(enum.Enum):
    HALT = "halt"  # stop the engine, sending nothing more
    LIFT = "lift"  # lift the fence
    FENCE = "fence"  # fence the bus
    STAY = "stay"  # stay fenced
    NOTE = "note"  # drive on; note the state (and say so if it changed)


def lease_action(state: LeaseState, *, fenced: bool) -> LeaseAction:
    """The action for a bus whose lease check answered ``state`` (see the table)."""
    if state is LeaseState.LOST:
        return LeaseAction.HALT
    if state is LeaseState.HELD:
        return LeaseAction.LIFT if fenced else LeaseAction.NOTE
    if fenced:
        return LeaseAction.STAY
    return LeaseAction.FENCE if state is LeaseState.CONTESTED else LeaseAction.NOTE
