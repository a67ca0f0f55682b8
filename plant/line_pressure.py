"""The line pressure the clutch valves are fed with: regulator droop and pump ripple.

The seed's test rig fed its valve from a constant 1.2 MPa; in a transmission the line is
an engine-driven pump and a spring-loaded regulator valve. Two things of it reach the
clutch valves' inlets (``docs/rig-realism.md``):

* **droop**: a proportional regulator holds its set pressure only at zero flow; the flow
  the clutches draw while they fill and compress their packs pulls the line down by the
  droop ``R = line_droop / line_droop_flow`` per m^3/s, with the regulator's lag ``tau``::

      tau dq/dt = Q - q,   Q = sum over the clutches of max(A_c v_c, 0)

* **ripple**: a positive-displacement pump delivers one pulse per displacement element
  (gerotor teeth, vanes), so the line carries a ripple at ``n`` times the engine speed::

      p_line = p_set - R q + a p_set sin(phi),   dphi/dt = n w_e

The flow demand is the piston's swept volume rate, what the fill and the pack's
compression take from the line; the valve's own leakage and the chambers' compression
are left out of it. Each actuator keeps its own set pressure (its ``line_pressure``
parameter, perturbed by ``--mismatch`` like the rest), droop and ripple are the supply's
and the same for both.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from clutch_gateway.calib.parameters import ParameterSet
from clutch_gateway.plant.errors import ParameterError
from clutch_gateway.plant.hydraulics import STATE_NAMES

#: Parameters of ``plant/params/powertrain.toml`` the supply reads.
PARAMETERS = ("line_droop", "line_droop_flow", "line_regulator_time_constant", "pump_elements", "line_ripple")

# Positions in the packed supply parameters.
_R = 0  # droop, Pa s/m^3
_TAU = 1  # regulator lag, s
_N = 2  # pump elements
_A = 3  # ripple amplitude, fraction of the set pressure
_SIZE = 4

#: Lowest line pressure, a fraction of the set pressure: the linear droop's floor.
MIN_LINE_FRACTION = 0.1

#: Index of the piston velocity in the hydraulic state.
_VC = STATE_NAMES.index("piston_velocity")

_TWO_PI = 2.0 * math.pi


def pack(params: ParameterSet) -> np.ndarray:
    """The supply's parameters from the powertrain set, flat for the compiled step.

    Raises
    ------
    ParameterError
        If one is missing, or ``pump_elements`` is not a whole number.
    """
    s = {name: params.scalar(name) for name in PARAMETERS}
    if s["pump_elements"] != round(s["pump_elements"]):
        raise ParameterError(
            f"{params.origin}: pump_elements must be a whole number, got {s['pump_elements']!r}"
        )
    out = np.empty(_SIZE)
    out[_R] = s["line_droop"] / s["line_droop_flow"]
    out[_TAU] = s["line_regulator_time_constant"]
    out[_N] = s["pump_elements"]
    out[_A] = s["line_ripple"]
    return out


def initial_state() -> np.ndarray:
    """Supply state at rest: no flow drawn, ripple phase 0 (filtered flow m^3/s, phase rad)."""
    return np.zeros(2)


@njit(cache=True, error_model="numpy")
def flow_demand(x: np.ndarray, piston_area: float) -> float:
    """Flow in m^3/s an actuator at ``x`` draws from the line: its piston's swept rate as it advances."""
    return float(max(piston_area * x[_VC], 0.0))


@njit(cache=True, error_model="numpy")
def advance(state: np.ndarray, demand: float, engine_speed: float, h: float, lp: np.ndarray) -> None:
    """Advance the supply ``state`` by ``h`` s at flow ``demand`` (m^3/s) and engine speed (rad/s), in place.

    The regulator's lag is stepped exactly for the held demand, so any step is stable.
    """
    state[0] = demand + (state[0] - demand) * math.exp(-h / lp[_TAU])
    phase = state[1] + lp[_N] * max(engine_speed, 0.0) * h
    state[1] = phase - _TWO_PI if phase >= _TWO_PI else phase


@njit(cache=True, error_model="numpy")
def line_pressure(state: np.ndarray, set_pressure: float, lp: np.ndarray) -> float:
    """Line pressure in Pa at the valve inlet for the regulator's ``set_pressure`` (Pa)."""
    line = set_pressure - lp[_R] * state[0] + lp[_A] * set_pressure * math.sin(state[1])
    # The droop is linear over the flows of a fill (its parameter's 20 L/min); a demand far
    # beyond them, as a diverging actuator's, must not take the line to or below tank.
    return float(max(line, MIN_LINE_FRACTION * set_pressure))


def ripple_frequency(engine_speed: float, lp: np.ndarray) -> float:
    """Frequency in Hz of the pump ripple at ``engine_speed`` (rad/s): elements times the engine's."""
    return float(lp[_N] * engine_speed / _TWO_PI)
