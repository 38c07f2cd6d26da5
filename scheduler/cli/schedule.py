"""``bbv schedule``: the next occurrences of every tour and job (being built)."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``bbv schedule`` to ``sub``."""
