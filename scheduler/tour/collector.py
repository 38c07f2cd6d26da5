"""The cyclic garbage collector, paused while tour files are read and checked.

Reading builds objects that all live on (nodes, dicts, marks, models) and are freed
by reference counting, not by the collector; but every 700 allocations wake it, and
its full passes walk everything alive, so a load pays for them again and again. For
5,000 tours (process time, libyaml): composing 1.4 s with the collector on and
0.5 s with it paused, the whole load without the calendar 4.2 s and 1.4 s. What a
load leaves in cycles is collected on the next pass once the collector runs again.

``bbv tour preview`` runs paused from start to end: its plans are freed before the
collector runs again. A compile alone is not paused: a plan is a few columns of ints
a camera (scheduler.tour.compiler.CameraRows), which gives the collector next to
nothing to walk (the bench day compiles in 0.095 s with it on or off). Its merged
rows, 920,000 tuples of ints for that day, are built only when asked for; when they
were what a compile built, passes along the way cost it 0.06 s of 0.35 s, and the
collector's first pass over them once back on took 0.2-0.6 s.
"""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["collector_paused"]


@contextmanager
def collector_paused() -> Iterator[None]:
    """No cyclic collection inside (nested or not); as it was, after."""
    was_on = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_on:
            gc.enable()
