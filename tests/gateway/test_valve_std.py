"""The std the valve model (1c) reports: transient windows on its current, and its lag."""

from __future__ import annotations

import math

import pytest

from clutch_gateway.gateway.estimators.base import (
    ClutchInputs,
    EstimatorContext,
    InputState,
    Measurement,
)
from clutch_gateway.gateway.estimators.driveline_model import default_parameters
from clutch_gateway.gateway.estimators.valve import ValveEstimator
from clutch_gateway.gateway.estimators.valve_std import ValveModelStd

DT = 0.01


@pytest.fixture()
def settings():  # type: ignore[no-untyped-def]
    return default_parameters("observers")


def _run(std: ValveModelStd, currents: list[float]) -> list[float]:
    return [std.update(c, DT) for c in currents]


def test_the_transient_windows_follow_the_dead_band_crossings(settings) -> None:  # type: ignore[no-untyped-def]
    std = ValveModelStd(settings)
    on = settings.scalar("phase_current_on")
    steady, transient = settings.scalar("std_valve_model"), settings.scalar("std_transient")
    rise = round(settings.scalar("transient_rise_window") / DT)
    fall = round(settings.scalar("transient_fall_window") / DT)
    assert transient > steady > 0.0 and rise != fall
    # The first current starts no transient, wherever it is.
    assert _run(std, [0.0] * 5) == [steady] * 5
    after_rise = _run(std, [2 * on] * (rise + 5))
    assert after_rise[:rise] == [transient] * rise and after_rise[rise:] == [steady] * 5
    after_fall = _run(std, [0.0] * (fall + 5))
    assert after_fall[:fall] == [transient] * fall and after_fall[fall:] == [steady] * 5
    assert ValveModelStd(settings).update(2 * on, DT) == steady


def test_a_lost_current_counts_as_off(settings) -> None:  # type: ignore[no-untyped-def]
    std = ValveModelStd(settings)
    on = settings.scalar("phase_current_on")
    _run(std, [2 * on] * 50)
    assert std.update(math.nan, DT) == settings.scalar("std_transient")
    assert std.transient_left == pytest.approx(settings.scalar("transient_fall_window"))


def test_the_lag_adds_in_quadrature_with_the_models_rate(settings) -> None:  # type: ignore[no-untyped-def]
    std = ValveModelStd(settings)
    lag = settings.scalar("lag_std")
    assert std.with_lag(3.0e4, 0.0) == 3.0e4
    assert std.with_lag(3.0e4, 4.0e4 / lag) == pytest.approx(5.0e4)
    assert std.with_lag(3.0e4, -4.0e4 / lag) == pytest.approx(5.0e4)


def _inputs(current: float) -> ClutchInputs:
    zero = Measurement(0.0, InputState.OK, 0.0)
    return ClutchInputs("A", Measurement(current, InputState.OK, 0.0), zero, zero, zero, zero)


def test_the_valve_estimator_reports_its_fill_and_then_its_steady_std(settings) -> None:  # type: ignore[no-untyped-def]
    est = ValveEstimator("A", 100.0, EstimatorContext())
    now = 1.0
    outs = []
    for k in range(100):
        outs.append(est.step(_inputs(0.3 if k >= 10 else 0.0), now))
        now += DT
    steady, transient = settings.scalar("std_valve_model"), settings.scalar("std_transient")
    assert outs[5].std == pytest.approx(steady)
    # The step: the fill's std, with the lag's share while the model rises.
    assert outs[11].std > transient and outs[11].pressure > outs[10].pressure
    settled = outs[11 + round(settings.scalar("transient_rise_window") / DT)]
    assert settled.std == pytest.approx(steady, rel=1e-3)
