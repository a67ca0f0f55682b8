"""The UKF's consistency supervisor on its own: NIS window, rollback point, fallback and recovery.

A two-state model stands in for the UKF's: ``propagate`` adds ``dt * current`` to the
measured state 0, so that a replay from the rollback point is easy to follow.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from clutch_gateway.gateway.estimators.base import Status
from clutch_gateway.gateway.estimators.monitor import NisMonitor, RepeatCounter
from clutch_gateway.gateway.estimators.supervisor import ConsistencySupervisor, Mode

WINDOW = 5
#: An innovation whose NIS (variance 1) is above the one-sample clip (6.63 at 0.99).
BAD = 10.0


def propagate(m: np.ndarray, dt: float, current: float) -> np.ndarray:
    out = m.copy()
    out[:, 0] += dt * current
    return out


def _supervisor(frozen_after: int = 3) -> ConsistencySupervisor:
    s = ConsistencySupervisor(NisMonitor(WINDOW, 0.99), RepeatCounter(frozen_after), 0.0, 0, np.zeros(2))
    s.converged()
    return s


def _x(v: float) -> np.ndarray:
    return np.array([v, 0.0])


def test_it_starts_unsettled_and_alarms_only_once_the_filter_has_converged() -> None:
    s = ConsistencySupervisor(NisMonitor(WINDOW, 0.99), RepeatCounter(3), 0.0, 0, np.zeros(2))
    assert s.mode is Mode.STARTING and s.status(False) is Status.INIT
    assert not any(s.watch(BAD, 1.0, _x(k), 0.0, 1e-3, True, False) for k in range(3 * WINDOW))
    s.converged()
    assert s.mode is Mode.FILTER and s.status(False) is Status.OK and s.status(True) is Status.DEGRADED
    assert [s.watch(BAD, 1.0, _x(0.0), 0.0, 1e-3, True, False) for _ in range(3)] == [False, False, True]


def test_the_model_error_is_allowed_on_top_of_the_filters_variance() -> None:
    s = ConsistencySupervisor(NisMonitor(WINDOW, 0.99), RepeatCounter(3), 99.0, 0, np.zeros(2))
    assert s.nis(BAD, 1.0) == pytest.approx(1.0)


def test_the_fallback_starts_from_the_last_consistent_state_and_replays_the_ticks_since() -> None:
    s = _supervisor()
    for k in range(4):
        assert not s.watch(0.1, 2.0, _x(float(k)), 0.0, 1e-3, True, False)
    # The fault: each tick pulls the filter away; the window needs three to alarm.
    alarms = [s.watch(BAD, 1.0, _x(50.0 + k), 1.0, 0.1, True, False) for k in range(3)]
    assert alarms == [False, False, True]
    s.enter_fallback(propagate, 0.5)
    assert s.mode is Mode.FALLBACK and s.status(False) is Status.OK  # the estimator reports the model
    # From x = 3 (the last consistent tick), three ticks of current 1 over 0.1 s.
    assert s.model_state[0] == pytest.approx([3.3, 0.0])
    assert s.fallback_variance == 2.0, "judged with the variance of the last consistent state"
    assert s.monitor.samples == 0


def test_before_the_first_update_the_fallback_judges_with_the_measurement_noise() -> None:
    s = _supervisor()
    s.enter_fallback(propagate, 0.5)
    assert s.fallback_variance == 0.5 and s.model_state[0] == pytest.approx([0.0, 0.0])


def test_the_filter_restarts_after_a_whole_window_that_agrees_with_the_model() -> None:
    s = _supervisor()
    s.enter_fallback(propagate, 1.0)
    assert s.fallback_step(propagate, 2.0, 0.5, None, False) == (None, False)
    assert s.model_state[0][0] == 1.0, "the model runs on without a measurement"
    steps = [s.fallback_step(propagate, 0.0, 1e-3, 1.0 + 0.1, False) for _ in range(WINDOW)]
    assert [y for y, _ in steps] == pytest.approx([0.1] * WINDOW)
    assert [ok for _, ok in steps] == [False] * (WINDOW - 1) + [True]


def test_a_frozen_or_inconsistent_measurement_keeps_the_fallback() -> None:
    for z, frozen in ((0.0, True), (BAD, False)):
        s = _supervisor()
        s.enter_fallback(propagate, 1.0)
        assert not any(s.fallback_step(propagate, 0.0, 1e-3, z, frozen)[1] for _ in range(3 * WINDOW))


def test_a_frozen_measurement_is_an_alarm_whatever_its_innovation() -> None:
    s = _supervisor(frozen_after=3)
    frozen = [s.frozen(0.6) for _ in range(3)]
    assert frozen == [False, False, True] and not s.frozen(None)
    assert s.watch(0.0, 1.0, _x(0.0), 0.0, 1e-3, True, True)
    assert not s.watch(0.0, 1.0, _x(0.0), 0.0, 1e-3, False, True), "no sample, nothing to judge"


def test_outliers_that_never_alarm_release_the_rollback_point_after_two_windows() -> None:
    s = _supervisor()
    # One outlier per window: never an alarm, but always one in the window.
    for k in range(4 * WINDOW):
        bad = k % WINDOW == 0
        assert not s.watch(BAD if bad else 0.0, 1.0, _x(float(k)), 1.0, 1.0, True, False)
    s.enter_fallback(propagate, 1.0)
    # Held back from x = 0, the fallback would replay 20 ticks (x = 20). At tick 10 the
    # pending ticks filled two windows: the rollback point moved to x = 10, and ticks
    # 11-19 are replayed from it.
    assert s.model_state[0][0] == pytest.approx(19.0)


def test_a_reset_starts_a_fresh_window_at_a_new_rollback_point() -> None:
    s = _supervisor()
    s.watch(BAD, 1.0, _x(1.0), 1.0, 1.0, True, False)
    s.reset(Mode.RECOVERING, _x(7.0))
    assert s.mode is Mode.RECOVERING and s.monitor.samples == 0 and s.status(False) is Status.DEGRADED
    s.enter_fallback(propagate, 1.0)
    assert s.model_state[0][0] == 7.0 and math.isclose(s.fallback_variance, 1.0)
