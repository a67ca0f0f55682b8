"""The rig's effects outside the actuator: line pressure, friction and oil temperature, drift, switches."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import can
import numpy as np
import pytest
from cantools.database.can import Database

from clutch_gateway.plant import drift, hydraulics, line_pressure, powertrain
from clutch_gateway.plant.effects import ALL_EFFECTS, EFFECTS, IDEAL, effects_without, parse_without
from clutch_gateway.plant.errors import PlantError
from clutch_gateway.plant.integrator import workspace
from clutch_gateway.plant.parameters import default_parameters, load_parameter_sets
from clutch_gateway.plant.recorder import record_scenario
from clutch_gateway.plant.rig import TICK, Rig, _advance_actuator
from clutch_gateway.plant.scenario import INPUT_NAMES, REFERENCE_OIL_TEMPERATURE, load_scenario
from clutch_gateway.plant.sensors import CHANNEL_INDEX

PS4_A = CHANNEL_INDEX["ps4_a"]
ENGINE = CHANNEL_INDEX["engine_speed"]


@pytest.fixture(scope="module")
def params():  # type: ignore[no-untyped-def]
    return load_parameter_sets()


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a).view(np.int64)


# --- line pressure ---------------------------------------------------------------------


def test_line_droops_by_the_documented_pressure_at_the_documented_flow() -> None:
    pt = default_parameters("powertrain")
    lp = line_pressure.pack(pt)
    state = line_pressure.initial_state()
    flow = pt.scalar("line_droop_flow")
    # 40 regulator time constants at the documented flow, the engine stopped (no ripple).
    for _ in range(800):
        line_pressure.advance(state, flow, 0.0, 2.5e-4, lp)
    drop = 1.2e6 - line_pressure.line_pressure(state, 1.2e6, lp)
    assert drop == pytest.approx(pt.scalar("line_droop"), rel=1e-9)
    assert pt.scalar("line_droop") == 6.0e4 and flow == pytest.approx(20e-3 / 60, rel=1e-3)
    # Half the flow, half the droop: the regulator is proportional.
    for _ in range(800):
        line_pressure.advance(state, flow / 2, 0.0, 2.5e-4, lp)
    assert 1.2e6 - line_pressure.line_pressure(state, 1.2e6, lp) == pytest.approx(3.0e4, rel=1e-9)


def test_a_demand_beyond_the_droops_range_leaves_the_line_at_its_floor() -> None:
    # A flow 100 times the documented one would take the linear droop to -4.8 MPa; the
    # actuators would then be fed a line below tank, which their model refuses.
    pt = default_parameters("powertrain")
    lp = line_pressure.pack(pt)
    state = line_pressure.initial_state()
    for _ in range(800):
        line_pressure.advance(state, 100 * pt.scalar("line_droop_flow"), 0.0, 2.5e-4, lp)
    floor = line_pressure.MIN_LINE_FRACTION * 1.2e6
    assert line_pressure.line_pressure(state, 1.2e6, lp) == pytest.approx(floor)


def test_the_fill_draws_the_line_down_and_the_line_recovers_at_rest(params) -> None:  # type: ignore[no-untyped-def]
    rig = Rig(load_scenario("step"), params, seed=0, effects=frozenset({"line"}))
    set_a = rig.hydraulics_a.scalar("line_pressure")
    seen = []
    for _ in range(1300):
        rig.run(1)
        seen.append(rig._pa[0])  # the supply slot the valve reads (hydraulics' _LINE)
    line = np.array(seen)
    ripple = 0.02 * set_a
    at_rest = line[:900]  # clutch A is applied at 1.0 s
    assert np.all(np.abs(at_rest - set_a) <= ripple * (1 + 1e-9))
    fill = line[1005:1060]  # the piston strokes to the kiss point
    assert np.mean(fill) < set_a - 20e3
    ideal = Rig(load_scenario("step"), params, seed=0, effects=IDEAL)
    ideal.run(1300)
    assert ideal._pa[0] == set_a


def test_pump_ripple_is_in_ps4_at_elements_times_engine_speed(tmp_path: Path, db: Database) -> None:
    # Clutch A held at 0.3 A with the output braked: the valve is wide open, PS4 is the line,
    # the engine idles at a steady speed. 0.8 s of PS4 and engine speed as recorded in a
    # candump log and decoded with the DBC (noise, quantisation, the frames' resolution).
    window = slice(1150, 1950)

    def spectrum(effects: frozenset[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        log = tmp_path / f"step-{len(effects)}.log"
        record_scenario("step", log, duration=2.0, seed=3, effects=effects)
        ps4, speed = [], []
        pressures, speeds = db.get_message_by_name("RIG_PressuresA"), db.get_message_by_name("RIG_Speeds")
        with can.LogReader(str(log)) as reader:
            for msg in reader:
                if msg.arbitration_id == pressures.frame_id:
                    ps4.append(pressures.decode(msg.data)["PS4"])
                elif msg.arbitration_id == speeds.frame_id:
                    speed.append(speeds.decode(msg.data)["EngineSpeed"])
        p = np.asarray(ps4)[window]
        amp = np.abs(np.fft.rfft((p - p.mean()) * np.hanning(p.size))) / p.size
        return np.fft.rfftfreq(p.size, TICK), amp, np.asarray(speed)

    freqs, amp, rpm = spectrum(ALL_EFFECTS)
    # RIG_Speeds comes every 10 ms: its samples in the window.
    idle = rpm[window.start // 10 : window.stop // 10]
    assert np.ptp(idle) < 5.0  # a steady engine speed
    elements = default_parameters("powertrain").scalar("pump_elements")
    expected = elements * float(np.mean(idle)) / 60.0
    assert 80.0 < expected < 150.0  # 9 x about 770 rpm
    peak = freqs[1:][np.argmax(amp[1:])]
    assert abs(peak - expected) <= freqs[1]  # within one bin (1.25 Hz)
    _, ideal, _ = spectrum(IDEAL)
    band = np.abs(freqs - expected) <= 2 * freqs[1]
    assert amp[band].max() > 20 * ideal[band].max()


# --- friction against slip and oil temperature -----------------------------------------


def test_friction_rises_with_slip_and_falls_with_oil_temperature() -> None:
    pp = powertrain.pack(default_parameters("powertrain"))
    slips = np.linspace(0.0, 400.0, 81)
    temps = np.array([30.0, 40.0, 60.0, 90.0, 120.0]) + 273.15
    mu = np.array([[powertrain.friction_coefficient(s, t, pp) for s in slips] for t in temps])
    # Positive slope in the slip at every temperature (shudder-free), up to the table's end.
    rising = slips <= 200.0
    assert np.all(np.diff(mu[:, rising], axis=1) > 0.0)
    assert np.all(np.diff(mu, axis=1) >= 0.0)
    # Lower at every slip as the oil warms; the table's own at 40 degC.
    assert np.all(np.diff(mu, axis=0) < 0.0)
    table = np.interp(
        slips,
        *(
            default_parameters("powertrain").table(n)
            for n in ("clutch_friction_slip", "clutch_friction_coefficient")
        ),
    )
    assert np.array_equal(mu[1], table)
    assert mu[3] == pytest.approx(table * (1 - 0.0015 * 50), rel=1e-12)
    # Symmetric in the slip's sign.
    assert powertrain.friction_coefficient(-20.0, 363.15, pp) == powertrain.friction_coefficient(
        20.0, 363.15, pp
    )


def test_the_clutch_torque_follows_the_oil_temperature() -> None:
    pp = powertrain.pack(default_parameters("powertrain"))
    y = np.array([80.0, 30.0, 0.0, 0.0, 0.0, 0.0])
    u = np.array([1.0e4, 1.0e4, 0.0, 0.0, 0.0])
    cold = powertrain.clutch_torques(y, u, pp)
    powertrain.set_oil_temperature(pp, 363.15)
    hot = powertrain.clutch_torques(y, u, pp)
    assert hot == pytest.approx(tuple(0.925 * t for t in cold), rel=1e-12)
    assert abs(hot[0]) < abs(cold[0])


def test_the_warm_up_scenario_runs_its_oil_from_30_to_90_degc_with_both_clutches_working() -> None:
    sc = load_scenario("warm-up")
    cmd = sc.commands(round(sc.duration / TICK))
    oil = cmd[:, INPUT_NAMES.index("oil_temperature")]
    assert oil[0] == pytest.approx(303.15) and oil[-1] == pytest.approx(363.15, abs=0.01)
    assert np.all(np.diff(oil) > 0.0)
    for name in ("current_a", "current_b"):
        on = cmd[:, INPUT_NAMES.index(name)] > 0.0
        assert np.count_nonzero(np.diff(on.astype(int)) == 1) == 15


def test_friction_temperature_changes_the_rig_only_away_from_40_degc(params) -> None:  # type: ignore[no-untyped-def]
    # The step at the reference temperature: the effect alone changes nothing, bit for bit.
    only = frozenset({"friction-temperature"})
    at_ref = Rig(load_scenario("step"), params, seed=1, effects=only).run(2500)
    ideal = Rig(load_scenario("step"), params, seed=1, effects=IDEAL).run(2500)
    assert np.array_equal(_bits(at_ref.truth), _bits(ideal.truth))
    # The warm-up's first engagement of A at 30 degC: more friction, the sun stops sooner.
    warm = Rig(load_scenario("warm-up"), params, seed=1, effects=only).run(1300)
    flat = Rig(load_scenario("warm-up"), params, seed=1, effects=IDEAL).run(1300)
    assert not np.array_equal(
        warm.truth[:, CHANNEL_INDEX["turbine_speed"]], flat.truth[:, CHANNEL_INDEX["turbine_speed"]]
    )


# --- drift ------------------------------------------------------------------------------


@pytest.mark.parametrize("mismatch", [0.0, 0.05])
def test_the_kiss_point_drifts_by_the_documented_amount_within_a_run(params, mismatch: float) -> None:  # type: ignore[no-untyped-def]
    pt = default_parameters("powertrain")
    total, tau = pt.scalar("kiss_stroke_drift"), pt.scalar("drift_time_constant")
    assert (total, tau) == (1.5e-4, 60.0)
    rig = Rig(load_scenario("warm-up"), params, seed=4, mismatch=mismatch)
    slot = drift._slot(rig.hydraulics_a, "kiss_stroke")
    start = (rig.hydraulics_a.scalar("kiss_stroke"), rig.hydraulics_b.scalar("kiss_stroke"))
    assert (rig._pa[slot], rig._pb[slot]) == start
    rig.run(60000)
    last = 59999 * TICK  # the last tick applied its drift
    expected = total * (1.0 - math.exp(-last / tau))
    assert expected == pytest.approx(0.63 * total, rel=0.01)
    assert rig._pa[slot] - start[0] == pytest.approx(expected, rel=1e-9)
    assert rig._pb[slot] - start[1] == pytest.approx(expected, rel=1e-9)
    preload = drift._slot(rig.hydraulics_a, "return_spring_preload")
    assert rig._pa[preload] - rig.hydraulics_a.scalar("return_spring_preload") == pytest.approx(
        pt.scalar("return_spring_preload_drift") * (1.0 - math.exp(-last / tau)), rel=1e-9
    )


def test_a_drifted_kiss_point_takes_a_longer_fill(params) -> None:  # type: ignore[no-untyped-def]
    # The same fill of clutch A at 0 and after the warm-up's drift: the pack force starts later.
    def first_force_tick(kiss_drift: float) -> int:
        hp = params["hydraulics"]
        hp = hp.with_values(kiss_stroke=hp.scalar("kiss_stroke") + kiss_drift)
        p = hydraulics.pack(hp)
        x = hydraulics.initial_state(p)
        for k in range(400):
            x = hydraulics.advance(x, 0.3, p, hydraulics.DEFAULT_STEP, 8)
            if hydraulics.pack_force(x, p) > 0.0:
                return k
        raise AssertionError("no kiss within 0.4 s")

    assert first_force_tick(0.63 * 1.5e-4) > first_force_tick(0.0) + 2


def test_the_ideal_rig_does_not_drift(params) -> None:  # type: ignore[no-untyped-def]
    rig = Rig(load_scenario("step"), params, seed=4, effects=IDEAL)
    before = rig._pa.copy()
    rig.run(3000)
    assert np.array_equal(_bits(rig._pa), _bits(before))


# --- the skip of an actuator at rest, with an operating point ---------------------------


def test_an_actuator_at_rest_is_stepped_again_when_its_line_pressure_changes(params) -> None:  # type: ignore[no-untyped-def]
    rig = Rig(load_scenario("shift-1-2"), params, seed=2, effects=IDEAL)
    rig.run(1200)
    assert rig._still[0, 0] == 0.3  # clutch A at rest at line pressure
    x, p, still = rig._xa.copy(), rig._pa.copy(), rig._still.copy()
    wh, wh_piv = workspace(8)
    oil = REFERENCE_OIL_TEMPERATURE
    at_rest = x.copy()
    _advance_actuator(x, 0.3, oil, p[0], False, p, wh, wh_piv, still, 0, np.empty(x.size))
    assert np.array_equal(_bits(x), _bits(at_rest))  # skipped: the same operating point
    _advance_actuator(x, 0.3, oil, 1.1e6, True, p, wh, wh_piv, still, 0, np.empty(x.size))
    assert p[0] == 1.1e6
    assert x[3] < at_rest[3]  # PS4 follows the lower line
    assert math.isnan(still[0, 0])


def test_an_actuator_rests_on_a_warming_oil_the_hydraulics_do_not_see(params) -> None:  # type: ignore[no-untyped-def]
    # Friction against temperature alone: the valves get the reference oil and a constant
    # line, so clutch A, held at 0.3 A from 1.0 s, comes to rest while the oil warms.
    rig = Rig(load_scenario("warm-up"), params, seed=2, effects=frozenset({"friction-temperature"}))
    block = rig.run(1900)
    assert (
        block.commands[-1, INPUT_NAMES.index("oil_temperature")]
        > block.commands[1000, INPUT_NAMES.index("oil_temperature")]
    )
    assert rig._still[0, 0] == 0.3
    assert rig._still[0, 1] == REFERENCE_OIL_TEMPERATURE


# --- the switches -----------------------------------------------------------------------


def test_every_effect_switches_something(params) -> None:  # type: ignore[no-untyped-def]
    ideal = Rig(load_scenario("warm-up"), params, seed=0, effects=IDEAL).run(2000).truth
    for name in EFFECTS:
        one = Rig(load_scenario("warm-up"), params, seed=0, effects=frozenset({name})).run(2000).truth
        assert not np.array_equal(_bits(one), _bits(ideal)), name
        rest = Rig(load_scenario("warm-up"), params, seed=0, effects=effects_without([name])).run(2000).truth
        assert not np.array_equal(_bits(rest), _bits(ideal)), name


def test_the_ideal_rig_ignores_the_oil_temperature(params) -> None:  # type: ignore[no-untyped-def]
    sc = load_scenario("warm-up")
    cold = Rig(sc, params, seed=0, effects=IDEAL).run(1500)
    without = dataclasses.replace(sc, inputs={k: v for k, v in sc.inputs.items() if k != "oil_temperature"})
    ref = Rig(without, params, seed=0, effects=IDEAL).run(1500)
    assert np.array_equal(_bits(cold.measured), _bits(ref.measured))
    assert ref.commands[0, INPUT_NAMES.index("oil_temperature")] == REFERENCE_OIL_TEMPERATURE


def test_unknown_effects_are_refused_by_name(params) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(PlantError, match=r"unknown effect.*bogus.*effects are driver, .*, line"):
        parse_without("line,bogus")
    with pytest.raises(PlantError, match="unknown effect"):
        Rig(load_scenario("step"), params, effects=frozenset({"ripple"}))
    assert parse_without("line, drift") == ALL_EFFECTS - {"line", "drift"}
    assert parse_without("") == ALL_EFFECTS


def test_the_rig_switches_every_effect_of_the_actuator_by_its_name() -> None:
    # The actuator's effects are its parameters' switches; the rig's selection names each of
    # them, and an effect left out of the selection is off in both clutches' parameters.
    assert set(hydraulics.EFFECTS) <= set(EFFECTS)
    params = load_parameter_sets()
    sc = load_scenario("step")
    assert hydraulics.effects_on(Rig(sc, params).hydraulics_a) == hydraulics.EFFECTS
    rig = Rig(sc, params, effects=ALL_EFFECTS - {"air", "overshoot"})
    for p in (rig.hydraulics_a, rig.hydraulics_b):
        assert set(hydraulics.effects_on(p)) == set(hydraulics.EFFECTS) - {"air", "overshoot"}
    assert hydraulics.effects_on(Rig(sc, params, effects=IDEAL).hydraulics_b) == ()


def test_the_help_of_without_names_every_effect(capsys: pytest.CaptureFixture[str]) -> None:
    # The command line lists the effects without importing the rig (its --help imports no
    # numpy): the list must follow the rig's.
    from clutch_gateway.plant.cli import main

    for command, names in (("record", list(EFFECTS)), ("activity", list(hydraulics.EFFECTS))):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        text = " ".join(capsys.readouterr().out.split())
        assert f"({', '.join(names)}:" in text, command
