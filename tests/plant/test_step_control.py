"""The hydraulic step's error control: ROS2's embedded estimate, a step over tolerance made in parts.

The case is the one that broke the fixed step (issue 14): a spool held open at 0.3 A in hot
oil runs back across its overlap when the current falls to 0 A. The reference is the same
model (pilot target, friction anchor and level held over each 0.125 ms step, as the rig
defines them) integrated in 64 fixed parts of each step, which agrees with scipy's Radau at
rtol 1e-10 to 0.1 kPa (docs/rig-realism.md, "The fixed step at the spool's return").
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from clutch_gateway.plant import hydraulics, solenoid
from clutch_gateway.plant.integrator import ros2_error_norm, scratch, workspace
from clutch_gateway.plant.parameters import load_parameter_sets

H = hydraulics.DEFAULT_STEP
HOT_OIL = 363.15  # K, 90 degC: the warm-up's end


@njit
def _fixed_parts_into(
    x: np.ndarray,
    current: float,
    p: np.ndarray,
    parts: int,
    rows: np.ndarray,
    piv: np.ndarray,
    out: np.ndarray,
) -> None:
    """``len(out)`` steps of ``H`` as ``advance_into`` makes them, each in ``parts`` fixed ROS2 parts.

    Row ``k`` of ``out`` is the state after step ``k``.
    """
    ws = scratch(rows, piv)
    stiff = x[:8]
    phi, decay, dead = hydraulics._chain_constants(p, H)
    for k in range(out.shape[0]):
        level = hydraulics._friction_level(x[2], p)
        target = hydraulics._chain_step(x, current, p, phi, decay, dead)
        for _ in range(parts):
            hydraulics._ros2_into(stiff, target, x[hydraulics._ANCHOR], level, p, H / parts, ws)
        level = hydraulics._friction_level(x[2], p)
        x[hydraulics._ANCHOR] = solenoid.play(x[hydraulics._ANCHOR], x[1], 2.0 * level / p[hydraulics._KS])
        out[k] = stiff


def _fixed_parts(x: np.ndarray, current: float, p: np.ndarray, n: int, parts: int) -> np.ndarray:
    out = np.empty((n, 8))
    _fixed_parts_into(x, current, p, parts, *workspace(8), out)
    return out


def _return_case() -> tuple[np.ndarray, np.ndarray]:
    """The shipped actuator in hot oil at 1.2 MPa supply, settled 1 s at 0.3 A (spool open on its stop)."""
    p = hydraulics.pack(load_parameter_sets()["hydraulics"])
    hydraulics.set_operating_point(p, HOT_OIL, 1.2e6)
    x = hydraulics.advance(hydraulics.initial_state(p), 0.3, p, H, 8000)
    return x, p


def test_the_error_norm_is_the_largest_weighted_estimate_and_nan_is_too_large() -> None:
    k1 = np.array([1.0e8, 2.0, 4.0e3])
    k2 = np.array([1.0e8, 0.0, -4.0e3])
    # h/2 (k1 + k2) = (1e4, 1e-4 ... ) at h = 1e-4: 1e4 Pa against 2e4, 1e-4 against 1e-5.
    assert math.isclose(ros2_error_norm(k1, k2, 1e-4, (2.0e4, 1.0e-5, 1.0), 3), 10.0)
    assert math.isclose(ros2_error_norm(k1, k2, 1e-4, (2.0e4, math.inf, 1.0), 3), 0.5)
    k1[2] = math.nan
    assert not ros2_error_norm(k1, k2, 1e-4, (2.0e4, math.inf, 1.0), 3) <= 1.0


def test_the_spools_return_in_hot_oil_follows_the_converged_solution() -> None:
    x0, p = _return_case()
    n = 320  # 40 ms at 0 A: the spool crosses its overlap after some 15 ms
    reference = _fixed_parts(x0.copy(), 0.0, p, n, 64)
    fixed = _fixed_parts(x0.copy(), 0.0, p, n, 1)
    x = x0.copy()
    controlled = np.empty((n, 8))
    for k in range(n):
        x = hydraulics.advance(x, 0.0, p, H, 1)
        controlled[k] = x[:8]
    # The spool does run back to its exhaust side, and 0.125 ms steps do not follow it there.
    assert reference[-1, 1] < -1.5e-3
    assert np.abs(fixed[:, 3] - reference[:, 3]).max() > 100e3
    error = np.abs(controlled - reference).max(axis=0)
    # PS4 (output) and PS3 (clutch) within a few kPa, PS2 (the 1 cm^3 feedback chamber) and
    # the spool within the tolerance's order.
    assert error[3] < 15e3 and error[7] < 5e3, error / 1e3
    assert error[4] < 60e3 and error[1] < 30e-6, error


def test_a_settled_actuator_steps_exactly_as_the_fixed_step() -> None:
    # Settled, with the spool on its stop, no step is over the tolerance: the controlled
    # step is the fixed one, bit for bit (a log differs from the fixed step's only from
    # the first current step to or from 0 A on, where the spool crosses its overlap).
    x0, p = _return_case()
    fixed = _fixed_parts(x0.copy(), 0.3, p, 400, 1)
    x = x0.copy()
    for k in range(400):
        x = hydraulics.advance(x, 0.3, p, H, 1)
        assert np.array_equal(x[:8], fixed[k])
