"""The demo's rig: its effects and driving condition, from the environment as for ``clutch-plant record``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from clutch_gateway.gateway.cli import main
from clutch_gateway.hil.demo import Demo, DemoSettings
from clutch_gateway.plant.effects import ALL_EFFECTS, CONDITIONS, EFFECTS, IDEAL


def _live(tmp_path: Path, *options: str) -> dict[str, object]:
    out = tmp_path / "out"
    assert main(["demo", "--duration", "0.3", "--scenario", "step", "--out", str(out), *options]) == 0
    live: dict[str, object] = json.loads((out / "report.json").read_text())["live"]
    return live


def test_the_demo_runs_the_default_rig_and_says_so(tmp_path: Path) -> None:
    rig = _live(tmp_path)["rig"]
    assert rig == {
        "effects": sorted(ALL_EFFECTS),
        "condition": {
            "vehicle_mass": None,
            "grade": 0.0,
            "engine_torque_scale": 1.0,
            "converter_capacity_scale": 1.0,
        },
    }


def test_the_ideal_off_nominal_rig_from_the_environment(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("CLUTCH_PLANT_IDEAL", "1")
    monkeypatch.setenv("CLUTCH_PLANT_CONDITION", "off-nominal")
    rig = _live(tmp_path)["rig"]
    assert isinstance(rig, dict)
    assert rig["effects"] == []
    assert rig["condition"]["vehicle_mass"] == 1725.0 and rig["condition"]["engine_torque_scale"] == 1.15


def test_the_command_line_wins_over_the_environment(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CLUTCH_PLANT_IDEAL", "1")
    rig = _live(tmp_path, "--without", "drift", "--condition", "off-nominal", "--vehicle-mass", "1600")["rig"]
    assert isinstance(rig, dict)
    assert rig["effects"] == sorted(ALL_EFFECTS - {"drift"})
    assert rig["condition"]["vehicle_mass"] == 1600.0 and rig["condition"]["engine_torque_scale"] == 1.15


def test_ideal_and_without_exclude_each_other_on_the_demo(tmp_path: Path) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["demo", "--ideal", "--without", "drift", "--out", str(tmp_path / "out")])
    assert exit_.value.code == 2


def test_a_bad_rig_setting_is_one_error_line_before_anything_is_written(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("CLUTCH_PLANT_WITHOUT", "line,ripple")
    out = tmp_path / "out"
    assert main(["demo", "--duration", "0.3", "--scenario", "step", "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"error: CLUTCH_PLANT_WITHOUT: unknown effect(s) ripple; effects are {', '.join(EFFECTS)}"
    ]
    assert not out.exists()


def test_the_plot_title_names_a_rig_that_is_not_the_default(tmp_path: Path) -> None:
    settings = DemoSettings(
        duration=0.1, out_dir=tmp_path, scenario="step", effects=IDEAL, condition=CONDITIONS["off-nominal"]
    )
    title = Demo(settings).title(0.0)
    assert "ideal rig (no effects)" in title and "mass 1725 kg, grade 5 deg" in title
    assert "effects" not in Demo(DemoSettings(duration=0.1, out_dir=tmp_path, scenario="step")).title(0.0)
