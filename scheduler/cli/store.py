"""``bbv db`` and the database commands of ``bbv tour`` (being built)."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``bbv db`` to ``sub``."""


def register_tour_commands(tsub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``apply``, ``list``, ``show``, ... to the ``bbv tour`` group."""
