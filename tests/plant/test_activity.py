"""The activity index of the full actuator model: the powers, their balance, the ranking, the command.

Each is checked on the shipped actuator (every effect of ``hydraulics.EFFECTS`` on) and on
the ideal one (``hydraulics.ideal``: the 8-state model before the effects, bit for bit).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from clutch_gateway.calib.parameters import ParameterSet
from clutch_gateway.plant import activity, hydraulics
from clutch_gateway.plant.activity import CONSTRAINT, DROPPED, ELEMENTS, KEPT, SOURCES, Trajectory
from clutch_gateway.plant.cli import main
from clutch_gateway.plant.effects import ALL_EFFECTS, IDEAL
from clutch_gateway.plant.errors import PlantError
from clutch_gateway.plant.parameters import load_parameter_sets
from clutch_gateway.plant.rig import Rig
from clutch_gateway.plant.scenario import load_scenario

# The packed parameters' positions are private to hydraulics (activity.py reads them too).
H = hydraulics

ACTUATORS = ("default", "ideal")
#: The rig's effects the activity runs: all but those outside the actuator that it holds constant.
HELD = ALL_EFFECTS - {"line", "drift"}


def _params(actuator: str) -> ParameterSet:
    shipped = load_parameter_sets()["hydraulics"]
    return shipped if actuator == "default" else hydraulics.ideal(shipped)


@pytest.fixture(scope="module")
def nominal() -> np.ndarray:
    return hydraulics.pack(load_parameter_sets()["hydraulics"])


@pytest.fixture(scope="module")
def trajectories() -> dict[tuple[str, str], Trajectory]:
    """Clutch A of the shipped and of the ideal actuator over the whole of ``step`` and ``sine``."""
    return {
        (actuator, name): activity.simulate(
            load_scenario(name), _params(actuator), "A", load_scenario(name).duration
        )
        for actuator in ACTUATORS
        for name in ("step", "sine")
    }


def _error_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("error: ")
    return err[0]


# --- the trajectory is the rig's ------------------------------------------------------------


def _rig_and_activity(
    scenario: str, clutch: str, effects: frozenset[str], seconds: float
) -> tuple[np.ndarray, Trajectory]:
    """The rig's true pressures of ``clutch`` at each tick and the activity's run on its parameters."""
    sc = load_scenario(scenario)
    rig = Rig(sc, load_parameter_sets(), noiseless=True, effects=effects)
    truth = rig.run(round(seconds / 1e-3)).truth
    column = 2 if clutch == "A" else 6
    params = rig.hydraulics_a if clutch == "A" else rig.hydraulics_b
    return truth[:, column : column + 4], activity.simulate(sc, params, clutch, seconds)


@pytest.mark.parametrize("effects", [HELD, IDEAL], ids=["default", "ideal"])
@pytest.mark.parametrize(("scenario", "clutch"), [("step", "A"), ("step-b", "B")])
def test_the_trajectory_is_the_rigs_run(scenario: str, clutch: str, effects: frozenset[str]) -> None:
    """At every tick the sampled states give the rig's own true pressures, bit for bit.

    The rig built with the actuator's effects and those it has outside the actuator that
    the activity holds constant (``line``: the supply's droop and ripple; ``drift``: the
    kiss point's) switched off, the clutch's parameters taken from the rig.
    """
    truth, tr = _rig_and_activity(scenario, clutch, effects, 1.5)
    assert len(tr.time) == 1500 * 8 + 1
    assert tr.state.shape[1] == hydraulics.N_STATES
    at_ticks = tr.state[:-1:8]
    # The rig's truth columns per clutch: PS1 pilot, PS2 feedback, PS3 clutch, PS4 output.
    np.testing.assert_array_equal(truth, at_ticks[:, [0, 4, 7, 3]])
    assert np.ptp(at_ticks[:, 7]) > 1e6, "the clutch was filled and pressed in the window"


@pytest.mark.parametrize("effect", ["line", "drift"])
def test_the_rigs_line_and_drift_are_what_the_activity_holds_constant(effect: str) -> None:
    """With its line or its drift running the rig's clutch departs from the activity's run."""
    truth, tr = _rig_and_activity("step", "A", HELD | {effect}, 1.5)
    assert not np.array_equal(truth, tr.state[:-1:8][:, [0, 4, 7, 3]])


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
    x = np.zeros(hydraulics.N_STATES)
    x[0] = 0.5e6  # pilot
    x[1] = 0.3e-3  # spool: the inlet 0.2 mm open
    x[2] = 0.05  # spool opening further
    x[3] = 0.3e6  # output
    x[4] = 0.35e6  # feedback above output: orifice 1 flows back to the output
    x[5] = 2.0e-3  # piston past the kiss point (1.5 mm)
    x[6] = 0.01  # piston stroking
    x[7] = 0.2e6  # clutch below output: orifice 2 fills it
    x[H._ANCHOR] = x[1] - 5e-6  # the friction's anchor trails the opening spool
    # Two samples a step apart: the spool 5 um further on the second, the anchor still.
    states = np.stack([x, x])
    states[0, 1] -= 5e-6
    h = activity.SAMPLE_STEP
    tr = Trajectory(
        time=np.array([0.0, h]),
        current=np.full(2, 0.2),
        state=states,
        p=nominal,
        oil_temperature=np.full(2, nominal[H._TREF]),
    )
    pw = {k: float(v[1]) for k, v in activity.powers(tr, ELEMENTS + SOURCES).items()}
    for dissipating in ("inlet edge", "orifice 1", "orifice 2", "spool damping", "piston damping"):
        assert pw[dissipating] > 0.0, dissipating
    # The lands leak from the supply to the output and from the output to tank.
    assert pw["land leakage"] > 0.0
    # Compressed further: the spool spring, the return spring, the plate pack and the
    # friction's presliding spring (its deflection grew by 5 um over the step) store.
    for storing in ("spool spring", "return spring", "plate pack", "presliding spring"):
        assert pw[storing] > 0.0, storing
    # The spool outran the spring's deflection: the rest of the friction's power is lost.
    assert pw["spool friction"] > 0.0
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
    # The ideal actuator has no friction and no leakage.
    ideal = Trajectory(tr.time, tr.current, tr.state, hydraulics.pack(_params("ideal")), tr.oil_temperature)
    off = activity.powers(ideal, ELEMENTS)
    for absent in ("land leakage", "presliding spring", "spool friction"):
        assert not off[absent].any(), absent


def test_quantities_refuse_a_state_of_the_old_length(nominal: np.ndarray) -> None:
    tr = Trajectory(np.zeros(1), np.zeros(1), np.zeros((1, 8)), nominal, np.full(1, 313.15))
    with pytest.raises(PlantError, match=f"{hydraulics.N_STATES} columns"):
        activity.powers(tr)


CASES = [(actuator, name) for actuator in ACTUATORS for name in ("step", "sine")]
CASE_IDS = [f"{actuator}-{name}" for actuator, name in CASES]


@pytest.mark.parametrize("case", CASES, ids=CASE_IDS)
def test_dissipating_elements_never_deliver_power(
    trajectories: dict[tuple[str, str], Trajectory], case: tuple[str, str]
) -> None:
    tr = trajectories[case]
    pw = activity.powers(tr)
    for e in ELEMENTS:
        if e.kind in ("damper", "edge", "orifice", "leakage"):
            assert pw[e.name].min() >= 0.0, e.name
    # The friction's power is its force on the spool less what its spring takes at the
    # deflection's rate over the step, a difference quotient: where the spool's speed
    # changes within the step the two part by a trace, below 1e-4 of its activity.
    friction = pw["spool friction"]
    activity_j = float(np.trapezoid(np.abs(friction), tr.time))
    given_back = -float(np.trapezoid(np.minimum(friction, 0.0), tr.time))
    if case[0] == "ideal":
        assert activity_j == 0.0
    else:
        assert activity_j > 0.0 and given_back <= 1e-4 * activity_j


@pytest.mark.parametrize("case", CASES, ids=CASE_IDS)
def test_the_sources_power_is_what_the_elements_take_at_every_sample(
    trajectories: dict[tuple[str, str], Trajectory], case: tuple[str, str]
) -> None:
    """Power balance of the whole network: the transformers (pilot, feedback and piston areas) pass it on.

    The chambers' powers use the model's bulk modulus at their pressure (with the air
    effect pressure dependent), the one their pressures' rates are formed with: with the
    air-free modulus instead the balance would miss the difference on the default actuator.
    """
    tr = trajectories[case]
    el = activity.powers(tr, ELEMENTS)
    src = activity.powers(tr, SOURCES)
    taken = np.sum(list(el.values()), axis=0)
    scale = np.sum(np.abs(list(el.values())), axis=0).max()
    np.testing.assert_allclose(np.sum(list(src.values()), axis=0), taken, rtol=0, atol=1e-9 * scale)
    report = activity.activity_report(tr, scenario=case[1], clutch="A")
    assert report.unaccounted <= 1e-12 * report.total


@pytest.mark.parametrize(
    ("actuator", "missing"),
    [
        ("ideal", "orifice 1"),
        ("default", "orifice 1"),
        ("default", "land leakage"),
        ("default", "spool friction"),
    ],
)
def test_an_element_missing_from_the_table_is_unaccounted(
    trajectories: dict[tuple[str, str], Trajectory], actuator: str, missing: str
) -> None:
    tr = trajectories[(actuator, "step")]
    full = activity.activity_report(tr, scenario="step", clutch="A")
    without = tuple(e for e in ELEMENTS if e.name != missing)
    short = activity.activity_report(tr, scenario="step", clutch="A", elements=without)
    element = next(e for e in full.elements if e.element.name == missing)
    assert element.activity > 0.0
    assert short.unaccounted == pytest.approx(element.activity, rel=1e-9)


def _compression_energy(pressure: np.ndarray, p: np.ndarray) -> np.ndarray:
    """``int_0^pressure s / beta(s) ds`` in J/m^3, with the model's own ``beta`` (a fine trapezoidal sum)."""
    grid = np.linspace(min(float(pressure.min()), 0.0), float(pressure.max()), 20001)
    f = grid / np.array([H._beta(s, p) for s in grid])
    cumulative = np.concatenate(([0.0], np.cumsum(0.5 * (f[1:] + f[:-1]) * np.diff(grid))))
    return np.asarray(np.interp(pressure, grid, cumulative) - np.interp(0.0, grid, cumulative))


def _stored_energy(tr: Trajectory) -> dict[str, np.ndarray]:
    """Energy each storage element holds, J, from the states (tests' own expressions)."""
    x, p = tr.state, tr.p
    energy = {
        "spool inertia": 0.5 * p[H._MV] * x[:, 2] ** 2,
        "piston inertia": 0.5 * p[H._MC] * x[:, 6] ** 2,
        "spool spring": p[H._F0] * x[:, 1] + 0.5 * p[H._KV] * x[:, 1] ** 2,
        "return spring": p[H._FR0] * x[:, 5] + 0.5 * p[H._KR] * x[:, 5] ** 2,
        "plate pack": 0.5 * p[H._KPACK] * np.maximum(x[:, 5] - p[H._XKISS], 0.0) ** 2,
        "output chamber": p[H._VO] * _compression_energy(x[:, 3], p),
    }
    if p[H._ON_FRICTION]:
        # The presliding spring F(d) = L s(z) / s(2), z = k_s d / L, s(z) = z / sqrt(1 + z^2),
        # holds L^2 (sqrt(1 + z^2) - 1) / (k_s s(2)) at the deflection d from the anchor.
        level = np.array([H._friction_level(v, p) for v in x[:, 2]])
        z = p[H._KS] * (x[:, 1] - x[:, H._ANCHOR]) / level
        energy["presliding spring"] = level**2 * (np.sqrt(1.0 + z**2) - 1.0) / (p[H._KS] * H._EDGE)
    return energy


# Relative tolerance of each balance, above the error seen, per actuator. The powers
# are the model's derivatives at the states of its 0.125 ms ROS2 steps; the return spring
# and the pack move slowly and balance within 0.1 % (the return spring 4e-6 on the ideal
# actuator), while the output node (0.01-0.04 ms) and the masses, pushed by the stiff
# chambers (the clutch chamber on the moving piston: below 1 us), have derivatives at the
# samples that the L-stable steps do not follow: on the ideal actuator within 1.4 %
# (spool), 4 % (output node) and 15 % (piston) over the step's fill; on the default one
# (air softens the chambers at low pressure) 9.5 % (spool spring), 7 % (output node) and 36 %
# (piston). The presliding spring's level moves with the spool's speed (Stribeck), which
# changes its energy at a fixed deflection: within 2 % over the fill.
BALANCE_TOLERANCE = {
    "ideal": {
        "spool spring": 1e-2,
        "return spring": 1e-4,
        "plate pack": 1e-3,
        "spool inertia": 5e-2,
        "output chamber": 1e-1,
        "piston inertia": 3e-1,
    },
    "default": {
        "spool spring": 2e-1,
        "return spring": 2e-3,
        "plate pack": 1e-3,
        "output chamber": 1.5e-1,
        "piston inertia": 5e-1,
        "presliding spring": 5e-2,
    },
}
# On the default actuator the spool, stuck on its friction's presliding spring, is damped
# within m_v / b_s = 0.35 ms, three steps: its acceleration at the samples (each just after
# the anchor's jump) misstates the work on its mass by up to 1.2 times the energy that passed
# through it, and the friction's dissipation by as much. Both hold below 0.2 % of the
# activity; the bound that matters is that the error cannot move an index by 0.1 point.
RANKING_BOUND = 1e-3


@pytest.mark.parametrize("case", CASES, ids=CASE_IDS)
@pytest.mark.parametrize(
    "element", sorted(set(BALANCE_TOLERANCE["ideal"]) | set(BALANCE_TOLERANCE["default"]))
)
def test_stored_energy_changes_by_the_integral_of_the_power_into_it(
    trajectories: dict[tuple[str, str], Trajectory], case: tuple[str, str], element: str
) -> None:
    """From rest at the current's step (``step``) or the sweep's start (``sine``) to the largest change."""
    tr = trajectories[case]
    stored = _stored_energy(tr)
    if element not in stored:
        assert case[0] == "ideal" and not activity.powers(tr)[element].any()
        return
    energy = stored[element]
    start = round((1.0 if case[1] == "step" else 0.5) / activity.SAMPLE_STEP)
    end = start + int(np.argmax(np.abs(energy[start : start + 4000] - energy[start])))
    change = energy[end] - energy[start]
    assert abs(change) > 0.0
    power = activity.powers(tr)[element][start : end + 1]
    work = float(np.trapezoid(power, tr.time[start : end + 1]))
    tolerance = BALANCE_TOLERANCE[case[0]].get(element)
    if tolerance is None:
        total = activity.activity_report(tr, scenario=case[1], clutch="A").total
        assert abs(work - change) <= RANKING_BOUND * total
    else:
        assert work == pytest.approx(change, rel=tolerance)


# --- the index ------------------------------------------------------------------------------


@pytest.mark.parametrize("case", CASES, ids=CASE_IDS)
def test_the_index_is_a_ranking_summing_to_one(
    trajectories: dict[tuple[str, str], Trajectory], case: tuple[str, str]
) -> None:
    report = activity.activity_report(trajectories[case], scenario=case[1], clutch="A")
    indices = [e.index for e in report.elements]
    assert sum(indices) == pytest.approx(1.0, abs=1e-12)
    assert indices == sorted(indices, reverse=True)
    assert {e.element.name for e in report.elements} == {e.name for e in ELEMENTS}
    assert report.total == pytest.approx(sum(e.activity for e in report.elements))
    effect_elements = {"presliding spring", "spool friction", "land leakage"}
    for e in report.elements:
        if case[0] == "ideal" and e.element.name in effect_elements:
            assert e.activity == 0.0, e.element.name
        else:
            assert e.activity > 0.0, e.element.name
    assert report.effects == (hydraulics.EFFECTS if case[0] == "default" else ())


@pytest.mark.parametrize("case", CASES, ids=CASE_IDS)
def test_the_sampling_step_resolves_the_index(
    trajectories: dict[tuple[str, str], Trajectory], case: tuple[str, str]
) -> None:
    """Every second sample (0.25 ms) moves no element's index by 0.01 percentage point."""
    tr = trajectories[case]
    half = Trajectory(tr.time[::2], tr.current[::2], tr.state[::2], tr.p, tr.oil_temperature[::2])
    fine = activity.activity_report(tr, scenario=case[1], clutch="A")
    coarse = {
        e.element.name: e.index for e in activity.activity_report(half, scenario=case[1], clutch="A").elements
    }
    for e in fine.elements:
        assert e.index == pytest.approx(coarse[e.element.name], abs=1e-4), e.element.name


#: The five most active elements, on both actuators; the model's, not the seed's (docs/activity-index.md).
MOST_ACTIVE = {"orifice 2", "inlet edge", "exhaust edge", "plate pack", "return spring"}


@pytest.mark.parametrize("name", ["step", "sine"])
def test_the_index_supports_what_the_reduction_drops_on_the_ideal_actuator(
    trajectories: dict[tuple[str, str], Trajectory], name: str
) -> None:
    report = activity.activity_report(trajectories[("ideal", name)], scenario=name, clutch="A")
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


@pytest.mark.parametrize("name", ["step", "sine"])
def test_the_land_leakage_is_the_one_dropped_element_the_index_keeps_on_the_default_actuator(
    trajectories: dict[tuple[str, str], Trajectory], name: str
) -> None:
    """The lands' standing leak from the supply to tank, which the reduced model lacks, reaches 1 %."""
    report = activity.activity_report(trajectories[("default", name)], scenario=name, clutch="A")
    assert [e.element.name for e in report.contradicted()] == ["land leakage"]
    index = {e.element.name: e.index for e in report.elements}
    assert 0.01 <= index["land leakage"] < 0.05
    # The other elements it drops stay below 1 % each; orifice 1 leads them on the step
    # (0.84 %), the spool friction, just ahead of orifice 1, on the sine (0.031 %, 0.030 %).
    dropped = [e.element.name for e in report.elements if e.element.reduction == DROPPED]
    assert dropped[:2] == ["land leakage", "orifice 1" if name == "step" else "spool friction"]
    # Friction and leakage together with the seed's dropped elements: 4.1 % on the step, 1.2 % on the sine.
    assert 0.01 < report.share(DROPPED) < 0.05
    # The ranking at the top is the ideal actuator's.
    assert {e.element.name for e in report.elements[:5]} == MOST_ACTIVE
    assert index["clutch chamber"] < 0.01 and index["return spring"] > 0.05
    # The friction's presliding spring stores almost nothing; the friction itself is below 0.2 %.
    assert index["presliding spring"] < 1e-4 < index["spool friction"] < 2e-3


def test_a_threshold_above_an_element_it_drops_contradicts_the_reduction(
    trajectories: dict[tuple[str, str], Trajectory],
) -> None:
    report = activity.activity_report(
        trajectories[("ideal", "step")], scenario="step", clutch="A", threshold=0.005
    )
    assert [e.element.name for e in report.contradicted()] == ["orifice 1"]
    lines = activity.format_report(report)
    assert lines[-1].startswith("the index does not support dropping orifice 1 (")
    default = activity.activity_report(
        trajectories[("default", "step")], scenario="step", clutch="A", threshold=0.005
    )
    assert [e.element.name for e in default.contradicted()] == ["land leakage", "orifice 1"]


@pytest.mark.parametrize("bad", [-0.01, 1.0, float("nan")])
def test_a_threshold_outside_0_100_percent_is_refused(
    trajectories: dict[tuple[str, str], Trajectory], bad: float
) -> None:
    with pytest.raises(PlantError, match="threshold"):
        activity.activity_report(trajectories[("ideal", "step")], scenario="step", clutch="A", threshold=bad)


# --- the command ----------------------------------------------------------------------------


def test_the_command_prints_the_table_and_writes_its_json(
    trajectories: dict[tuple[str, str], Trajectory], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "sine.json"
    assert main(["activity", "--scenario", "sine", "--json", str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == (
        "activity of clutch A's full model over sine (5 s, sampled every 0.125 ms); threshold 1 %; "
        "actuator effects driver, hysteresis, overshoot, friction, leakage, temperature, air"
    )
    rows = lines[2 : 2 + len(ELEMENTS)]
    doc = json.loads(out.read_text())
    assert [r.split("  ")[0].strip() for r in rows] == [e["element"] for e in doc["elements"]]
    shown = [float(r.split()[-3]) for r in rows]
    assert shown == sorted(shown, reverse=True)
    assert sum(e["index_percent"] for e in doc["elements"]) == pytest.approx(100.0)
    assert lines[-1].startswith("the index does not support dropping land leakage (1.")
    expected = activity.activity_report(trajectories[("default", "sine")], scenario="sine", clutch="A")
    assert doc["total_activity_J"] == expected.total
    assert doc["contradicted"] == ["land leakage"] and doc["threshold_percent"] == 1.0
    assert doc["effects"] == list(hydraulics.EFFECTS)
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


def test_the_command_runs_the_ideal_actuator_or_one_without_named_effects(
    trajectories: dict[tuple[str, str], Trajectory],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """``--ideal`` and ``--without`` as ``record``'s, over ``CLUTCH_PLANT_IDEAL``/``CLUTCH_PLANT_WITHOUT``."""
    monkeypatch.delenv("CLUTCH_PLANT_IDEAL", raising=False)
    monkeypatch.delenv("CLUTCH_PLANT_WITHOUT", raising=False)
    out = tmp_path / "ideal.json"
    assert main(["activity", "--scenario", "sine", "--ideal", "--json", str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].endswith("; threshold 1 %; ideal actuator (no effects)")
    assert lines[-1] == "the index supports dropping each of them"
    doc = json.loads(out.read_text())
    ideal = activity.activity_report(trajectories[("ideal", "sine")], scenario="sine", clutch="A")
    assert doc["total_activity_J"] == ideal.total and doc["effects"] == []
    # The environment's choice, and the command line's over it.
    monkeypatch.setenv("CLUTCH_PLANT_IDEAL", "1")
    assert main(["activity", "--scenario", "sine", "--json", str(out)]) == 0
    assert json.loads(out.read_text())["total_activity_J"] == ideal.total
    assert main(["activity", "--scenario", "sine", "--without", "leakage", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["effects"] == [e for e in hydraulics.EFFECTS if e != "leakage"]
    assert doc["contradicted"] == []
    capsys.readouterr()


def test_the_command_analyses_clutch_b(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["activity", "--scenario", "step-b", "--clutch", "b", "--duration", "1.5"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("activity of clutch B's full model over step-b (1.5 s")
    # Clutch A's current stays at zero in step-b: on the ideal actuator nothing moves,
    # nothing to rank; on the default one its lands still leak, and that is all there is.
    assert main(["activity", "--scenario", "step-b", "--clutch", "A", "--duration", "1.5", "--ideal"]) == 1
    assert "no element exchanges power" in _error_line(capsys)
    assert main(["activity", "--scenario", "step-b", "--clutch", "A", "--duration", "1.5"]) == 0
    rows = capsys.readouterr().out.splitlines()[2:]
    assert rows[0].startswith("land leakage") and float(rows[0].split()[-3]) > 99.9


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--scenario", "nope"], "unknown scenario 'nope'"),
        (["--scenario", "step", "--duration", "0"], "--duration must be positive"),
        (["--scenario", "step", "--duration", "-1"], "--duration must be positive"),
        (["--scenario", "step", "--threshold", "100"], "threshold must lie in [0, 100) %"),
        (["--scenario", "step", "--json", "/nonexistent-dir/x.json"], "no such directory /nonexistent-dir"),
        (["--scenario", "step", "--without", "nope"], "unknown effect(s) nope"),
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
    with pytest.raises(SystemExit) as exit_:
        main(["activity", "--scenario", "step", "--ideal", "--without", "air"])
    assert exit_.value.code == 2
    assert "argument --without: not allowed with argument --ideal" in capsys.readouterr().err


def test_the_help_has_a_description_and_an_example(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["activity", "--help"])
    text = capsys.readouterr().out
    assert "\nexample:\n  clutch-plant activity --scenario sine" in text
    assert "--threshold PERCENT" in text and "--json FILE" in text
    assert "--ideal" in text and "--without EFFECT[,EFFECT]" in text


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
