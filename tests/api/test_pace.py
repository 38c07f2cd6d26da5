"""The status pace: turns a fixed gap apart, the far ones refused (a fake clock)."""

from __future__ import annotations

import pytest

from scheduler.api.pace import Pace


def test_requests_at_once_are_spread_a_gap_apart() -> None:
    pace = Pace(per_s=100, max_wait=1.0)
    waits = [pace.turn(10.0) for _ in range(5)]
    assert waits == pytest.approx([0.0, 0.01, 0.02, 0.03, 0.04])


def test_a_request_after_a_quiet_spell_waits_for_nothing() -> None:
    pace = Pace(per_s=100, max_wait=1.0)
    assert pace.turn(10.0) == 0.0
    assert pace.turn(10.005) == pytest.approx(0.005)
    assert pace.turn(11.0) == 0.0


def test_a_turn_too_far_off_is_refused_and_takes_no_turn() -> None:
    pace = Pace(per_s=10, max_wait=0.25)
    assert [pace.turn(0.0) for _ in range(3)] == pytest.approx([0.0, 0.1, 0.2])
    assert pace.turn(0.0) is None  # its turn would be 0.3 s off
    assert pace.turn(0.0) is None
    assert pace.turn(0.1) == pytest.approx(0.2), "the refusals pushed no one back"


@pytest.mark.parametrize(("per_s", "max_wait"), [(0, 1.0), (-5, 1.0), (10, -1.0)])
def test_a_pace_that_cannot_be_kept_is_refused(per_s: float, max_wait: float) -> None:
    with pytest.raises(ValueError, match="a pace needs"):
        Pace(per_s=per_s, max_wait=max_wait)
