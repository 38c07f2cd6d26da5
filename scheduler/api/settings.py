"""What the API's child process is told at start that is not the target's: the live
stream's pace and where the console's and the docs page's files are.

Light on purpose: the engine reads it when it starts the child (:mod:`.server`)
without importing the web framework.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

LIVE_POLL_S = 0.5  # how often /live looks at the shared snapshot
LIVE_HEARTBEAT_S = 15.0  # a comment line, so that proxies and browsers keep the stream


def console_dir() -> Path | None:
    """``scheduler/console/static`` as installed (package data), if the console is there."""
    folder = resources.files("scheduler").joinpath("console", "static")
    if not folder.is_dir():
        return None
    return Path(str(folder))


def docs_assets_dir() -> Path | None:
    """Swagger UI's files, vendored by the ``fastapi-offline`` package: the docs page
    works on a site network with no way out."""
    try:
        folder = resources.files("fastapi_offline").joinpath("static")
    except ModuleNotFoundError:
        return None
    return Path(str(folder)) if folder.is_dir() else None
