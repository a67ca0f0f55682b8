"""Tests of the 8-state clutch actuator model against the UKF seed paper's reported behaviour.

Targets (SAGE Adv. Mech. Eng. 2024, DOI 10.1177/16878132241278409, Figs. 3 and 11): pilot
pressure rise and fall about 50 ms, PCV output pressure (PS4) response about 0.1 s, the
clutch pressure lagging during the fill before PS2, PS3 and PS4 reach line pressure, and
release times of about 40 ms (PS2) and 60 ms (PS3). Each must lie within a factor of two.
The measures are defined in :class:`clutch_gateway.plant.step_response.StepCharacteristics`.

These targets calibrated the ideal rig (``docs/calibration.md``), the 8-state model with
the seed's first-order solenoid: the step, the LSODA comparison and the rest-state tests
run it explicitly (``hydraulics.ideal``). The shipped rig's non-idealities and their
signatures are ``test_valve_realism.py``'s.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from types import MappingProxyType

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from clutch_gateway.calib.parameters import ParameterError, ParameterSet
from clutch_gateway.plant import hydraulics as hy
from clutch_gateway.plant.parameters import default_parameters
from clutch_gateway.plant.step_response import (
    FRAME,
    STEP_CURRENT,
    STEP_OFF,
    STEP_ON,
    StepResult,
    measure,
    plot_step,
    simulate_step,
)

LINE = 1.2e6


@pytest.fixture(scope="module")
def params() -> ParameterSet:
    return default_parameters("hydraulics")


@pytest.fixture(scope="module")
def ideal_params(params: ParameterSet) -> ParameterSet:
    return hy.ideal(params)


@pytest.fixture(scope="module")
def packed(ideal_params: ParameterSet) -> np.ndarray:
    return hy.pack(ideal_params)


@pytest.fixture(scope="module")
def step(ideal_params: ParameterSet) -> StepResult:
    return simulate_step(ideal_params)


def within_factor_two(value: float, target: float) -> bool:
    return target / 2.0 <= value <= 2.0 * target


# --- the seed's Fig. 11 step ----------------------------------------------------------


def test_pilot_pressure_rises_and_falls_in_about_50_ms(step: StepResult) -> None:
    c = step.characteristics
    assert within_factor_two(c.pilot_rise, 0.050), c.pilot_rise
    assert within_factor_two(c.pilot_fall, 0.050), c.pilot_fall


def test_output_pressure_responds_in_about_100_ms(step: StepResult) -> None:
    assert within_factor_two(step.characteristics.output_response, 0.100)


def test_clutch_pressure_lags_output_pressure_during_fill(step: StepResult) -> None:
    c = step.characteristics
    assert np.isfinite(c.fill_time) and c.fill_time > 0.0
    # A plant with PS4 close to PS3 would make the estimation trivial.
    assert c.max_lag >= 0.1e6
    assert c.clutch_rise > c.output_response


def test_output_is_the_fastest_pressure_of_the_rise(step: StepResult) -> None:
    c = step.characteristics
    assert c.output_response <= c.feedback_rise <= c.clutch_rise


def test_feedback_lies_between_output_and_line_while_the_spool_opens(step: StepResult) -> None:
    t, ps2, ps4 = step.time, step.pressures[:, 1], step.pressures[:, 3]
    fill = (t >= STEP_ON) & (t <= STEP_ON + step.characteristics.fill_time)
    assert np.max(ps2[fill] - ps4[fill]) > 0.05e6
    assert np.max(ps2[fill]) <= 1.01 * LINE


def test_pressures_rise_to_line_pressure(step: StepResult) -> None:
    k = int(np.searchsorted(step.time, STEP_OFF))
    _, ps2, ps3, ps4 = step.pressures[k]
    for value in (ps2, ps3, ps4):
        assert value == pytest.approx(LINE, rel=0.01)


def test_feedback_falls_first_in_about_40_ms_and_clutch_in_about_60_ms(step: StepResult) -> None:
    c = step.characteristics
    assert within_factor_two(c.feedback_fall, 0.040), c.feedback_fall
    assert within_factor_two(c.clutch_fall, 0.060), c.clutch_fall
    assert c.feedback_fall < c.clutch_fall


def test_pressures_stay_physical_during_the_step(step: StepResult) -> None:
    assert np.isfinite(step.states).all()
    assert step.pressures.min() >= -5e3
    assert step.pressures.max() <= 1.05 * LINE


def test_step_returns_to_rest(step: StepResult, packed: np.ndarray) -> None:
    rest = hy.initial_state(packed)
    final = step.states[-1]
    assert np.abs(final[[0, 3, 4, 7]]).max() < 1e3
    assert final[5] == pytest.approx(rest[5], abs=1e-6)


def test_fixed_step_matches_lsoda(step: StepResult, packed: np.ndarray) -> None:
    """Compare with an adaptive solver at tight tolerances, restarted at each current step."""
    x = hy.initial_state(packed)[:8]
    pieces = []
    for start, end, current in ((0.0, STEP_ON, 0.0), (STEP_ON, STEP_OFF, STEP_CURRENT), (STEP_OFF, 3.0, 0.0)):
        u = np.array([current])
        t_eval = step.time[(step.time > start) & (step.time <= end + 1e-9)]
        sol = solve_ivp(
            lambda _t, y, u=u: hy.rhs(y, u, packed),
            (start, end),
            x,
            method="LSODA",
            rtol=1e-8,
            atol=hy.STATE_SCALE * 1e-9,
            max_step=1e-3,
            first_step=1e-7,
            t_eval=t_eval,
        )
        assert sol.success, sol.message
        pieces.append(sol.y.T)
        x = sol.y[:, -1]
    reference = np.vstack(pieces)
    fixed = step.states[1:, :8]
    for column in (3, 7, 4):  # PS4, PS3, PS2
        assert np.abs(fixed[:, column] - reference[:, column]).max() < 0.01e6


# --- the seed's Fig. 4 activity-index scenario ---------------------------------------------


def test_one_hertz_sine_runs_stably_over_the_full_pressure_range(packed: np.ndarray) -> None:
    x = hy.initial_state(packed)
    frames = 3000
    states = np.empty((frames, hy.N_STATES))
    for k in range(frames):
        current = 0.15 * (1.0 - np.cos(2.0 * np.pi * k * FRAME))
        x = hy.advance(x, current, packed, hy.DEFAULT_STEP, round(FRAME / hy.DEFAULT_STEP))
        states[k] = x
    assert np.isfinite(states).all()
    pressures = np.array([hy.sensor_pressures(s) for s in states])
    assert pressures.min() >= -5e3
    assert pressures.max() <= 1.05 * LINE
    clutch = pressures[1000:, 2]
    assert clutch.max() > 0.95 * LINE
    assert clutch.min() < 0.05 * LINE


# --- rest state, outputs ------------------------------------------------------------


def test_rest_state_is_an_equilibrium(packed: np.ndarray) -> None:
    x0 = hy.initial_state(packed)
    assert np.abs(hy.rhs(x0, np.array([0.0]), packed) / hy.STATE_SCALE).max() < 1e-3
    x = hy.advance(x0, 0.0, packed, hy.DEFAULT_STEP, 5000)
    assert np.abs((x - x0)[:8] / hy.STATE_SCALE).max() < 1e-6
    assert x0[1] == pytest.approx(-2.0e-3, abs=0.05e-3)  # exhaust side: output vented
    assert -0.05e-3 < x0[5] <= 0.0


def test_pilot_map_is_linear_from_50_ma_to_full_pressure_at_300_ma(packed: np.ndarray) -> None:
    assert hy.pilot_target(0.0, packed) == 0.0
    assert hy.pilot_target(0.05, packed) == 0.0
    assert hy.pilot_target(0.175, packed) == pytest.approx(0.4e6)
    assert hy.pilot_target(0.3, packed) == pytest.approx(0.8e6)
    assert hy.pilot_target(5.0, packed) == pytest.approx(0.8e6)


def test_sensor_pressures_follow_the_rig_numbering() -> None:
    x = np.arange(1.0, 9.0)
    assert hy.sensor_pressures(x) == (1.0, 5.0, 8.0, 4.0)  # PS1 pilot, PS2, PS3, PS4


def test_pack_force_is_zero_before_the_kiss_point(params: ParameterSet, packed: np.ndarray) -> None:
    kiss, stiffness = params.scalar("kiss_stroke"), params.scalar("pack_stiffness")
    x = np.zeros(hy.N_STATES)
    x[5] = 0.9 * kiss
    assert hy.pack_force(x, packed) == 0.0
    x[5] = kiss + 0.5e-3
    assert hy.pack_force(x, packed) == pytest.approx(stiffness * 0.5e-3)


def test_engaged_pack_force_balances_the_clutch_pressure(step: StepResult, packed: np.ndarray) -> None:
    params = default_parameters("hydraulics")
    x = step.states[int(np.searchsorted(step.time, STEP_OFF))]
    spring = params.scalar("return_spring_preload") + params.scalar("return_spring_rate") * x[5]
    assert hy.pack_force(x, packed) == pytest.approx(x[7] * params.scalar("piston_area") - spring, rel=1e-3)


# --- measures ------------------------------------------------------------------------


def test_measure_of_a_first_order_lag_is_three_time_constants() -> None:
    tau = 0.01
    t = np.arange(3001) * FRAME
    on = np.clip(t - STEP_ON, 0.0, None)
    lag = 1.0 - np.exp(-on / tau)
    lag = np.where(t > STEP_OFF, lag[int(STEP_OFF / FRAME)] * np.exp(-(t - STEP_OFF) / tau), lag)
    states = np.zeros((t.size, 8))
    for column in (0, 3, 4, 7):
        states[:, column] = lag
    states[:, 5] = np.where(t > STEP_ON + 0.05, 1.0, 0.0)
    c = measure(t, states, kiss_stroke=0.5)
    assert c.pilot_rise == pytest.approx(-tau * np.log(0.05), abs=1e-3)
    assert c.pilot_fall == pytest.approx(-tau * np.log(0.05), abs=1e-3)
    assert c.clutch_fall == pytest.approx(-tau * np.log(0.10), abs=1e-3)
    assert c.fill_time == pytest.approx(0.05, abs=FRAME)
    assert c.max_lag == 0.0


def test_plot_step_writes_a_png(tmp_path: Path) -> None:
    path = tmp_path / "step.png"
    c = plot_step(path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert np.isfinite(c.output_response)


# --- parameter file ------------------------------------------------------------------


def test_parameter_file_names_exactly_the_parameters_pack_reads(params: ParameterSet) -> None:
    assert params.model == "hydraulics" and params.version == "1.1.0"
    assert set(params.parameters) == set(hy.SCALAR_PARAMETERS) | set(hy.TABLE_PARAMETERS)


def test_every_parameter_changes_the_packed_model(params: ParameterSet) -> None:
    packed = hy.pack(params)
    for name, par in params.parameters.items():
        if name.startswith("effect_"):
            changed = dataclasses.replace(par, value=1.0 - par.value)
        elif isinstance(par.value, tuple):
            changed = dataclasses.replace(par, value=tuple(v * 1.01 + 1e-3 for v in par.value))
        else:
            new = par.value * 1.01 if par.value * 1.01 <= par.maximum else par.value * 0.99
            changed = dataclasses.replace(par, value=new)
        pars = dict(params.parameters, **{name: changed})
        variant = dataclasses.replace(params, parameters=MappingProxyType(pars))
        assert not np.array_equal(hy.pack(variant), packed), name


@pytest.mark.parametrize("name", [*hy.SCALAR_PARAMETERS, *hy.TABLE_PARAMETERS])
def test_pack_names_a_missing_parameter(params: ParameterSet, name: str) -> None:
    pars = {k: v for k, v in params.parameters.items() if k != name}
    broken = dataclasses.replace(params, parameters=MappingProxyType(pars))
    with pytest.raises(ParameterError, match=f"'{name}'"):
        hy.pack(broken)


def test_pack_rejects_an_inconsistent_solenoid_map(params: ParameterSet) -> None:
    current = params.parameter("solenoid_map_current")
    for bad in ((0.0, 0.3, 0.3, 1.0), (0.0, 0.05, 0.3)):
        pars = dict(params.parameters, solenoid_map_current=dataclasses.replace(current, value=bad))
        with pytest.raises(ParameterError, match="solenoid_map"):
            hy.pack(dataclasses.replace(params, parameters=MappingProxyType(pars)))


def test_numerical_settings_and_the_non_idealities_are_exempt_from_mismatch(params: ParameterSet) -> None:
    # The non-idealities (everything after the 1.0.0 file's last parameter) are unknown to
    # the TCU, and a mismatched one would draw a number and shift every later draw.
    numerical = {name for name, par in params.parameters.items() if par.note.startswith("numerical")}
    assert numerical >= {"laminar_transition", "spool_stop_stiffness", "piston_stop_stiffness"}
    names = list(params.parameters)
    realism = set(names[names.index("piston_stop_width") + 1 :])
    assert realism >= {f"effect_{name}" for name in hy.EFFECTS}
    for name, par in params.parameters.items():
        assert par.mismatch == (name not in numerical | realism | {"solenoid_map_current"}), name


def test_calibrated_parameters_point_to_the_calibration_notes(params: ParameterSet) -> None:
    for name, par in params.parameters.items():
        assert (par.source == "C") == par.note.startswith("calibrated: see docs/calibration.md"), name
