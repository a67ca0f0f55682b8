"""The rig's compiled steps give the bits of the textbook ROS2 step they replace.

The rig steps its models in place (:mod:`clutch_gateway.plant.integrator`'s ``*_into``
stages) and evaluates the finite-difference Jacobian sparsely (each perturbation
recomputes only the derivatives that depend on the moved state). Neither may change a
single bit: the reference here is the step written as the integrator's docstring spells
it, from the models' public right-hand sides, ``fd_points`` and the allocating stages.
"""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from numba import njit

from clutch_gateway.plant import hydraulics, powertrain
from clutch_gateway.plant.effects import IDEAL
from clutch_gateway.plant.integrator import (
    GAMMA,
    fd_points,
    fd_steps_into,
    lu_factor,
    lu_solve,
    ros2_first_stage,
    ros2_second_stage,
    ros2_second_stage_into,
    scratch,
    workspace,
)
from clutch_gateway.plant.parameters import load_parameter_sets
from clutch_gateway.plant.rig import Rig
from clutch_gateway.plant.scenario import load_scenario


def _bits(a: np.ndarray) -> np.ndarray:
    """The bit patterns of a float array: equal ones are equal to the sign of a zero."""
    return np.ascontiguousarray(a, dtype=np.float64).view(np.int64)


@njit
def _hydraulic_step(x: np.ndarray, current: float, p: np.ndarray, h: float) -> np.ndarray:
    # The integrated states alone, the friction anchored at the spool: the textbook step
    # of rhs. The solenoid chain and the anchor, stepped outside ROS2, are left out (the
    # comparison below switches them off in a copy of the parameters).
    u = np.array([current])
    f0 = hydraulics.rhs(x, u, p)
    xs, dx = fd_points(x, hydraulics._SCALE)
    fs = np.empty_like(xs)
    for j in range(x.shape[0]):
        fs[j] = hydraulics.rhs(xs[j], u, p)
    lu, piv, k1 = ros2_first_stage(f0, fs, dx, h)
    return ros2_second_stage(lu, piv, x, k1, hydraulics.rhs(x + h * k1, u, p), h)


@njit
def _in_place_steps(
    x: np.ndarray, current: float, p: np.ndarray, h: float, n: int, rows: np.ndarray, piv: np.ndarray
) -> np.ndarray:
    # The fixed step the rig's error-controlled one is made of (hydraulics._ros2_into), with
    # the chain and the friction off as above; test_step_control checks that a step the
    # control accepts is this one, bit for bit.
    ws = scratch(rows, piv)
    stiff = x[:8].copy()
    target = hydraulics.pilot_target(current, p)
    for _ in range(n):
        hydraulics._ros2_into(stiff, target, stiff[1], 1.0, p, h, ws)
    return stiff


@njit
def _powertrain_step(y: np.ndarray, u: np.ndarray, p: np.ndarray, h: float) -> np.ndarray:
    f0 = powertrain.rhs(y, u, p)
    ys, dy = fd_points(y, powertrain._SCALE)
    fs = np.empty_like(ys)
    for j in range(y.shape[0]):
        fs[j] = powertrain.rhs(ys[j], u, p)
    lu, piv, k1 = ros2_first_stage(f0, fs, dy, h)
    return ros2_second_stage(lu, piv, y, k1, powertrain.rhs(y + h * k1, u, p), h)


@njit
def _hydraulic_rows(x: np.ndarray, target: float, p: np.ndarray, rows: np.ndarray, piv: np.ndarray) -> None:
    # The friction's anchor and level held, as over a step (advance_into).
    ws = scratch(rows, piv)
    anchor = x[hydraulics._ANCHOR]
    level = hydraulics._friction_level(x[2], p)
    stiff = x[:8]
    parts, stops = hydraulics._rhs_stops_into(stiff, target, anchor, level, p, ws.f0)
    fd_steps_into(stiff, hydraulics._SCALE, ws.dx)
    hydraulics._perturbed_rows(stiff, target, anchor, level, p, ws.f0, parts, stops, ws.dx, ws.fs)


@njit
def _held_rhs(xs: np.ndarray, state: np.ndarray, target: float, p: np.ndarray) -> np.ndarray:
    """The full right-hand side at each row of ``xs``, the friction's anchor and level those of ``state``."""
    out = np.empty((xs.shape[0], 8))
    level = hydraulics._friction_level(state[2], p)
    for j in range(xs.shape[0]):
        hydraulics._rhs_into(xs[j], target, state[hydraulics._ANCHOR], level, p, out[j])
    return out


@njit
def _powertrain_rows(y: np.ndarray, u: np.ndarray, p: np.ndarray, rows: np.ndarray, piv: np.ndarray) -> None:
    ws = scratch(rows, piv)
    parts = powertrain._rhs_into(y, u, p, ws.f0)
    fd_steps_into(y, powertrain._SCALE, ws.dx)
    powertrain._perturbed_rows(y, u, p, ws.f0, parts, ws.dx, ws.fs)


@pytest.fixture(scope="module")
def trajectory() -> tuple[Rig, list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]]:
    """Rig states and commands along the 1-2 upshift (launch, fill, torque and inertia phases,
    both clutches moving), with model error so that A and B differ: one tick in 40."""
    rig = Rig(load_scenario("shift-1-2"), load_parameter_sets(), seed=3, mismatch=0.05)
    out = []
    for _ in range(250):
        block = rig.run(40)
        out.append((rig._xa.copy(), rig._xb.copy(), rig._y.copy(), block.commands[-1].copy()))
    return rig, out


def test_first_stage_skips_only_divisions_of_zero_by_positive_steps() -> None:
    # Half the entries do not depend on the perturbed state: an exactly zero difference,
    # whose signed zero the stage writes without dividing. The factors must be those of
    # the formula's matrix to the sign of every zero.
    rng = np.random.default_rng(4)
    n, h = 6, 1e-4
    f0 = rng.standard_normal(n)
    fs = f0 + rng.standard_normal((n, n)) * (rng.random((n, n)) < 0.5)
    dx = rng.uniform(1e-8, 1e-6, n)
    w, piv, k1 = ros2_first_stage(f0, fs, dx, h)
    expected = np.ascontiguousarray((-GAMMA * h * (fs - f0) / dx[:, None]).T)
    expected[np.diag_indices(n)] += 1.0
    expected_piv = np.empty(n, dtype=np.int64)
    lu_factor(expected, expected_piv)
    expected_k1 = f0.copy()
    lu_solve(expected, expected_piv, expected_k1)
    assert np.array_equal(_bits(w), _bits(expected))
    assert np.array_equal(piv, expected_piv)
    assert np.array_equal(_bits(k1), _bits(expected_k1))
    x, f1 = rng.standard_normal(n), rng.standard_normal(n)
    in_place = x.copy()
    ros2_second_stage_into(w, piv, in_place, k1, f1, h, np.empty(n), in_place, n)
    k2 = f1 - 2.0 * k1
    lu_solve(w, piv, k2)
    assert np.array_equal(_bits(in_place), _bits(x + h * (1.5 * k1 + 0.5 * k2)))


def test_sparse_jacobian_rows_are_the_full_evaluations(trajectory) -> None:  # type: ignore[no-untyped-def]
    rig, states = trajectory
    rows, piv = workspace(8)
    prows, ppiv = workspace(6)
    rng = np.random.default_rng(8)
    for xa, xb, y, cmd in states:
        for x, current, p in ((xa, cmd[0], rig._pa), (xb, cmd[1], rig._pb)):
            # Also off the trajectory: spool and piston against their stops, odd pressures.
            odd = x.copy()
            odd[:8] *= rng.uniform(0.5, 1.5, 8)
            for state in (x, odd):
                target = hydraulics.pilot_target(current, p)
                _hydraulic_rows(state, target, p, rows, piv)
                xs, _ = fd_points(state[:8], hydraulics._SCALE)
                full = _held_rhs(xs, state, target, p)
                assert np.array_equal(_bits(rows[:8]), _bits(full))
        u = np.array([hydraulics.pack_force(xa, rig._pa), hydraulics.pack_force(xb, rig._pb), *cmd[2:5]])
        for state in (y, y * rng.uniform(0.5, 1.5, 6)):
            _powertrain_rows(state, u, rig._pp, prows, ppiv)
            ys, _ = fd_points(state, powertrain._SCALE)
            full = np.array([powertrain.rhs(ys[j], u, rig._pp) for j in range(6)])
            assert np.array_equal(_bits(prows[:6]), _bits(full))


def test_in_place_steps_follow_the_textbook_step_bit_for_bit(trajectory) -> None:  # type: ignore[no-untyped-def]
    rig, states = trajectory
    h_h, h_p = hydraulics.DEFAULT_STEP, powertrain.DEFAULT_STEP
    for xa, xb, y, cmd in states[::10]:
        for x, current, packed in ((xa, cmd[0], rig._pa), (xb, cmd[1], rig._pb)):
            # The shipped rig's stiff physics (friction, leakage, air, temperature) without
            # the parts that are stepped outside ROS2: the solenoid chain and the anchor.
            p = packed.copy()
            p[hydraulics._ON_CHAIN] = 0.0
            p[hydraulics._ON_FRICTION] = 0.0
            ref = x[:8].copy()
            for _ in range(40):
                ref = _hydraulic_step(ref, current, p, h_h)
            assert np.array_equal(_bits(_in_place_steps(x, current, p, h_h, 40, *workspace(8))), _bits(ref))
        u = np.array([hydraulics.pack_force(xa, rig._pa), hydraulics.pack_force(xb, rig._pb), *cmd[2:5]])
        ref = y.copy()
        for _ in range(20):
            ref = _powertrain_step(ref, u, rig._pp, h_p)
        assert np.array_equal(_bits(powertrain.advance(y, u, rig._pp, h_p, 20)), _bits(ref))


def test_the_rig_reports_the_same_however_its_ticks_are_grouped() -> None:
    params = load_parameter_sets()
    whole = Rig(load_scenario("sine"), params, seed=9, mismatch=0.02).run(2600)
    rig = Rig(load_scenario("sine"), params, seed=9, mismatch=0.02)
    sizes = [1, 1, 7, 999, 1, 1000, 3, 588]
    parts = [rig.run(n) for n in sizes]
    for name in ("ticks", "times", "commands", "truth", "measured"):
        joined = np.concatenate([getattr(b, name) for b in parts])
        assert np.array_equal(joined.view(np.int64), getattr(whole, name).view(np.int64)), name


#: The shipped actuator's effects, none of the rig's outside it.
ACTUATOR_EFFECTS = frozenset(hydraulics.EFFECTS)


@pytest.mark.parametrize("ideal", [True, False], ids=["ideal", "shipped"])
def test_an_actuator_at_rest_is_skipped_without_changing_a_bit(ideal: bool) -> None:
    # Clutch A is held at line pressure until the upshift at 7.5 s: its state becomes a fixed
    # point of the step, which the rig then stops computing. The truth must be what stepping
    # every actuator every time gives. The ideal rig gets there within 1.2 s; whether the
    # shipped actuator does hangs on the rounding of its friction and air terms, but it must
    # give the same truth either way. The rig's effects outside the actuator (the line's
    # ripple, drift: test_rig_effects.py has the skip with a changing operating point) are
    # left out, since the reference below steps the actuators alone.
    params = load_parameter_sets()
    rig = Rig(load_scenario("shift-1-2"), params, seed=2, effects=IDEAL if ideal else ACTUATOR_EFFECTS)
    xa, xb, y = rig._xa.copy(), rig._xb.copy(), rig._y.copy()
    block = rig.run(1200)
    if ideal:
        assert rig._still[0, 0] == block.commands[-1, 0] == 0.3  # the skip is what this test exercises
    u = np.zeros(5)
    for k, cmd in enumerate(block.commands):
        currents = (
            hydraulics.solenoid_current(xa, cmd[0], rig._pa),
            hydraulics.solenoid_current(xb, cmd[1], rig._pb),
        )
        truth = [*currents, *hydraulics.sensor_pressures(xa), *hydraulics.sensor_pressures(xb), *y[:3]]
        assert np.array_equal(_bits(np.array(truth)), _bits(block.truth[k])), k
        u[2:] = cmd[2:5]
        for _ in range(4):
            xa = hydraulics.advance(xa, cmd[0], rig._pa, hydraulics.DEFAULT_STEP, 2)
            xb = hydraulics.advance(xb, cmd[1], rig._pb, hydraulics.DEFAULT_STEP, 2)
            u[0], u[1] = hydraulics.pack_force(xa, rig._pa), hydraulics.pack_force(xb, rig._pb)
            y = powertrain.advance(y, u, rig._pp, powertrain.DEFAULT_STEP, 1)


#: Counts numba's allocations in compiled code (NUMBA_NRT_STATS is read at start-up: a child).
_COUNT_ALLOCATIONS = """
from numba.core.runtime import rtsys
from clutch_gateway.plant.parameters import load_parameter_sets
from clutch_gateway.plant.rig import Rig
from clutch_gateway.plant.scenario import load_scenario
rig = Rig(load_scenario("shift-1-2"), load_parameter_sets(), seed=1)
rig.run(1000)
for n in (100, 1000):
    before = rtsys.get_allocation_stats().alloc
    rig.run(n)
    print(rtsys.get_allocation_stats().alloc - before)
"""


def test_a_block_of_ticks_allocates_no_memory_per_tick() -> None:
    # The actuators' rest test copied the 37-state vector every powertrain step: eight
    # allocations a tick in the compiled loop, which the live loop's one-tick calls pay too.
    env = {**os.environ, "NUMBA_NRT_STATS": "1"}
    child = subprocess.run(
        [sys.executable, "-c", _COUNT_ALLOCATIONS], env=env, capture_output=True, text=True, check=True
    )
    hundred, thousand = (int(line) for line in child.stdout.split())
    assert hundred == thousand, (hundred, thousand)
