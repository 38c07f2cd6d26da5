"""The operator console: a page the engine serves at ``/console/`` (``static/``).

Plain HTML, CSS and JavaScript, nothing fetched from elsewhere, so it works on a site
network with no internet. It reads ``GET /status`` (live over ``GET /live``, or polled
when that fails), ``GET /timeline.svg`` and ``GET /log``, and drives the cameras through
``POST /control``, ``/hold``, ``/release``, ``/pause`` and ``/resume``; docs/console.md
says what it shows and how it logs in.
"""

from __future__ import annotations

from importlib.resources import files
from importlib.resources.abc import Traversable

__all__ = ["static_files"]


def static_files() -> Traversable:
    """The directory of the page and its assets, inside the installed package."""
    return files(__name__) / "static"
