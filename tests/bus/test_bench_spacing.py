"""The bus bench's account of short reader gaps: late delivery or writes too close."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import pytest

from scheduler.protocol import Frame, GotoPreset, encode

FT = 80 / 9600


@pytest.fixture(scope="module")
def bench() -> ModuleType:
    path = Path(__file__).resolve().parents[2] / "bench" / "bus.py"
    spec = importlib.util.spec_from_file_location("bench_bus", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def _frames(count: int) -> list[Frame]:
    return [encode(1 + i, GotoPreset(1)) for i in range(count)]


def test_a_late_first_frame_is_delivery_jitter(bench: ModuleType) -> None:
    # Writes exactly a frame time apart; frame 1 reaches the reader 4 ms late.
    writes = [(i * FT, i * FT + 0.00005) for i in range(4)]
    arrive = [w[1] + 0.0001 for w in writes]
    arrive[1] += 0.004
    seen = list(zip(arrive, _frames(4), strict=True))
    delivery = {i: (arrive[i] - writes[i][1]) * 1e3 for i in range(4)}
    gaps = bench._short_reader_gaps([0, 1, 2, 3], seen, writes, delivery, FT)
    # Only 1 -> 2 looks short (about 0.52 frame time); 0 -> 1 looks long.
    assert (gaps["count"], gaps["late_delivery"], gaps["writes_too_close"]) == (1, 1, 0)
    assert gaps["late_delivery_ms"]["max"] == pytest.approx(4.0)


def test_writes_too_close_are_counted_as_such(bench: ModuleType) -> None:
    starts = [0.0, FT, 1.5 * FT, 2.5 * FT]  # the third write only half a frame after
    writes = [(t, t + 0.00005) for t in starts]
    seen = list(zip([w[1] for w in writes], _frames(4), strict=True))
    delivery = dict.fromkeys(range(4), 0.0)
    gaps = bench._short_reader_gaps([0, 1, 2, 3], seen, writes, delivery, FT)
    assert (gaps["count"], gaps["late_delivery"], gaps["writes_too_close"]) == (1, 0, 1)
    assert gaps["write_spacing_of_those"] == [pytest.approx(0.5)]
