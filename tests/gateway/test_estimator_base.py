"""The estimator seam: checks done once in the base, around the subclass hook."""

from __future__ import annotations

import math

import numpy as np
import pytest

from clutch_gateway.gateway.errors import EstimatorError
from clutch_gateway.gateway.estimators.base import (
    MAX_STEP_INTERVAL,
    ClutchInputs,
    Estimator,
    EstimatorContext,
    InputState,
    Measurement,
    Source,
    Status,
    StepOutput,
)

OK = InputState.OK


DEFAULT_OUT = StepOutput(5e5, 1e3)


class Scripted(Estimator):
    """Returns what it is told and remembers the calls."""

    source = Source.UKF
    requires = frozenset({"current", "ps4"})

    def __init__(self, out: StepOutput = DEFAULT_OUT) -> None:
        super().__init__("A", 1000.0, EstimatorContext())
        self.out = out
        self.calls: list[float] = []

    def _step(self, inputs: ClutchInputs, dt: float) -> StepOutput:
        self.calls.append(dt)
        return self.out


def _inputs(**changes: Measurement) -> ClutchInputs:
    base = {
        name: Measurement(1.0, OK, 0.0)
        for name in ("current", "ps4", "engine_speed", "turbine_speed", "output_speed")
    }
    return ClutchInputs("A", **(base | changes))


def test_good_inputs_give_the_hooks_estimate() -> None:
    est = Scripted()
    e = est.step(_inputs(), 1.0)
    assert (e.pressure, e.std, e.source, e.status) == (5e5, 1e3, Source.UKF, Status.OK)
    assert est.calls == [pytest.approx(1e-3)]


def test_non_finite_input_is_invalid_and_the_hook_is_not_called() -> None:
    est = Scripted()
    e = est.step(_inputs(engine_speed=Measurement(math.inf, OK, 0.0)), 1.0)
    assert e.status is Status.INVALID and math.isnan(e.pressure)
    assert est.calls == [] and est.stats.nonfinite_inputs == 1


@pytest.mark.parametrize(
    ("changes", "status", "called"),
    [
        ({"ps4": Measurement(1.0, InputState.STALE, 0.006)}, Status.DEGRADED, True),
        ({"engine_speed": Measurement(math.nan, InputState.INVALID, 0.2)}, Status.DEGRADED, True),
        ({"ps4": Measurement(math.nan, InputState.INVALID, math.inf)}, Status.INIT, False),
        ({"ps4": Measurement(math.nan, InputState.INVALID, 0.02)}, Status.INVALID, False),
        (
            {
                "ps4": Measurement(math.nan, InputState.INVALID, math.inf),
                "current": Measurement(math.nan, InputState.INVALID, 0.02),
            },
            Status.INVALID,
            False,
        ),
    ],
)
def test_stale_or_failed_inputs_are_never_ok(
    changes: dict[str, Measurement], status: Status, called: bool
) -> None:
    est = Scripted()
    assert est.step(_inputs(**changes), 1.0).status is status
    assert bool(est.calls) == called


def test_the_estimators_own_status_is_kept_when_worse() -> None:
    est = Scripted(StepOutput(5e5, 1e3, Status.INIT))
    assert est.step(_inputs(ps4=Measurement(1.0, InputState.STALE, 0.006)), 1.0).status is Status.INIT


@pytest.mark.parametrize("out", [StepOutput(math.nan, 1.0), StepOutput(1e5, -1.0), StepOutput(1e5, math.inf)])
def test_bad_outputs_are_rejected(out: StepOutput) -> None:
    est = Scripted(out)
    assert est.step(_inputs(), 1.0).status is Status.INVALID
    assert est.stats.rejected_outputs == 1


@pytest.mark.parametrize(
    ("pressure", "clamped"), [(-10.0, 0.0), (1.2e6 + 0.2e6 + 1.0, 1.4e6), (1.4e6, 1.4e6)]
)
def test_pressure_is_clamped_to_the_physical_range(pressure: float, clamped: float) -> None:
    est = Scripted(StepOutput(pressure, 1.0))
    assert est.step(_inputs(), 1.0).pressure == clamped
    assert est.stats.clamps == (0 if pressure == clamped else 1)


def test_dt_spans_the_ticks_the_hook_missed() -> None:
    est = Scripted()
    est.step(_inputs(), 1.000)
    est.step(_inputs(ps4=Measurement(math.nan, InputState.INVALID, 0.02)), 1.001)
    est.step(_inputs(), 1.002)
    assert est.calls == [pytest.approx(1e-3), pytest.approx(2e-3)]
    with pytest.raises(ValueError, match="not after"):
        est.step(_inputs(), 1.002)


def test_a_long_outage_is_integrated_as_the_longest_step_only() -> None:
    est = Scripted()
    est.step(_inputs(), 1.0)
    est.step(_inputs(ps4=Measurement(math.nan, InputState.INVALID, 3600.0)), 1800.0)
    est.step(_inputs(), 3601.0)
    est.step(_inputs(), 3601.001)
    assert est.calls == [pytest.approx(1e-3), MAX_STEP_INTERVAL, pytest.approx(1e-3)]


def test_covariance_repair() -> None:
    est = Scripted()
    rng = np.random.default_rng(3)
    a = rng.normal(size=(3, 3))
    healthy = a @ a.T + np.eye(3)
    assert est._repair_covariance(healthy, floor=1e-9) is healthy
    assert est.stats.covariance_repairs == 0
    skew = healthy.copy()
    skew[0, 1] += 1e-3
    fixed = est._repair_covariance(skew, floor=1e-9)
    np.testing.assert_array_equal(fixed, fixed.T)
    indefinite = np.diag([1.0, -2.0, 3.0])
    fixed = est._repair_covariance(indefinite, floor=1e-6)
    assert np.linalg.eigvalsh(fixed).min() >= 1e-6 * (1 - 1e-9)
    np.testing.assert_allclose(np.diag(fixed), [1.0, 1e-6, 3.0])
    assert est.stats.covariance_repairs == 2
    with pytest.raises(EstimatorError, match="not finite"):
        est._repair_covariance(np.array([[np.nan]]), floor=1.0)


@pytest.mark.parametrize("name", ["current", "ps4", "engine_speed", "turbine_speed", "output_speed"])
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_any_non_finite_input_among_ok_ones_is_invalid(name: str, value: float) -> None:
    est = Scripted()
    e = est.step(_inputs(**{name: Measurement(value, OK, 0.0)}), 1.0)
    assert e.status is Status.INVALID and math.isnan(e.pressure)
    assert est.calls == [] and est.stats.nonfinite_inputs == 1


def test_finite_inputs_whose_sum_overflows_reach_the_hook() -> None:
    # The checks' common case tests the sum of the values; two huge finite ones overflow
    # it, and are still finite inputs.
    est = Scripted()
    huge = Measurement(1.5e308, OK, 0.0)
    e = est.step(_inputs(current=huge, engine_speed=huge, turbine_speed=huge), 1.0)
    assert e.status is Status.OK and est.calls and est.stats.nonfinite_inputs == 0


@pytest.mark.parametrize(("raw", "status"), [(0, Status.INIT), (1, Status.OK), (2, Status.DEGRADED)])
def test_a_hooks_status_given_as_a_number_is_the_dbcs_value(raw: int, status: Status) -> None:
    est = Scripted(StepOutput(5e5, 1e3, raw))  # type: ignore[arg-type]
    assert est.step(_inputs(), 1.0).status is status
    invalid = Scripted(StepOutput(5e5, 1e3, 3))  # type: ignore[arg-type]
    assert math.isnan(invalid.step(_inputs(), 1.0).pressure)
