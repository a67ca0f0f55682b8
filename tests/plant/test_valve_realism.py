"""Signatures of the rig's non-idealities (plant/hydraulics.py EFFECTS, plant/solenoid.py).

Each test shows its effect where it is the only one that could cause it and checks that
the signature is gone with the effect switched off, so that each can fail.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from clutch_gateway.calib.parameters import ParameterError, ParameterSet
from clutch_gateway.plant import hydraulics as hy
from clutch_gateway.plant import oil, solenoid
from clutch_gateway.plant.parameters import default_parameters
from clutch_gateway.plant.step_response import STEP_ON, simulate_step

H = hy.DEFAULT_STEP
FRAME_STEPS = 8


@pytest.fixture(scope="module")
def shipped() -> ParameterSet:
    return default_parameters("hydraulics")


def only(params: ParameterSet, *effects: str) -> ParameterSet:
    """``params`` with only the named effects on."""
    return hy.without(params, *(e for e in hy.EFFECTS if e not in effects))


def sweep(p: np.ndarray, currents: np.ndarray, settle: float = 0.06) -> np.ndarray:
    """States after each frame of a current sweep, from the state settled at its first current."""
    x = hy.advance(hy.initial_state(p), float(currents[0]), p, H, round(1.0 / H))
    out = np.empty((currents.size, hy.N_STATES))
    for k, i in enumerate(currents):
        x = hy.advance(x, float(i), p, H, FRAME_STEPS)
        out[k] = x
    return out


def triangle(low: float, high: float, seconds: float) -> np.ndarray:
    """Frame currents rising from ``low`` to ``high`` and back in ``seconds`` each way."""
    up = np.linspace(low, high, round(seconds * 1000))
    return np.concatenate((up, up[::-1]))


def band(states: np.ndarray, column: int, currents: np.ndarray, at: float) -> float:
    """Rising-branch minus falling-branch value of state ``column`` at current ``at``."""
    half = currents.size // 2
    rise = np.interp(at, currents[:half], states[:half, column])
    fall = np.interp(at, currents[half:][::-1], states[half:, column][::-1])
    return float(rise - fall)


# --- switches ----------------------------------------------------------------------------


def test_ideal_switches_every_effect_off_and_the_shipped_file_has_them_all_on(shipped: ParameterSet) -> None:
    assert hy.effects_on(shipped) == hy.EFFECTS
    assert hy.effects_on(hy.ideal(shipped)) == ()
    assert hy.effects_on(hy.without(shipped, "air", "driver")) == tuple(
        e for e in hy.EFFECTS if e not in ("air", "driver")
    )


def test_a_switch_is_zero_or_one_and_an_unknown_effect_is_named(shipped: ParameterSet) -> None:
    with pytest.raises(ParameterError, match="effect_leakage must be 0"):
        hy.pack(shipped.with_values(effect_leakage=0.5))
    with pytest.raises(ParameterError, match="unknown effect"):
        hy.without(shipped, "backlash")


def test_new_parameters_leave_the_mismatch_draws_alone(shipped: ParameterSet) -> None:
    # One uniform per mismatched parameter: the ideal file draws what version 1.0.0 drew.
    a = shipped.perturbed(0.05, np.random.default_rng(3))
    b = hy.ideal(shipped).perturbed(0.05, np.random.default_rng(3))
    for name in hy.SCALAR_PARAMETERS:
        if not name.startswith("effect_"):
            assert a.scalar(name) == b.scalar(name), name
    assert sum(par.mismatch for par in shipped.parameters.values()) == 30


# --- operating point ------------------------------------------------------------------


def test_pack_leaves_the_reference_condition_and_the_temperature_switch_ignores_it(
    shipped: ParameterSet,
) -> None:
    p = hy.pack(shipped)
    again = p.copy()
    hy.set_operating_point(again, shipped.scalar("reference_temperature"), shipped.scalar("line_pressure"))
    assert np.array_equal(p, again)
    hot = p.copy()
    hy.set_operating_point(hot, 363.15, 1.5e6)
    assert hot[hy._LINE] == 1.5e6 and not np.array_equal(hot, p)
    # Back at the reference: the same entries as pack's, whatever came between.
    hy.set_operating_point(hot, 300.0, 1.3e6)
    hy.set_operating_point(hot, shipped.scalar("reference_temperature"), shipped.scalar("line_pressure"))
    assert np.array_equal(hot, p)
    cold_off = hy.pack(hy.without(shipped, "temperature"))
    hot_off = cold_off.copy()
    hy.set_operating_point(hot_off, 363.15, shipped.scalar("line_pressure"))
    assert np.array_equal(hot_off, cold_off)


def test_a_temperature_in_celsius_is_refused(shipped: ParameterSet) -> None:
    p = hy.pack(shipped)
    with pytest.raises(ParameterError, match=r"233\.15-423\.15 K"):
        hy.set_operating_point(p, 40.0, 1.2e6)
    with pytest.raises(ParameterError, match="line_pressure"):
        hy.set_operating_point(p, 313.15, 0.0)


# --- driver -----------------------------------------------------------------------------


def test_the_coil_current_answers_a_step_after_the_dead_time_then_with_the_coil_lag(
    shipped: ParameterSet,
) -> None:
    p = hy.pack(only(shipped, "driver"))
    dead = round(shipped.scalar("driver_dead_time") / H)
    x = hy.initial_state(p)
    coil, pilot = [], []
    for _ in range(200):
        x = hy.advance(x, 0.3, p, H, 1)
        coil.append(hy.solenoid_current(x, 0.3, p))
        pilot.append(x[0])
    first = int(np.argmax(np.array(coil) > 0.0))
    assert first == dead > 0  # zero-based: steps 0 .. dead-1 still carry the old command
    assert max(pilot[:dead]) == 0.0
    tau = shipped.scalar("coil_inductance") / (
        shipped.scalar("coil_resistance") * (1 + shipped.scalar("coil_temperature_coefficient") * 20.0)
    )
    m = round(tau / H)  # about one time constant after the dead time: 63 %
    assert coil[dead + m - 1] == pytest.approx(0.3 * (1 - math.exp(-m * H / tau)), rel=1e-9)
    # Off: the coil is the command, the pilot moves in the first step.
    q = hy.pack(hy.ideal(shipped))
    y = hy.advance(hy.initial_state(q), 0.3, q, H, 1)
    assert hy.solenoid_current(y, 0.3, q) == 0.3 and y[0] > 0.0


def test_the_coil_is_faster_hot_as_its_resistance_rises(shipped: ParameterSet) -> None:
    p = hy.pack(shipped)
    cold = p[hy._COIL_TAU]
    hy.set_operating_point(p, 373.15, 1.2e6)
    assert p[hy._COIL_TAU] == pytest.approx(cold * (1 + 3.93e-3 * 20) / (1 + 3.93e-3 * 80))


# --- hysteresis -------------------------------------------------------------------------


def test_a_slow_current_triangle_shows_the_hysteresis_band_in_the_pilot_pressure(
    shipped: ParameterSet,
) -> None:
    currents = triangle(0.08, 0.27, 3.0)
    slope = 0.8e6 / 0.25  # Pa/A of the shipped map
    width = shipped.scalar("solenoid_hysteresis")
    with_band = band(sweep(hy.pack(shipped), currents), 0, currents, 0.17)
    without = band(sweep(hy.pack(hy.without(shipped, "hysteresis")), currents), 0, currents, 0.17)
    # Falling, the force answers to a current w higher: the pilot is higher by slope * w.
    assert -with_band == pytest.approx(slope * width + (-without), rel=0.1)
    assert abs(without) < 0.2 * slope * width


def test_the_play_operator_holds_inside_its_band() -> None:
    assert solenoid.play(0.10, 0.104, 0.005) == 0.10
    assert solenoid.play(0.10, 0.2, 0.005) == pytest.approx(0.195)
    assert solenoid.play(0.10, 0.0, 0.005) == pytest.approx(0.005)


# --- friction ------------------------------------------------------------------------------


def test_spool_friction_opens_a_band_in_the_output_pressure_of_a_slow_sweep(shipped: ParameterSet) -> None:
    currents = triangle(0.10, 0.22, 3.0)
    area = shipped.scalar("feedback_area")
    coulomb, static = shipped.scalar("spool_coulomb_friction"), shipped.scalar("spool_static_friction")
    with_friction = band(sweep(hy.pack(only(shipped, "friction")), currents), 3, currents, 0.16)
    without = band(sweep(hy.pack(hy.ideal(shipped)), currents), 3, currents, 0.16)
    # Rising, friction holds the spool back against the feedback: PS4 lags by F/A_f each way.
    assert 0.7 * 2 * coulomb / area < -with_friction + without < 1.3 * 2 * static / area


def test_friction_opposes_the_motion_and_is_bounded_by_its_level(shipped: ParameterSet) -> None:
    p = hy.pack(shipped)
    level = hy._friction_level
    assert hy.spool_friction(1e-6, 0.0, 0.0, p) > 0.0 > hy.spool_friction(-1e-6, 0.0, 0.0, p)
    far = hy.spool_friction(1e-3, 0.2, 0.0, p)
    # Far beyond the band (in-step, before the anchor follows) the spring is saturated.
    assert far == pytest.approx(level(0.2, p) / hy._EDGE, rel=0.01)
    # The band's edge, where the anchor holds it between steps: the friction level.
    edge = 2.0 * level(0.0, p) / shipped.scalar("presliding_stiffness")
    assert hy.spool_friction(edge, 0.0, 0.0, p) == pytest.approx(level(0.0, p), rel=1e-12)
    assert hy.spool_friction(1e-3, 0.2, 0.0, hy.pack(hy.ideal(shipped))) == 0.0


# --- leakage ----------------------------------------------------------------------------


def test_leakage_at_the_closed_valve_follows_the_annulus_law_and_rises_with_temperature(
    shipped: ParameterSet,
) -> None:
    p = hy.pack(shipped)
    s = shipped.scalar
    a, b = oil.walther_constants(s("kinematic_viscosity_40c"), s("kinematic_viscosity_100c"))
    po = 0.3e6
    flows = []
    for t in (273.15, 313.15, 353.15, 393.15):
        hy.set_operating_point(p, t, 1.2e6)
        mu = oil.kinematic_viscosity(t, a, b) * oil.density(
            t, s("oil_density"), 313.15, s("thermal_expansion")
        )
        e = s("eccentricity")
        law = (
            math.pi
            * s("spool_diameter")
            * s("radial_clearance") ** 3
            * (1 + 1.5 * e * e)
            / (12 * mu * s("leakage_length"))
        )
        inlet, exhaust = hy.leakage_flows(po, p)
        assert inlet == pytest.approx(law * (1.2e6 - po), rel=1e-12)
        assert exhaust == pytest.approx(law * po, rel=1e-12)
        flows.append(inlet)
    assert np.all(np.diff(flows) > 0.0)
    assert hy.leakage_flows(po, hy.pack(hy.without(shipped, "leakage"))) == (0.0, 0.0)


def test_leakage_lifts_the_vented_output_above_tank_more_when_hot(shipped: ParameterSet) -> None:
    def rest_output(params: ParameterSet, temperature: float) -> float:
        p = hy.pack(params)
        hy.set_operating_point(p, temperature, 1.2e6)
        return float(hy.advance(hy.initial_state(p), 0.0, p, H, 4000)[3])

    leaky = only(shipped, "leakage", "temperature")
    assert rest_output(leaky, 373.15) > rest_output(leaky, 313.15) > 10.0
    assert abs(rest_output(only(shipped, "temperature"), 373.15)) < 1e-6


# --- overshoot and the solenoid against temperature -----------------------------------------


def test_the_step_overshoots_about_30_ms_after_it_and_settles_in_about_50_ms(shipped: ParameterSet) -> None:
    step = simulate_step(shipped)
    t, pilot = step.time, step.pressures[:, 0]
    on = (t > STEP_ON) & (t < STEP_ON + 0.5)
    final = pilot[int(np.searchsorted(t, STEP_ON + 0.9))]
    peak = int(np.argmax(np.where(on, pilot, -np.inf)))
    assert 1.02 <= t[peak] <= 1.045  # the seed's Fig. 3: "an overshoot at about 1.03 s"
    assert pilot[peak] > 1.02 * final
    outside = np.nonzero(on & (np.abs(pilot - final) > 0.02 * final))[0]
    assert 0.025 <= t[outside[-1]] - STEP_ON <= 0.1  # the seed: "rising time ... 50 ms"
    first_order = simulate_step(hy.without(shipped, "overshoot")).pressures[:, 0]
    assert first_order[on].max() <= first_order[int(np.searchsorted(t, STEP_ON + 0.9))] + 1.0


def test_the_solenoid_is_slower_cold_and_rings_more_hot(shipped: ParameterSet) -> None:
    p = hy.pack(shipped)
    zetas = []
    for t in (273.15, 313.15, 373.15):
        hy.set_operating_point(p, t, 1.2e6)
        zetas.append(p[hy._ZETA])
    assert zetas[0] > zetas[1] == shipped.scalar("pilot_damping_ratio") > zetas[2]
    q = hy.pack(hy.without(shipped, "overshoot"))
    taus = []
    for t in (273.15, 313.15, 373.15):
        hy.set_operating_point(q, t, 1.2e6)
        taus.append(q[hy._TAU])
    assert taus[0] > taus[1] == shipped.scalar("solenoid_time_constant") > taus[2]


def test_the_armature_step_is_the_matrix_exponential() -> None:
    for zeta in (0.2, 1.0, 2.5):
        wn, h = 150.0, 1.25e-4
        a = np.array([[0.0, 1.0], [-wn * wn, -2 * zeta * wn]])
        phi = expm(a * h)
        g = np.linalg.solve(a, (phi - np.eye(2)) @ np.array([0.0, wn * wn]))
        got = solenoid.second_order_zoh(wn, zeta, h)
        np.testing.assert_allclose(got[:4], phi.ravel(), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(got[4:], g, rtol=1e-10, atol=1e-12)


# --- the shipped rig on the seed's scenarios ------------------------------------------------


def test_the_shipped_rig_stays_physical_on_the_one_hertz_sine_hot_and_cold(shipped: ParameterSet) -> None:
    for t in (263.15, 313.15, 373.15):
        p = hy.pack(shipped)
        hy.set_operating_point(p, t, 1.2e6)
        x = hy.initial_state(p)
        low, high = 0.0, 0.0
        for k in range(2000):
            x = hy.advance(x, 0.15 * (1.0 - np.cos(2.0 * np.pi * k * 1e-3)), p, H, FRAME_STEPS)
            pressures = x[[0, 3, 4, 7]]
            low, high = min(low, pressures.min()), max(high, pressures.max())
        assert np.isfinite(x).all(), t
        assert low > -0.1e6 and high < 1.3e6, (t, low, high)
