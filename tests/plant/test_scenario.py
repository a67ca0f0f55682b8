"""Scenarios are data: loading, validation, and sampling on the 1 kHz command grid."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from clutch_gateway.plant.errors import ScenarioError
from clutch_gateway.plant.scenario import INPUT_NAMES, list_scenarios, load_scenario, parse_scenario

BASE = """
[meta]
name = "t"
description = "test"
duration = 2.0
[inputs.current_a]
kind = "hold"
t = [0.0, 1.0]
v = [0.0, 0.3]
[inputs.throttle]
kind = "linear"
t = [0.0, 1.0, 1.0, 2.0]
v = [0.0, 0.5, 0.2, 0.2]
[inputs.current_b]
kind = "sine"
offset = 0.15
amplitude = 0.15
frequency = 1.0
phase = -1.5707963267948966
start = 0.5
stop = 1.5
"""


def test_shipped_scenarios_include_the_seed_tests() -> None:
    names = {s.name for s in list_scenarios()}
    assert {"step", "sine", "shift-1-2"} <= names


def test_step_scenario_is_the_seed_fig_11() -> None:
    sc = load_scenario("step")
    cmd = sc.commands(3000)
    current_a = cmd[:, INPUT_NAMES.index("current_a")]
    assert np.all(current_a[:1000] == 0.0)
    assert np.all(current_a[1000:2000] == pytest.approx(0.3))
    assert np.all(current_a[2000:] == 0.0)


def test_hold_steps_fall_on_the_tick_they_name() -> None:
    cmd = parse_scenario(BASE, "t.toml").commands(2000)
    a = cmd[:, INPUT_NAMES.index("current_a")]
    assert a[999] == 0.0 and a[1000] == 0.3


def test_linear_with_repeated_time_is_a_jump() -> None:
    cmd = parse_scenario(BASE, "t.toml").commands(2000)
    thr = cmd[:, INPUT_NAMES.index("throttle")]
    assert thr[500] == pytest.approx(0.25)
    assert thr[1000] == pytest.approx(0.2)


def test_sine_holds_its_edge_values_outside_its_window() -> None:
    cmd = parse_scenario(BASE, "t.toml").commands(2000)
    b = cmd[:, INPUT_NAMES.index("current_b")]
    assert b[0] == pytest.approx(0.0, abs=1e-12)
    assert b[1000] == pytest.approx(0.3)
    assert b[1999] == pytest.approx(b[1500])


def test_commands_continue_from_a_start_tick() -> None:
    sc = parse_scenario(BASE, "t.toml")
    whole = sc.commands(2000)
    assert np.array_equal(whole[1200:1300], sc.commands(100, start_tick=1200))


def test_unknown_scenario_names_the_known_ones() -> None:
    with pytest.raises(ScenarioError, match=r"unknown scenario 'stpe'; known: .*step"):
        load_scenario("stpe")


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (("t = [0.0, 1.0]\nv", "t = [1.0, 0.0]\nv"), "must not decrease"),
        (("v = [0.0, 0.3]", "v = [0.0, 3.0]"), "leave the input's range"),
        (('kind = "hold"', 'kind = "spline"'), "kind must be"),
        (("[inputs.current_a]", "[inputs.current_c]"), "unknown input"),
        (("duration = 2.0", "duration = -1"), "duration must be positive"),
        (("frequency = 1.0", "frequency = 0.0"), "frequency > 0"),
    ],
)
def test_malformed_scenarios_are_rejected(edit: tuple[str, str], message: str) -> None:
    with pytest.raises(ScenarioError, match=message):
        parse_scenario(BASE.replace(*edit, 1), "t.toml")


def test_user_scenario_file_by_path(tmp_path: Path) -> None:
    path = tmp_path / "mine.toml"
    path.write_text(BASE)
    assert load_scenario(str(path)).origin == str(path)
    with pytest.raises(ScenarioError, match="cannot read scenario file"):
        load_scenario(str(tmp_path / "absent.toml"))
