"""The shift-quality figures of a 1-2 upshift (hil/shift_quality.py) on series whose answers are known."""

from __future__ import annotations

import numpy as np
import pytest

from clutch_gateway.hil.shift_quality import shift_quality

COMMAND = 7.5


def _shift(*, locks: bool = True, flare: float = 0.0) -> tuple[np.ndarray, ...]:
    """1st gear (ratio 1.55) to direct over 7.8-8.2 s at 100 rad/s output; the output torque
    falls from 500 to 300 N m by 7.7 s and is back by 7.8 s (2000 N m/s each way)."""
    t = np.round(np.arange(7.0, 9.0, 1e-3), 6)
    w_o = np.full_like(t, 100.0)
    ratio = np.interp(t, [7.8, 8.2], [1.55, 1.0]) if locks else np.full_like(t, 1.55)
    w_t = ratio * w_o
    w_t[(t >= 7.79) & (t < 7.80)] += flare
    torque = np.interp(t, [7.5, 7.6, 7.7, 7.8], [500.0, 500.0, 300.0, 500.0])
    return t, w_t, w_o, torque


def test_a_completed_shift_has_its_inertia_phase_dip_rate_and_flare() -> None:
    q = shift_quality(*_shift(flare=5.0), COMMAND)
    # Progress (7.8 s -> 8.2 s, 0 -> 1) reaches 5 % at 7.82 s and 98 % at 8.192 s.
    assert q.inertia_start == pytest.approx(7.82, abs=1.5e-3)
    assert q.slip_end == pytest.approx(8.192, abs=1.5e-3)
    assert q.duration == pytest.approx(0.372, abs=3e-3)
    assert q.torque_before == pytest.approx(500.0)
    assert q.torque_dip == pytest.approx(0.4, abs=1e-9)
    assert q.torque_rate == pytest.approx(2000.0, rel=1e-6)
    assert q.flare == pytest.approx(5.0)


def test_a_shift_whose_oncoming_clutch_never_locks_has_no_duration() -> None:
    q = shift_quality(*_shift(locks=False), COMMAND)
    assert q.inertia_start is None and q.slip_end is None and q.duration is None
    # The whole rest of the run is the torque phase then.
    assert q.torque_dip == pytest.approx(0.4, abs=1e-9)
    assert q.flare == 0.0


def test_series_must_match_and_the_vehicle_must_move_before_the_command() -> None:
    t, w_t, w_o, torque = _shift()
    with pytest.raises(ValueError, match="samples"):
        shift_quality(t, w_t[:-1], w_o, torque, COMMAND)
    with pytest.raises(ValueError, match="must move"):
        shift_quality(t, w_t, np.zeros_like(w_o), torque, COMMAND)
