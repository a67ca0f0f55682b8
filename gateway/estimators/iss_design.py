"""Offline gain design of the reduced-order ISS clutch-pressure observer.

Gao, Chen, Zhao and Sanada, "A Reduced-Order Nonlinear Clutch Pressure Observer for
Automatic Transmission", IEEE TCST 18(2) 2010, §III. With P_hat = z + l y the error
e = P_B - P_hat obeys (their (8))

    de/dt = -(1/tau_v + l g(y)) e + d_P - l d_y,

and with V = e^2/2 and Young's inequality it is ISS with decay rate alpha if (11)

    1/tau_v + l g_j >= alpha + gamma/2        at every vertex g_j of the polytope of g,

which for our scalar error is the paper's LMI (21) at each vertex: linear in l, so the
smallest admissible |l| is found in closed form instead of by a convex solver (no cvxpy):
``|l| = max(0, alpha + gamma/2 - 1/tau_v) / min_j |g_j|`` with the sign of -g. The
steady offset then obeys (15), written here with both model errors as inputs,

    |e(inf)| <= (dbar_P + |l| dbar_y) / sqrt(2 alpha gamma).

Remark 3.1 of the paper: a larger gamma lowers the offset bound but raises the gain. With
|l| affine in gamma the bound is (A + B gamma) / sqrt(2 alpha gamma), A = dbar_P + (alpha -
1/tau_v) dbar_y / s, B = dbar_y / (2 s), s = min |g_j|, whose minimum is at gamma = A / B:
the paper's iteration S2-S5 solved analytically. Discretised at the observer rate by
forward Euler (as the paper does at 100 Hz), the error pole at each vertex is
``1 - T_s (1/tau_v + l g_j)``; gamma is capped where the most negative pole reaches
``discrete_pole_min`` (a margin inside the unit circle), so the guard |pole| < 1 holds over
the whole operating set with room for model error.

The polytope: mu(|s|) over the phase's slip range (the table is monotone, so its ends
are vertices), z_B R_B A_B scaled by 1 +- ``design_clutch_uncertainty``, the inertias by
1 +- ``design_inertia_uncertainty`` and, in the torque phase, the vehicle mass at its
nominal and off-nominal value (the paper's 1500 and 1725 kg).

Run ``python -m clutch_gateway.gateway.estimators.iss_design`` to print the gains, vertices, bounds and
discrete margins of the shipped parameters.
"""

from __future__ import annotations

import itertools
import math
import sys
from dataclasses import dataclass

from clutch_gateway.calib.parameters import ParameterSet
from clutch_gateway.gateway.estimators.driveline_model import (
    SLIP_SIGN_SCALE,
    SPEED_PHASES,
    DrivelineModel,
    Phase,
    default_parameters,
)

#: Prefix of each phase's parameters in ``observers.toml``.
PHASE_KEYS: dict[Phase, str] = {Phase.TORQUE: "torque", Phase.INERTIA: "inertia"}


@dataclass(frozen=True)
class PhaseDesign:
    """The designed ISS gain of one phase and its certificates (SI units).

    Attributes
    ----------
    phase : Phase
        ``TORQUE`` or ``INERTIA``.
    vertices : tuple of float
        g_j of the polytope, rad/s^2 per Pa.
    gamma : float
        Young's-inequality parameter chosen, 1/s.
    gain : float
        l, the gain on the phase's output y, Pa per rad/s.
    paper_gain : tuple of float
        The same gain as the paper's L on y = [w_t, w_s], Pa per rad/s.
    decay_rate : float
        min_j (1/tau_v + l g_j), the guaranteed continuous-time decay rate, 1/s.
    offset_bound : float
        (dbar_P + |l| dbar_y) / sqrt(2 alpha gamma), Pa.
    poles : tuple of float
        Forward-Euler error poles 1 - T_s (1/tau_v + l g_j) at the vertices.
    """

    phase: Phase
    vertices: tuple[float, ...]
    gamma: float
    gain: float
    paper_gain: tuple[float, float]
    decay_rate: float
    offset_bound: float
    poles: tuple[float, ...]

    @property
    def margin(self) -> float:
        """1 - max_j |pole_j|: how far inside the unit circle the worst vertex is."""
        return 1.0 - max(abs(p) for p in self.poles)


def discrete_poles(gain: float, vertices: tuple[float, ...], tau_v: float, step: float) -> tuple[float, ...]:
    """Forward-Euler error poles ``1 - T_s (1/tau_v + l g_j)`` at each vertex."""
    return tuple(1.0 - step * (1.0 / tau_v + gain * g) for g in vertices)


def check_stability(gain: float, vertices: tuple[float, ...], tau_v: float, step: float) -> float:
    """Return the margin 1 - max|pole| of the guard |1 - T_s (1/tau_v + l g)| < 1.

    Raises
    ------
    ValueError
        If a vertex has |pole| >= 1, i.e. the gain is unstable at this step.
    """
    poles = discrete_poles(gain, vertices, tau_v, step)
    worst = max(abs(p) for p in poles)
    if worst >= 1.0:
        raise ValueError(
            f"gain {gain:.4g} Pa/(rad/s) is unstable at T_s = {step:g} s: "
            f"|1 - T_s (1/tau_v + l g)| reaches {worst:.3f} >= 1 "
            f"(poles {', '.join(f'{p:.3f}' for p in poles)})"
        )
    return 1.0 - worst


def vertices(model: DrivelineModel, phase: Phase, settings: ParameterSet) -> tuple[float, ...]:
    """The vertices g_j of the polytope of g over the phase's operating set (module docstring)."""
    key = PHASE_KEYS[phase]
    slips = (settings.scalar("phase_lock_slip"), settings.scalar(f"{key}_slip_max"))
    if phase is Phase.TORQUE:
        slips = (settings.scalar("torque_slip_min"), slips[1])
    k_values = [model.clutch_gain(s) for s in slips]
    dc = settings.scalar("design_clutch_uncertainty")
    di = settings.scalar("design_inertia_uncertainty")
    masses: tuple[float | None, ...] = (None,)
    if phase is Phase.TORQUE:
        off = settings.scalar("design_offnominal_mass")
        masses = (None, model.vehicle_inertia * off / model.vehicle_mass)
    out = []
    for k, c, j, jv in itertools.product(k_values, (1.0 - dc, 1.0 + dc), (1.0 - di, 1.0 + di), masses):
        m = model.speed_model(phase, inertia_scale=j, vehicle_inertia=jv)
        out.append(-m.pressure_weight * k * c / m.inertia)
    return tuple(out)


def design_phase(model: DrivelineModel, phase: Phase, settings: ParameterSet) -> PhaseDesign:
    """Design the ISS gain of ``phase`` (module docstring).

    Raises
    ------
    ValueError
        If the polytope straddles g = 0 (no constant gain can satisfy (11) on it), or the
        parameters admit no stable gain.
    """
    key = PHASE_KEYS[phase]
    tau = model.valve_time_constant
    alpha = settings.scalar("decay_rate")
    step = 1.0 / settings.scalar("rate_hz")
    d_p = settings.scalar("valve_error_rate_bound")
    d_y = settings.scalar(f"{key}_speed_error_bound")
    pole_min = settings.scalar("discrete_pole_min")
    g = vertices(model, phase, settings)
    if not (all(v < 0.0 for v in g) or all(v > 0.0 for v in g)):
        raise ValueError(f"{phase.name}: the polytope of g straddles 0: {g}")
    sign = -1.0 if g[0] < 0.0 else 1.0
    s_min = min(abs(v) for v in g)
    s_max = max(abs(v) for v in g)
    a_max = (1.0 - pole_min) / step
    if a_max <= 1.0 / tau:
        raise ValueError(f"T_s = {step:g} s: even l = 0 puts the pole below {pole_min}")
    gamma_lo = max(2.0 * (1.0 / tau - alpha), 0.0)
    gamma_hi = 2.0 * ((a_max - 1.0 / tau) * s_min / s_max + 1.0 / tau - alpha)
    a_coef = d_p + (alpha - 1.0 / tau) * d_y / s_min
    b_coef = d_y / (2.0 * s_min)
    gamma = gamma_hi if b_coef <= 0.0 else min(max(a_coef / b_coef, gamma_lo), gamma_hi)
    gamma = max(gamma, sys.float_info.min)
    excess = alpha + gamma / 2.0 - 1.0 / tau
    gain = sign * excess / s_min if excess > 0.0 else 0.0
    sm = model.speed_model(phase)
    return PhaseDesign(
        phase=phase,
        vertices=g,
        gamma=gamma,
        gain=gain,
        paper_gain=sm.paper_gain(gain),
        decay_rate=min(1.0 / tau + gain * v for v in g),
        offset_bound=(d_p + abs(gain) * d_y) / math.sqrt(2.0 * alpha * gamma),
        poles=discrete_poles(gain, g, tau, step),
    )


def design(model: DrivelineModel | None = None,
           settings: ParameterSet | None = None) -> dict[Phase, PhaseDesign]:
    """Design both phases' gains from the shipped (or given) parameters."""
    model = DrivelineModel.from_parameters() if model is None else model
    settings = default_parameters("observers") if settings is None else settings
    return {phase: design_phase(model, phase, settings) for phase in SPEED_PHASES}


def report(designs: dict[Phase, PhaseDesign], settings: ParameterSet) -> str:
    """Human-readable summary of :func:`design`: gains, vertices, bounds, margins."""
    lines = [
        "ISS observer design (Gao, Chen, Zhao, Sanada, IEEE TCST 18(2) 2010, section III)",
        f"  rate {settings.scalar('rate_hz'):g} Hz, decay rate alpha {settings.scalar('decay_rate'):g} 1/s, "
        f"pole floor {settings.scalar('discrete_pole_min'):g}, valve model error bound "
        f"{settings.scalar('valve_error_rate_bound'):.3g} Pa/s, sgn(s) smoothed over {SLIP_SIGN_SCALE} rad/s",
    ]
    for phase, d in designs.items():
        key = PHASE_KEYS[phase]
        shipped = settings.scalar(f"{key}_gain")
        lines += [
            f"{phase.name.lower()} phase:",
            "  vertices g_j [rad/s^2 per Pa]: " + ", ".join(f"{v:.4e}" for v in d.vertices),
            f"  gamma {d.gamma:.4g} 1/s -> gain l {d.gain:.5g} Pa/(rad/s) on y "
            f"(paper form L = [{d.paper_gain[0]:.5g}, {d.paper_gain[1]:.5g}] on [w_t, w_s]); "
            f"shipped {shipped:.5g}",
            f"  decay rate min(1/tau + l g) {d.decay_rate:.4g} 1/s; "
            f"offset bound {d.offset_bound / 1e6:.4f} MPa "
            f"(speed model error bound {settings.scalar(f'{key}_speed_error_bound'):g} rad/s^2)",
            "  discrete poles 1 - T_s(1/tau + l g): " + ", ".join(f"{p:.3f}" for p in d.poles)
            + f"; margin 1 - max|pole| = {d.margin:.3f}",
        ]
    return "\n".join(lines) + "\n"


def main() -> None:
    """Print the design of the shipped parameters (``python -m
    clutch_gateway.gateway.estimators.iss_design``)."""
    settings = default_parameters("observers")
    sys.stdout.write(report(design(settings=settings), settings))


if __name__ == "__main__":
    main()
