"""The driving condition (the ISS paper's hard case), oil temperature in scenarios, the CLI's rig options."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from clutch_gateway.plant import powertrain
from clutch_gateway.plant.cli import main
from clutch_gateway.plant.effects import (
    ALL_EFFECTS,
    CONDITIONS,
    EFFECTS,
    IDEAL,
    NOMINAL,
    condition,
    resolve_condition,
    resolve_effects,
)
from clutch_gateway.plant.errors import PlantError, ScenarioError
from clutch_gateway.plant.parameters import default_parameters, load_parameter_sets
from clutch_gateway.plant.rig import Rig
from clutch_gateway.plant.scenario import INPUT_NAMES, load_scenario, parse_scenario

GRADE = INPUT_NAMES.index("grade")
OIL = INPUT_NAMES.index("oil_temperature")
G = powertrain.GRAVITY

SCENARIO = """
[meta]
name = "t"
description = "t"
duration = 1.0
"""


def test_off_nominal_is_the_iss_papers_hard_case() -> None:
    c = CONDITIONS["off-nominal"]
    assert c.vehicle_mass == 1725.0
    assert math.degrees(c.grade) == pytest.approx(5.0)
    assert c.engine_torque_scale == c.converter_capacity_scale == 1.15
    assert CONDITIONS["nominal"] == NOMINAL


def test_the_grade_adds_m_g_sin_grade_to_the_road_load() -> None:
    params = load_parameter_sets()
    rig = Rig(load_scenario("step"), params, condition=CONDITIONS["off-nominal"], effects=IDEAL)
    block = rig.run(10)
    grade = block.commands[0, GRADE]
    assert grade == pytest.approx(math.radians(5.0))  # the step's own grade is 0
    assert rig.powertrain.scalar("vehicle_mass") == 1725.0
    nominal = Rig(load_scenario("step"), params, effects=IDEAL)
    assert nominal.run(10).commands[0, GRADE] == 0.0
    # At standstill rolling resistance and drag vanish: the road load is the grade force.
    assert powertrain._road_load(0.0, grade, rig._pp) == pytest.approx(
        1725.0 * G * math.sin(grade), rel=1e-12
    )
    assert powertrain._road_load(0.0, 0.0, nominal._pp) == 0.0
    # Rolling, the grade's part of the load is m g sin(grade) plus the rolling resistance's cos.
    v = 20.0
    extra = powertrain._road_load(v, grade, rig._pp) - powertrain._road_load(v, 0.0, rig._pp)
    f_r = rig.powertrain.scalar("rolling_resistance")
    rolling = f_r * 1725.0 * G * (math.cos(grade) - 1.0) * math.tanh(v / (0.3 * 0.01))
    assert extra == pytest.approx(1725.0 * G * math.sin(grade) + rolling, rel=1e-12)


def test_the_engine_torque_scale_multiplies_the_whole_map() -> None:
    pt = default_parameters("powertrain")
    nominal = powertrain.pack(pt)
    scaled = powertrain.pack(pt.with_values(engine_torque_scale=1.15))
    for throttle in np.linspace(0.0, 1.0, 11):
        for w_e in np.linspace(70.0, 600.0, 23):
            t0 = powertrain.engine_torque(throttle, w_e, nominal)
            assert powertrain.engine_torque(throttle, w_e, scaled) == pytest.approx(
                1.15 * t0, rel=1e-12, abs=1e-12
            )
    t_p, t_t = powertrain.converter_torques(200.0, 100.0, nominal)
    capacity = powertrain.pack(pt.with_values(converter_capacity_scale=1.15))
    assert powertrain.converter_torques(200.0, 100.0, capacity) == pytest.approx(
        (1.15 * t_p, 1.15 * t_t), rel=1e-12
    )


def test_the_off_nominal_car_launches_slower_up_the_grade() -> None:
    params = load_parameter_sets()
    out = {}
    for name in ("nominal", "off-nominal"):
        rig = Rig(load_scenario("shift-1-2"), params, condition=CONDITIONS[name], effects=IDEAL)
        out[name] = rig.run(7000).truth[-1, -1]  # output speed just before the upshift
    assert out["off-nominal"] < 0.9 * out["nominal"]


def test_a_condition_keeps_the_mismatch_draws() -> None:
    # The condition replaces nominal values; the perturbation factors drawn stay the same.
    params = load_parameter_sets()
    a = Rig(load_scenario("step"), params, seed=3, mismatch=0.05)
    b = Rig(load_scenario("step"), params, seed=3, mismatch=0.05, condition=condition(vehicle_mass=1725.0))
    nominal_mass = default_parameters("powertrain").scalar("vehicle_mass")
    ratio = a.powertrain.scalar("vehicle_mass") / nominal_mass
    assert b.powertrain.scalar("vehicle_mass") == pytest.approx(1725.0 * ratio, rel=1e-12)
    assert a.powertrain.scalar("shaft_stiffness") == b.powertrain.scalar("shaft_stiffness")
    assert a.hydraulics_a.parameters == b.hydraulics_a.parameters


def test_scenarios_take_a_condition_table_and_an_oil_temperature_in_degc() -> None:
    sc = parse_scenario(
        SCENARIO
        + """
[condition]
name = "off-nominal"
vehicle_mass = 1600.0

[inputs.oil_temperature_c]
kind = "linear"
t = [0.0, 1.0]
v = [30.0, 90.0]
""",
        "t.toml",
    )
    assert sc.condition.vehicle_mass == 1600.0
    assert sc.condition.engine_torque_scale == 1.15
    cmd = sc.commands(1001)
    assert cmd[0, OIL] == pytest.approx(303.15) and cmd[1000, OIL] == pytest.approx(363.15)
    plain = parse_scenario(SCENARIO, "t.toml")
    assert plain.condition == NOMINAL and np.all(plain.commands(5)[:, OIL] == 313.15)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ("[condition]\nname = 'uphill'\n", "unknown driving condition 'uphill'"),
        ("[condition]\nmass = 1600.0\n", "unknown key.*mass"),
        ("[condition]\nvehicle_mass = -3.0\n", "vehicle_mass must be positive"),
        ("[inputs.oil_temperature_c]\nkind = 'hold'\nt = [0.0]\nv = [200.0]\n", "range \\[-40, 150\\]"),
        (
            "[inputs.oil_temperature]\nkind = 'hold'\nt = [0.0]\nv = [300.0]\n",
            "unknown input.*oil_temperature_c",
        ),
    ],
)
def test_bad_conditions_and_oil_temperatures_are_named(extra: str, message: str) -> None:
    with pytest.raises(ScenarioError, match=message):
        parse_scenario(SCENARIO + extra, "t.toml")


def test_precedence_cli_over_environment_over_scenario() -> None:
    scenario = condition(vehicle_mass=1600.0)
    assert resolve_condition(scenario, {}) == scenario
    env = {"CLUTCH_PLANT_CONDITION": "off-nominal"}
    assert resolve_condition(scenario, env) == CONDITIONS["off-nominal"]
    both = resolve_condition(scenario, {**env, "CLUTCH_PLANT_GRADE": "2"}, vehicle_mass=1800.0)
    assert both.vehicle_mass == 1800.0 and math.degrees(both.grade) == pytest.approx(2.0)
    assert resolve_condition(scenario, env, name="nominal") == NOMINAL
    assert resolve_effects({}) == ALL_EFFECTS
    assert resolve_effects({"CLUTCH_PLANT_IDEAL": "1"}) == IDEAL
    assert resolve_effects({"CLUTCH_PLANT_IDEAL": "1"}, without="line") == ALL_EFFECTS - {"line"}
    assert resolve_effects({"CLUTCH_PLANT_WITHOUT": "drift"}, ideal=True) == IDEAL
    with pytest.raises(PlantError, match="CLUTCH_PLANT_IDEAL='maybe'"):
        resolve_effects({"CLUTCH_PLANT_IDEAL": "maybe"})
    with pytest.raises(PlantError, match="CLUTCH_PLANT_GRADE='steep'"):
        resolve_condition(NOMINAL, {"CLUTCH_PLANT_GRADE": "steep"})


def _record(tmp_path: Path, name: str, *args: str) -> bytes:
    out = tmp_path / name
    assert (
        main(["record", "--scenario", "step", "--duration", "1.5", "--seed", "2", "--out", str(out), *args])
        == 0
    )
    return out.read_bytes()


def test_ideal_from_the_command_line_or_the_environment(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    ideal = _record(tmp_path, "ideal.log", "--ideal")
    real = _record(tmp_path, "real.log")
    assert ideal != real
    monkeypatch.setenv("CLUTCH_PLANT_IDEAL", "yes")
    assert _record(tmp_path, "env.log") == ideal
    assert _record(tmp_path, "cli.log", "--without", "drift") not in (ideal, real)


def test_off_nominal_from_the_command_line(tmp_path: Path) -> None:
    named = _record(tmp_path, "named.log", "--ideal", "--condition", "off-nominal")
    assert named != _record(tmp_path, "nominal.log", "--ideal")
    # The step's brake holds the car: the grade and mass change nothing but the engine does.
    spelt = _record(
        tmp_path,
        "spelt.log",
        "--ideal",
        "--vehicle-mass",
        "1725",
        "--grade",
        "5",
        "--engine-torque-scale",
        "1.15",
    )
    assert spelt != named  # the converter's capacity is the named condition's alone


def test_bad_rig_options_are_one_error_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    base = ["record", "--scenario", "step", "--duration", "0.01", "--out", str(tmp_path / "x.log")]
    assert main([*base, "--without", "ripple"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"error: unknown effect(s) ripple; effects are {', '.join(EFFECTS)}"]
    assert main([*base, "--condition", "uphill"]) == 1
    assert "unknown driving condition 'uphill'" in capsys.readouterr().err
    assert main([*base, "--vehicle-mass", "5000"]) == 1
    assert "vehicle_mass" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_:
        main([*base, "--ideal", "--without", "line"])
    assert exit_.value.code == 2
