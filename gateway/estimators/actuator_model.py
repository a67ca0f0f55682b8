"""Reduced 4-state model of one electro-hydraulic clutch actuator, as the TCU knows it.

This is the reduced-order model of the seed's UKF paper (SAGE *Advances in Mechanical
Engineering*, 2024, DOI 10.1177/16878132241278409; ``docs/models.md`` §1.1), section "Model
reduction of the hydraulic system": the activity index drops the inertia of the valve spool
and of the clutch piston, orifice 1 and the feedback chamber. What is left (this project's
reconstruction, ``docs/models.md`` §3):

=====  =====================  ======  ==============================================
index  name                   unit    meaning
=====  =====================  ======  ==============================================
0      ``pilot_pressure``     Pa      p_p, solenoid output on the PCV spool
1      ``output_pressure``    Pa      p_o, PCV output chamber (PS4, measured)
2      ``piston_position``    m       x_c, 0 = retracted, kiss point at x_kiss
3      ``clutch_pressure``    Pa      p_c, clutch piston chamber (the estimate)
=====  =====================  ======  ==============================================

Equations (tank pressure 0, gauge pressures)::

    tau_s dp_p/dt = f(i) - p_p
    0 = p_p A_p - p_o A_f - (F_0 + k_v x_v) + K_j [a_ex p_o - a_in (p_s - p_o)]    (spool, p_f = p_o)
    ((V_o + V_f)/beta) dp_o/dt = Q(g_w a_in, p_s - p_o) - Q(g_w a_ex, p_o) - Q(theta g_2, p_o - p_c)
    b_c dx_c/dt = p_c A_c - (F_r0 + k_r x_c) - k_pack max(x_c - x_kiss, 0)          (piston)
    ((V_c0 + A_c x_c)/beta) dp_c/dt = Q(theta g_2, p_o - p_c) - A_c dx_c/dt

with ``a_in = max(x_v - x_ol, 0)``, ``a_ex = max(-x_v - x_ol, 0)``, the flow-force gain
``K_j = 2 C_d C_v w cos(theta_jet)``, conductances ``g = C_d A sqrt(2/rho)`` and the
regularised orifice law ``Q(g, dp) = g dp / (dp^2 + dp_tr^2)^(1/4)`` (docs/models.md §2.3).
The quasi-static spool (inertia neglected) is linear in ``x_v`` on each of its three
lands, so it is solved in closed form. The piston is quasi-static too (inertia
neglected); its hard stops are a projection: at a stop the piston may only move away
from it. ``theta`` scales the clutch feed (orifice 2); it is 1 for the nominal
model and the UKF's augmented fill parameter; the UKF also augments the line pressure
p_s and ``xi``, a factor on the stroke to the kiss point x_kiss (:func:`propagate`).

Discretisation. The output node (``V/(beta dQ/dp)`` about 0.01-0.04 ms), the clutch
chamber on the moving piston (``(V_c0/beta)/(A_c^2/b_c)`` below 1 us) and the piston on
the plate pack (``b_c/k_pack`` = 0.1 ms) are 10-1000 times faster than the 1 ms filter
step: explicit Euler (the seed's choice) would need thousands of sub-steps. The solenoid
lag is linear with the current held, so ``p_p`` is updated exactly (exponential). The
output node takes a backward-Euler sub-step solved exactly (safeguarded Newton on its
monotone flow balance, :func:`_solve_outputs`); the clutch pair (x_c, p_c) then takes a
linearly implicit (Rosenbrock-Euler) sub-step ``(I - h J) dx = h f`` with the analytic
Jacobian. Both are L-stable, so the fast modes relax to their quasi-static values
instead of oscillating, while the slow fill and pack dynamics (10-100 ms) are followed
to first order in ``h``.

Every row of the state array is one sigma point; :func:`propagate` advances all of them
in one compiled call, and clips pressures to ``[0, pressure limit]`` and the piston to
``[0, x_max]`` after every sub-step, so no sigma point leaves the physical set.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from clutch_gateway.calib.parameters import ParameterSet, packaged_parameters
from clutch_gateway.dbc.kernels import compiled, njit
from clutch_gateway.gateway.errors import ConfigError

#: Models of the gateway's shipped parameter files (``gateway/params/<model>.toml``).
PARAMETER_MODELS: tuple[str, ...] = ("actuator", "ukf")

#: Names of the states, in state-vector order.
STATE_NAMES: tuple[str, ...] = ("pilot_pressure", "output_pressure", "piston_position", "clutch_pressure")
#: Index of the measured output pressure (PS4) and of the estimated clutch pressure (PS3).
OUTPUT, CLUTCH = 1, 3
#: Typical magnitude of each state (Pa, Pa, m, Pa).
STATE_SCALE: NDArray[np.float64] = np.array([1.0e6, 1.0e6, 1.0e-3, 1.0e6])

# Positions in the packed parameter vector; the solenoid map follows as ``n`` current
# breakpoints then ``n`` pilot pressures.
_LINE = 0  # p_s, Pa
_BETA = 1  # effective bulk modulus, Pa
_TAU = 2  # solenoid time constant, s
_XVMAX = 3  # spool stroke limit, m
_XOL = 4  # spool overlap, m
_GW = 5  # metering edges: C_d w sqrt(2/rho)
_AP = 6  # pilot area, m^2
_AF = 7  # feedback area, m^2
_KV = 8  # spool spring rate, N/m
_F0 = 9  # spool spring force at the centred spool, N
_KJET = 10  # flow-force gain 2 C_d C_v w cos(theta_jet), m
_VO = 11  # output + feedback chamber volume, m^3
_G2 = 12  # orifice 2: C_d A_2 sqrt(2/rho)
_AC = 13  # piston area, m^2
_KR = 14  # return spring rate, N/m
_FR0 = 15  # return spring preload at x_c = 0, N
_XKISS = 16  # stroke to the kiss point, m
_XCMAX = 17  # piston stroke limit, m
_KPACK = 18  # plate-pack stiffness, N/m
_VC0 = 19  # clutch dead volume, m^3
_BC = 20  # piston viscous damping, N s/m
_DPTR2 = 21  # square of the laminar transition pressure drop, Pa^2
_HMAX = 22  # longest sub-step, s
_PLIM = 23  # upper pressure constraint, Pa
_NMAP = 24  # number of solenoid map breakpoints
_MAP = 25  # first breakpoint

#: Scalar parameters of ``gateway/params/actuator.toml`` read by :func:`pack_parameters`.
SCALAR_PARAMETERS: tuple[str, ...] = (
    "line_pressure",
    "oil_density",
    "bulk_modulus",
    "discharge_coefficient",
    "velocity_coefficient",
    "jet_angle",
    "laminar_transition",
    "solenoid_time_constant",
    "spool_stroke",
    "spool_overlap",
    "area_gradient",
    "pilot_area",
    "feedback_area",
    "spool_spring_rate",
    "spool_spring_preload",
    "output_volume",
    "feedback_volume",
    "orifice_2_diameter",
    "piston_area",
    "return_spring_rate",
    "return_spring_preload",
    "kiss_stroke",
    "piston_stroke",
    "pack_stiffness",
    "clutch_dead_volume",
    "piston_damping",
    "max_sub_step",
)


def default_parameters(model: str) -> ParameterSet:
    """The shipped parameters of ``model`` (``"actuator"`` or ``"ukf"``), from ``gateway/params``."""
    return packaged_parameters("clutch_gateway.gateway", model, PARAMETER_MODELS)


def pack_parameters(params: ParameterSet, pressure_limit: float) -> NDArray[np.float64]:
    """Flatten the ``actuator`` parameters into the vector the compiled model reads.

    Parameters
    ----------
    params : ParameterSet
        The ``actuator`` parameters, e.g. ``default_parameters("actuator")``.
    pressure_limit : float
        Upper constraint on every pressure state, Pa (line pressure plus a margin: a
        plant off its nominal line pressure must stay representable).

    Returns
    -------
    ndarray
        Flat float64 parameter vector (layout private to this module).

    Raises
    ------
    ConfigError
        If the file is not the ``actuator`` model, or its solenoid map or geometry is
        inconsistent.
    """
    if params.model != "actuator":
        raise ConfigError(f"{params.origin}: model '{params.model}' is not 'actuator'")
    s = {name: params.scalar(name) for name in SCALAR_PARAMETERS}
    current = params.table("solenoid_map_current")
    pressure = params.table("solenoid_map_pressure")
    if current.shape != pressure.shape or np.any(np.diff(current) <= 0.0):
        raise ConfigError(f"{params.origin}: the solenoid map needs equally long tables and "
                             "strictly increasing currents")
    if s["kiss_stroke"] >= s["piston_stroke"]:
        raise ConfigError(f"{params.origin}: kiss_stroke must be shorter than piston_stroke")
    if not pressure_limit > 0.0:
        raise ConfigError(f"pressure limit must be positive, got {pressure_limit!r}")
    cd = s["discharge_coefficient"]
    flow = cd * math.sqrt(2.0 / s["oil_density"])
    head = np.empty(_MAP)
    head[_LINE] = s["line_pressure"]
    head[_BETA] = s["bulk_modulus"]
    head[_TAU] = s["solenoid_time_constant"]
    head[_XVMAX] = s["spool_stroke"]
    head[_XOL] = s["spool_overlap"]
    head[_GW] = flow * s["area_gradient"]
    head[_AP] = s["pilot_area"]
    head[_AF] = s["feedback_area"]
    head[_KV] = s["spool_spring_rate"]
    head[_F0] = s["spool_spring_preload"]
    head[_KJET] = 2.0 * cd * s["velocity_coefficient"] * s["area_gradient"] * math.cos(s["jet_angle"])
    # The seed keeps the feedback chamber's volume on the output node once p_f = p_o.
    head[_VO] = s["output_volume"] + s["feedback_volume"]
    head[_G2] = flow * math.pi * s["orifice_2_diameter"] ** 2 / 4.0
    head[_AC] = s["piston_area"]
    head[_KR] = s["return_spring_rate"]
    head[_FR0] = s["return_spring_preload"]
    head[_XKISS] = s["kiss_stroke"]
    head[_XCMAX] = s["piston_stroke"]
    head[_KPACK] = s["pack_stiffness"]
    head[_VC0] = s["clutch_dead_volume"]
    head[_BC] = s["piston_damping"]
    head[_DPTR2] = s["laminar_transition"] ** 2
    head[_HMAX] = s["max_sub_step"]
    head[_PLIM] = pressure_limit
    head[_NMAP] = current.size
    return np.concatenate((head, current, pressure))


@njit(cache=True)
def pilot_target(current: float, p: NDArray[np.float64]) -> float:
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


@njit(cache=True)
def _orifice(dp: float, dp_tr2: float) -> tuple[float, float]:
    """Unit-conductance orifice flow ``dp / (dp^2 + dp_tr^2)^(1/4)`` and its derivative in ``dp``."""
    s = dp * dp + dp_tr2
    r = 1.0 / math.sqrt(math.sqrt(s))
    return dp * r, r * (1.0 - 0.5 * dp * dp / s)


@njit(cache=True)
def _spool(pp: float, po: float, ps: float, p: NDArray[np.float64]) -> tuple[float, float]:
    """Quasi-static spool position x_v (m) and dx_v/dp_o, solved land by land in closed form.

    The net force falls strictly with x_v (spring and flow forces both restore), so the
    land whose solution lies on it is the one the centred-spool solution points to.
    """
    xol, kj, af = p[_XOL], p[_KJET], p[_AF]
    c = pp * p[_AP] - po * af - p[_F0]
    xv = c / p[_KV]
    dxv = -af / p[_KV]
    if xv > xol:
        head = max(ps - po, 0.0)
        den = p[_KV] + kj * head
        xv = (c + kj * xol * head) / den
        dxv = (-af - kj * xol + kj * xv) / den if po < ps else -af / den
    elif xv < -xol:
        head = max(po, 0.0)
        den = p[_KV] + kj * head
        xv = (c - kj * xol * head) / den
        dxv = (-af - kj * xol - kj * xv) / den if po > 0.0 else -af / den
    if xv > p[_XVMAX]:
        return p[_XVMAX], 0.0
    if xv < -p[_XVMAX]:
        return -p[_XVMAX], 0.0
    return xv, dxv


@njit(cache=True)
def wide_open_at(pilot: float, output: float, line: float, p: NDArray[np.float64]) -> bool:
    """Whether the quasi-static spool at these pressures (Pa) is on its stop, the inlet wide open.

    ``p`` is the packed parameter vector (:func:`pack_parameters`).
    """
    xv, _ = _spool(pilot, output, line, p)
    return bool(xv >= p[_XVMAX])


@njit(cache=True)
def _piston_velocity(xc: float, pc: float, xkiss: float,
                     p: NDArray[np.float64]) -> tuple[float, float, float]:
    """Quasi-static piston velocity (m/s) and its derivatives in x_c and p_c; kiss point at ``xkiss``."""
    force = pc * p[_AC] - (p[_FR0] + p[_KR] * xc)
    stiffness = p[_KR]
    if xc > xkiss:
        force -= p[_KPACK] * (xc - xkiss)
        stiffness += p[_KPACK]
    if (xc <= 0.0 and force < 0.0) or (xc >= p[_XCMAX] and force > 0.0):
        return 0.0, 0.0, 0.0
    return force / p[_BC], -stiffness / p[_BC], p[_AC] / p[_BC]


@njit(cache=True)
def _output_flow(pp: float, po: float, pc: float, g2: float, ps: float,
                 p: NDArray[np.float64]) -> tuple[float, float]:
    """Net flow into the output node, ``Q_in - Q_ex - Q_2`` (m^3/s), and its derivative in p_o."""
    gw, dp_tr2 = p[_GW], p[_DPTR2]
    xv, dxv = _spool(pp, po, ps, p)
    a_in = xv - p[_XOL]
    a_ex = -xv - p[_XOL]
    q_c, dq_c = _orifice(po - pc, dp_tr2)
    flow = -g2 * q_c
    dflow = -g2 * dq_c
    if a_in > 0.0:
        q_s, dq_s = _orifice(ps - po, dp_tr2)
        flow += gw * a_in * q_s
        dflow += gw * (dxv * q_s - a_in * dq_s)
    if a_ex > 0.0:
        q_t, dq_t = _orifice(po, dp_tr2)
        flow -= gw * a_ex * q_t
        dflow -= gw * (-dxv * q_t + a_ex * dq_t)
    return flow, dflow


#: Rows of :func:`_propagate`'s per-sigma-point scratch: p_p, p_o, x_c, p_c, g_2 theta, p_s,
#: x_kiss, and the output node's Newton iterate and bracket.
_ROW_FIELDS = 10


# Inlined into its one caller: as a call, with its twelve arguments, _propagate took 0.2-0.4 us more.
@njit(cache=True, inline="always")
def _solve_outputs(pp: NDArray[np.float64], po: NDArray[np.float64], pc: NDArray[np.float64],
                   g2: NDArray[np.float64], ps: NDArray[np.float64], h: float, p: NDArray[np.float64],
                   x: NDArray[np.float64], lo: NDArray[np.float64], hi: NDArray[np.float64],
                   pending: NDArray[np.bool_], alike: NDArray[np.bool_]) -> None:
    """Backward-Euler step of every row's output node, ``(V/beta)(p_new - p_o)/h = Q_net(p_new)``, into ``x``.

    The net flow falls strictly with p_o (the inlet closes, the exhaust and orifice 2
    open), so the residual rises strictly and has one root in ``[0, limit]`` (or sits at
    a bound); Newton steps leaving the bracket are replaced by bisection. A linearised
    step instead overshoots where the spool changes land, the kink in Q_net, and the
    clip to 0 then looks like an output pressure that falls as the pilot rises.

    The rows are solved in lockstep, one Newton step of every row still pending per
    round, each row by the same iterates as alone. One row at a time, every step waits
    on its own chain of square roots and divisions; rows side by side are independent,
    so the processor overlaps them. A row whose inputs equal row 0's (a sigma point
    apart from the mean only in states the node does not see, xi or the piston position:
    in the first sub-step, and in the next while they have not moved the chamber
    pressure apart) takes row 0's root instead of solving again.
    """
    cap = p[_VO] / (p[_BETA] * h)
    plim = p[_PLIM]
    rows = pp.shape[0]
    left = rows
    for r in range(rows):
        x[r] = min(max(po[r], 0.0), plim)
        lo[r] = 0.0
        hi[r] = plim
        pending[r] = True
    alike[0] = False
    for r in range(1, rows):
        alike[r] = pp[r] == pp[0] and po[r] == po[0] and pc[r] == pc[0] and g2[r] == g2[0] and ps[r] == ps[0]
        if alike[r]:
            pending[r] = False
            left -= 1
    for _ in range(60):
        for r in range(rows):
            if not pending[r]:
                continue
            xr = x[r]
            flow, dflow = _output_flow(pp[r], xr, pc[r], g2[r], ps[r], p)
            res = cap * (xr - po[r]) - flow
            if res > 0.0:
                hi[r] = xr
            else:
                lo[r] = xr
            nxt = xr - res / (cap - dflow)
            if not lo[r] < nxt < hi[r]:
                nxt = 0.5 * (lo[r] + hi[r])
            if abs(nxt - xr) < 1e-2 or hi[r] - lo[r] < 1e-2:
                pending[r] = False
                left -= 1
            x[r] = nxt
        if left == 0:
            break
    for r in range(1, rows):
        if alike[r]:
            x[r] = x[0]


@njit(cache=True)
def _clutch_step(po: float, xc: float, pc: float, g2: float, xkiss: float, h: float,
                 p: NDArray[np.float64]) -> tuple[float, float]:
    """(x_c, p_c) after one Rosenbrock-Euler sub-step ``(I - h J) dx = h f`` at output pressure ``po``.

    The clutch pair sees the new output pressure; J is the analytic 2 x 2 Jacobian of (x_c, p_c).
    """
    beta = p[_BETA]
    q_c, dq_c = _orifice(po - pc, p[_DPTR2])
    q2 = g2 * q_c
    dq2 = g2 * dq_c
    v, dv_dx, dv_dp = _piston_velocity(xc, pc, xkiss, p)
    vol = p[_VC0] + p[_AC] * xc
    kc = beta / vol
    net_c = q2 - p[_AC] * v
    b1 = h * v
    b2 = h * kc * net_c
    a11 = 1.0 - h * dv_dx
    a12 = -h * dv_dp
    a21 = h * kc * p[_AC] * (net_c / vol + dv_dx)
    a22 = 1.0 + h * kc * (dq2 + p[_AC] * dv_dp)
    det = a11 * a22 - a12 * a21
    return xc + (b1 * a22 - a12 * b2) / det, pc + (a11 * b2 - a21 * b1) / det


@njit(cache=True)
def _propagate(z: NDArray[np.float64], scale: NDArray[np.float64], current: float, dt: float,
               p: NDArray[np.float64], fill_min: float, fill_max: float, kiss_min: float, kiss_max: float,
               kiss_hold: float, out: NDArray[np.float64]) -> None:
    """Advance every row of ``z`` by ``dt`` into ``out`` (see :func:`propagate`).

    Each sub-step takes the output node by backward Euler (:func:`_solve_outputs`, all
    rows at once), then the clutch pair by Rosenbrock-Euler (:func:`_clutch_step`).
    """
    n_sub = max(1, math.ceil(dt / p[_HMAX] - 1e-9))
    h = dt / n_sub
    target = pilot_target(current, p)
    decay = math.exp(-h / p[_TAU])
    plim, xmax = p[_PLIM], p[_XCMAX]
    rows, ncol = z.shape
    scratch = np.empty((_ROW_FIELDS, rows))
    pp, po, xc, pc, g2, ps, xkiss, x, lo, hi = scratch
    pending, alike = np.empty((2, rows), dtype=np.bool_)
    for r in range(rows):
        # Constraints hold on entry too: a sigma point drawn outside the physical set
        # (a negative pressure) would otherwise meet sqrt of a negative drop.
        pp[r] = min(max(z[r, 0] * scale[0], 0.0), plim)
        po[r] = min(max(z[r, 1] * scale[1], 0.0), plim)
        xc[r] = min(max(z[r, 2] * scale[2], 0.0), xmax)
        pc[r] = min(max(z[r, 3] * scale[3], 0.0), plim)
        theta = 1.0
        if ncol > 4:
            theta = min(max(z[r, 4], fill_min), fill_max)
            out[r, 4] = theta
        ps[r] = p[_LINE]
        if ncol > 5:
            # As far below the nominal line pressure as the limit is above it: the relief
            # valve's tolerance both ways. A learnt p_s outside that band is a sensor's
            # fault explained away, and pinning it there lets the innovations show it.
            ps[r] = min(max(z[r, 5] * scale[1], 2.0 * p[_LINE] - plim, 0.0), plim)
            out[r, 5] = ps[r] / scale[1]
        xkiss[r] = p[_XKISS]
        if ncol > 6:
            xi = min(max(z[r, 6], kiss_min), kiss_max)
            out[r, 6] = xi
            xkiss[r] *= max(xi, kiss_hold)
        g2[r] = p[_G2] * theta
    for _ in range(n_sub):
        for r in range(rows):
            pp[r] = target + (pp[r] - target) * decay
        _solve_outputs(pp, po, pc, g2, ps, h, p, x, lo, hi, pending, alike)
        for r in range(rows):
            xc_new, pc_new = _clutch_step(x[r], xc[r], pc[r], g2[r], xkiss[r], h, p)
            po[r] = min(max(x[r], 0.0), plim)
            pc[r] = min(max(pc_new, 0.0), plim)
            xc[r] = min(max(xc_new, 0.0), xmax)
    for r in range(rows):
        out[r, 0] = pp[r] / scale[0]
        out[r, 1] = po[r] / scale[1]
        out[r, 2] = xc[r] / scale[2]
        out[r, 3] = pc[r] / scale[3]


_UNIT_SCALE = np.ones(len(STATE_NAMES))


def propagate(z: NDArray[np.float64], current: float, dt: float, p: NDArray[np.float64], *,
              scale: NDArray[np.float64] = _UNIT_SCALE,
              fill_bounds: tuple[float, float] = (1.0, 1.0),
              kiss_bounds: tuple[float, float] = (1.0, 1.0),
              kiss_hold: float = 0.0) -> NDArray[np.float64]:
    """Advance all rows (sigma points) of ``z`` by ``dt`` with the current held, in one call.

    Parameters
    ----------
    z : ndarray, shape (m, 4), (m, 5), (m, 6) or (m, 7)
        One state per row, in the order of :data:`STATE_NAMES` and in units of ``scale``
        (SI by default); not modified. Optional parameter columns, carried unchanged (a
        random walk) after clipping: 5th, the fill parameter theta, the factor on the
        orifice-2 conductance, in ``fill_bounds`` (1 without it); 6th, the line pressure
        p_s in the unit of ``scale[1]``, within the pressure limit's margin of the
        nominal p_s on either side (the nominal p_s without it); 7th, the kiss factor
        xi on the stroke to the kiss point, in ``kiss_bounds`` (1 without it).
    current : float
        Solenoid current i in A over the step (zero-order hold).
    dt : float
        Step length in s; cut into ``ceil(dt / max_sub_step)`` equal sub-steps.
    p : ndarray
        Packed parameters from :func:`pack_parameters`.
    scale : ndarray, shape (4,)
        Unit of each state in SI, e.g. :data:`STATE_SCALE` for MPa, MPa, mm, MPa.
    fill_bounds : (float, float)
        Smallest and largest theta.
    kiss_bounds : (float, float)
        Smallest and largest xi.
    kiss_hold : float
        Smallest factor on the kiss stroke over this step, whatever a row's xi: the stroke
        a filter holds open until it has seen the kiss (``UkfEstimator``). xi itself is
        carried as it is; 0 holds nothing.

    Returns
    -------
    ndarray, same shape as ``z``
        States after ``dt``, every row inside the physical set.
    """
    if z.ndim != 2 or z.shape[1] not in (4, 5, 6, 7):
        raise ValueError(f"expected states of shape (m, 4) to (m, 7), got {z.shape}")
    out = np.empty(z.shape)
    # The ahead-of-time build when the command loaded one (clutch_gateway.dbc.kernels).
    kernel = compiled(_propagate)
    kernel(np.ascontiguousarray(z, dtype=np.float64), scale, float(current), float(dt), p,
           float(fill_bounds[0]), float(fill_bounds[1]), float(kiss_bounds[0]), float(kiss_bounds[1]),
           float(kiss_hold), out)
    return out


def rest_state() -> NDArray[np.float64]:
    """The state at zero current: every pressure at tank, the piston retracted."""
    return np.zeros(len(STATE_NAMES))


class ActuatorModel:
    """The reduced model with its packed nominal parameters.

    Parameters
    ----------
    params : ParameterSet
        ``actuator`` parameters (:func:`default_parameters` gives the shipped ones).
    pressure_limit : float
        Upper constraint on every pressure state, Pa.
    """

    def __init__(self, params: ParameterSet, pressure_limit: float) -> None:
        self.params = params
        self.pressure_limit = pressure_limit
        self.packed = pack_parameters(params, pressure_limit)

    def propagate(self, z: NDArray[np.float64], current: float, dt: float, *,
                  scale: NDArray[np.float64] = _UNIT_SCALE,
                  fill_bounds: tuple[float, float] = (1.0, 1.0),
                  kiss_bounds: tuple[float, float] = (1.0, 1.0),
                  kiss_hold: float = 0.0) -> NDArray[np.float64]:
        """:func:`propagate` with this model's parameters."""
        return propagate(z, current, dt, self.packed, scale=scale, fill_bounds=fill_bounds,
                         kiss_bounds=kiss_bounds, kiss_hold=kiss_hold)

    def inlet_wide_open(self, pilot: float, output: float, line: float) -> bool:
        """Whether the quasi-static spool at these pressures (Pa) is on its stop, the inlet wide open.

        The valve then no longer regulates: PS4 is the line pressure less the drop that the
        fill flow makes across the open edge.
        """
        return bool(wide_open_at(pilot, output, line, self.packed))
