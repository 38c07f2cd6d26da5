"""``bbv tour``: the tour command group.

File commands (``validate``, ``preview``) are registered here; database commands
(``apply``, ``list``, ``show``, ...) by :mod:`scheduler.cli.store`.
"""

from __future__ import annotations

import argparse

from scheduler.cli import store


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    tour = sub.add_parser(
        "tour",
        help="validate, preview and manage tours",
        description="Validate and preview tour files; apply them to the database and manage them.",
    )
    tsub = tour.add_subparsers(dest="tour_command", metavar="SUBCOMMAND", required=True)
    register_file_commands(tsub)
    store.register_tour_commands(tsub)


def register_file_commands(tsub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """``tour validate`` and ``tour preview``."""
