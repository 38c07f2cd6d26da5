"""Simulated RX457/RX557 receivers on a simulated line.

``receiver`` is one receiver (``head`` its physical model), ``line`` many on one wire
plus the registry of named lines, ``protocol_sim`` the pyserial handler for
``sim://NAME?addresses=1-96`` URLs, ``serve`` the pty / TCP server behind
``bbv simulate``, ``tap`` the read-only copy of a served line's bytes for monitors,
``rfc2217`` an RFC 2217 device server in front of a line,
``addresses`` the ``1-8,12`` address-set syntax.
"""

from scheduler.sim.addresses import format_addresses, parse_addresses
from scheduler.sim.head import Pose
from scheduler.sim.line import LineStats, Reception, SimLine, TraceEvent, get_line, reset_lines
from scheduler.sim.receiver import Effect, Ignored, Receiver, ReceiverState

__all__ = [
    "Effect",
    "Ignored",
    "LineStats",
    "Pose",
    "Receiver",
    "ReceiverState",
    "Reception",
    "SimLine",
    "TraceEvent",
    "format_addresses",
    "get_line",
    "parse_addresses",
    "reset_lines",
]
