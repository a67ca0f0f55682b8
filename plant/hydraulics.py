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
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from scipy.optimize import brentq

from clutch_gateway.calib.parameters import ParameterSet
from clutch_gateway.plant.errors import ParameterError
from clutch_gateway.plant.integrator import (
    Workspace,
    fd_steps_into,
    ros2_first_stage_into,
    ros2_second_stage_into,
    ros2_stage_point_into,
    scratch,
    workspace,
)

#: Names of the states, in state-vector order.
STATE_NAMES: tuple[str, ...] = (
    "pilot_pressure",
    "spool_position",
    "spool_velocity",
    "output_pressure",
    "feedback_pressure",
    "piston_position",
    "piston_velocity",
    "clutch_pressure",
)

#: Typical magnitude of each state (Pa, m, m/s), for the finite-difference Jacobian.
# A tuple inside the compiled code: numba does not cache functions that read global arrays.
_SCALE = (1.0e6, 1.0e-3, 0.1, 1.0e6, 1.0e6, 1.0e-3, 0.01, 1.0e6)
STATE_SCALE: np.ndarray = np.array(_SCALE)
# The number of states, a constant of the compiled steps (their LU loops unroll).
_N = len(_SCALE)

#: Integration step in s: 8 ROS2 steps per 1 ms frame, 2 per powertrain step (0.25 ms).
#: Within 0.7 kPa (PS3, PS4) and 2.1 kPa (PS2) of LSODA on the Fig. 11 step, about as
#: close as 0.1 ms (0.4 and 2.0 kPa); docs/calibration.md has the figures.
DEFAULT_STEP = 1.25e-4

# Positions of the packed parameters in the flat array ``p``; the solenoid map follows
# them as ``n`` current breakpoints then ``n`` pilot pressures. Orifice conductances
# carry C_d sqrt(2/rho) so that the right-hand side multiplies only.
_LINE = 0  # p_s, Pa
_BETA = 1  # effective bulk modulus, Pa
_TAU = 2  # solenoid time constant, s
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
_NMAP = 33  # number of solenoid map breakpoints
_MAP = 34  # first breakpoint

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
)
TABLE_PARAMETERS: tuple[str, ...] = ("solenoid_map_current", "solenoid_map_pressure")


def pack(params: ParameterSet) -> np.ndarray:
    """Flatten validated hydraulic parameters into the array the compiled model reads.

    Derived quantities are formed here once: orifice areas from diameters, the flow-force
    gain ``2 C_d C_v w cos(theta_jet)`` (Merritt's steady-state flow force) and the
    critical-type damping of the hard stops, ``2 zeta sqrt(k m)``.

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
        If a parameter is missing, a scalar is given as a table or vice versa, or the
        solenoid map is inconsistent (lengths differ, currents not increasing).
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
    return np.concatenate((head, current, pressure))


@njit(cache=True)
def set_operating_point(p: np.ndarray, oil_temperature: float, line_pressure: float) -> None:
    """Write the supply pressure ``line_pressure`` (Pa) at ``oil_temperature`` (K) into ``p``, in place.

    The rig calls it when its line pressure or oil temperature changes; the entries it
    writes depend only on these two arguments, so a state that is a fixed point of the
    step stays one while they are unchanged.
    """
    p[_LINE] = line_pressure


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
    retracted stop, so that the rest state is an equilibrium of :func:`rhs`.

    Parameters
    ----------
    p : ndarray
        Packed parameters from :func:`pack`.

    Returns
    -------
    ndarray, shape (8,)
        State vector in the order of :data:`STATE_NAMES`.
    """
    xv_max = p[_XVMAX]

    def spool(xv: float) -> float:
        return float(-(p[_F0] + p[_KV] * xv) + _contact(-xv_max - xv, 0.0, p[_KSV], 0.0, p[_ESV]))

    def piston(xc: float) -> float:
        return float(-(p[_FR0] + p[_KR] * xc) + _contact(-xc, 0.0, p[_KSC], 0.0, p[_ESC]))

    # Both force balances fall monotonically in the position; the brackets reach from
    # deep inside the stop to the far end of the stroke.
    x = np.zeros(8)
    x[1] = brentq(spool, -2.0 * xv_max, xv_max, xtol=1e-15)
    x[5] = brentq(piston, -p[_XCMAX], p[_XCMAX], xtol=1e-15)
    return x


@njit(cache=True, error_model="numpy")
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
    """Time derivative of the 8-state actuator model (equations in the module docstring).

    Parameters
    ----------
    x : ndarray, shape (8,)
        State in the order of :data:`STATE_NAMES` (Pa, m, m/s).
    u : ndarray, shape (1,)
        Solenoid current i in A.
    p : ndarray
        Packed parameters from :func:`pack`.

    Returns
    -------
    ndarray, shape (8,)
        dx/dt in SI units.
    """
    dx = np.empty(8)
    _rhs_into(x, pilot_target(u[0], p), p, dx)
    return dx


@njit(cache=True, error_model="numpy")
def _openings(xv: float, p: np.ndarray) -> tuple[float, float]:
    """Open lengths (m) of the inlet and exhaust metering edges at spool position ``xv``."""
    return max(xv - p[_XOL], 0.0), max(-xv - p[_XOL], 0.0)


@njit(cache=True, error_model="numpy")
def _spool_acceleration(
    pp: float, xv: float, vv: float, po: float, pf: float, a_in: float, a_ex: float, p: np.ndarray
) -> float:
    """dv_v/dt in m/s^2, for the edge openings ``a_in, a_ex`` of :func:`_openings` at ``xv``."""
    ps = p[_LINE]
    # Flow forces push each open metering edge towards closing.
    f_flow = p[_KJET] * (a_ex * po - a_in * (ps - po))
    f_spool = (
        pp * p[_AP]
        - pf * p[_AF]
        - (p[_F0] + p[_KV] * xv)
        - p[_BV] * vv
        + f_flow
        + _contact(-p[_XVMAX] - xv, -vv, p[_KSV], p[_BSV], p[_ESV])
        - _contact(xv - p[_XVMAX], vv, p[_KSV], p[_BSV], p[_ESV])
    )
    return float(f_spool / p[_MV])


@njit(cache=True, error_model="numpy")
def _piston_acceleration(xc: float, vc: float, pc: float, p: np.ndarray) -> float:
    """dv_c/dt in m/s^2."""
    f_piston = (
        pc * p[_AC]
        - (p[_FR0] + p[_KR] * xc)
        - p[_BC] * vc
        - p[_KPACK] * max(xc - p[_XKISS], 0.0)
        + _contact(-xc, -vc, p[_KSC], p[_BSC], p[_ESC])
        - _contact(xc - p[_XCMAX], vc, p[_KSC], p[_BSC], p[_ESC])
    )
    return float(f_piston / p[_MC])


@njit(cache=True, error_model="numpy")
def _inlet_flow(a_in: float, po: float, p: np.ndarray) -> float:
    return _orifice(p[_GW] * a_in, p[_LINE] - po, p[_DPTR2])


@njit(cache=True, error_model="numpy")
def _exhaust_flow(a_ex: float, po: float, p: np.ndarray) -> float:
    return _orifice(p[_GW] * a_ex, po, p[_DPTR2])


@njit(cache=True, error_model="numpy")
def _orifice_1_flow(po: float, pf: float, p: np.ndarray) -> float:
    return _orifice(p[_G1], po - pf, p[_DPTR2])


@njit(cache=True, error_model="numpy")
def _orifice_2_flow(po: float, pc: float, p: np.ndarray) -> float:
    return _orifice(p[_G2], po - pc, p[_DPTR2])


@njit(cache=True, error_model="numpy")
def _output_rate(q_in: float, q_ex: float, q_1: float, q_2: float, p: np.ndarray) -> float:
    """dp_o/dt in Pa/s."""
    return float(p[_BETA] / p[_VO] * (q_in - q_ex - q_1 - q_2))


@njit(cache=True, error_model="numpy")
def _feedback_rate(xv: float, vv: float, q_1: float, p: np.ndarray) -> float:
    """dp_f/dt in Pa/s."""
    return float(p[_BETA] / (p[_VF] - p[_AF] * xv) * (q_1 + p[_AF] * vv))


@njit(cache=True, error_model="numpy")
def _clutch_rate(xc: float, vc: float, q_2: float, p: np.ndarray) -> float:
    """dp_c/dt in Pa/s."""
    return float(p[_BETA] / (p[_VC0] + p[_AC] * xc) * (q_2 - p[_AC] * vc))


@njit(cache=True, error_model="numpy")
def _rhs_into(
    x: np.ndarray, target: float, p: np.ndarray, dx: np.ndarray
) -> tuple[float, float, float, float, float, float]:
    """:func:`rhs` into ``dx``, for the pilot target ``f(i)`` in Pa (the map read once per step).

    Returns the edge openings and the four flows (``a_in, a_ex, q_in, q_ex, q_1, q_2``),
    which :func:`_perturbed_rows` reuses where a perturbation leaves them unchanged.
    """
    pp, xv, vv, po, pf, xc, vc, pc = x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7]
    a_in, a_ex = _openings(xv, p)
    q_in = _inlet_flow(a_in, po, p)
    q_ex = _exhaust_flow(a_ex, po, p)
    q_1 = _orifice_1_flow(po, pf, p)
    q_2 = _orifice_2_flow(po, pc, p)
    dx[0] = (target - pp) / p[_TAU]
    dx[1] = vv
    dx[2] = _spool_acceleration(pp, xv, vv, po, pf, a_in, a_ex, p)
    dx[3] = _output_rate(q_in, q_ex, q_1, q_2, p)
    dx[4] = _feedback_rate(xv, vv, q_1, p)
    dx[5] = vc
    dx[6] = _piston_acceleration(xc, vc, pc, p)
    dx[7] = _clutch_rate(xc, vc, q_2, p)
    return a_in, a_ex, q_in, q_ex, q_1, q_2


@njit(cache=True, error_model="numpy")
def _perturbed_rows(
    x: np.ndarray,
    target: float,
    p: np.ndarray,
    f0: np.ndarray,
    parts: tuple[float, float, float, float, float, float],
    dx: np.ndarray,
    fs: np.ndarray,
) -> None:
    """Row ``j`` of ``fs``: :func:`rhs` at ``x`` with state ``j`` moved by ``dx[j]`` (:func:`fd_points`).

    Each perturbation recomputes only the derivatives that depend on the moved state,
    from the same functions :func:`_rhs_into` calls; every other entry is the one of
    ``f0``, which the full evaluation would reproduce bit for bit. That is about a third
    of eight full evaluations (``tests/plant/test_hydraulics.py`` compares the two).
    """
    pp, xv, vv, po, pf, xc, vc, pc = x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7]
    a_in, a_ex, q_in, q_ex, q_1, q_2 = parts
    for j in range(8):
        for i in range(8):
            fs[j, i] = f0[i]
    v = pp + dx[0]
    fs[0, 0] = (target - v) / p[_TAU]
    fs[0, 2] = _spool_acceleration(v, xv, vv, po, pf, a_in, a_ex, p)
    v = xv + dx[1]
    ai, ae = _openings(v, p)
    fs[1, 2] = _spool_acceleration(pp, v, vv, po, pf, ai, ae, p)
    fs[1, 3] = _output_rate(_inlet_flow(ai, po, p), _exhaust_flow(ae, po, p), q_1, q_2, p)
    fs[1, 4] = _feedback_rate(v, vv, q_1, p)
    v = vv + dx[2]
    fs[2, 1] = v
    fs[2, 2] = _spool_acceleration(pp, xv, v, po, pf, a_in, a_ex, p)
    fs[2, 4] = _feedback_rate(xv, v, q_1, p)
    v = po + dx[3]
    q1 = _orifice_1_flow(v, pf, p)
    q2 = _orifice_2_flow(v, pc, p)
    fs[3, 2] = _spool_acceleration(pp, xv, vv, v, pf, a_in, a_ex, p)
    fs[3, 3] = _output_rate(_inlet_flow(a_in, v, p), _exhaust_flow(a_ex, v, p), q1, q2, p)
    fs[3, 4] = _feedback_rate(xv, vv, q1, p)
    fs[3, 7] = _clutch_rate(xc, vc, q2, p)
    v = pf + dx[4]
    q1 = _orifice_1_flow(po, v, p)
    fs[4, 2] = _spool_acceleration(pp, xv, vv, po, v, a_in, a_ex, p)
    fs[4, 3] = _output_rate(q_in, q_ex, q1, q_2, p)
    fs[4, 4] = _feedback_rate(xv, vv, q1, p)
    v = xc + dx[5]
    fs[5, 6] = _piston_acceleration(v, vc, pc, p)
    fs[5, 7] = _clutch_rate(v, vc, q_2, p)
    v = vc + dx[6]
    fs[6, 5] = v
    fs[6, 6] = _piston_acceleration(xc, v, pc, p)
    fs[6, 7] = _clutch_rate(xc, v, q_2, p)
    v = pc + dx[7]
    q2 = _orifice_2_flow(po, v, p)
    fs[7, 3] = _output_rate(q_in, q_ex, q_1, q2, p)
    fs[7, 6] = _piston_acceleration(xc, vc, v, p)
    fs[7, 7] = _clutch_rate(xc, vc, q2, p)


def advance(x: np.ndarray, current: float, p: np.ndarray, h: float, n: int) -> np.ndarray:
    """Advance the state by ``n`` ROS2 steps of length ``h`` with the current held.

    Parameters
    ----------
    x : ndarray, shape (8,)
        State at the start (not modified).
    current : float
        Solenoid current i in A, constant over the ``n * h`` interval (zero-order hold).
    p : ndarray
        Packed parameters from :func:`pack`.
    h : float
        Step length in s, e.g. :data:`DEFAULT_STEP`.
    n : int
        Number of steps.

    Returns
    -------
    ndarray, shape (8,)
        State at the end of the interval.
    """
    out = np.array(x, dtype=np.float64)
    advance_into(out, current, p, h, n, *workspace(8))
    return out


@njit(cache=True, error_model="numpy")
def advance_into(
    x: np.ndarray, current: float, p: np.ndarray, h: float, n: int, rows: np.ndarray, piv: np.ndarray
) -> None:
    """:func:`advance` in place in ``x``, with the scratch arrays of ``integrator.workspace(8)``."""
    target = pilot_target(current, p)
    ws = scratch(rows, piv)
    for _ in range(n):
        _ros2_into(x, target, p, h, ws)


@njit(cache=True, error_model="numpy")
def _ros2_into(x: np.ndarray, target: float, p: np.ndarray, h: float, ws: Workspace) -> None:
    """One ROS2 step of :func:`rhs` in place (spelt out as :mod:`clutch_gateway.plant.integrator` says)."""
    parts = _rhs_into(x, target, p, ws.f0)
    fd_steps_into(x, _SCALE, ws.dx)
    _perturbed_rows(x, target, p, ws.f0, parts, ws.dx, ws.fs)
    ros2_first_stage_into(ws.f0, ws.fs, ws.dx, h, ws.w, ws.piv, ws.k1, _N)
    ros2_stage_point_into(x, ws.k1, h, ws.point, _N)
    _rhs_into(ws.point, target, p, ws.f1)
    ros2_second_stage_into(ws.w, ws.piv, x, ws.k1, ws.f1, h, ws.k2, x, _N)


@njit(cache=True, error_model="numpy")
def sensor_pressures(x: np.ndarray) -> tuple[float, float, float, float]:
    """Return the rig's four pressure readings (PS1 pilot, PS2 feedback, PS3 clutch, PS4 output) in Pa.

    Sensor numbering as on the seed paper's test rig (Figs. 9-11), without noise.
    """
    return x[0], x[4], x[7], x[3]


@njit(cache=True, error_model="numpy")
def pack_force(x: np.ndarray, p: np.ndarray) -> float:
    """Normal force on the plate pack in N: ``k_pack (x_c - x_kiss)`` past the kiss point, else 0."""
    return float(p[_KPACK] * max(x[5] - p[_XKISS], 0.0))
