"""Tests of the reduced 4-state actuator model (gateway/estimators/actuator_model.py)."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from clutch_gateway.gateway.estimators.actuator_model import (
    CLUTCH,
    OUTPUT,
    STATE_SCALE,
    ActuatorModel,
    default_parameters,
    propagate,
    rest_state,
)

ROOT = Path(__file__).resolve().parents[2]
LIMIT = 1.4e6


@pytest.fixture(scope="module")
def model() -> ActuatorModel:
    return ActuatorModel(default_parameters("actuator"), LIMIT)


def _random_states(rng: np.random.Generator, m: int, columns: int) -> np.ndarray:
    z = np.column_stack([
        rng.uniform(0.0, 1.0, m),
        rng.uniform(0.0, 1.3, m),
        rng.uniform(0.0, 3.0, m),
        rng.uniform(0.0, 1.3, m),
        rng.uniform(0.7, 1.3, m),
        rng.uniform(1.0, 1.3, m),
        rng.uniform(0.7, 1.4, m),
    ])
    return z[:, :columns]


def test_nominal_values_are_the_rigs() -> None:
    plant = tomllib.loads((ROOT / "plant/params/hydraulics.toml").read_text())["parameters"]
    ours = default_parameters("actuator")
    for name, par in ours.parameters.items():
        if name in plant:
            assert par.value == (tuple(plant[name]["value"]) if par.is_table else plant[name]["value"])
            assert par.source == plant[name]["source"]
            assert par.note.startswith("nominal, as plant/params/hydraulics.toml")


@pytest.mark.parametrize("columns", [4, 5, 6, 7])
def test_vectorised_propagation_equals_a_loop_over_rows(model: ActuatorModel, columns: int) -> None:
    rng = np.random.default_rng(1)
    z = _random_states(rng, 13, columns)
    for current in (0.0, 0.12, 0.3):
        together = model.propagate(z, current, 1e-3, scale=STATE_SCALE, fill_bounds=(0.7, 1.3))
        one_by_one = np.vstack([model.propagate(row[np.newaxis, :], current, 1e-3, scale=STATE_SCALE,
                                                fill_bounds=(0.7, 1.3)) for row in z])
        np.testing.assert_array_equal(together, one_by_one)


def test_rows_alike_at_the_output_node_are_each_propagated_as_alone(model: ActuatorModel) -> None:
    # Sigma points apart from the mean only in xi meet the output node with the mean's
    # inputs, and take its root there instead of solving again (_solve_outputs). Their
    # piston is past the kiss point here, on the pack by as much as xi says, so xi moves
    # each one's chamber pressure in the first sub-step, and the second sub-step's output
    # node sees them apart. Row 4 is 1e-9 MPa of pilot pressure off the mean: its own solve.
    kiss = default_parameters("actuator").scalar("kiss_stroke") * 1e3
    mean = np.array([0.35, 0.55, 1.2 * kiss, 0.2, 1.0, 1.2, 1.0])
    z = np.vstack([mean, mean, mean, mean, mean])
    z[1:4, 6] = (0.9, 1.1, 1.3)
    z[4, 0] += 1e-9
    for current in (0.12, 0.17, 0.3):
        together = model.propagate(z, current, 1e-3, scale=STATE_SCALE, fill_bounds=(0.7, 1.3),
                                   kiss_bounds=(0.7, 1.4))
        one_by_one = np.vstack([model.propagate(row[np.newaxis, :], current, 1e-3, scale=STATE_SCALE,
                                                fill_bounds=(0.7, 1.3), kiss_bounds=(0.7, 1.4)) for row in z])
        np.testing.assert_array_equal(together, one_by_one)
        assert len({together[i, OUTPUT] for i in range(4)}) == 4


def test_a_held_kiss_point_lets_the_piston_stroke_on_past_xi(model: ActuatorModel) -> None:
    # Filter units (MPa, mm): a regulated fill, the piston 10 % past xi's kiss point.
    kiss = default_parameters("actuator").scalar("kiss_stroke") * 1e3
    z = np.array([[0.35, 0.55, 1.1 * kiss, 0.11, 1.0, 1.2, 1.0]])

    def ahead(hold: float) -> np.ndarray:
        return model.propagate(z, 0.17, 1e-3, scale=STATE_SCALE, fill_bounds=(0.7, 1.3),
                               kiss_bounds=(0.7, 1.4), kiss_hold=hold)[0]

    on_the_pack, held = ahead(0.0), ahead(1.3)
    # Without the hold the pack brakes the piston and the chamber pressure jumps (0.33
    # MPa); held at 1.3 the piston strokes on against the return spring alone (0.11).
    assert on_the_pack[CLUTCH] > held[CLUTCH] + 0.1
    assert held[2] > on_the_pack[2]
    # xi itself is carried, not raised to the hold.
    assert held[6] == on_the_pack[6] == 1.0


def test_every_row_stays_physical(model: ActuatorModel) -> None:
    rng = np.random.default_rng(2)
    z = rng.normal(0.0, 1e7, (200, 6)) * np.array([1, 1, 1e-9, 1, 1e-7, 1])
    out = propagate(z, 5.0, 1e-3, model.packed, fill_bounds=(0.7, 1.3))
    assert np.all(np.isfinite(out))
    assert np.all(out[:, [0, 1, 3]] >= 0.0) and np.all(out[:, [0, 1, 3]] <= LIMIT)
    stroke = default_parameters("actuator").scalar("piston_stroke")
    assert np.all(out[:, 2] >= 0.0) and np.all(out[:, 2] <= stroke)
    assert np.all((out[:, 4] >= 0.7) & (out[:, 4] <= 1.3))


def test_rest_is_an_equilibrium_and_full_current_reaches_line_pressure(model: ActuatorModel) -> None:
    x = rest_state()[np.newaxis, :]
    np.testing.assert_allclose(model.propagate(x, 0.0, 1e-3), x, atol=1.0)
    for _ in range(300):
        x = model.propagate(x, 0.3, 1e-3)
    line = default_parameters("actuator").scalar("line_pressure")
    assert x[0, OUTPUT] == pytest.approx(line, abs=2e3)
    assert x[0, CLUTCH] == pytest.approx(line, abs=2e3)


def test_open_loop_close_to_the_full_model_on_the_seed_step(model: ActuatorModel) -> None:
    from clutch_gateway.plant import hydraulics
    from clutch_gateway.plant.parameters import default_parameters as plant_parameters

    # The reduction's fidelity to the full model of the same structure: the ideal rig (the
    # shipped one adds what no reduction of it knows, docs/rig-realism.md).
    p = hydraulics.pack(hydraulics.ideal(plant_parameters("hydraulics")))
    x = hydraulics.advance(hydraulics.initial_state(p), 0.0, p, hydraulics.DEFAULT_STEP, 800)
    z = rest_state()[np.newaxis, :]
    n = 3000
    current = np.where((np.arange(n) >= 1000) & (np.arange(n) < 2000), 0.3, 0.0)
    full = np.empty(n)
    reduced = np.empty(n)
    for k in range(n):
        full[k], reduced[k] = x[7], z[0, CLUTCH]
        x = hydraulics.advance(x, current[k], p, hydraulics.DEFAULT_STEP, 8)
        z = model.propagate(z, current[k], 1e-3)
    err = (reduced - full)[200:] / 1e6
    assert np.sqrt(np.mean(err**2)) < 0.05
    # The seed's reduced model leads the full one by about 7 ms in the rise; ours by 9 ms.
    half = 0.5 * full[1999]
    lead = np.argmax(full > half) - np.argmax(reduced > half)
    assert 0 <= lead <= 12
