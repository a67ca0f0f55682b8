"""The activity index of the full actuator model: the powers, their balance, the ranking, the command."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from clutch_gateway.plant import activity, hydraulics
from clutch_gateway.plant.activity import CONSTRAINT, DROPPED, ELEMENTS, KEPT, SOURCES, Trajectory
from clutch_gateway.plant.cli import main
from clutch_gateway.plant.errors import PlantError
from clutch_gateway.plant.parameters import load_parameter_sets
from clutch_gateway.plant.rig import Rig
from clutch_gateway.plant.scenario import load_scenario

# The packed parameters' positions are private to hydraulics (activity.py reads them too).
H = hydraulics


@pytest.fixture(scope="module")
def nominal() -> np.ndarray:
    return hydraulics.pack(load_parameter_sets()["hydraulics"])


@pytest.fixture(scope="module")
def trajectories() -> dict[str, Trajectory]:
    """The nominal clutch A over the whole of ``step`` and ``sine``."""
    params = load_parameter_sets()["hydraulics"]
    return {
        name: activity.simulate(load_scenario(name), params, "A", load_scenario(name).duration)
        for name in ("step", "sine")
    }


def _error_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("error: ")
    return err[0]


# --- the trajectory is the rig's ------------------------------------------------------------


@pytest.mark.parametrize(("scenario", "clutch", "column"), [("step", "A", 2), ("step-b", "B", 6)])
def test_the_trajectory_is_the_rigs_run(scenario: str, clutch: str, column: int) -> None:
    """At every tick the sampled states give the rig's own true pressures, bit for bit."""
    sc = load_scenario(scenario)
    params = load_parameter_sets()
    rig = Rig(sc, params, noiseless=True)
    truth = rig.run(1500).truth
    tr = activity.simulate(sc, params["hydraulics"], clutch, 1.5)
    assert len(tr.time) == 1500 * 8 + 1
    at_ticks = tr.state[:-1:8]
    # The rig's truth columns per clutch: PS1 pilot, PS2 feedback, PS3 clutch, PS4 output.
    np.testing.assert_array_equal(truth[:, column : column + 4], at_ticks[:, [0, 4, 7, 3]])
    assert np.ptp(at_ticks[:, 7]) > 1e6, "the clutch was filled and pressed in the window"


def test_simulate_refuses_a_bad_clutch_or_duration() -> None:
    sc = load_scenario("step")
    params = load_parameter_sets()["hydraulics"]
    with pytest.raises(PlantError, match="unknown clutch 'C'"):
        activity.simulate(sc, params, "C", 1.0)
    for bad in (0.0, -1.0, float("nan"), 1e-4):
        with pytest.raises(PlantError, match="duration"):
            activity.simulate(sc, params, "A", bad)


# --- the powers ---------------------------------------------------------------------------


def test_the_table_names_each_element_once_with_a_state_of_the_model() -> None:
    names = [e.name for e in ELEMENTS + SOURCES]
    assert len(names) == len(set(names))
    for e in ELEMENTS:
        assert e.state in hydraulics.STATE_NAMES, e
        assert e.reduction in (KEPT, DROPPED, CONSTRAINT), e
    # The seed's reduction: the inertia of spool and piston, orifice 1 and the feedback chamber.
    dropped = {e.name for e in ELEMENTS if e.reduction == DROPPED}
    assert {"spool inertia", "piston inertia", "orifice 1", "feedback chamber"} <= dropped


def test_power_signs_on_an_opening_spool_and_a_stroking_piston(nominal: np.ndarray) -> None:
    """Energy flows into an element when it dissipates, stores, or speeds its mass up."""
    x = np.zeros(8)
    x[0] = 0.5e6  # pilot
    x[1] = 0.3e-3  # spool: the inlet 0.2 mm open
    x[2] = 0.05  # spool opening further
    x[3] = 0.3e6  # output
    x[4] = 0.35e6  # feedback above output: orifice 1 flows back to the output
    x[5] = 2.0e-3  # piston past the kiss point (1.5 mm)
    x[6] = 0.01  # piston stroking
    x[7] = 0.2e6  # clutch below output: orifice 2 fills it
    tr = Trajectory(time=np.zeros(1), current=np.full(1, 0.2), state=x[None, :], p=nominal)
    pw = {k: float(v[0]) for k, v in activity.powers(tr, ELEMENTS + SOURCES).items()}
    for dissipating in ("inlet edge", "orifice 1", "orifice 2", "spool damping", "piston damping"):
        assert pw[dissipating] > 0.0, dissipating
    # Compressed further: the spool spring, the return spring and the plate pack store.
    for storing in ("spool spring", "return spring", "plate pack"):
        assert pw[storing] > 0.0, storing
    # The flow force closes the open inlet edge, against the opening spool: it takes power.
    assert pw["flow force"] > 0.0
    # Exhaust closed, stops far: nothing.
    assert pw["exhaust edge"] == 0.0
    assert abs(pw["spool stops"]) < 1e-12 and abs(pw["piston stops"]) < 1e-12
    # The pilot pushes the opening spool: it delivers power; the supply feeds the inlet.
    assert pw["pilot stage"] > 0.0 and pw["line supply"] > 0.0
    # An inertia takes power when the mass speeds up along its velocity.
    rates = hydraulics.rhs(x, np.array([0.2]), nominal)
    assert np.sign(pw["spool inertia"]) == np.sign(rates[2] * x[2]) != 0.0
    assert np.sign(pw["piston inertia"]) == np.sign(rates[6] * x[6]) != 0.0
    # A chamber takes power when its pressure rises.
    assert np.sign(pw["clutch chamber"]) == np.sign(rates[7]) != 0.0
    assert np.sign(pw["output chamber"]) == np.sign(rates[3]) != 0.0


@pytest.mark.parametrize("name", ["step", "sine"])
def test_dissipating_elements_never_deliver_power(trajectories: dict[str, Trajectory], name: str) -> None:
    pw = activity.powers(trajectories[name])
    for e in ELEMENTS:
        if e.kind in ("damper", "edge", "orifice"):
            assert pw[e.name].min() >= 0.0, e.name


@pytest.mark.parametrize("name", ["step", "sine"])
def test_the_sources_power_is_what_the_elements_take_at_every_sample(
    trajectories: dict[str, Trajectory], name: str
) -> None:
    """Power balance of the whole network: the transformers (pilot, feedback and piston areas) pass it on."""
    tr = trajectories[name]
    el = activity.powers(tr, ELEMENTS)
    src = activity.powers(tr, SOURCES)
    taken = np.sum(list(el.values()), axis=0)
    scale = np.sum(np.abs(list(el.values())), axis=0).max()
    np.testing.assert_allclose(np.sum(list(src.values()), axis=0), taken, rtol=0, atol=1e-9 * scale)
    report = activity.activity_report(tr, scenario=name, clutch="A")
    assert report.unaccounted <= 1e-12 * report.total


def test_an_element_missing_from_the_table_is_unaccounted(trajectories: dict[str, Trajectory]) -> None:
    tr = trajectories["step"]
    full = activity.activity_report(tr, scenario="step", clutch="A")
    without = tuple(e for e in ELEMENTS if e.name != "orifice 1")
    short = activity.activity_report(tr, scenario="step", clutch="A", elements=without)
    orifice_1 = next(e for e in full.elements if e.element.name == "orifice 1")
    assert short.unaccounted == pytest.approx(orifice_1.activity, rel=1e-9)


def _stored_energy(tr: Trajectory) -> dict[str, np.ndarray]:
    """Energy each storage element holds, J, from the states (tests' own expressions)."""
    x, p = tr.state, tr.p
    return {
        "spool inertia": 0.5 * p[H._MV] * x[:, 2] ** 2,
        "piston inertia": 0.5 * p[H._MC] * x[:, 6] ** 2,
        "spool spring": p[H._F0] * x[:, 1] + 0.5 * p[H._KV] * x[:, 1] ** 2,
        "return spring": p[H._FR0] * x[:, 5] + 0.5 * p[H._KR] * x[:, 5] ** 2,
        "plate pack": 0.5 * p[H._KPACK] * np.maximum(x[:, 5] - p[H._XKISS], 0.0) ** 2,
        "output chamber": p[H._VO] * x[:, 3] ** 2 / (2.0 * p[H._BETA]),
    }


# Relative tolerance of each balance, a few times the error seen. The powers are the model's
# derivatives at the states of its 0.125 ms ROS2 steps; the springs and the pack move slowly
# and balance within 0.3 % (the return spring 4e-6), while the output node (0.01-0.04 ms)
# and the masses, pushed by the stiff chambers (the clutch chamber on the moving piston:
# below 1 us), have derivatives at the samples that the L-stable steps do not follow:
# within 1.4 % (spool), 4.3 % (output node) and 17 % (piston) over the step's fill.
BALANCE_TOLERANCE = {
    "spool spring": 1e-2,
    "return spring": 1e-4,
    "plate pack": 1e-3,
    "spool inertia": 5e-2,
    "output chamber": 1e-1,
    "piston inertia": 3e-1,
}


@pytest.mark.parametrize("name", ["step", "sine"])
@pytest.mark.parametrize("element", sorted(BALANCE_TOLERANCE))
def test_stored_energy_changes_by_the_integral_of_the_power_into_it(
    trajectories: dict[str, Trajectory], name: str, element: str
) -> None:
    """From rest at the current's step (``step``) or the sweep's start (``sine``) to the largest change."""
    tr = trajectories[name]
    energy = _stored_energy(tr)[element]
    start = round((1.0 if name == "step" else 0.5) / activity.SAMPLE_STEP)
    end = start + int(np.argmax(np.abs(energy[start : start + 4000] - energy[start])))
    change = energy[end] - energy[start]
    assert abs(change) > 0.0
    power = activity.powers(tr)[element][start : end + 1]
    work = float(np.trapezoid(power, tr.time[start : end + 1]))
    assert work == pytest.approx(change, rel=BALANCE_TOLERANCE[element])


# --- the index ------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["step", "sine"])
def test_the_index_is_a_ranking_summing_to_one(trajectories: dict[str, Trajectory], name: str) -> None:
    report = activity.activity_report(trajectories[name], scenario=name, clutch="A")
    indices = [e.index for e in report.elements]
    assert sum(indices) == pytest.approx(1.0, abs=1e-12)
    assert indices == sorted(indices, reverse=True)
    assert {e.element.name for e in report.elements} == {e.name for e in ELEMENTS}
    assert report.total == pytest.approx(sum(e.activity for e in report.elements))
    assert all(e.activity > 0.0 for e in report.elements)


@pytest.mark.parametrize("name", ["step", "sine"])
def test_the_sampling_step_resolves_the_index(trajectories: dict[str, Trajectory], name: str) -> None:
    """Every second sample (0.25 ms) moves no element's index by 0.01 percentage point."""
    tr = trajectories[name]
    half = Trajectory(tr.time[::2], tr.current[::2], tr.state[::2], tr.p)
    fine = activity.activity_report(tr, scenario=name, clutch="A")
    coarse = {
        e.element.name: e.index for e in activity.activity_report(half, scenario=name, clutch="A").elements
    }
    for e in fine.elements:
        assert e.index == pytest.approx(coarse[e.element.name], abs=1e-4), e.element.name


#: The five most active elements; the model's, not the seed's (docs/activity-index.md).
MOST_ACTIVE = {"orifice 2", "inlet edge", "exhaust edge", "plate pack", "return spring"}


@pytest.mark.parametrize("name", ["step", "sine"])
def test_the_index_supports_what_the_reduction_drops(trajectories: dict[str, Trajectory], name: str) -> None:
    report = activity.activity_report(trajectories[name], scenario=name, clutch="A")
    # Every element the reduced model drops is below 1 %, together below 1 %.
    assert report.contradicted() == ()
    assert report.share(DROPPED) < 0.01
    assert report.share(KEPT) + report.share(CONSTRAINT) > 0.99
    # Orifice 1 is the most active of them (0.64 % on the step: a threshold of 0.5 % keeps it).
    dropped = [e.element.name for e in report.elements if e.element.reduction == DROPPED]
    assert dropped[0] == "orifice 1"
    assert {e.element.name for e in report.elements[:5]} == MOST_ACTIVE
    # Where the model departs from the seed's Fig. 5: the clutch chamber's compressibility
    # is among the least active (the seed: among the most), the return spring among the
    # most (the seed: the least), and elements the reduced model keeps fall below 1 %.
    index = {e.element.name: e.index for e in report.elements}
    assert index["clutch chamber"] < 0.01
    assert index["return spring"] > 0.05
    assert {"output chamber", "flow force", "spool spring"} <= {
        e.element.name for e in report.elements if e.element.reduction == KEPT and report.below_threshold(e)
    }


def test_a_threshold_above_an_element_it_drops_contradicts_the_reduction(
    trajectories: dict[str, Trajectory],
) -> None:
    report = activity.activity_report(trajectories["step"], scenario="step", clutch="A", threshold=0.005)
    assert [e.element.name for e in report.contradicted()] == ["orifice 1"]
    lines = activity.format_report(report)
    assert lines[-1].startswith("the index does not support dropping orifice 1 (")


@pytest.mark.parametrize("bad", [-0.01, 1.0, float("nan")])
def test_a_threshold_outside_0_100_percent_is_refused(
    trajectories: dict[str, Trajectory], bad: float
) -> None:
    with pytest.raises(PlantError, match="threshold"):
        activity.activity_report(trajectories["step"], scenario="step", clutch="A", threshold=bad)


# --- the command ----------------------------------------------------------------------------


def test_the_command_prints_the_table_and_writes_its_json(
    trajectories: dict[str, Trajectory], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "sine.json"
    assert main(["activity", "--scenario", "sine", "--json", str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("activity of clutch A's full model over sine (5 s, sampled every 0.125 ms)")
    rows = lines[2 : 2 + len(ELEMENTS)]
    doc = json.loads(out.read_text())
    assert [r.split("  ")[0].strip() for r in rows] == [e["element"] for e in doc["elements"]]
    shown = [float(r.split()[-3]) for r in rows]
    assert shown == sorted(shown, reverse=True)
    assert sum(e["index_percent"] for e in doc["elements"]) == pytest.approx(100.0)
    assert lines[-1] == "the index supports dropping each of them"
    expected = activity.activity_report(trajectories["sine"], scenario="sine", clutch="A")
    assert doc["total_activity_J"] == expected.total
    assert doc["contradicted"] == [] and doc["threshold_percent"] == 1.0
    assert [s["element"] for s in doc["sources"]] == [s.name for s in SOURCES]
    inlet = next(e for e in doc["elements"] if e["element"] == "inlet edge")
    assert inlet == {
        "element": "inlet edge",
        "state": "output_pressure",
        "kind": "edge",
        "power": "(p_s - p_o) Q_in",
        "activity_J": inlet["activity_J"],
        "index_percent": inlet["index_percent"],
        "reduction": "kept",
        "below_threshold": False,
    }


def test_the_command_analyses_clutch_b(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["activity", "--scenario", "step-b", "--clutch", "b", "--duration", "1.5"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("activity of clutch B's full model over step-b (1.5 s")
    # Clutch A's current stays at zero in step-b: nothing moves, nothing to rank.
    assert main(["activity", "--scenario", "step-b", "--clutch", "A", "--duration", "1.5"]) == 1
    assert "no element exchanges power" in _error_line(capsys)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--scenario", "nope"], "unknown scenario 'nope'"),
        (["--scenario", "step", "--duration", "0"], "--duration must be positive"),
        (["--scenario", "step", "--duration", "-1"], "--duration must be positive"),
        (["--scenario", "step", "--threshold", "100"], "threshold must lie in [0, 100) %"),
        (["--scenario", "step", "--json", "/nonexistent-dir/x.json"], "no such directory /nonexistent-dir"),
    ],
)
def test_bad_input_is_one_error_line(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["activity", *argv]) == 1
    assert message in _error_line(capsys)
    assert capsys.readouterr().out == ""


def test_an_unknown_clutch_is_argument_misuse(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["activity", "--scenario", "step", "--clutch", "C"])
    assert exit_.value.code == 2
    assert "argument --clutch: invalid choice: 'C'" in capsys.readouterr().err


def test_the_help_has_a_description_and_an_example(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["activity", "--help"])
    text = capsys.readouterr().out
    assert "\nexample:\n  clutch-plant activity --scenario sine" in text
    assert "--threshold PERCENT" in text and "--json FILE" in text


def test_a_scenario_file_with_a_small_current_step_is_ranked(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A 1 mA step is far above the rounding floor: the floor refuses only an actuator at rest."""
    path = tmp_path / "tiny.toml"
    path.write_text(
        '[meta]\nname = "tiny"\ndescription = "1 mA step"\nduration = 1.0\n'
        '[inputs.current_a]\nkind = "hold"\nt = [0.0, 0.5]\nv = [0.1, 0.101]\n'
    )
    out = tmp_path / "tiny.json"
    assert main(["activity", "--scenario", str(path), "--json", str(out)]) == 0
    assert capsys.readouterr().out.startswith("activity of clutch A's full model over tiny (1 s")
    doc = json.loads(out.read_text())
    assert doc["total_activity_J"] > 1e6 * activity.MIN_TOTAL
