"""Properties of every registered estimator on arbitrary inputs (hypothesis).

Each estimator of the registry, on each clutch it serves, is stepped through the seam
(:meth:`Estimator.step`) on inputs of any value (finite, huge, subnormal, NaN, infinite),
any state and age, and ticks at irregular times. Whatever it is fed, it returns an
:class:`Estimate` that is either "no value" (NaN pressure and std) or a finite pressure
inside the physical range with a finite, non-negative std, and it is ``ok`` only when
every input was. The one exception it may raise is the documented
:class:`~clutch_gateway.gateway.errors.EstimatorError` (a state no repair recovers), which the gateway
turns into an invalid clutch.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from clutch_gateway.gateway.errors import EstimatorError
from clutch_gateway.gateway.estimators.base import (
    INPUT_NAMES,
    ClutchInputs,
    Estimate,
    Estimator,
    EstimatorContext,
    InputState,
    Measurement,
    Source,
    Status,
)
from clutch_gateway.gateway.estimators.registry import BUILTIN

#: (name, clutch) of every built-in estimator.
SERVED = sorted((name, c) for name, spec in BUILTIN.items() for c in spec.clutches)

#: Values a wire cannot carry but a caller of the seam may pass, and ones the DBC can.
ANY_VALUE = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 5e-324, -1e-300, 1e300, -1e300, 6.5535, 1.2e6, 4e6, 1716.0]),
    st.floats(-2e6, 5e6),
)


@st.composite
def measurements(draw: st.DrawFn) -> Measurement:
    state = draw(st.sampled_from(InputState))
    if state is InputState.INVALID:
        # As the monitor gives it: never seen (age infinite), or seen too long ago.
        return Measurement(math.nan, state, draw(st.sampled_from([math.inf, 0.011, 1.0])))
    return Measurement(draw(ANY_VALUE), state, draw(st.floats(0.0, 0.1)))


def _ticks(rate_hz: float) -> st.SearchStrategy[list[float]]:
    """Time steps: mostly the estimator's period, some shorter, some after a silence."""
    period = 1.0 / rate_hz
    return st.lists(
        st.one_of(
            st.just(period),
            st.sampled_from([1e-6, 0.5 * period, 3 * period, 0.25]),
            st.floats(1e-6, 0.1),
        ),
        min_size=1,
        max_size=40,
    )


def _build(name: str, clutch: str) -> Estimator:
    spec = BUILTIN[name]
    return spec.load()(clutch, spec.rate_hz, EstimatorContext())


def _check(est: Estimator, inputs: ClutchInputs, out: Estimate) -> None:
    # The source may differ from the estimator's own: a UKF that falls back says ``model``.
    assert out.source in Source and out.status in Status
    if math.isnan(out.pressure) or math.isnan(out.std):
        assert math.isnan(out.pressure) and math.isnan(out.std)
        assert out.status in (Status.INIT, Status.INVALID)
    else:
        assert math.isfinite(out.pressure) and 0.0 <= out.pressure <= est.pressure_max
        assert math.isfinite(out.std) and out.std >= 0.0
    ms = inputs.measurements()
    if out.status is Status.OK:
        assert all(m.state is InputState.OK and math.isfinite(m.value) for m in ms)
    if any(m.state is not InputState.INVALID and not math.isfinite(m.value) for m in ms):
        assert out.status is Status.INVALID and math.isnan(out.pressure)


@pytest.mark.parametrize(("name", "clutch"), SERVED)
@settings(max_examples=40)
@given(data=st.data())
def test_any_input_gives_a_finite_estimate_or_none(name: str, clutch: str, data: st.DataObject) -> None:
    est = _build(name, clutch)
    now = data.draw(st.floats(-1e3, 1e6), label="start")
    for dt in data.draw(_ticks(est.rate_hz), label="ticks"):
        now += dt
        inputs = ClutchInputs(clutch, *(data.draw(measurements(), label=f) for f in INPUT_NAMES))
        try:
            out = est.step(inputs, now)
        except EstimatorError:
            return
        _check(est, inputs, out)


@pytest.mark.parametrize(("name", "clutch"), SERVED)
@settings(max_examples=25)
@given(data=st.data())
def test_inputs_inside_the_dbc_ranges_never_fault_an_estimator(
    name: str, clutch: str, data: st.DataObject
) -> None:
    # What the input monitor can deliver: values of accepted frames, in SI, within the DBC.
    est = _build(name, clutch)
    bounds = {"current": (0.0, 6.5535), "ps4": (-0.1e6, 3.9955e6)}
    speed = (0.0, 16383.75 * 2.0 * math.pi / 60.0)
    now = 0.0
    for dt in data.draw(_ticks(est.rate_hz), label="ticks"):
        now += dt
        ms = []
        for field in INPUT_NAMES:
            lo, hi = bounds.get(field, speed)
            state = data.draw(st.sampled_from([InputState.OK] * 4 + [InputState.STALE]), label="state")
            ms.append(Measurement(data.draw(st.floats(lo, hi), label=field), state, 0.0))
        inputs = ClutchInputs(clutch, *ms)
        out = est.step(inputs, now)
        _check(est, inputs, out)
    assert est.stats.rejected_outputs == 0
