"""Full-order (8-state) model of one electro-hydraulic clutch actuator.

The actuator is the chain of the seed's UKF paper (SAGE *Advances in Mechanical
Engineering*, 2024, DOI 10.1177/16878132241278409; ``docs/models.md`` §1.1): a proportional
solenoid valve sets a pilot pressure, a pilot-operated pressure control valve (PCV) meters
line pressure to its output, and the output feeds the clutch piston through a passage
(orifice 2). The paper's equations were not recovered; the structure below is this
project's reconstruction, ``docs/models.md`` §2, with the orifice regularisation of §2.3.

States, in order (SI units throughout):

=====  =====================  ======  =====================================================
index  name                   unit    meaning
=====  =====================  ======  =====================================================
0      ``pilot_pressure``     Pa      p_p, solenoid output acting on the PCV spool (PS1)
1      ``spool_position``     m       x_v, > 0 opens supply -> output, < 0 output -> tank
2      ``spool_velocity``     m/s     v_v
3      ``output_pressure``    Pa      p_o, PCV output chamber (PS4, the measured signal)
4      ``feedback_pressure``  Pa      p_f, feedback chamber behind damping orifice 1 (PS2)
5      ``piston_position``    m       x_c, 0 = retracted, kiss point at x_kiss
6      ``piston_velocity``    m/s     v_c
7      ``clutch_pressure``    Pa      p_c, clutch piston chamber (PS3)
=====  =====================  ======  =====================================================

Equations (tank pressure 0, gauge pressures)::

    tau_s dp_p/dt     = f(i) - p_p
    m_v dv_v/dt       = p_p A_p - p_f A_f - (F_0 + k_v x_v) - b_v v_v + F_flow + F_stop,v
    F_flow            = K_j [a_ex p_o - a_in (p_s - p_o)],  K_j = 2 C_d C_v w cos(theta)
    a_in = max(x_v - x_ol, 0),   a_ex = max(-x_v - x_ol, 0)
    (V_o/beta) dp_o/dt = Q(C_d w a_in, p_s - p_o) - Q(C_d w a_ex, p_o) - Q_1 - Q_2
    (V_f(x_v)/beta) dp_f/dt = Q_1 + A_f v_v,      V_f = V_f0 - A_f x_v
    Q_1 = Q(C_d A_1, p_o - p_f),   Q_2 = Q(C_d A_2, p_o - p_c)
    m_c dv_c/dt       = p_c A_c - (F_r0 + k_r x_c) - b_c v_c - F_pack + F_stop,c
    F_pack            = k_pack max(x_c - x_kiss, 0)
    ((V_c0 + A_c x_c)/beta) dp_c/dt = Q_2 - A_c v_c

with the regularised orifice law ``Q(C_d A, dp) = C_d A sqrt(2/rho) dp / (dp^2 + dp_tr^2)^(1/4)``
(turbulent for ``|dp| >> dp_tr``, laminar near zero, so dQ/dp stays finite at rest).

The feedback chamber sits on the side the spool moves into when it opens the inlet, so
an opening spool must push oil out through orifice 1: the orifice damps the spool, and
while the spool travels (the first 15-20 ms of a fill) the feedback pressure lies
between the output and the line pressure, as the seed reports for the filling phase.
The hard stops (spool at +-x_vmax, piston at 0 and x_max) are penalty contacts whose
force and damping rise smoothly over a width of a few um (:func:`_contact`).
The parameters and their sources are in ``plant/params/hydraulics.toml``; the
calibration is in ``docs/calibration.md``.

The rig's non-idealities (:data:`EFFECTS`, ``docs/rig-realism.md``, "Valve, solenoid and
oil"), each switched by a parameter ``effect_<name>``, change these equations where marked:

* ``driver``, ``hysteresis``, ``overshoot``: ``f(i)`` becomes the output of the solenoid
  chain of :mod:`clutch_gateway.plant.solenoid` (dead time, coil lag, play operator, the
  map, an underdamped armature stage), stepped exactly ahead of each integration step
  and held over it; with ``overshoot`` the pilot lag ``tau_s`` is the pilot chamber's.
  The chain's states follow the eight integrated ones (:data:`STATE_NAMES`):
  ``coil_current``, ``magnetic_current``, ``armature_pressure``, ``armature_rate``, then
  the friction's ``friction_anchor`` and the dead-time register.
* ``friction``: ``- F_fr`` on the spool, an elasto-plastic contact (:func:`spool_friction`).
* ``leakage``: ``+ G_L (p_s - p_o) - G_L p_o`` in the output chamber's balance
  (:func:`leakage_flows`).
* ``air``: ``beta`` is ``beta_e(p)`` of each chamber's own pressure
  (:func:`clutch_gateway.plant.oil.effective_bulk_modulus`).
* ``temperature``: :func:`set_operating_point` sets the viscosity-, density- and
  temperature-dependent entries (conductances, ``b_v``, ``G_L``, ``beta``, the coil and
  the solenoid's damping).

With all off (:func:`ideal`) the model is the one above, bit for bit.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from scipy.optimize import brentq

from clutch_gateway.calib.parameters import ParameterSet
from clutch_gateway.plant import oil, solenoid
from clutch_gateway.plant.errors import ParameterError
from clutch_gateway.plant.integrator import (
    Workspace,
    fd_steps_into,
    ros2_error_norm,
    ros2_first_stage_into,
    ros2_second_stage_into,
    ros2_stage_point_into,
    scratch,
    workspace,
)

#: Names of the states, in state-vector order: the eight of the stiff model (the
#: integrated ones, :data:`STATE_SCALE`), then the solenoid chain's (:mod:`.solenoid`),
#: which are stepped exactly ahead of each integration step and stay zero while their
#: effects are off.
_STIFF_NAMES: tuple[str, ...] = (
    "pilot_pressure",
    "spool_position",
    "spool_velocity",
    "output_pressure",
    "feedback_pressure",
    "piston_position",
    "piston_velocity",
    "clutch_pressure",
)
#: Length of the driver's dead-time shift register, in hydraulic steps (3 ms at the default step).
DELAY_LENGTH = 24
STATE_NAMES: tuple[str, ...] = (
    *_STIFF_NAMES,
    "coil_current",
    "magnetic_current",
    "armature_pressure",
    "armature_rate",
    "friction_anchor",
    *(f"delayed_current_{k}" for k in range(DELAY_LENGTH)),
)

#: Typical magnitude of each integrated state (Pa, m, m/s), for the finite-difference Jacobian.
# A tuple inside the compiled code: numba does not cache functions that read global arrays.
_SCALE = (1.0e6, 1.0e-3, 0.1, 1.0e6, 1.0e6, 1.0e-3, 0.01, 1.0e6)
STATE_SCALE: np.ndarray = np.array(_SCALE)
# The number of integrated states, a constant of the compiled steps (their LU loops unroll).
_N = len(_SCALE)
# Positions of the solenoid chain's states.
_COIL = _N  # measured coil current, A
_MAGNETIC = _N + 1  # play operator's output: the current the force answers to, A
_ARMATURE = _N + 2  # armature stage output, Pa of pilot pressure
_ARMATURE_RATE = _N + 3  # its rate, Pa/s
_ANCHOR = _N + 4  # spool position the friction's presliding spring is anchored at, m
_DELAY = _N + 5  # first entry of the dead-time shift register, A
#: Length of the state vector.
N_STATES = len(STATE_NAMES)

#: Integration step in s: 8 ROS2 steps per 1 ms frame, 2 per powertrain step (0.25 ms).
#: Within 0.7 kPa (PS3, PS4) and 2.1 kPa (PS2) of LSODA on the Fig. 11 step, about as
#: close as 0.1 ms (0.4 and 2.0 kPa); docs/calibration.md has the figures.
DEFAULT_STEP = 1.25e-4

#: Local error a hydraulic step may make (:func:`~clutch_gateway.plant.integrator.ros2_error_norm`),
#: per integrated state: 10 kPa on the pressures, 10 um on the positions; the velocities
#: are left out (inf), their estimate being that of the stiff stop and pack contacts, which
#: the L-stable step damps, and an error in them shows in the positions a step later. A
#: step over the tolerance is made in halves, down to :data:`MAX_HALVINGS`. At rest, on the
#: sine and on the ideal valve no step or almost none exceeds it; with the rig's effects the
#: spool's runs across its overlap after a current steps to or from 0 A do (most at the
#: return, where 0.125 ms steps were off the converged solution by up to 800 kPa on PS4
#: and once broke away; docs/rig-realism.md, "Integration soundness").
STEP_TOLERANCE: tuple[float, ...] = (1.0e4, 1.0e-5, math.inf, 1.0e4, 1.0e4, 1.0e-5, math.inf, 1.0e4)
#: Halvings of a hydraulic step at most (16 parts of 7.8 us): bounds a tick's cost.
MAX_HALVINGS = 4

#: The rig's non-idealities, each switched by the parameter ``effect_<name>`` (1 on, 0 off):
#: ``driver`` current-driver dead time and coil lag; ``hysteresis`` magnetic hysteresis of
#: the current-to-force map; ``overshoot`` the underdamped armature stage in place of the
#: first-order solenoid lag; ``friction`` Coulomb/Stribeck friction of the PCV spool;
#: ``leakage`` laminar leakage across the spool's lands; ``temperature`` the oil's
#: temperature acting on viscosity, density, bulk modulus, coil resistance and the
#: solenoid's damping; ``air`` entrained air making the bulk modulus pressure dependent.
#: All off is the rig of parameter-file version 1.0.0, bit for bit (:func:`ideal`).
EFFECTS: tuple[str, ...] = ("driver", "hysteresis", "overshoot", "friction", "leakage", "temperature", "air")

# Positions of the packed parameters in the flat array ``p``; the solenoid map follows
# them as ``n`` current breakpoints then ``n`` pilot pressures. Orifice conductances
# carry C_d sqrt(2/rho) so that the right-hand side multiplies only.
_LINE = 0  # p_s, Pa
_BETA = 1  # effective bulk modulus (without the air effect), Pa
_TAU = 2  # time constant of the pilot pressure's lag, s
_MV = 3  # spool mass, kg
_XVMAX = 4  # spool stroke limit, m
_XOL = 5  # spool overlap, m
_GW = 6  # metering edges: C_d w sqrt(2/rho), m^2.5/kg^0.5 per m of opening
_AP = 7  # pilot area, m^2
_AF = 8  # feedback area, m^2
_KV = 9  # spool spring rate, N/m
_F0 = 10  # spool spring force at the centred spool, N
_BV = 11  # spool viscous damping, N s/m
_KJET = 12  # flow-force gain 2 C_d C_v w cos(theta), m
_VO = 13  # output chamber volume, m^3
_VF = 14  # feedback chamber volume at the centred spool, m^3
_G1 = 15  # orifice 1: C_d A_1 sqrt(2/rho)
_G2 = 16  # orifice 2: C_d A_2 sqrt(2/rho)
_AC = 17  # piston area, m^2
_MC = 18  # piston mass, kg
_KR = 19  # return spring rate, N/m
_FR0 = 20  # return spring preload at x_c = 0, N
_XKISS = 21  # stroke to the kiss point, m
_XCMAX = 22  # piston stroke limit, m
_KPACK = 23  # plate-pack stiffness, N/m
_VC0 = 24  # clutch dead volume, m^3
_BC = 25  # piston viscous damping, N s/m
_DPTR2 = 26  # square of the laminar transition pressure drop, Pa^2
_KSV = 27  # spool stop stiffness, N/m
_BSV = 28  # spool stop damping, N s/m
_KSC = 29  # piston stop stiffness, N/m
_BSC = 30  # piston stop damping, N s/m
_ESV = 31  # spool contact smoothing width, m
_ESC = 32  # piston contact smoothing width, m
# The effects' switches, 1.0 or 0.0, in the order of EFFECTS; _ON_CHAIN is 1.0 when any
# of the solenoid chain's (driver, hysteresis, overshoot) is on.
_ON_DRIVER = 33
_ON_HYSTERESIS = 34
_ON_OVERSHOOT = 35
_ON_FRICTION = 36
_ON_LEAKAGE = 37
_ON_TEMPERATURE = 38
_ON_AIR = 39
_ON_CHAIN = 40
# Reference values that set_operating_point derives the temperature-dependent entries from.
_TREF = 41  # reference temperature, K
_WALTHER_A = 42  # Walther's A and B of the oil (oil.walther_constants)
_WALTHER_B = 43
_RHO_REF = 44  # density at the reference temperature, kg/m^3
_EXPANSION = 45  # volumetric thermal expansion, 1/K
_CD = 46  # discharge coefficient
_W = 47  # metering width (area gradient), m
_A1 = 48  # orifice 1 area, m^2
_A2 = 49  # orifice 2 area, m^2
_BETA_REF = 50  # bulk_modulus at the reference temperature, Pa
_BETA_OIL_REF = 51  # air-free oil bulk modulus at the reference temperature, Pa
_BETA_TCOEF = 52  # its temperature coefficient, 1/K
_AIR = 53  # entrained air volume fraction at atmospheric pressure
_BETA_OIL = 54  # air-free oil bulk modulus at the operating temperature, Pa
_BV_REF = 55  # spool viscous damping at the reference temperature, N s/m
_MU_REF = 56  # dynamic viscosity at the reference temperature, Pa s
_LEAK_GEOMETRY = 57  # pi d c^3 (1 + 1.5 e^2) / (12 L), m^3
_LEAK = 58  # leakage conductance of one land, m^3/(s Pa)
_TAU_REF = 59  # solenoid_time_constant, s
_TAU_CHAMBER = 60  # pilot chamber lag behind the armature stage, s
_VISCOUS_SHARE = 61  # share of the solenoid's damping that scales with viscosity
_WN = 62  # armature stage natural frequency, rad/s
_ZETA_REF = 63  # its damping ratio at the reference temperature
_PHI = 64  # 6 entries: second_order_zoh of the armature stage at the step _PHI_STEP
_PHI_STEP = 70  # the step _PHI, _COIL_DECAY and _DEAD_STEPS hold for, s
_DEAD = 71  # driver dead time, s
_DEAD_STEPS = 72  # dead time in steps of _PHI_STEP
_COIL_L = 73  # coil inductance, H
_COIL_R20 = 74  # coil resistance at 20 degC, ohm
_COIL_ALPHA = 75  # its temperature coefficient, 1/K
_COIL_TAU = 76  # coil time constant at the operating temperature, s
_COIL_DECAY = 77  # exp(-step / coil time constant)
_HALF_BAND = 78  # half width of the hysteresis band, A
_FC = 79  # spool Coulomb friction, N
_FS = 80  # spool static (breakaway) friction, N
_VS = 81  # Stribeck velocity, m/s
_KS = 82  # presliding stiffness of the friction contact, N/m
_ZETA = 83  # armature damping ratio at the operating temperature
_TEMPERATURE = 84  # the operating temperature set_operating_point was last given, K
_BS = 85  # damping of the presliding contact, N s/m
_NMAP = 86  # number of solenoid map breakpoints
_MAP = 87  # first breakpoint

#: Parameters of ``plant/params/hydraulics.toml`` read by :func:`pack`, scalars then tables.
SCALAR_PARAMETERS: tuple[str, ...] = (
    "line_pressure",
    "oil_density",
    "bulk_modulus",
    "discharge_coefficient",
    "velocity_coefficient",
    "jet_angle",
    "solenoid_time_constant",
    "spool_mass",
    "spool_stroke",
    "spool_overlap",
    "area_gradient",
    "pilot_area",
    "feedback_area",
    "spool_spring_rate",
    "spool_spring_preload",
    "spool_damping",
    "output_volume",
    "feedback_volume",
    "orifice_1_diameter",
    "orifice_2_diameter",
    "piston_area",
    "piston_mass",
    "return_spring_rate",
    "return_spring_preload",
    "kiss_stroke",
    "piston_stroke",
    "pack_stiffness",
    "clutch_dead_volume",
    "piston_damping",
    "laminar_transition",
    "spool_stop_stiffness",
    "piston_stop_stiffness",
    "stop_damping_ratio",
    "spool_stop_width",
    "piston_stop_width",
    *(f"effect_{name}" for name in EFFECTS),
    "reference_temperature",
    "kinematic_viscosity_40c",
    "kinematic_viscosity_100c",
    "thermal_expansion",
    "oil_bulk_modulus",
    "oil_bulk_modulus_temperature_coefficient",
    "air_fraction",
    "spool_diameter",
    "radial_clearance",
    "leakage_length",
    "eccentricity",
    "driver_dead_time",
    "coil_inductance",
    "coil_resistance",
    "coil_temperature_coefficient",
    "solenoid_hysteresis",
    "pilot_natural_frequency",
    "pilot_damping_ratio",
    "pilot_chamber_time_constant",
    "solenoid_viscous_share",
    "spool_coulomb_friction",
    "spool_static_friction",
    "stribeck_velocity",
    "presliding_stiffness",
    "presliding_damping_ratio",
)
TABLE_PARAMETERS: tuple[str, ...] = ("solenoid_map_current", "solenoid_map_pressure")


def without(params: ParameterSet, *effects: str) -> ParameterSet:
    """Return ``params`` with the named :data:`EFFECTS` switched off (their ``effect_*`` set to 0).

    Raises
    ------
    ParameterError
        If a name is not one of :data:`EFFECTS`.
    """
    unknown = [name for name in effects if name not in EFFECTS]
    if unknown:
        raise ParameterError(f"unknown effect(s) {', '.join(unknown)}: the effects are {', '.join(EFFECTS)}")
    return params.with_values(**{f"effect_{name}": 0.0 for name in effects})


def ideal(params: ParameterSet) -> ParameterSet:
    """Return ``params`` with every effect off: the ideal rig of parameter-file version 1.0.0, bit for bit."""
    return without(params, *EFFECTS)


def effects_on(params: ParameterSet) -> tuple[str, ...]:
    """The :data:`EFFECTS` switched on in ``params``, in their order."""
    return tuple(name for name in EFFECTS if params.scalar(f"effect_{name}") == 1.0)


def pack(params: ParameterSet) -> np.ndarray:
    """Flatten validated hydraulic parameters into the array the compiled model reads.

    Derived quantities are formed here once: orifice areas from diameters, the flow-force
    gain ``2 C_d C_v w cos(theta_jet)`` (Merritt's steady-state flow force) and the
    critical-type damping of the hard stops, ``2 zeta sqrt(k m)``. The entries that
    depend on the oil temperature and the line pressure are then set for the file's
    reference condition (``reference_temperature``, ``line_pressure``) by
    :func:`set_operating_point`, which a rig calls again as they change.

    Parameters
    ----------
    params : ParameterSet
        The ``hydraulics`` model parameters, e.g. ``default_parameters("hydraulics")``.

    Returns
    -------
    ndarray
        Flat float64 parameter vector (layout private to this module).

    Raises
    ------
    ParameterError
        If a parameter is missing, a scalar is given as a table or vice versa, an
        ``effect_*`` switch is neither 0 nor 1, or the values are inconsistent (solenoid
        map lengths differ or currents do not increase, viscosity not falling from 40 to
        100 degC, static friction below Coulomb friction).
    """
    if params.model != "hydraulics":
        raise ParameterError(f"{params.origin}: model '{params.model}' is not 'hydraulics'")
    s = {name: params.scalar(name) for name in SCALAR_PARAMETERS}
    current = params.table("solenoid_map_current")
    pressure = params.table("solenoid_map_pressure")
    if current.shape != pressure.shape:
        raise ParameterError(
            f"{params.origin}: solenoid_map_current and solenoid_map_pressure differ in length"
        )
    if np.any(np.diff(current) <= 0.0):
        raise ParameterError(f"{params.origin}: solenoid_map_current must increase strictly")
    cd = s["discharge_coefficient"]
    flow = cd * math.sqrt(2.0 / s["oil_density"])
    zeta = s["stop_damping_ratio"]
    head = np.empty(_MAP)
    head[_LINE] = s["line_pressure"]
    head[_BETA] = s["bulk_modulus"]
    head[_TAU] = s["solenoid_time_constant"]
    head[_MV] = s["spool_mass"]
    head[_XVMAX] = s["spool_stroke"]
    head[_XOL] = s["spool_overlap"]
    head[_GW] = flow * s["area_gradient"]
    head[_AP] = s["pilot_area"]
    head[_AF] = s["feedback_area"]
    head[_KV] = s["spool_spring_rate"]
    head[_F0] = s["spool_spring_preload"]
    head[_BV] = s["spool_damping"]
    head[_KJET] = 2.0 * cd * s["velocity_coefficient"] * s["area_gradient"] * math.cos(s["jet_angle"])
    head[_VO] = s["output_volume"]
    head[_VF] = s["feedback_volume"]
    head[_G1] = flow * math.pi * s["orifice_1_diameter"] ** 2 / 4.0
    head[_G2] = flow * math.pi * s["orifice_2_diameter"] ** 2 / 4.0
    head[_AC] = s["piston_area"]
    head[_MC] = s["piston_mass"]
    head[_KR] = s["return_spring_rate"]
    head[_FR0] = s["return_spring_preload"]
    head[_XKISS] = s["kiss_stroke"]
    head[_XCMAX] = s["piston_stroke"]
    head[_KPACK] = s["pack_stiffness"]
    head[_VC0] = s["clutch_dead_volume"]
    head[_BC] = s["piston_damping"]
    head[_DPTR2] = s["laminar_transition"] ** 2
    head[_KSV] = s["spool_stop_stiffness"]
    head[_BSV] = 2.0 * zeta * math.sqrt(s["spool_stop_stiffness"] * s["spool_mass"])
    head[_KSC] = s["piston_stop_stiffness"]
    head[_BSC] = 2.0 * zeta * math.sqrt(s["piston_stop_stiffness"] * s["piston_mass"])
    head[_ESV] = s["spool_stop_width"]
    head[_ESC] = s["piston_stop_width"]
    head[_NMAP] = current.size
    if head[_XKISS] >= head[_XCMAX]:
        raise ParameterError(f"{params.origin}: kiss_stroke must be shorter than piston_stroke")
    if head[_AF] * head[_XVMAX] >= head[_VF]:
        raise ParameterError(f"{params.origin}: feedback_volume must exceed feedback_area * spool_stroke")
    _pack_realism(params.origin, s, head)
    p = np.concatenate((head, current, pressure))
    set_operating_point(p, s["reference_temperature"], s["line_pressure"])
    return p


def _pack_realism(origin: str, s: dict[str, float], head: np.ndarray) -> None:
    """The entries of the effects (:data:`EFFECTS`) and their reference values, into ``head``."""
    for k, name in enumerate(EFFECTS):
        flag = s[f"effect_{name}"]
        if flag not in (0.0, 1.0):
            raise ParameterError(f"{origin}: effect_{name} must be 0 (off) or 1 (on), got {flag:g}")
        head[_ON_DRIVER + k] = flag
    head[_ON_CHAIN] = max(head[_ON_DRIVER], head[_ON_HYSTERESIS], head[_ON_OVERSHOOT])
    nu40, nu100 = s["kinematic_viscosity_40c"], s["kinematic_viscosity_100c"]
    if nu100 >= nu40:
        raise ParameterError(f"{origin}: kinematic_viscosity_100c must be below kinematic_viscosity_40c")
    if s["spool_static_friction"] < s["spool_coulomb_friction"]:
        raise ParameterError(f"{origin}: spool_static_friction must not be below spool_coulomb_friction")
    a, b = oil.walther_constants(nu40, nu100)
    t_ref = s["reference_temperature"]
    head[_TREF] = t_ref
    head[_WALTHER_A] = a
    head[_WALTHER_B] = b
    head[_RHO_REF] = s["oil_density"]
    head[_EXPANSION] = s["thermal_expansion"]
    head[_CD] = s["discharge_coefficient"]
    head[_W] = s["area_gradient"]
    head[_A1] = math.pi * s["orifice_1_diameter"] ** 2 / 4.0
    head[_A2] = math.pi * s["orifice_2_diameter"] ** 2 / 4.0
    head[_BETA_REF] = s["bulk_modulus"]
    head[_BETA_OIL_REF] = s["oil_bulk_modulus"]
    head[_BETA_OIL] = s["oil_bulk_modulus"]
    head[_BETA_TCOEF] = s["oil_bulk_modulus_temperature_coefficient"]
    head[_AIR] = s["air_fraction"]
    head[_BV_REF] = s["spool_damping"]
    mu_ref = oil.kinematic_viscosity(t_ref, a, b) * s["oil_density"]
    head[_MU_REF] = mu_ref
    e = s["eccentricity"]
    head[_LEAK_GEOMETRY] = (
        math.pi * s["spool_diameter"] * s["radial_clearance"] ** 3 * (1.0 + 1.5 * e * e)
        / (12.0 * s["leakage_length"])
    )
    head[_LEAK] = head[_LEAK_GEOMETRY] / mu_ref
    head[_TAU_REF] = s["solenoid_time_constant"]
    head[_TAU_CHAMBER] = s["pilot_chamber_time_constant"]
    head[_VISCOUS_SHARE] = s["solenoid_viscous_share"]
    head[_WN] = 2.0 * math.pi * s["pilot_natural_frequency"]
    head[_ZETA_REF] = s["pilot_damping_ratio"]
    head[_DEAD] = s["driver_dead_time"]
    head[_COIL_L] = s["coil_inductance"]
    head[_COIL_R20] = s["coil_resistance"]
    head[_COIL_ALPHA] = s["coil_temperature_coefficient"]
    head[_HALF_BAND] = 0.5 * s["solenoid_hysteresis"]
    head[_FC] = s["spool_coulomb_friction"]
    head[_FS] = s["spool_static_friction"]
    head[_VS] = s["stribeck_velocity"]
    head[_KS] = s["presliding_stiffness"]
    # No operating temperature yet: set_operating_point's first call sets its entries.
    head[_TEMPERATURE] = math.nan
    head[_BS] = 2.0 * s["presliding_damping_ratio"] * math.sqrt(s["presliding_stiffness"] * s["spool_mass"])


#: Oil temperatures set_operating_point accepts, K (-40 to 150 degC).
TEMPERATURE_RANGE = (233.15, 423.15)


@njit(cache=True, error_model="numpy")
def set_operating_point(p: np.ndarray, oil_temperature: float, line_pressure: float) -> None:
    """Set the entries of ``p`` that depend on the oil temperature and the supply, in place.

    The line pressure is always set (``p_s``, the PCV's supply). With the ``temperature``
    effect on, the oil temperature sets the viscosity (Walther/ASTM D341) and density,
    hence the orifice and metering conductances (``sqrt(2/rho)``), the spool's viscous
    damping and the land leakage (both with the dynamic viscosity), the air-free and the
    effective bulk modulus, the coil resistance and with it the driver's electrical time
    constant, and the solenoid's damping (its time constant, or the armature stage's
    damping ratio with the ``overshoot`` effect). With it off the temperature is ignored
    and those entries keep their reference values. :func:`pack` calls this at the file's
    reference condition, so a rig that never calls it runs at 40 degC and nominal supply.

    Parameters
    ----------
    p : ndarray
        Packed parameters from :func:`pack`, changed in place.
    oil_temperature : float
        Oil (and coil) temperature in K, within :data:`TEMPERATURE_RANGE`.
    line_pressure : float
        Supply pressure at the PCV inlet in Pa (gauge), positive.

    Raises
    ------
    ParameterError
        If the temperature lies outside :data:`TEMPERATURE_RANGE` (a value in degC passed
        for kelvin, most likely) or the line pressure is not positive.
    """
    if not (233.15 <= oil_temperature <= 423.15):
        raise ParameterError("set_operating_point: oil_temperature must lie in 233.15-423.15 K")
    if not line_pressure > 0.0:
        raise ParameterError("set_operating_point: line_pressure must be positive (Pa)")
    p[_LINE] = line_pressure
    temperature = oil_temperature if p[_ON_TEMPERATURE] != 0.0 else p[_TREF]
    if temperature == p[_TEMPERATURE]:
        # The rig calls this whenever its line pressure moves (a rippling supply: every
        # step); the temperature's entries are set already.
        return
    ratio = 1.0
    if p[_ON_TEMPERATURE] != 0.0:
        rho = oil.density(temperature, p[_RHO_REF], p[_TREF], p[_EXPANSION])
        mu = oil.kinematic_viscosity(temperature, p[_WALTHER_A], p[_WALTHER_B]) * rho
        ratio = mu / p[_MU_REF]
        flow = p[_CD] * math.sqrt(2.0 / rho)
        p[_GW] = flow * p[_W]
        p[_G1] = flow * p[_A1]
        p[_G2] = flow * p[_A2]
        beta_oil = oil.oil_bulk_modulus(temperature, p[_BETA_OIL_REF], p[_TREF], p[_BETA_TCOEF])
        p[_BETA_OIL] = beta_oil
        p[_BETA] = p[_BETA_REF] * (beta_oil / p[_BETA_OIL_REF])
        p[_BV] = p[_BV_REF] * ratio
        p[_LEAK] = p[_LEAK_GEOMETRY] / mu
        share = p[_VISCOUS_SHARE]
        damping = (1.0 - share) + share * ratio
        p[_ZETA] = p[_ZETA_REF] * damping
        tau = p[_TAU_REF] * damping
    else:
        p[_ZETA] = p[_ZETA_REF]
        tau = p[_TAU_REF]
    p[_TAU] = p[_TAU_CHAMBER] if p[_ON_OVERSHOOT] != 0.0 else tau
    p[_TEMPERATURE] = temperature
    p[_COIL_TAU] = solenoid.coil_time_constant(p[_COIL_L], p[_COIL_R20], p[_COIL_ALPHA], temperature)
    phi = solenoid.second_order_zoh(p[_WN], p[_ZETA], DEFAULT_STEP)
    for k in range(6):
        p[_PHI + k] = phi[k]
    p[_PHI_STEP] = DEFAULT_STEP
    p[_COIL_DECAY] = math.exp(-DEFAULT_STEP / p[_COIL_TAU])
    p[_DEAD_STEPS] = _dead_steps(p[_DEAD], DEFAULT_STEP)


@njit(cache=True, error_model="numpy")
def _dead_steps(dead_time: float, h: float) -> int:
    """The driver's dead time in steps of ``h`` (rounded); it must fit :data:`DELAY_LENGTH`."""
    n = round(dead_time / h)
    if n > DELAY_LENGTH:
        raise ParameterError("driver_dead_time is longer than the dead-time register holds at this step")
    return int(n)


@njit(cache=True, error_model="numpy")
def _orifice(g: float, dp: float, dp_tr2: float) -> float:
    """Regularised orifice flow in m^3/s for conductance ``g = C_d A sqrt(2/rho)`` (docs/models.md §2.3)."""
    return g * dp / math.sqrt(math.sqrt(dp * dp + dp_tr2))


@njit(cache=True, error_model="numpy")
def _softplus(z: float) -> float:
    """``log(1 + exp(z))`` without overflow."""
    if z > 0.0:
        return z + math.log1p(math.exp(-z))
    return math.log1p(math.exp(z))


@njit(cache=True, error_model="numpy")
def _contact(depth: float, rate: float, k: float, b: float, eps: float) -> float:
    """Penalty contact force (N) for penetration ``depth`` (m) growing at ``rate`` (m/s).

    The force ``k eps softplus(depth/eps)`` with damping ``b rate sigmoid(depth/eps)``
    rises smoothly over a few ``eps``: the ROS2 step linearises at the start of each
    step, and a kinked contact would be invisible to that Jacobian until penetrated,
    which makes a body resting on its stop chatter from step to step.
    """
    z = depth / eps
    if z < -40.0:
        # Far from the stop the force is below 1e-17 k eps: skip the transcendentals.
        return 0.0
    if z >= 0.0:
        weight = 1.0 / (1.0 + math.exp(-z))
    else:
        e = math.exp(z)
        weight = e / (1.0 + e)
    return k * eps * _softplus(z) + b * rate * weight


def initial_state(p: np.ndarray) -> np.ndarray:
    """Return the rest state at zero current.

    All pressures are at tank (0 Pa). The spool rests where its spring balances the
    exhaust-side stop contact, the piston where the return-spring preload balances the
    retracted stop, so that the rest state is an equilibrium of :func:`rhs`. The solenoid
    chain rests at zero current (coil, hysteresis, armature, dead-time register).

    Parameters
    ----------
    p : ndarray
        Packed parameters from :func:`pack`.

    Returns
    -------
    ndarray, shape (N_STATES,)
        State vector in the order of :data:`STATE_NAMES`.
    """
    xv_max = p[_XVMAX]

    def spool(xv: float) -> float:
        return float(-(p[_F0] + p[_KV] * xv) + _contact(-xv_max - xv, 0.0, p[_KSV], 0.0, p[_ESV]))

    def piston(xc: float) -> float:
        return float(-(p[_FR0] + p[_KR] * xc) + _contact(-xc, 0.0, p[_KSC], 0.0, p[_ESC]))

    # Both force balances fall monotonically in the position; the brackets reach from
    # deep inside the stop to the far end of the stroke.
    x = np.zeros(N_STATES)
    x[1] = brentq(spool, -2.0 * xv_max, xv_max, xtol=1e-15)
    x[5] = brentq(piston, -p[_XCMAX], p[_XCMAX], xtol=1e-15)
    x[_ANCHOR] = x[1]
    return x


@njit(cache=True, error_model="numpy", inline="always")
def pilot_target(current: float, p: np.ndarray) -> float:
    """Static solenoid map f(i) in Pa, linear between breakpoints and held at the ends."""
    n = int(p[_NMAP])
    first = _MAP
    if current <= p[first]:
        return float(p[first + n])
    for j in range(first + 1, first + n):
        if current <= p[j]:
            frac = (current - p[j - 1]) / (p[j] - p[j - 1])
            return float(p[j - 1 + n] + frac * (p[j + n] - p[j - 1 + n]))
    return float(p[first + 2 * n - 1])


@njit(cache=True, error_model="numpy")
def rhs(x: np.ndarray, u: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Time derivative of the 8 integrated states (equations in the module docstring).

    The pilot target is the static map ``f(i)`` of the current: the solenoid chain
    (driver, hysteresis, armature stage) is not part of it, :func:`advance_into` steps it
    ahead of each integration step and hands the stiff model its output instead.

    Parameters
    ----------
    x : ndarray, shape (8,) or (N_STATES,)
        State in the order of :data:`STATE_NAMES` (Pa, m, m/s); the first 8 and the
        friction anchor are read (an 8-entry state: the anchor where the spool is).
    u : ndarray, shape (1,)
        Solenoid current i in A.
    p : ndarray
        Packed parameters from :func:`pack`.

    Returns
    -------
    ndarray, shape (8,)
        dx/dt of the integrated states in SI units.
    """
    dx = np.empty(8)
    anchor = x[_ANCHOR] if x.shape[0] == N_STATES else x[1]
    level = _friction_level(x[2], p) if p[_ON_FRICTION] != 0.0 else 1.0
    _rhs_into(x, pilot_target(u[0], p), anchor, level, p, dx)
    return dx


@njit(cache=True, error_model="numpy", inline="always")
def _openings(xv: float, p: np.ndarray) -> tuple[float, float]:
    """Open lengths (m) of the inlet and exhaust metering edges at spool position ``xv``."""
    return max(xv - p[_XOL], 0.0), max(-xv - p[_XOL], 0.0)


#: The presliding spring's saturation ``z / sqrt(1 + z^2)`` at the edge of its band, z = 2.
_EDGE = 2.0 / math.sqrt(5.0)


@njit(cache=True, error_model="numpy", inline="always")
def _friction_level(vv: float, p: np.ndarray) -> float:
    """Friction level in N at spool velocity ``vv``, ``F_c + (F_s - F_c) exp(-(v/v_s)^2)``."""
    r = vv / p[_VS]
    return float(p[_FC] + (p[_FS] - p[_FC]) * math.exp(-r * r))


@njit(cache=True, error_model="numpy")
def spool_friction(xv: float, vv: float, anchor: float, p: np.ndarray) -> float:
    """Friction force on the PCV spool in N, opposing its motion; 0 with the ``friction`` effect off.

    An elasto-plastic (presliding) contact: a spring of stiffness ``k_s`` from the anchor
    ``anchor`` to the spool at ``xv``, saturating smoothly at the friction level ``F(v)``
    of :func:`_friction_level` (Coulomb and Stribeck, Armstrong-Helouvry, Dupont, Canudas de
    Wit 1994): ``F(v) s(z) / s(2) + b_s v (1 - s(z)^2)``, ``z = k_s (xv - anchor) / F(v)``,
    with the smooth sign ``s(z) = z / sqrt(1 + z^2)`` (as a tanh, for a third of its cost),
    the damper ``b_s`` (LuGre's micro-viscous damping) acting while the contact sticks, so
    that a stuck spool does not ring on the spring. Between steps the anchor
    follows the spool as a play operator of half width ``2 F(v) / k_s``
    (:func:`advance_into`), so a sliding spool feels ``F(v)``, and a spool at rest holds any
    force within ``+-F_s`` with a displacement of micrometres: the stick a smoothed sign
    function cannot give without a step the fixed-step integrator cannot take. The
    viscous part is ``spool_damping``. The integration holds the level ``F(v)`` over each
    step at the step's starting velocity (the Stribeck fall treated explicitly).
    """
    if p[_ON_FRICTION] == 0.0:
        return 0.0
    return _presliding(xv, vv, anchor, _friction_level(vv, p), p)


@njit(cache=True, error_model="numpy", inline="always")
def _presliding(xv: float, vv: float, anchor: float, level: float, p: np.ndarray) -> float:
    """:func:`spool_friction` for the friction level ``level`` in N."""
    z = p[_KS] * (xv - anchor) / level
    stuck = 1.0 / (1.0 + z * z)
    return float(level * (z * math.sqrt(stuck)) / _EDGE + p[_BS] * vv * stuck)


@njit(cache=True, error_model="numpy", inline="always")
def _beta(pressure: float, p: np.ndarray) -> float:
    """Bulk modulus in Pa of a chamber at ``pressure``: pressure dependent with the ``air`` effect."""
    if p[_ON_AIR] != 0.0:
        return float(oil.effective_bulk_modulus(pressure, p[_BETA_OIL], p[_AIR]))
    return float(p[_BETA])


@njit(cache=True, error_model="numpy", inline="always")
def _spool_acceleration(
    pp: float,
    xv: float,
    vv: float,
    po: float,
    pf: float,
    a_in: float,
    a_ex: float,
    friction: float,
    p: np.ndarray,
) -> float:
    """dv_v/dt in m/s^2, for the edge openings of :func:`_openings` and the :func:`spool_friction`."""
    low, high = _spool_stops(xv, vv, p)
    return _spool_acceleration_at(pp, xv, vv, po, pf, a_in, a_ex, friction, low, high, p)


@njit(cache=True, error_model="numpy", inline="always")
def _spool_stops(xv: float, vv: float, p: np.ndarray) -> tuple[float, float]:
    """Contact forces in N of the spool's exhaust-side and inlet-side stops at ``xv``, ``vv``."""
    return (
        _contact(-p[_XVMAX] - xv, -vv, p[_KSV], p[_BSV], p[_ESV]),
        _contact(xv - p[_XVMAX], vv, p[_KSV], p[_BSV], p[_ESV]),
    )


@njit(cache=True, error_model="numpy", inline="always")
def _spool_acceleration_at(
    pp: float,
    xv: float,
    vv: float,
    po: float,
    pf: float,
    a_in: float,
    a_ex: float,
    friction: float,
    low: float,
    high: float,
    p: np.ndarray,
) -> float:
    """:func:`_spool_acceleration` with the stops' forces ``low, high`` of :func:`_spool_stops` given.

    The perturbed rows of the Jacobian that move neither spool position nor velocity reuse
    the stops of the unperturbed point: a spool resting on a stop costs two exponentials
    and a logarithm a contact.
    """
    ps = p[_LINE]
    # Flow forces push each open metering edge towards closing.
    f_flow = p[_KJET] * (a_ex * po - a_in * (ps - po))
    f_spool = (
        pp * p[_AP]
        - pf * p[_AF]
        - (p[_F0] + p[_KV] * xv)
        - p[_BV] * vv
        + f_flow
        + low
        - high
    )
    if p[_ON_FRICTION] != 0.0:
        f_spool -= friction
    return float(f_spool / p[_MV])


@njit(cache=True, error_model="numpy", inline="always")
def _piston_acceleration(xc: float, vc: float, pc: float, p: np.ndarray) -> float:
    """dv_c/dt in m/s^2."""
    low, high = _piston_stops(xc, vc, p)
    return _piston_acceleration_at(xc, vc, pc, low, high, p)


@njit(cache=True, error_model="numpy", inline="always")
def _piston_stops(xc: float, vc: float, p: np.ndarray) -> tuple[float, float]:
    """Contact forces in N of the piston's retracted and far stops at ``xc``, ``vc``."""
    return (
        _contact(-xc, -vc, p[_KSC], p[_BSC], p[_ESC]),
        _contact(xc - p[_XCMAX], vc, p[_KSC], p[_BSC], p[_ESC]),
    )


@njit(cache=True, error_model="numpy", inline="always")
def _piston_acceleration_at(xc: float, vc: float, pc: float, low: float, high: float, p: np.ndarray) -> float:
    """:func:`_piston_acceleration` with the stops' forces of :func:`_piston_stops` given."""
    f_piston = (
        pc * p[_AC]
        - (p[_FR0] + p[_KR] * xc)
        - p[_BC] * vc
        - p[_KPACK] * max(xc - p[_XKISS], 0.0)
        + low
        - high
    )
    return float(f_piston / p[_MC])


@njit(cache=True, error_model="numpy", inline="always")
def _inlet_flow(a_in: float, po: float, p: np.ndarray) -> float:
    return _orifice(p[_GW] * a_in, p[_LINE] - po, p[_DPTR2])


@njit(cache=True, error_model="numpy", inline="always")
def _exhaust_flow(a_ex: float, po: float, p: np.ndarray) -> float:
    return _orifice(p[_GW] * a_ex, po, p[_DPTR2])


@njit(cache=True, error_model="numpy", inline="always")
def _orifice_1_flow(po: float, pf: float, p: np.ndarray) -> float:
    return _orifice(p[_G1], po - pf, p[_DPTR2])


@njit(cache=True, error_model="numpy", inline="always")
def _orifice_2_flow(po: float, pc: float, p: np.ndarray) -> float:
    return _orifice(p[_G2], po - pc, p[_DPTR2])


@njit(cache=True, error_model="numpy", inline="always")
def leakage_flows(po: float, p: np.ndarray) -> tuple[float, float]:
    """Laminar leakage in m^3/s across the inlet (supply -> output) and exhaust (output -> tank) lands.

    ``Q = pi d c^3 (1 + 1.5 e^2) dp / (12 mu L)`` per land (Merritt 1967: a concentric
    annulus, up to 2.5 times that fully eccentric), ``mu`` the oil's dynamic viscosity at
    the operating temperature. Both 0 with the ``leakage`` effect off.
    """
    if p[_ON_LEAKAGE] == 0.0:
        return 0.0, 0.0
    return p[_LEAK] * (p[_LINE] - po), p[_LEAK] * po


@njit(cache=True, error_model="numpy", inline="always")
def _output_rate(
    q_in: float, q_ex: float, q_1: float, q_2: float, po: float, beta: float, p: np.ndarray
) -> float:
    """dp_o/dt in Pa/s, ``beta`` the chamber's bulk modulus (:func:`_beta` at ``po``)."""
    q = q_in - q_ex - q_1 - q_2
    if p[_ON_LEAKAGE] != 0.0:
        leak_in, leak_ex = leakage_flows(po, p)
        q += leak_in - leak_ex
    return float(beta / p[_VO] * q)


@njit(cache=True, error_model="numpy", inline="always")
def _feedback_rate(xv: float, vv: float, q_1: float, beta: float, p: np.ndarray) -> float:
    """dp_f/dt in Pa/s."""
    return float(beta / (p[_VF] - p[_AF] * xv) * (q_1 + p[_AF] * vv))


@njit(cache=True, error_model="numpy", inline="always")
def _clutch_rate(xc: float, vc: float, q_2: float, beta: float, p: np.ndarray) -> float:
    """dp_c/dt in Pa/s."""
    return float(beta / (p[_VC0] + p[_AC] * xc) * (q_2 - p[_AC] * vc))


@njit(cache=True, error_model="numpy", inline="always")
def _rhs_into(
    x: np.ndarray, target: float, anchor: float, level: float, p: np.ndarray, dx: np.ndarray
) -> tuple[float, float, float, float, float, float, float, float, float, float]:
    """:func:`rhs` into ``dx`` (see :func:`_rhs_stops_into`), returning its ``parts`` alone."""
    parts, _ = _rhs_stops_into(x, target, anchor, level, p, dx)
    return parts


@njit(cache=True, error_model="numpy", inline="always")
def _rhs_stops_into(
    x: np.ndarray, target: float, anchor: float, level: float, p: np.ndarray, dx: np.ndarray
) -> tuple[
    tuple[float, float, float, float, float, float, float, float, float, float],
    tuple[float, float, float, float],
]:
    """:func:`rhs` into ``dx``, for the pilot target in Pa (the map or the solenoid chain, read once per step)
    and the friction's anchor in m and level in N (:func:`spool_friction`), all held over the step.

    Returns the edge openings, the four flows, the three chambers' bulk moduli and the
    spool friction (``a_in, a_ex, q_in, q_ex, q_1, q_2, beta_o, beta_f, beta_c, friction``),
    and the stops' forces (spool's :func:`_spool_stops`, piston's :func:`_piston_stops`),
    which :func:`_perturbed_rows` reuses where a perturbation leaves them unchanged.
    """
    pp, xv, vv, po, pf, xc, vc, pc = x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7]
    a_in, a_ex = _openings(xv, p)
    q_in = _inlet_flow(a_in, po, p)
    q_ex = _exhaust_flow(a_ex, po, p)
    q_1 = _orifice_1_flow(po, pf, p)
    q_2 = _orifice_2_flow(po, pc, p)
    b_o, b_f, b_c = _beta(po, p), _beta(pf, p), _beta(pc, p)
    friction = _presliding(xv, vv, anchor, level, p) if p[_ON_FRICTION] != 0.0 else 0.0
    dx[0] = (target - pp) / p[_TAU]
    dx[1] = vv
    sv_low, sv_high = _spool_stops(xv, vv, p)
    sc_low, sc_high = _piston_stops(xc, vc, p)
    dx[2] = _spool_acceleration_at(pp, xv, vv, po, pf, a_in, a_ex, friction, sv_low, sv_high, p)
    dx[3] = _output_rate(q_in, q_ex, q_1, q_2, po, b_o, p)
    dx[4] = _feedback_rate(xv, vv, q_1, b_f, p)
    dx[5] = vc
    dx[6] = _piston_acceleration_at(xc, vc, pc, sc_low, sc_high, p)
    dx[7] = _clutch_rate(xc, vc, q_2, b_c, p)
    return (a_in, a_ex, q_in, q_ex, q_1, q_2, b_o, b_f, b_c, friction), (sv_low, sv_high, sc_low, sc_high)


# A call, not inlined as the step's other parts are: numba types an inlined function's
# body again at each call site, and inlined here it made the step take 30 s to compile
# instead of 17 s, for the same time per step.
@njit(cache=True, error_model="numpy")
def _perturbed_rows(
    x: np.ndarray,
    target: float,
    anchor: float,
    level: float,
    p: np.ndarray,
    f0: np.ndarray,
    parts: tuple[float, float, float, float, float, float, float, float, float, float],
    stops: tuple[float, float, float, float],
    dx: np.ndarray,
    fs: np.ndarray,
) -> None:
    """Row ``j`` of ``fs``: :func:`rhs` at ``x`` with state ``j`` moved by ``dx[j]`` (:func:`fd_points`).

    Each perturbation recomputes only the derivatives that depend on the moved state,
    from the same functions :func:`_rhs_into` calls; every other entry is the one of
    ``f0``, which the full evaluation would reproduce bit for bit. That is about a third
    of eight full evaluations (``tests/plant/test_compiled_steps.py`` compares the two).
    ``parts, stops`` are what :func:`_rhs_stops_into` returned at ``x``.
    """
    pp, xv, vv, po, pf, xc, vc, pc = x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7]
    a_in, a_ex, q_in, q_ex, q_1, q_2, b_o, b_f, b_c, fr = parts
    sv_low, sv_high, sc_low, sc_high = stops
    friction = p[_ON_FRICTION] != 0.0
    for j in range(8):
        for i in range(8):
            fs[j, i] = f0[i]
    v = pp + dx[0]
    fs[0, 0] = (target - v) / p[_TAU]
    fs[0, 2] = _spool_acceleration_at(v, xv, vv, po, pf, a_in, a_ex, fr, sv_low, sv_high, p)
    v = xv + dx[1]
    ai, ae = _openings(v, p)
    fr1 = _presliding(v, vv, anchor, level, p) if friction else 0.0
    fs[1, 2] = _spool_acceleration(pp, v, vv, po, pf, ai, ae, fr1, p)
    fs[1, 3] = _output_rate(_inlet_flow(ai, po, p), _exhaust_flow(ae, po, p), q_1, q_2, po, b_o, p)
    fs[1, 4] = _feedback_rate(v, vv, q_1, b_f, p)
    v = vv + dx[2]
    fs[2, 1] = v
    fr2 = _presliding(xv, v, anchor, level, p) if friction else 0.0
    fs[2, 2] = _spool_acceleration(pp, xv, v, po, pf, a_in, a_ex, fr2, p)
    fs[2, 4] = _feedback_rate(xv, v, q_1, b_f, p)
    v = po + dx[3]
    q1 = _orifice_1_flow(v, pf, p)
    q2 = _orifice_2_flow(v, pc, p)
    fs[3, 2] = _spool_acceleration_at(pp, xv, vv, v, pf, a_in, a_ex, fr, sv_low, sv_high, p)
    fs[3, 3] = _output_rate(_inlet_flow(a_in, v, p), _exhaust_flow(a_ex, v, p), q1, q2, v, _beta(v, p), p)
    fs[3, 4] = _feedback_rate(xv, vv, q1, b_f, p)
    fs[3, 7] = _clutch_rate(xc, vc, q2, b_c, p)
    v = pf + dx[4]
    q1 = _orifice_1_flow(po, v, p)
    fs[4, 2] = _spool_acceleration_at(pp, xv, vv, po, v, a_in, a_ex, fr, sv_low, sv_high, p)
    fs[4, 3] = _output_rate(q_in, q_ex, q1, q_2, po, b_o, p)
    fs[4, 4] = _feedback_rate(xv, vv, q1, _beta(v, p), p)
    v = xc + dx[5]
    fs[5, 6] = _piston_acceleration(v, vc, pc, p)
    fs[5, 7] = _clutch_rate(v, vc, q_2, b_c, p)
    v = vc + dx[6]
    fs[6, 5] = v
    fs[6, 6] = _piston_acceleration(xc, v, pc, p)
    fs[6, 7] = _clutch_rate(xc, v, q_2, b_c, p)
    v = pc + dx[7]
    q2 = _orifice_2_flow(po, v, p)
    fs[7, 3] = _output_rate(q_in, q_ex, q_1, q2, po, b_o, p)
    fs[7, 6] = _piston_acceleration_at(xc, vc, v, sc_low, sc_high, p)
    fs[7, 7] = _clutch_rate(xc, vc, q2, _beta(v, p), p)


def advance(x: np.ndarray, current: float, p: np.ndarray, h: float, n: int) -> np.ndarray:
    """Advance the state by ``n`` ROS2 steps of length ``h`` with the current held.

    Parameters
    ----------
    x : ndarray, shape (N_STATES,)
        State at the start (not modified).
    current : float
        Commanded solenoid current i in A, constant over the ``n * h`` interval (zero-order hold).
    p : ndarray
        Packed parameters from :func:`pack`.
    h : float
        Step length in s, e.g. :data:`DEFAULT_STEP`.
    n : int
        Number of steps.

    Returns
    -------
    ndarray, shape (N_STATES,)
        State at the end of the interval.
    """
    out = np.array(x, dtype=np.float64)
    advance_into(out, current, p, h, n, *workspace(8))
    return out


@njit(cache=True, error_model="numpy")
def advance_into(
    x: np.ndarray,
    current: float,
    p: np.ndarray,
    h: float,
    n: int | np.int64,
    rows: np.ndarray,
    piv: np.ndarray,
) -> None:
    """:func:`advance` in place in ``x``, with the scratch arrays of ``integrator.workspace(8)``.

    With any of the solenoid chain's effects on (driver, hysteresis, overshoot), the chain
    is stepped exactly ahead of each ROS2 step and its output, averaged over the step,
    is the pilot target; otherwise the target is the static map of ``current``. With the
    ``friction`` effect on, the friction anchor follows the spool after each step.
    """
    if x.shape[0] != N_STATES:
        raise ParameterError("hydraulics.advance_into: the state vector must have N_STATES entries")
    ws = scratch(rows, piv)
    stiff = x[:_N]
    target = pilot_target(current, p)
    chain = p[_ON_CHAIN] != 0.0
    friction = p[_ON_FRICTION] != 0.0
    if chain:
        phi, decay, dead = _chain_constants(p, h)
    else:
        phi, decay, dead = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0), 0.0, 0
    level = _friction_level(x[2], p) if friction else 1.0
    for _ in range(n):
        if chain:
            target = _chain_step(x, current, p, phi, decay, dead)
        _ros2_controlled_into(stiff, target, x[_ANCHOR], level, p, h, ws)
        if friction:
            level = _friction_level(x[2], p)
            x[_ANCHOR] = solenoid.play(x[_ANCHOR], x[1], 2.0 * level / p[_KS])


@njit(cache=True, error_model="numpy")
def _chain_constants(
    p: np.ndarray, h: float
) -> tuple[tuple[float, float, float, float, float, float], float, int]:
    """The solenoid chain's step constants for the step ``h``: armature ``Phi, g``, coil decay, dead steps.

    :func:`set_operating_point` keeps them for :data:`DEFAULT_STEP`; another step computes its own.
    """
    if h == p[_PHI_STEP]:
        phi = (p[_PHI], p[_PHI + 1], p[_PHI + 2], p[_PHI + 3], p[_PHI + 4], p[_PHI + 5])
        return phi, p[_COIL_DECAY], int(p[_DEAD_STEPS])
    return (
        solenoid.second_order_zoh(p[_WN], p[_ZETA], h),
        math.exp(-h / p[_COIL_TAU]),
        _dead_steps(p[_DEAD], h),
    )


@njit(cache=True, error_model="numpy", inline="always")
def _chain_step(
    x: np.ndarray,
    current: float,
    p: np.ndarray,
    phi: tuple[float, float, float, float, float, float],
    decay: float,
    dead: int,
) -> float:
    """Step the solenoid chain's states in ``x`` over one step; return the pilot target (Pa) for it.

    Dead time (the command of ``dead`` steps ago), coil lag (exact for the held input),
    play operator, static map, armature stage (exact, :func:`.solenoid.second_order_zoh`,
    stopped inelastically at zero as the armature seats); the target is the mean of the
    armature output at the step's two ends.
    """
    if p[_ON_DRIVER] != 0.0:
        u = solenoid.delay(x, _DELAY, dead, current)
        coil = u + (x[_COIL] - u) * decay
    else:
        coil = current
    x[_COIL] = coil
    magnetic = solenoid.play(x[_MAGNETIC], coil, p[_HALF_BAND]) if p[_ON_HYSTERESIS] != 0.0 else coil
    x[_MAGNETIC] = magnetic
    force = pilot_target(magnetic, p)
    before = x[_ARMATURE]
    if p[_ON_OVERSHOOT] != 0.0:
        after, rate = solenoid.natural_step(before, x[_ARMATURE_RATE], force, phi)
        if after < 0.0:
            # The armature seats: the pilot cannot be drawn below tank pressure.
            after, rate = 0.0, 0.0
        x[_ARMATURE_RATE] = rate
    else:
        after = force
    x[_ARMATURE] = after
    return float(0.5 * (before + after))


@njit(cache=True, error_model="numpy", inline="always")
def _ros2_controlled_into(
    x: np.ndarray, target: float, anchor: float, level: float, p: np.ndarray, h: float, ws: Workspace
) -> None:
    """One step ``h`` of :func:`rhs` in place, made in parts where its error estimate asks for them.

    A ROS2 step whose estimate exceeds :data:`STEP_TOLERANCE` is undone and made as two
    of half the length, each again as needed, down to ``h / 2**MAX_HALVINGS``, where a
    part is taken as it is (the rig's soundness check still watches it); after a part
    well inside the tolerance (a quarter: the estimate is of second order in the step),
    ending where a part twice as long would, the next is twice as long. The parts tile
    the step exactly, so the pilot target, the friction's anchor and level and the
    operating point stay held over ``h``, as in one step: only the integration is finer.
    A step within the tolerance is one :func:`_ros2_into`, bit for bit.
    """
    full = 1 << MAX_HALVINGS
    depth = 0
    done = 0
    while done < full:
        part = h / (1 << depth)
        for i in range(_N):
            ws.start[i] = x[i]
        _ros2_into(x, target, anchor, level, p, part, ws)
        norm = ros2_error_norm(ws.k1, ws.k2, part, STEP_TOLERANCE, _N)
        if not norm <= 1.0 and depth < MAX_HALVINGS:
            for i in range(_N):
                x[i] = ws.start[i]
            depth += 1
            continue
        done += full >> depth
        if depth > 0 and norm <= 0.25 and done % (full >> (depth - 1)) == 0:
            depth -= 1


@njit(cache=True, error_model="numpy", inline="always")
def _ros2_into(
    x: np.ndarray, target: float, anchor: float, level: float, p: np.ndarray, h: float, ws: Workspace
) -> None:
    """One ROS2 step of :func:`rhs` in place (spelt out as :mod:`clutch_gateway.plant.integrator` says)."""
    parts, stops = _rhs_stops_into(x, target, anchor, level, p, ws.f0)
    fd_steps_into(x, _SCALE, ws.dx)
    _perturbed_rows(x, target, anchor, level, p, ws.f0, parts, stops, ws.dx, ws.fs)
    ros2_first_stage_into(ws.f0, ws.fs, ws.dx, h, ws.w, ws.piv, ws.k1, _N)
    ros2_stage_point_into(x, ws.k1, h, ws.point, _N)
    _rhs_into(ws.point, target, anchor, level, p, ws.f1)
    ros2_second_stage_into(ws.w, ws.piv, x, ws.k1, ws.f1, h, ws.k2, x, _N)


@njit(cache=True, error_model="numpy")
def sensor_pressures(x: np.ndarray) -> tuple[float, float, float, float]:
    """Return the rig's four pressure readings (PS1 pilot, PS2 feedback, PS3 clutch, PS4 output) in Pa.

    Sensor numbering as on the seed paper's test rig (Figs. 9-11), without noise.
    """
    return x[0], x[4], x[7], x[3]


@njit(cache=True, error_model="numpy")
def solenoid_current(x: np.ndarray, command: float, p: np.ndarray) -> float:
    """The coil current in A a rig's current sense reads at state ``x`` while ``command`` is commanded.

    With the ``driver`` effect on, the coil's current (dead time and electrical lag behind
    the commands); with it off, the command itself, as the ideal rig reports.
    """
    if p[_ON_DRIVER] != 0.0:
        return float(x[_COIL])
    return float(command)


@njit(cache=True, error_model="numpy")
def pack_force(x: np.ndarray, p: np.ndarray) -> float:
    """Normal force on the plate pack in N: ``k_pack (x_c - x_kiss)`` past the kiss point, else 0."""
    return float(p[_KPACK] * max(x[5] - p[_XKISS], 0.0))
