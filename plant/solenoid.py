"""The solenoid's input side: current driver, coil, magnetic hysteresis, armature stage.

What the TCU commands is not what pushes on the PCV's spool. Between the two, in order:

1. the current driver's dead time (PWM period and current-loop sampling, 1-2 ms);
2. the coil's electrical lag, ``L/R``, with the copper resistance rising with temperature;
3. magnetic hysteresis in the current-to-force map, a play (backlash) operator on the
   coil current: the force, hence the pilot pressure, follows the current up along one
   branch and down along another, a band ``w`` apart in current;
4. the static map f(i) (``hydraulics.pilot_target``);
5. the armature and pilot spool of a direct-acting pressure solenoid: a mass on the
   hydraulic spring of its own pressure feedback, damped by the oil it moves in, hence a
   second-order stage whose damping falls as the oil thins; underdamped, it overshoots.

All are linear between their inputs' samples or memoryless, so each is stepped exactly
(zero-order hold on the hydraulic sub-step): these functions give the step's constants
and the steps; :mod:`clutch_gateway.plant.hydraulics` keeps their states (its
``STATE_NAMES``) and feeds the result to the stiff model as the pilot target.
Sources and values: ``docs/rig-realism.md``, "Valve, solenoid and oil".
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: Temperature at which coil resistances are stated (datasheets, IEC 60028), K.
COIL_REFERENCE_TEMPERATURE = 293.15


@njit(cache=True, error_model="numpy")
def coil_time_constant(inductance: float, r20: float, alpha: float, temperature: float) -> float:
    """Electrical time constant ``L / R(T)`` in s, ``R(T) = r20 (1 + alpha (T - 293.15 K))``."""
    return float(inductance / (r20 * (1.0 + alpha * (temperature - COIL_REFERENCE_TEMPERATURE))))


@njit(cache=True, error_model="numpy", inline="always")
def delay(line: np.ndarray, start: int, n: int, value: float) -> float:
    """Push ``value`` into the register ``line[start:start + n]``; return the one pushed ``n`` calls ago.

    ``n = 0`` is no delay. A shift, not a ring index: a register full of one value is left
    bit for bit as it was, so a settled driver is a fixed point of the step (the rig skips
    actuators at rest, ``rig._advance_actuator``).
    """
    if n <= 0:
        return value
    out = float(line[start + n - 1])
    for j in range(start + n - 1, start, -1):
        line[j] = line[j - 1]
    line[start] = value
    return out


@njit(cache=True, error_model="numpy", inline="always")
def play(state: float, current: float, half_width: float) -> float:
    """Play (backlash) operator: the output follows ``current`` only once it is ``half_width`` away.

    Rising, the output is ``current - half_width``; falling, ``current + half_width``; in
    between it holds. Rate-independent, so a slow sweep shows the full band ``2 half_width``.
    """
    if current > state + half_width:
        return current - half_width
    if current < state - half_width:
        return current + half_width
    return state


@njit(cache=True, error_model="numpy")
def second_order_zoh(wn: float, zeta: float, h: float) -> tuple[float, float, float, float, float, float]:
    """Exact zero-order-hold step of ``y'' + 2 zeta wn y' + wn^2 y = wn^2 u`` over ``h`` s.

    Returns ``phi11, phi12, phi21, phi22, g1, g2`` with ``[y, y']_{k+1} = Phi [y, y']_k + g u_k``.
    ``Phi = expm(A h)`` by scaling and squaring of its Taylor series (any damping, under-,
    critically or over-damped, without case analysis); ``g = A^-1 (Phi - I) b``.
    """
    a11, a12, a21, a22 = 0.0, h, -wn * wn * h, -2.0 * zeta * wn * h
    norm = max(abs(a11) + abs(a21), abs(a12) + abs(a22))
    squarings = 0
    while norm > 0.25:
        norm *= 0.5
        squarings += 1
    scale = 0.5**squarings
    a11, a12, a21, a22 = a11 * scale, a12 * scale, a21 * scale, a22 * scale
    # Taylor series to the 14th power: the terms fall below 0.25^14 / 14! of the norm.
    e11, e12, e21, e22 = 1.0, 0.0, 0.0, 1.0
    t11, t12, t21, t22 = 1.0, 0.0, 0.0, 1.0
    for k in range(1, 15):
        t11, t12, t21, t22 = (
            (t11 * a11 + t12 * a21) / k,
            (t11 * a12 + t12 * a22) / k,
            (t21 * a11 + t22 * a21) / k,
            (t21 * a12 + t22 * a22) / k,
        )
        e11 += t11
        e12 += t12
        e21 += t21
        e22 += t22
    for _ in range(squarings):
        e11, e12, e21, e22 = (
            e11 * e11 + e12 * e21,
            e11 * e12 + e12 * e22,
            e21 * e11 + e22 * e21,
            e21 * e12 + e22 * e22,
        )
    # A^-1 = [[-2 zeta wn, -1], [wn^2, 0]] / wn^2 and b = [0, wn^2]: A^-1 (Phi - I) b.
    return e11, e12, e21, e22, -2.0 * zeta * wn * e12 - (e22 - 1.0), wn * wn * e12


@njit(cache=True, error_model="numpy", inline="always")
def natural_step(
    y: float, v: float, u: float, phi: tuple[float, float, float, float, float, float]
) -> tuple[float, float]:
    """One step of :func:`second_order_zoh`'s ``phi`` from ``(y, y')`` with the input ``u`` held."""
    return (
        phi[0] * y + phi[1] * v + phi[4] * u,
        phi[2] * y + phi[3] * v + phi[5] * u,
    )
