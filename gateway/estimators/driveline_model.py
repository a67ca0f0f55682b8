"""The TCU's nominal driveline model for the speed-based clutch-pressure observers.

Gao, Chen, Zhao and Sanada, "A Reduced-Order Nonlinear Clutch Pressure Observer for
Automatic Transmission", IEEE TCST 18(2) 2010, write the measured speed dynamics of each
shift phase as affine in the unknown pressure of the on-coming clutch B, their (5a),

    dy/dt = phi(y, w_e) + g(y) P_B + d_y,

and the pressure through the "simplified control valve dynamics" (1c),

    dP_B/dt = (-P_B + K_v f(u)) / tau_v + d_P,

with the engine, converter and friction characteristics as lookup tables "in their
original form". This module evaluates phi and g for the two phases the observer runs in,
and the valve model for all phases; the ISS, valve and SMO observers share it.

Topology (``plant/powertrain.py``, met here only through the nominal tables of
``gateway/params/driveline.toml``): the turbine drives the ring, the carrier is the
output, clutch A brakes the sun (1st gear, ratio i_1 = 1 + rho), clutch B couples ring
and carrier (2nd gear, direct); slip of B s = w_t - w_c. With the sun eliminated by the
kinematics, the ring (with turbine) and carrier obey

    M [dw_t/dt, dw_c/dt] = [T_t - T_B + T_A/rho,  T_B - T_s/i_f - T_A (1 + rho)/rho],
    M = [[I_t + I_r + I_s/rho^2, -I_s (1+rho)/rho^2], [-I_s (1+rho)/rho^2, I_c + I_s (1+rho)^2/rho^2]],

T_B = mu(|s|) z_B R_B A_B (P_B - P_B0) sgn(s), T_t = t(e) C(e) w_e^2 with e = w_t/w_e and
C = 1/K(e)^2 (negative, -1/K_c^2, in coast). Which combination of the measured speeds is
"y" in each phase is the design choice that matters:

* Inertia phase (A open, B slipping): the ring row holds no shaft torque T_s, so
  ``y_I = w_t + (M12/M11) w_c`` obeys ``M11 dy_I/dt = T_t - T_B`` exactly. The drive-shaft
  oscillation and the tyre slip, which the paper's design model leaves out and its
  plant has, do not enter d_y at all. In the paper's output y = [w_t, w_s] this is the
  gain direction L = l [1 + M12/M11, -M12/M11].
* Torque phase (A locked, B slipping): (1 + rho) x ring row + carrier row eliminates A's
  unknown reaction, but the shaft torque stays; as in the paper the shaft is taken
  rigid and the tyres without slip (T_s/i_f = J_v dw_c/dt + T_L, J_v = (I_w + m r_w^2)/i_f^2,
  T_L the road load at the carrier), so ``y_T`` is normalised to equal w_t on the 1st-gear
  kinematics w_t = i_1 w_c and ``J_n dy_T/dt = (1 + rho) T_t - rho T_B - T_L``. The omitted
  compliance is the torque phase's main model error, as the paper reports.

Units: SI (Pa, rad/s, N m, kg m^2, s).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from clutch_gateway.calib.parameters import ParameterSet, packaged_parameters

#: Parameter models shipped in ``gateway/params``: this module's and the observers' settings.
MODELS: tuple[str, ...] = ("driveline", "observers")

#: Standard gravity, m/s^2.
GRAVITY = 9.80665

#: Slip speed (rad/s) over which sgn(s) of the friction torque is smoothed with tanh. It is
#: ten times the slip noise of the speed sensors (0.07 rad/s), so measurement noise around a
#: locked clutch cannot flip the sign of g; the observers leave the speed phases long before
#: the slip gets this small.
SLIP_SIGN_SCALE = 0.5

#: Vehicle speed (m/s) over which the sign of the rolling resistance is smoothed, as the
#: plant-independent way to keep the road load continuous through standstill.
ROLLING_SIGN_SPEED = 0.1

#: Engine speed floor (rad/s) of the converter speed ratio, so that a stalled engine or a
#: zero reading cannot divide by zero.
ENGINE_SPEED_FLOOR = 1.0


class Phase(enum.IntEnum):
    """Phase of a power-on 1-2 upshift as the observers see it (clutch B on-coming).

    ``BEFORE``: no shift (B vented); ``FILL``: B's piston strokes to the kiss point;
    ``TORQUE``: A still locked, B slipping and taking over the torque; ``INERTIA``: A open,
    B slipping, the turbine pulled down to the 2nd-gear speed; ``LOCKED``: B locked.
    Only ``TORQUE`` and ``INERTIA`` have a speed model of the pressure; in the others the
    paper computes the pressure from the valve model (1c) alone.
    """

    BEFORE = 0
    FILL = 1
    TORQUE = 2
    INERTIA = 3
    LOCKED = 4


#: Phases with a speed model (phi, g).
SPEED_PHASES: tuple[Phase, ...] = (Phase.TORQUE, Phase.INERTIA)


def default_parameters(model: str) -> ParameterSet:
    """The shipped ``gateway/params/<model>.toml`` (``"driveline"`` or ``"observers"``)."""
    return packaged_parameters("clutch_gateway.gateway", model, MODELS)


def _axis(params: ParameterSet, name: str) -> NDArray[np.float64]:
    axis = params.table(name)
    if np.any(np.diff(axis) <= 0.0):
        raise ValueError(f"{params.origin}: {name} must increase strictly")
    return axis


@dataclass(frozen=True)
class SpeedModel:
    """The affine speed model of one phase: y = c_t w_t + c_c w_c, dy/dt = phi + g P_B.

    Attributes
    ----------
    phase : Phase
        ``TORQUE`` or ``INERTIA``.
    c_t, c_c : float
        Weights of the turbine and output speeds in y (1).
    inertia : float
        The inertia J that divides the torque balance of y, kg m^2 (M11 or J_n).
    pressure_weight : float
        Share of T_B in that torque balance (1 in the inertia phase, rho in the torque phase).
    """

    phase: Phase
    c_t: float
    c_c: float
    inertia: float
    pressure_weight: float

    def output(self, w_t: float, w_c: float) -> float:
        """y in rad/s from the measured turbine and output speeds."""
        return self.c_t * w_t + self.c_c * w_c

    def paper_gain(self, gain: float) -> tuple[float, float]:
        """The gain ``l`` on y as the paper's row vector L on y = [w_t, w_s], Pa/(rad/s)."""
        # + 0.0 turns the -0.0 of a zero gain into 0.0 for the printed design.
        return gain * (self.c_t + self.c_c) + 0.0, -gain * self.c_c + 0.0


@dataclass(frozen=True)
class DrivelineModel:
    """Nominal driveline of the TCU, from ``gateway/params/driveline.toml``.

    Build it with :meth:`from_parameters`. All methods take and return SI scalars.
    """

    rho: float
    i_1: float
    final_drive: float
    mass_matrix: tuple[float, float, float]
    vehicle_inertia: float
    clutch_b_lever: float
    return_spring_pressure: float
    wheel_radius: float
    vehicle_mass: float
    rolling_resistance: float
    drag_factor: float
    grade: float
    cap_axis: NDArray[np.float64]
    cap_values: NDArray[np.float64]
    ratio_axis: NDArray[np.float64]
    ratio_values: NDArray[np.float64]
    mu_axis: NDArray[np.float64]
    mu_values: NDArray[np.float64]
    valve_current: NDArray[np.float64]
    valve_pressure: NDArray[np.float64]
    valve_time_constant: float

    @classmethod
    def from_parameters(cls, params: ParameterSet | None = None) -> DrivelineModel:
        """Build the model from a ``driveline`` parameter set (the shipped one by default).

        The converter capacity is stored signed on one speed-ratio axis (1/K^2 on the drive
        side, 0 at e = 1, -1/K_c^2 in coast), so that the pump torque is one continuous
        table lookup through the coupling point.

        Raises
        ------
        clutch_gateway.calib.parameters.ParameterError
            If a parameter is missing or out of range.
        ValueError
            If a table axis does not increase or the drive and coast axes overlap e = 1.
        """
        p = default_parameters("driveline") if params is None else params
        if p.model != "driveline":
            raise ValueError(f"{p.origin}: model {p.model!r} is not 'driveline'")
        rho = p.scalar("sun_teeth") / p.scalar("ring_teeth")
        i_s = p.scalar("sun_inertia")
        m11 = p.scalar("turbine_inertia") + p.scalar("ring_inertia") + i_s / rho**2
        m12 = -i_s * (1.0 + rho) / rho**2
        m22 = p.scalar("carrier_inertia") + i_s * (1.0 + rho) ** 2 / rho**2
        i_f = p.scalar("final_drive_ratio")
        r_w = p.scalar("wheel_radius")
        mass = p.scalar("vehicle_mass")
        e_drive = _axis(p, "tc_speed_ratio")
        e_coast = _axis(p, "tc_coast_speed_ratio")
        if e_drive[-1] >= 1.0 or e_coast[0] <= 1.0:
            raise ValueError(f"{p.origin}: tc_speed_ratio must end below 1 and tc_coast_speed_ratio "
                             "start above 1")
        k_drive = p.table("tc_capacity_factor")
        k_coast = p.table("tc_coast_capacity_factor")
        t_ratio = p.table("tc_torque_ratio")
        mu_axis = _axis(p, "clutch_friction_slip")
        mu = p.table("clutch_friction_coefficient")
        valve_i = _axis(p, "valve_map_current")
        valve_p = p.table("valve_map_pressure")
        for axis, values, name in ((e_drive, k_drive, "tc_capacity_factor"),
                                   (e_drive, t_ratio, "tc_torque_ratio"),
                                   (e_coast, k_coast, "tc_coast_capacity_factor"),
                                   (mu_axis, mu, "clutch_friction_coefficient"),
                                   (valve_i, valve_p, "valve_map_pressure")):
            if values.shape != axis.shape:
                raise ValueError(f"{p.origin}: {name} must have as many values as its axis")
        return cls(
            rho=rho,
            i_1=1.0 + rho,
            final_drive=i_f,
            mass_matrix=(m11, m12, m22),
            vehicle_inertia=(p.scalar("wheel_inertia") + mass * r_w**2) / i_f**2,
            clutch_b_lever=p.scalar("clutch_b_surfaces") * p.scalar("clutch_b_mean_radius")
            * p.scalar("clutch_b_piston_area"),
            return_spring_pressure=p.scalar("clutch_b_return_spring_pressure"),
            wheel_radius=r_w,
            vehicle_mass=mass,
            rolling_resistance=p.scalar("rolling_resistance"),
            drag_factor=0.5 * p.scalar("air_density") * p.scalar("drag_coefficient")
            * p.scalar("frontal_area"),
            grade=p.scalar("road_grade"),
            cap_axis=np.concatenate((e_drive, [1.0], e_coast)),
            cap_values=np.concatenate((1.0 / k_drive**2, [0.0], -1.0 / k_coast**2)),
            ratio_axis=e_drive,
            ratio_values=t_ratio,
            mu_axis=mu_axis,
            mu_values=mu,
            valve_current=valve_i,
            valve_pressure=valve_p,
            valve_time_constant=p.scalar("valve_time_constant"),
        )

    # --- lookup tables -------------------------------------------------------------------

    def turbine_torque(self, w_e: float, w_t: float) -> float:
        """T_t = t(e) C(e) w_e |w_e| in N m from the converter tables, e = w_t / w_e."""
        e = w_t / max(w_e, ENGINE_SPEED_FLOOR)
        pump = float(np.interp(e, self.cap_axis, self.cap_values)) * w_e * abs(w_e)
        return float(np.interp(e, self.ratio_axis, self.ratio_values)) * pump

    def friction(self, slip: float) -> float:
        """mu(|s|) of clutch B's plates (1), held at the ends of the table."""
        return float(np.interp(abs(slip), self.mu_axis, self.mu_values))

    def valve_target(self, current: float) -> float:
        """K_v f(u): settled clutch-B pressure of the static valve map at ``current`` A, Pa."""
        return float(np.interp(current, self.valve_current, self.valve_pressure))

    def valve_rate(self, pressure: float, current: float) -> float:
        """dP_B/dt of the simplified valve dynamics (1c), Pa/s."""
        return (self.valve_target(current) - pressure) / self.valve_time_constant

    def road_torque(self, w_c: float) -> float:
        """T_L: rolling resistance, grade and drag at the carrier (rigid, slip-free driveline), N m."""
        v = self.wheel_radius * w_c / self.final_drive
        weight = self.vehicle_mass * GRAVITY
        force = (self.rolling_resistance * weight * math.cos(self.grade) * math.tanh(v / ROLLING_SIGN_SPEED)
                 + weight * math.sin(self.grade) + self.drag_factor * v * abs(v))
        return self.wheel_radius * force / self.final_drive

    # --- the phases' speed models ---------------------------------------------------------

    def speed_model(self, phase: Phase, *, inertia_scale: float = 1.0,
                    vehicle_inertia: float | None = None) -> SpeedModel:
        """The output combination and torque balance of ``phase`` (module docstring).

        Parameters
        ----------
        phase : Phase
            ``TORQUE`` or ``INERTIA``.
        inertia_scale : float
            Factor on the transmission inertias M (the offline design's polytope).
        vehicle_inertia : float, optional
            J_v in kg m^2 instead of the nominal one (the design's mass vertices).

        Raises
        ------
        ValueError
            If ``phase`` has no speed model.
        """
        m11, m12, m22 = (inertia_scale * m for m in self.mass_matrix)
        if phase is Phase.INERTIA:
            return SpeedModel(phase, 1.0, m12 / m11, m11, 1.0)
        if phase is Phase.TORQUE:
            j_v = self.vehicle_inertia if vehicle_inertia is None else vehicle_inertia
            a_r = self.i_1 * m11 + m12
            a_c = self.i_1 * m12 + m22 + j_v
            j_n = a_r + a_c / self.i_1
            return SpeedModel(phase, a_r / j_n, a_c / j_n, j_n, self.rho)
        raise ValueError(f"phase {phase.name} has no speed model")

    def clutch_gain(self, slip: float) -> float:
        """dT_B/dP_B = mu(|s|) z_B R_B A_B tanh(s / SLIP_SIGN_SCALE), N m/Pa."""
        return self.friction(slip) * self.clutch_b_lever * math.tanh(slip / SLIP_SIGN_SCALE)

    def phi_g(self, model: SpeedModel, w_e: float, w_t: float, w_c: float) -> tuple[float, float]:
        """(phi, g) of dy/dt = phi + g P_B: rad/s^2 and rad/s^2 per Pa.

        T_B = clutch_gain(s) (P_B - P_B0) is affine in P_B; its P_B0 part goes into phi.
        """
        k = self.clutch_gain(w_t - w_c)
        t_t = self.turbine_torque(w_e, w_t)
        w = model.pressure_weight
        drive = t_t if model.phase is Phase.INERTIA else self.i_1 * t_t - self.road_torque(w_c)
        phi = (drive + w * k * self.return_spring_pressure) / model.inertia
        return phi, -w * k / model.inertia
