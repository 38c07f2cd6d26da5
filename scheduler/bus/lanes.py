"""Priority lanes of a telemetry line (pure: no I/O).

A lower value is served first. Within a lane the arbiter serves the earliest deadline
first, so a stop waits behind at most the frame already on the wire.
"""

from __future__ import annotations

import enum


class Lane(enum.IntEnum):
    SAFETY = 0  # stops, relay OFFs from the watchdog, shutdown
    MANUAL = 1  # an operator at a keyboard or the control API
    SCHEDULED = 2  # tours and maintenance jobs
    BACKGROUND = 3  # refreshes, position polls, anything that can wait
