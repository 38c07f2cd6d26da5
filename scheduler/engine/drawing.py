"""A day's timeline picture, drawn in a process of its own.

A day of 96 cameras walking a 32-preset tour is 460,000 commands: seconds of CPU to
compile and draw. Drawn on a thread of the engine's process it held the tours' frames
back (the interpreter's lock, and the collector's passes over everything the drawing
keeps alive): in one run of ``bench/console.py --seconds 20`` (96 cameras at a 1.5 s
dwell, a 2-core VM) the scheduled lateness p99 was 379 ms while drawing on a
thread, 11.6 ms drawing in a process of its own, 1.7 ms quiet. So :func:`draw_apart` runs
:func:`draw_day` in ``python -m scheduler.engine.drawing``: a new interpreter, niced
behind the engine, given the definitions and the day as a pickle on its stdin and
answering the SVG on its stdout. It is a plain subprocess, not multiprocessing: that
would import the caller's ``__main__`` again in the child.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import subprocess
import sys
from datetime import UTC, date, datetime, time, timedelta

from scheduler.errors import EngineError
from scheduler.tour.collector import collector_paused
from scheduler.tour.model import Bundle, Site
from scheduler.tour.svg import render_svg
from scheduler.tour.timeline import plans

__all__ = ["DRAW_TIMEOUT_S", "day_span", "draw_apart", "draw_day"]

#: how long a drawing may take in its own process (the bench day takes about 8 s)
DRAW_TIMEOUT_S = 120.0


def day_span(day: date, site: Site) -> tuple[datetime, datetime]:
    """The local day ``day`` of ``site`` as UTC instants, midnight to midnight."""
    zone = site.zone
    start = datetime.combine(day, time(0), tzinfo=zone).astimezone(UTC)
    end = datetime.combine(day + timedelta(days=1), time(0), tzinfo=zone).astimezone(UTC)
    return start, end


def draw_day(bundle: Bundle, day: date) -> str:
    """The picture of ``day`` for ``bundle``, without a now line (in this process)."""
    start, end = day_span(day, bundle.site)
    # Plans are rows of ints the cyclic collector need not scan (see collector.py).
    with collector_paused():
        return render_svg(bundle, plans(bundle, start, end), start, end)


def draw_apart(bundle: Bundle, day: date, *, timeout_s: float = DRAW_TIMEOUT_S) -> str:
    """:func:`draw_day` in a process of its own: the caller spends nothing but the
    wait (without the interpreter's lock) and the picture's text."""
    try:
        done = subprocess.run(
            [sys.executable, "-m", __name__],
            input=pickle.dumps((bundle, day)),
            capture_output=True,
            timeout=timeout_s,
            check=False,
        )
    except subprocess.TimeoutExpired:
        raise EngineError(f"the timeline of {day} was not drawn within {timeout_s:g} s") from None
    except OSError as err:
        raise EngineError(f"the timeline of {day} was not drawn: {err}") from err
    if done.returncode != 0:
        lines = done.stderr.decode(errors="replace").strip().splitlines() or ["no message"]
        raise EngineError(
            f"the timeline of {day} was not drawn (exit {done.returncode}): {lines[-1]}"
        )
    return done.stdout.decode()


def main() -> int:
    """The child's side: (bundle, day) pickled on stdin, the SVG on stdout."""
    # Behind the engine for the CPU: on a small host the drawing has a core to itself
    # only when the engine does not want it.
    with contextlib.suppress(OSError):
        os.nice(10)
    # The pickle comes from the engine that started this process, and from nothing else.
    bundle, day = pickle.loads(sys.stdin.buffer.read())
    sys.stdout.buffer.write(draw_day(bundle, day).encode())
    return 0


if __name__ == "__main__":
    sys.exit(main())
