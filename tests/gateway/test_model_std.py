"""The std the open-loop model estimator reports: its fill and release windows, and its rate."""

from __future__ import annotations

import math

import pytest

from clutch_gateway.calib.parameters import ParameterSet
from clutch_gateway.gateway.estimators.actuator_model import default_parameters
from clutch_gateway.gateway.estimators.base import (
    ClutchInputs,
    Estimate,
    EstimatorContext,
    InputState,
    Measurement,
)
from clutch_gateway.gateway.estimators.model import ModelEstimator
from clutch_gateway.gateway.estimators.valve_std import MODEL_STD_NAMES, ValveModelStd

DT = 1e-3
#: Ticks at rest, with the current on, and after it is back off.
REST, ON, OFF = 20, 600, 600


@pytest.fixture()
def actuator() -> ParameterSet:
    return default_parameters("actuator")


def _inputs(current: float) -> ClutchInputs:
    zero = Measurement(0.0, InputState.OK, 0.0)
    return ClutchInputs("A", Measurement(current, InputState.OK, 0.0), zero, zero, zero, zero)


@pytest.fixture(scope="module")
def step_outputs() -> list[Estimate]:
    """The model estimator over a 0 -> 0.3 A -> 0 step of clutch A's current, at 1 kHz."""
    est = ModelEstimator("A", 1.0 / DT, EstimatorContext())
    currents = [0.0] * REST + [0.3] * ON + [0.0] * OFF
    return [est.step(_inputs(c), 1.0 + k * DT) for k, c in enumerate(currents)]


def test_the_model_reads_its_own_std_values_from_the_actuator_set(actuator: ParameterSet) -> None:
    std = ValveModelStd(actuator, MODEL_STD_NAMES)
    assert std.steady == actuator.scalar("std_model")
    assert std.transient == actuator.scalar("std_model_transient")
    assert std.lag == actuator.scalar("std_lag")
    assert std.transient > std.steady > 0.0 and std.lag > 0.0


def test_the_fill_after_a_current_step_reports_a_wider_std_than_the_steady_one(
        step_outputs: list[Estimate], actuator: ParameterSet) -> None:
    steady, transient = actuator.scalar("std_model"), actuator.scalar("std_model_transient")
    rise = round(actuator.scalar("std_rise_window") / DT)
    at_rest = step_outputs[:REST]
    assert [o.std for o in at_rest] == pytest.approx([steady] * REST, rel=1e-6)
    fill = step_outputs[REST:REST + rise - 1]
    assert min(o.std for o in fill) >= transient
    # After the window, with the model settled at the line pressure: the steady std.
    settled = step_outputs[REST + ON - 1]
    assert settled.pressure > 1.0e6
    assert settled.std == pytest.approx(steady, rel=1e-3)


def test_the_release_reports_the_transient_std_for_its_window(
        step_outputs: list[Estimate], actuator: ParameterSet) -> None:
    steady, transient = actuator.scalar("std_model"), actuator.scalar("std_model_transient")
    fall = round(actuator.scalar("std_fall_window") / DT)
    release = step_outputs[REST + ON:REST + ON + fall - 1]
    assert min(o.std for o in release) >= transient
    # The release ends with the piston retracting at its return spring, the model's
    # pressure creeping down: the steady std with a small share of that rate.
    assert step_outputs[REST + ON + fall + 50].std == pytest.approx(steady, rel=2e-2)


def test_the_std_grows_with_the_models_rate(step_outputs: list[Estimate], actuator: ParameterSet) -> None:
    lag, transient = actuator.scalar("std_lag"), actuator.scalar("std_model_transient")
    rise = round(actuator.scalar("std_rise_window") / DT)
    fill = range(REST + 1, REST + rise - 1)
    rates = {k: abs(step_outputs[k].pressure - step_outputs[k - 1].pressure) / DT for k in fill}
    for k in fill:
        assert step_outputs[k].std == pytest.approx(math.hypot(transient, lag * rates[k]), rel=1e-9)
    # The fill's pressure rises at tens of MPa/s: its std then is several times the window's.
    fastest = max(fill, key=rates.__getitem__)
    assert rates[fastest] > 10.0e6
    assert step_outputs[fastest].std > 2.0 * transient
    by_rate = sorted(fill, key=rates.__getitem__)
    stds = [step_outputs[k].std for k in by_rate]
    assert stds == sorted(stds)
