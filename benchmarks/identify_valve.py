"""Identify the simplified valve model of clutch B from the rig's nominal hydraulics.

The ISS observer of Gao, Chen, Zhao and Sanada (IEEE TCST 18(2) 2010) needs the
"simplified control valve dynamics" (1c), ``dP/dt = (-P + K_v f(u)) / tau_v``: a static
current -> clutch-pressure map and one time constant. A TCU gets both from bench steps of
its valves; here the bench is the rig's nominal 8-state actuator (:mod:`clutch_gateway.plant.hydraulics`,
shipped parameters, no mismatch, no sensor noise), so that the gateway's nominal model is
identified the way a calibration engineer would identify it, never copied from the
plant's equations.

* Static map: the clutch pressure PS3 after 1.5 s at each constant current of a grid
  (the piston is at the kiss point and every transient has died out).
* Time constant: small current steps inside the working range (0.09 -> 0.11 A,
  0.11 -> 0.13 A, 0.13 -> 0.16 A, 0.16 -> 0.20 A); for each, the first-order lag with the
  same area between the step and the response, ``tau = integral(1 - x(t)) dt`` with
  ``x`` the normalised PS3 response (the method of moments: exact for a first-order lag,
  and for a higher-order lag the time constant with the same mean delay). The median
  over the steps is shipped.

Usage::

    python benchmarks/identify_valve.py

Prints the table and time constant to paste into ``gateway/params/driveline.toml``.
"""

from __future__ import annotations

import numpy as np

from clutch_gateway.plant import hydraulics
from clutch_gateway.plant.parameters import load_parameter_sets

#: Current grid of the static map, A: the dead band, the kiss region and the working range.
MAP_CURRENTS = (0.0, 0.05, 0.07, 0.08, 0.085, 0.09, 0.10, 0.12, 0.14, 0.17, 0.20, 0.23, 0.25, 0.26, 0.30)
#: Small steps (from, to) in A for the time constant, inside the working range.
STEPS = ((0.09, 0.11), (0.11, 0.13), (0.13, 0.16), (0.16, 0.20))
SETTLE = 1.5
STEP_WINDOW = 0.4


def _settled(p: np.ndarray, current: float) -> np.ndarray:
    h = hydraulics.DEFAULT_STEP
    return hydraulics.advance(hydraulics.initial_state(p), current, p, h, round(SETTLE / h))


def static_map(p: np.ndarray) -> list[tuple[float, float]]:
    """(current A, settled clutch pressure Pa) on :data:`MAP_CURRENTS`."""
    return [(i, float(hydraulics.sensor_pressures(_settled(p, i))[2])) for i in MAP_CURRENTS]


def step_time_constant(p: np.ndarray, i0: float, i1: float) -> float:
    """Method-of-moments first-order time constant of PS3 for a current step i0 -> i1, s."""
    h = hydraulics.DEFAULT_STEP
    x = _settled(p, i0)
    p0 = hydraulics.sensor_pressures(x)[2]
    n = round(STEP_WINDOW / h)
    trace = np.empty(n)
    for k in range(n):
        x = hydraulics.advance(x, i1, p, h, 1)
        trace[k] = hydraulics.sensor_pressures(x)[2]
    normalised = (trace - p0) / (trace[-1] - p0)
    return float(np.sum(1.0 - normalised) * h)


def main() -> None:
    p = hydraulics.pack(load_parameter_sets()["hydraulics"])
    table = static_map(p)
    print("current_A  pressure_Pa")
    for i, pc in table:
        print(f"{i:9.3f}  {pc:11.0f}")
    taus = [step_time_constant(p, a, b) for a, b in STEPS]
    for (a, b), tau in zip(STEPS, taus, strict=True):
        print(f"step {a:.2f} -> {b:.2f} A: tau = {tau * 1e3:.1f} ms")
    print(f"median tau = {float(np.median(taus)) * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
