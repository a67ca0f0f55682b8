"""Powertrain of the rig: engine, torque converter, two-clutch planetary, driveline, vehicle.

The plant is the 2-speed automatic transmission of Gao, Chen, Zhao and Sanada, "A
Reduced-Order Nonlinear Clutch Pressure Observer for Automatic Transmission", IEEE TCST
18(2), 2010 (Fig. 1 and §IV-A of the seed): engine map, torque converter, one simple
planetary set with clutches A and B, final drive, compliant drive shafts, tire slip and
road loads, for a mid-size front-wheel-drive car. The paper's AMESim equations were not
recovered; the structure below is this project's reconstruction (``docs/models.md`` §5) with
the topology fixed for this project:

* the turbine drives the ring gear r; the carrier c is the output;
* clutch A brakes the sun gear s to the housing: 1st gear, w_r = (1 + rho) w_c;
* clutch B couples ring and carrier: 2nd gear, direct, w_r = w_c;
* kinematics rho w_s + w_r = (1 + rho) w_c with rho = Z_s/Z_r, so the slip of A is
  w_s and the slip of B is w_r - w_c (turbine minus output speed).

States (SI):

=====  ==================  =====  ===================================================
index  name                unit   meaning
=====  ==================  =====  ===================================================
0      ``engine_speed``    rad/s  w_e, engine with impeller
1      ``ring_speed``      rad/s  w_r = w_t, turbine and ring gear (rigidly joined)
2      ``carrier_speed``   rad/s  w_c, carrier = transmission output
3      ``shaft_twist``     rad    theta = phi_c/i_f - phi_w, twist of the drive shafts
4      ``wheel_speed``     rad/s  w_w, driven wheels
5      ``vehicle_speed``   m/s    v
=====  ==================  =====  ===================================================

Equations::

    I_e dw_e/dt = T_e(theta_eff, w_e) - T_p
    theta_eff   = max(theta_thr, min(k_g (w_idle - w_e), theta_g,max)) * clip((w_max - w_e)/w_band, 0, 1)
    T_p = C(e) w_e^2,  T_t = t(e) T_p,  e = w_t/w_e,  C = 1/K^2 (e < 1), 0 (e = 1), -1/K_c^2 (e > 1)
    T_X = mu(|s_X|, T_oil) z_X R_X F_X tanh(s_X/eps),  X in {A, B},  s_A = w_s,  s_B = w_r - w_c
    mu(|s|, T_oil) = mu_ref(|s|) (1 - k_T (T_oil - T_ref))
    M [dw_r/dt, dw_c/dt] = [T_t - T_B + T_A/rho,  T_B - T_s/i_f - T_A (1 + rho)/rho]
    M = [[I_r + I_s/rho^2, -I_s (1+rho)/rho^2], [-I_s (1+rho)/rho^2, I_c + I_s (1+rho)^2/rho^2]]
    T_s = k_s theta + c_s (w_c/i_f - w_w),   dtheta/dt = w_c/i_f - w_w
    I_w dw_w/dt = T_s - r_w F_x - T_brk tanh(w_w/w_0)
    F_x = F_z D sin(C atan(B kappa - E (B kappa - atan(B kappa))))
    kappa = (r_w w_w - v)/max(|r_w w_w|, |v|, v_0)
    m dv/dt = F_x - 0.5 rho_a C_D A v|v| - f_r m g cos(alpha) tanh(v/(r_w w_0)) - m g sin(alpha)

The mass matrix M follows from the kinetic energy of ring (with turbine), carrier and sun
with the sun speed eliminated through the kinematic constraint; the generalized forces
are the virtual powers of the clutch torques, so clutch A's reaction appears on both
ring and carrier exactly as the ideal planetary's torque split demands (sun : ring :
carrier = rho : 1 : -(1 + rho)).

Stick-slip of the clutches is regularised, not switched. A Karnopp-type stick switch
needs the torque a locked clutch must carry, which for two clutches on one planetary
means solving four constraint configurations and detecting switching events inside a
fixed step; the regularised law instead is one smooth right-hand side whose stiffness
(slope ``mu z R F / eps``, up to ~1e6 1/s on the ring) the L-stable ROS2 integrator of
:mod:`clutch_gateway.plant.integrator` absorbs. A locked clutch carrying the fraction ``f`` of its
capacity slips ``eps artanh(f)``: with ``eps = 0.02 rad/s`` that is 0.1 rpm at half
capacity and 0.28 rpm at 90 %, well below 1 rpm; the test suite checks it. The brake
and the rolling-resistance sign are regularised alike, so a held wheel creeps below
0.01 rad/s.

Known limits: the slip-ratio tire has no relaxation length, so a car held on a grade by
its wheels alone creeps (millimetres per second); the engine map is held beyond its
800-4800 rpm axis (the idle governor keeps the engine above it, the rev limiter below
6000 rpm); the converter's coast side uses ADVISOR's coast capacity with torque ratio 1.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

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

#: Names of the states, in state-vector order (rad/s, rad, m/s).
STATE_NAMES: tuple[str, ...] = (
    "engine_speed",
    "ring_speed",
    "carrier_speed",
    "shaft_twist",
    "wheel_speed",
    "vehicle_speed",
)

#: Typical magnitude of each state, for the finite-difference Jacobian of ROS2.
_SCALE = (100.0, 100.0, 100.0, 0.01, 30.0, 10.0)
STATE_SCALE: np.ndarray = np.array(_SCALE)
# The number of states, a constant of the compiled steps (their LU loops unroll).
_N = len(_SCALE)

#: Inputs of :func:`rhs`, in order: pack forces of A and B (N), throttle (0..1),
#: brake torque at the wheels (N m), road grade (rad).
INPUT_NAMES = ("pack_force_a", "pack_force_b", "throttle", "brake_torque", "grade")

#: Integration step in s: 4 ROS2 steps per 1 ms tick (plant/rig.py needs it to divide the
#: tick and to be a multiple of the hydraulics' step). Against Radau and a 10 us step it
#: is accurate to a few hundredths of an rpm over launch and shift
#: (``tests/plant/test_powertrain.py``) at 40 % of the cost of 0.1 ms steps.
DEFAULT_STEP = 2.5e-4

#: Standard gravity, m/s^2.
GRAVITY = 9.80665

#: Engine speed below which the converter speed ratio is computed with this floor
#: instead (rad/s), so that a stalled engine does not divide by zero.
_ENGINE_SPEED_FLOOR = 1.0

# Positions of the packed parameters in the flat array ``p``. Lookup tables follow the
# scalars; their offsets and lengths are stored in the header as floats.
_IE = 0  # engine + impeller inertia, kg m^2
_WIDLE = 1  # idle set point, rad/s
_KGOV = 2  # idle governor gain, s/rad
_GOVMAX = 3  # idle governor authority, throttle
_RHO = 4  # Z_s/Z_r
_IF = 5  # final drive ratio
_CAPA = 6  # z_A R_A, m
_CAPB = 7  # z_B R_B, m
_EPS = 8  # clutch slip regularisation, rad/s
_KS = 9  # shaft stiffness, N m/rad
_CS = 10  # shaft damping, N m s/rad
_IW = 11  # wheel inertia, kg m^2
_RW = 12  # wheel radius, m
_M = 13  # vehicle mass, kg
_FZ = 14  # static driven-axle load, N
_TB = 15  # magic formula B
_TC = 16  # magic formula C
_TD = 17  # magic formula D
_TE = 18  # magic formula E
_V0 = 19  # slip-ratio floor speed, m/s
_FR = 20  # rolling-resistance coefficient
_DRAG = 21  # 0.5 rho_a C_D A, kg/m
_W0 = 22  # standstill regularisation, rad/s
_MI11 = 23  # inverse planetary mass matrix, 1/(kg m^2)
_MI12 = 24
_MI22 = 25
_WMAX = 26  # rev-limiter speed, rad/s
_WBAND = 27  # rev-limiter band, rad/s
_ENG = 28  # offset of the engine map: throttle axis, speed axis, torques (row-major)
_NTHR = 29  # throttle breakpoints
_NSPD = 30  # speed breakpoints
_CAP = 31  # offset of the signed converter capacity table C(e): axis then values
_NCAP = 32
_TRQ = 33  # offset of the torque-ratio table t(e)
_NTRQ = 34
_MU = 35  # offset of the friction table mu(|slip|)
_NMU = 36
_ETS = 37  # engine torque scale (driving condition), 1
_CCS = 38  # converter capacity scale (driving condition), 1
_MUF = 39  # friction factor of the oil temperature, 1; written by set_oil_temperature
_MUK = 40  # friction temperature coefficient, 1/K
_MUT0 = 41  # reference oil temperature of the friction table, K
_HEAD = 42

#: Scalar parameters of ``plant/params/powertrain.toml`` read by :func:`pack`.
SCALAR_PARAMETERS: tuple[str, ...] = (
    "engine_inertia",
    "engine_speed_limit",
    "engine_limiter_band",
    "idle_speed",
    "idle_governor_gain",
    "idle_governor_max_throttle",
    "turbine_inertia",
    "ring_inertia",
    "sun_inertia",
    "carrier_inertia",
    "sun_teeth",
    "ring_teeth",
    "final_drive_ratio",
    "clutch_a_surfaces",
    "clutch_a_mean_radius",
    "clutch_b_surfaces",
    "clutch_b_mean_radius",
    "clutch_slip_regularisation",
    "shaft_stiffness",
    "shaft_damping",
    "wheel_inertia",
    "wheel_radius",
    "vehicle_mass",
    "driven_axle_load_fraction",
    "tire_stiffness_factor",
    "tire_shape_factor",
    "tire_peak_factor",
    "tire_curvature_factor",
    "tire_slip_speed_floor",
    "rolling_resistance",
    "drag_coefficient",
    "frontal_area",
    "air_density",
    "standstill_regularisation",
    "engine_torque_scale",
    "converter_capacity_scale",
    "friction_temperature_coefficient",
    "reference_oil_temperature",
)


def _increasing(params: ParameterSet, name: str) -> np.ndarray:
    axis = params.table(name)
    if np.any(np.diff(axis) <= 0.0):
        raise ParameterError(f"{params.origin}: {name} must increase strictly")
    return axis


def _paired(params: ParameterSet, axis_name: str, value_name: str) -> tuple[np.ndarray, np.ndarray]:
    axis = _increasing(params, axis_name)
    values = params.table(value_name)
    if values.shape != axis.shape:
        raise ParameterError(f"{params.origin}: {value_name} must have as many values as {axis_name}")
    return axis, values


def pack(params: ParameterSet) -> np.ndarray:
    """Flatten validated powertrain parameters into the array the compiled model reads.

    Derived quantities are formed here once: rho = Z_s/Z_r, the clutch lever arms
    z R, the driven-axle load, the aerodynamic factor 0.5 rho_a C_D A, the inverse of the
    planetary mass matrix (turbine and ring inertia lumped), and the signed converter
    capacity C(e) = 1/K(e)^2 on one speed-ratio axis that runs from the drive table
    through C(1) = 0 into the coast table (C = -1/K_c^2), so that pump torque is
    continuous through the coupling point and changes sign when the turbine overruns.

    Parameters
    ----------
    params : ParameterSet
        The ``powertrain`` model parameters, e.g. ``default_parameters("powertrain")``.

    Returns
    -------
    ndarray
        Flat float64 parameter vector (layout private to this module).

    Raises
    ------
    ParameterError
        If a parameter is missing or of the wrong kind, an axis does not increase, a table's
        length does not match its axis, the engine map is not throttle x speed, or the
        drive and coast speed-ratio tables overlap the coupling point e = 1.
    """
    if params.model != "powertrain":
        raise ParameterError(f"{params.origin}: model '{params.model}' is not 'powertrain'")
    s = {name: params.scalar(name) for name in SCALAR_PARAMETERS}
    thr = _increasing(params, "engine_map_throttle")
    spd = _increasing(params, "engine_map_speed")
    torque = params.table("engine_map_torque")
    if torque.size != thr.size * spd.size:
        raise ParameterError(
            f"{params.origin}: engine_map_torque needs {thr.size} x {spd.size} values "
            f"(throttle x speed, row-major), got {torque.size}"
        )
    e_drive, k_drive = _paired(params, "tc_speed_ratio", "tc_capacity_factor")
    e_trq, t_ratio = _paired(params, "tc_speed_ratio", "tc_torque_ratio")
    e_coast, k_coast = _paired(params, "tc_coast_speed_ratio", "tc_coast_capacity_factor")
    if e_drive[-1] >= 1.0 or e_coast[0] <= 1.0:
        raise ParameterError(
            f"{params.origin}: tc_speed_ratio must end below 1 and tc_coast_speed_ratio start above 1"
        )
    slip, mu = _paired(params, "clutch_friction_slip", "clutch_friction_coefficient")

    rho = s["sun_teeth"] / s["ring_teeth"]
    i_r = s["turbine_inertia"] + s["ring_inertia"]
    i_s = s["sun_inertia"]
    mass = np.array(
        [
            [i_r + i_s / rho**2, -i_s * (1.0 + rho) / rho**2],
            [-i_s * (1.0 + rho) / rho**2, s["carrier_inertia"] + i_s * (1.0 + rho) ** 2 / rho**2],
        ]
    )
    m_inv = np.linalg.inv(mass)
    e_cap = np.concatenate((e_drive, [1.0], e_coast))
    c_cap = np.concatenate((1.0 / k_drive**2, [0.0], -1.0 / k_coast**2))

    head = np.empty(_HEAD)
    head[_IE] = s["engine_inertia"]
    head[_WIDLE] = s["idle_speed"]
    head[_KGOV] = s["idle_governor_gain"]
    head[_GOVMAX] = s["idle_governor_max_throttle"]
    head[_RHO] = rho
    head[_IF] = s["final_drive_ratio"]
    head[_CAPA] = s["clutch_a_surfaces"] * s["clutch_a_mean_radius"]
    head[_CAPB] = s["clutch_b_surfaces"] * s["clutch_b_mean_radius"]
    head[_EPS] = s["clutch_slip_regularisation"]
    head[_KS] = s["shaft_stiffness"]
    head[_CS] = s["shaft_damping"]
    head[_IW] = s["wheel_inertia"]
    head[_RW] = s["wheel_radius"]
    head[_M] = s["vehicle_mass"]
    head[_FZ] = s["driven_axle_load_fraction"] * s["vehicle_mass"] * GRAVITY
    head[_TB] = s["tire_stiffness_factor"]
    head[_TC] = s["tire_shape_factor"]
    head[_TD] = s["tire_peak_factor"]
    head[_TE] = s["tire_curvature_factor"]
    head[_V0] = s["tire_slip_speed_floor"]
    head[_FR] = s["rolling_resistance"]
    head[_DRAG] = 0.5 * s["air_density"] * s["drag_coefficient"] * s["frontal_area"]
    head[_W0] = s["standstill_regularisation"]
    head[_MI11] = m_inv[0, 0]
    head[_MI12] = m_inv[0, 1]
    head[_MI22] = m_inv[1, 1]
    head[_WMAX] = s["engine_speed_limit"]
    head[_WBAND] = s["engine_limiter_band"]
    head[_ETS] = s["engine_torque_scale"]
    head[_CCS] = s["converter_capacity_scale"]
    # At the reference temperature until the rig sets the oil's (set_oil_temperature).
    head[_MUF] = 1.0
    head[_MUK] = s["friction_temperature_coefficient"]
    head[_MUT0] = s["reference_oil_temperature"]
    # Each table: (offset slot, length slot of its first axis, arrays stored in order).
    tables = (
        (_ENG, _NTHR, (thr, spd, torque)),
        (_CAP, _NCAP, (e_cap, c_cap)),
        (_TRQ, _NTRQ, (e_trq, t_ratio)),
        (_MU, _NMU, (slip, mu)),
    )
    offset = _HEAD
    for slot, count, parts in tables:
        head[slot] = offset
        head[count] = parts[0].size
        offset += sum(part.size for part in parts)
    head[_NSPD] = spd.size
    return np.concatenate((head, *(part for _, _, parts in tables for part in parts)))


@njit(cache=True, error_model="numpy")
def _bracket(p: np.ndarray, off: int, n: int, x: float) -> tuple[int, float]:
    """Interval index and fraction of ``x`` on the axis ``p[off:off+n]``, held at the ends."""
    if x <= p[off]:
        return 0, 0.0
    if x >= p[off + n - 1]:
        return n - 2, 1.0
    lo = 0
    hi = n - 1
    while hi - lo > 1:
        mid = (lo + hi) >> 1
        if p[off + mid] <= x:
            lo = mid
        else:
            hi = mid
    return lo, (x - p[off + lo]) / (p[off + lo + 1] - p[off + lo])


@njit(cache=True, error_model="numpy")
def _lookup(p: np.ndarray, off: int, n: int, x: float) -> float:
    """Linear interpolation in the table at ``off`` (``n`` breakpoints, then ``n`` values)."""
    k, f = _bracket(p, off, n, x)
    v = off + n + k
    return float(p[v] + f * (p[v + 1] - p[v]))


@njit(cache=True, error_model="numpy")
def engine_torque(throttle: float, w_e: float, p: np.ndarray) -> float:
    """Engine torque T_e in N m from the 2-D map, with idle governor and rev limiter.

    The governor is a proportional idle-air bypass: below the set point it opens the
    throttle by ``k_g (w_idle - w_e)`` up to its authority, and the larger of driver and
    governor throttle wins, as on an engine whose idle valve bypasses a closed throttle.
    The rev limiter cuts fuel over a band below the speed limit, down to the map's
    zero-throttle (motoring) torque, so that an unloaded engine cannot run away. The
    driving condition's ``engine_torque_scale`` multiplies the whole map.
    """
    gov = min(p[_KGOV] * (p[_WIDLE] - w_e), p[_GOVMAX])
    cut = min(max((p[_WMAX] - w_e) / p[_WBAND], 0.0), 1.0)
    theta = max(throttle, gov) * cut
    off = int(p[_ENG])
    nt = int(p[_NTHR])
    ns = int(p[_NSPD])
    i, fi = _bracket(p, off, nt, theta)
    j, fj = _bracket(p, off + nt, ns, w_e)
    base = off + nt + ns + i * ns + j
    t0 = p[base] + fj * (p[base + 1] - p[base])
    t1 = p[base + ns] + fj * (p[base + ns + 1] - p[base + ns])
    return float((t0 + fi * (t1 - t0)) * p[_ETS])


@njit(cache=True, error_model="numpy")
def converter_torques(w_e: float, w_t: float, p: np.ndarray) -> tuple[float, float]:
    """Pump and turbine torque (T_p, T_t) in N m of the torque converter.

    ``T_p = C(e) w_e^2`` with the signed capacity of :func:`pack` (negative when the
    turbine overruns, e > 1), scaled by the driving condition's
    ``converter_capacity_scale``, and ``T_t = t(e) T_p``.
    """
    e = w_t / max(w_e, _ENGINE_SPEED_FLOOR)
    t_p = _lookup(p, int(p[_CAP]), int(p[_NCAP]), e) * w_e * abs(w_e) * p[_CCS]
    return t_p, _lookup(p, int(p[_TRQ]), int(p[_NTRQ]), e) * t_p


@njit(cache=True, error_model="numpy")
def _sun(w_r: float, w_c: float, rho: float) -> float:
    """Sun speed in rad/s from ring and carrier (the planetary's kinematics)."""
    return float(((1.0 + rho) * w_c - w_r) / rho)


@njit(cache=True, error_model="numpy")
def _sun_speed(y: np.ndarray, rho: float) -> float:
    return _sun(y[1], y[2], rho)


@njit(cache=True, error_model="numpy")
def _friction(slip: float, lever: float, force: float, p: np.ndarray) -> float:
    """Regularised friction torque mu(|slip|, T) z R F tanh(slip/eps) in N m."""
    mu = _lookup(p, int(p[_MU]), int(p[_NMU]), abs(slip)) * p[_MUF]
    return float(mu * lever * max(force, 0.0) * math.tanh(slip / p[_EPS]))


@njit(cache=True, error_model="numpy")
def friction_coefficient(slip: float, oil_temperature: float, p: np.ndarray) -> float:
    """Friction coefficient mu(|slip|, T) of the wet clutches at slip ``slip`` (rad/s) and oil ``T`` (K).

    ``mu(|s|, T) = mu_ref(|s|) (1 - k_T (T - T_ref))``: the table's positive slope in the
    slip (what keeps an engagement free of shudder) at every temperature, the level
    falling with the oil's temperature. Clipped to [0.5, 1.5] times the table, far
    outside the scenarios' 30-90 degC.
    """
    return float(_lookup(p, int(p[_MU]), int(p[_NMU]), abs(slip)) * _temperature_factor(oil_temperature, p))


@njit(cache=True, error_model="numpy")
def _temperature_factor(oil_temperature: float, p: np.ndarray) -> float:
    return float(min(max(1.0 - p[_MUK] * (oil_temperature - p[_MUT0]), 0.5), 1.5))


@njit(cache=True, error_model="numpy")
def set_oil_temperature(p: np.ndarray, oil_temperature: float) -> None:
    """Set the clutches' friction to the oil temperature ``oil_temperature`` (K), in place in ``p``.

    Until it is called the friction is the table's, the reference temperature's.
    """
    p[_MUF] = _temperature_factor(oil_temperature, p)


@njit(cache=True, error_model="numpy")
def tire_force(w_w: float, v: float, normal_load: float, p: np.ndarray) -> float:
    """Longitudinal force F_x in N of the driven tires (magic formula in the slip ratio)."""
    rw = p[_RW] * w_w
    kappa = (rw - v) / max(abs(rw), abs(v), p[_V0])
    bk = p[_TB] * kappa
    return float(normal_load * p[_TD] * math.sin(p[_TC] * math.atan(bk - p[_TE] * (bk - math.atan(bk)))))


@njit(cache=True, error_model="numpy")
def shaft_torque(y: np.ndarray, p: np.ndarray) -> float:
    """Torque T_s = k_s theta + c_s (w_c/i_f - w_w) in the drive shafts at the wheels (N m)."""
    return _shaft(y[3], y[2], y[4], p)


@njit(cache=True, error_model="numpy")
def _shaft(theta: float, w_c: float, w_w: float, p: np.ndarray) -> float:
    """:func:`shaft_torque` of the twist ``theta`` (rad), carrier and wheel speeds (rad/s)."""
    return float(p[_KS] * theta + p[_CS] * (w_c / p[_IF] - w_w))


@njit(cache=True, error_model="numpy")
def rhs(y: np.ndarray, u: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Time derivative of the powertrain state (equations in the module docstring).

    Parameters
    ----------
    y : ndarray, shape (6,)
        State in the order of :data:`STATE_NAMES` (rad/s, rad, m/s).
    u : ndarray, shape (5,)
        Inputs in the order of :data:`INPUT_NAMES`: pack forces F_A, F_B (N), throttle
        (0..1), brake torque at the wheels (N m, >= 0), grade alpha (rad).
    p : ndarray
        Packed parameters from :func:`pack`.

    Returns
    -------
    ndarray, shape (6,)
        dy/dt in SI units.
    """
    dy = np.empty(6)
    _rhs_into(y, u, p, dy)
    return dy


@njit(cache=True, error_model="numpy")
def _road_load(v: float, grade: float, p: np.ndarray) -> float:
    """Aerodynamic drag, rolling resistance and grade force on the vehicle in N."""
    mg = p[_M] * GRAVITY
    w0 = p[_W0]
    return float(
        p[_DRAG] * v * abs(v)
        + p[_FR] * mg * math.cos(grade) * math.tanh(v / (p[_RW] * w0))
        + mg * math.sin(grade)
    )


@njit(cache=True, error_model="numpy")
def _generalized_forces(t_t: float, t_a: float, t_b: float, t_s: float, p: np.ndarray) -> tuple[float, float]:
    """dw_r/dt and dw_c/dt in rad/s^2 from turbine, clutch and shaft torques (the mass matrix inverted)."""
    rho = p[_RHO]
    q_r = t_t - t_b + t_a / rho
    q_c = t_b - t_s / p[_IF] - t_a * (1.0 + rho) / rho
    return p[_MI11] * q_r + p[_MI12] * q_c, p[_MI12] * q_r + p[_MI22] * q_c


@njit(cache=True, error_model="numpy")
def _wheel_acceleration(t_s: float, f_x: float, brake: float, p: np.ndarray) -> float:
    """dw_w/dt in rad/s^2 for the brake torque ``brake`` (N m, already signed by the wheel speed)."""
    return float((t_s - p[_RW] * f_x - brake) / p[_IW])


@njit(cache=True, error_model="numpy")
def _brake(w_w: float, u: np.ndarray, p: np.ndarray) -> float:
    return float(u[3] * math.tanh(w_w / p[_W0]))


@njit(cache=True, error_model="numpy", inline="always")
def _rhs_into(
    y: np.ndarray, u: np.ndarray, p: np.ndarray, dy: np.ndarray
) -> tuple[float, float, float, float, float, float, float, float, float]:
    """:func:`rhs` into ``dy``.

    Returns the intermediate torques and forces (``T_e, T_t, T_A, T_B, T_s, F_x, road
    load, brake, normal load``), which :func:`_perturbed_rows` reuses where a
    perturbation leaves them unchanged.
    """
    w_e, w_r, w_c, theta, w_w, v = y[0], y[1], y[2], y[3], y[4], y[5]
    rho = p[_RHO]
    t_e = engine_torque(u[2], w_e, p)
    t_p, t_t = converter_torques(w_e, w_r, p)
    t_a = _friction(_sun(w_r, w_c, rho), p[_CAPA], u[0], p)
    t_b = _friction(w_r - w_c, p[_CAPB], u[1], p)
    t_s = _shaft(theta, w_c, w_w, p)
    normal = p[_FZ] * math.cos(u[4])
    f_x = tire_force(w_w, v, normal, p)
    road = _road_load(v, u[4], p)
    brake = _brake(w_w, u, p)
    dy[0] = (t_e - t_p) / p[_IE]
    dy[1], dy[2] = _generalized_forces(t_t, t_a, t_b, t_s, p)
    dy[3] = w_c / p[_IF] - w_w
    dy[4] = _wheel_acceleration(t_s, f_x, brake, p)
    dy[5] = (f_x - road) / p[_M]
    return t_e, t_t, t_a, t_b, t_s, f_x, road, brake, normal


@njit(cache=True, error_model="numpy", inline="always")
def _perturbed_rows(
    y: np.ndarray,
    u: np.ndarray,
    p: np.ndarray,
    f0: np.ndarray,
    parts: tuple[float, float, float, float, float, float, float, float, float],
    dy: np.ndarray,
    fs: np.ndarray,
) -> None:
    """Row ``j`` of ``fs``: :func:`rhs` at ``y`` with state ``j`` moved by ``dy[j]`` (:func:`fd_points`).

    As in the hydraulics, each perturbation recomputes only what depends on the moved
    state, with the functions :func:`_rhs_into` calls; the other entries are ``f0``'s,
    bit for bit what a full evaluation gives (``tests/plant/test_powertrain.py``).
    """
    w_e, w_r, w_c, theta, w_w, v = y[0], y[1], y[2], y[3], y[4], y[5]
    t_e, t_t, t_a, t_b, t_s, f_x, road, brake, normal = parts
    rho = p[_RHO]
    for j in range(6):
        for i in range(6):
            fs[j, i] = f0[i]
    x = w_e + dy[0]
    tp, tt = converter_torques(x, w_r, p)
    fs[0, 0] = (engine_torque(u[2], x, p) - tp) / p[_IE]
    fs[0, 1], fs[0, 2] = _generalized_forces(tt, t_a, t_b, t_s, p)
    x = w_r + dy[1]
    tp, tt = converter_torques(w_e, x, p)
    ta = _friction(_sun(x, w_c, rho), p[_CAPA], u[0], p)
    tb = _friction(x - w_c, p[_CAPB], u[1], p)
    fs[1, 0] = (t_e - tp) / p[_IE]
    fs[1, 1], fs[1, 2] = _generalized_forces(tt, ta, tb, t_s, p)
    x = w_c + dy[2]
    ta = _friction(_sun(w_r, x, rho), p[_CAPA], u[0], p)
    tb = _friction(w_r - x, p[_CAPB], u[1], p)
    ts = _shaft(theta, x, w_w, p)
    fs[2, 1], fs[2, 2] = _generalized_forces(t_t, ta, tb, ts, p)
    fs[2, 3] = x / p[_IF] - w_w
    fs[2, 4] = _wheel_acceleration(ts, f_x, brake, p)
    x = theta + dy[3]
    ts = _shaft(x, w_c, w_w, p)
    fs[3, 1], fs[3, 2] = _generalized_forces(t_t, t_a, t_b, ts, p)
    fs[3, 4] = _wheel_acceleration(ts, f_x, brake, p)
    x = w_w + dy[4]
    ts = _shaft(theta, w_c, x, p)
    fx = tire_force(x, v, normal, p)
    fs[4, 1], fs[4, 2] = _generalized_forces(t_t, t_a, t_b, ts, p)
    fs[4, 3] = w_c / p[_IF] - x
    fs[4, 4] = _wheel_acceleration(ts, fx, _brake(x, u, p), p)
    fs[4, 5] = (fx - road) / p[_M]
    x = v + dy[5]
    fx = tire_force(w_w, x, normal, p)
    fs[5, 4] = _wheel_acceleration(t_s, fx, brake, p)
    fs[5, 5] = (fx - _road_load(x, u[4], p)) / p[_M]


def advance(y: np.ndarray, u: np.ndarray, p: np.ndarray, h: float, n: int) -> np.ndarray:
    """Advance the state by ``n`` ROS2 steps of length ``h`` with the inputs held.

    Parameters
    ----------
    y : ndarray, shape (6,)
        State at the start (not modified).
    u : ndarray, shape (5,)
        Inputs (:data:`INPUT_NAMES`), constant over the ``n * h`` interval.
    p : ndarray
        Packed parameters from :func:`pack`.
    h : float
        Step length in s, e.g. :data:`DEFAULT_STEP`.
    n : int
        Number of steps.

    Returns
    -------
    ndarray, shape (6,)
        State at the end of the interval.
    """
    out = np.array(y, dtype=np.float64)
    advance_into(out, np.asarray(u, dtype=np.float64), p, h, n, *workspace(6))
    return out


@njit(cache=True, error_model="numpy")
def advance_into(
    y: np.ndarray,
    u: np.ndarray,
    p: np.ndarray,
    h: float,
    n: int | np.int64,
    rows: np.ndarray,
    piv: np.ndarray,
) -> None:
    """:func:`advance` in place in ``y``, with the scratch arrays of ``integrator.workspace(6)``."""
    ws = scratch(rows, piv)
    for _ in range(n):
        _ros2_into(y, u, p, h, ws)


@njit(cache=True, error_model="numpy", inline="always")
def _ros2_into(y: np.ndarray, u: np.ndarray, p: np.ndarray, h: float, ws: Workspace) -> None:
    """One ROS2 step of :func:`rhs` in place (spelt out as :mod:`clutch_gateway.plant.integrator` says)."""
    parts = _rhs_into(y, u, p, ws.f0)
    fd_steps_into(y, _SCALE, ws.dx)
    _perturbed_rows(y, u, p, ws.f0, parts, ws.dx, ws.fs)
    ros2_first_stage_into(ws.f0, ws.fs, ws.dx, h, ws.w, ws.piv, ws.k1, _N)
    ros2_stage_point_into(y, ws.k1, h, ws.point, _N)
    _rhs_into(ws.point, u, p, ws.f1)
    ros2_second_stage_into(ws.w, ws.piv, y, ws.k1, ws.f1, h, ws.k2, y, _N)


@njit(cache=True, error_model="numpy")
def sensor_speeds(y: np.ndarray, p: np.ndarray) -> tuple[float, float, float]:
    """True (engine, turbine, output) speeds in rad/s, as the rig's speed sensors see them."""
    return y[0], y[1], y[2]


@njit(cache=True, error_model="numpy")
def clutch_slips(y: np.ndarray, p: np.ndarray) -> tuple[float, float]:
    """Slip speeds (s_A, s_B) in rad/s: sun against housing, ring against carrier."""
    return _sun_speed(y, p[_RHO]), y[1] - y[2]


@njit(cache=True, error_model="numpy")
def clutch_torques(y: np.ndarray, u: np.ndarray, p: np.ndarray) -> tuple[float, float]:
    """Friction torques (T_A, T_B) in N m the clutches transmit, signed like their slips."""
    return (
        _friction(_sun_speed(y, p[_RHO]), p[_CAPA], u[0], p),
        _friction(y[1] - y[2], p[_CAPB], u[1], p),
    )


def gear_ratio(p: np.ndarray, gear: int) -> float:
    """Turbine-to-output speed ratio of ``gear`` (1: 1 + rho, 2: 1)."""
    if gear == 1:
        return 1.0 + float(p[_RHO])
    if gear == 2:
        return 1.0
    raise ParameterError(f"gear must be 1 or 2 for a ratio, got {gear!r}")


def _balanced_engine_speed(w_t: float | None, p: np.ndarray) -> float:
    """Engine speed at zero driver throttle where engine and pump torque balance.

    ``w_t`` is the turbine speed, or None for a free turbine (neutral), which runs at the
    engine speed and loads it with nothing. Solved by bisection: the net torque falls
    with engine speed over the whole map (governor droop, pump load rising as w_e^2).
    """

    def net(w_e: float) -> float:
        pump = 0.0 if w_t is None else converter_torques(w_e, w_t, p)[0]
        return float(engine_torque(0.0, w_e, p)) - float(pump)

    lo, hi = 10.0, 800.0
    if net(lo) <= 0.0 or net(hi) >= 0.0:
        raise ParameterError("no engine-speed balance at zero throttle within 10-800 rad/s")
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if net(mid) > 0.0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def initial_state(p: np.ndarray, vehicle_speed: float, gear: int) -> np.ndarray:
    """Return a consistent initial state at ``vehicle_speed`` in ``gear``.

    The wheels roll without slip (w_w = v/r_w), the carrier turns at i_f w_w and, in
    gear 1 or 2, the turbine at the gear's ratio of it; the engine runs at the speed where
    its zero-throttle torque (idle governor included) balances the pump torque, and the
    drive shafts carry the turbine torque times the overall ratio as static twist. In
    gear 0 (both clutches open) the free turbine runs at engine speed, so the engine is
    unloaded and the shafts are relaxed. The clutch pack forces that hold the gear are
    the hydraulics' business.

    Parameters
    ----------
    p : ndarray
        Packed parameters from :func:`pack`.
    vehicle_speed : float
        v in m/s.
    gear : int
        0 (neutral, both clutches open), 1 or 2.

    Returns
    -------
    ndarray, shape (6,)
        State vector in the order of :data:`STATE_NAMES`.

    Raises
    ------
    ParameterError
        If ``gear`` is not 0, 1 or 2.
    """
    if gear not in (0, 1, 2):
        raise ParameterError(f"gear must be 0, 1 or 2, got {gear!r}")
    w_w = vehicle_speed / float(p[_RW])
    w_c = float(p[_IF]) * w_w
    y = np.array([0.0, 0.0, w_c, 0.0, w_w, vehicle_speed])
    if gear == 0:
        y[0] = y[1] = _balanced_engine_speed(None, p)
        return y
    ratio = gear_ratio(p, gear)
    y[1] = ratio * w_c
    y[0] = _balanced_engine_speed(y[1], p)
    t_t = converter_torques(y[0], y[1], p)[1]
    y[3] = t_t * ratio * float(p[_IF]) / float(p[_KS])
    return y
