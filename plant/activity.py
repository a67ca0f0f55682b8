"""Activity index of the elements of the full-order actuator model over a scenario.

The energy-based reduction the seed's UKF paper applies (``docs/activity-index.md``; Louca,
Stein, Hulbert and Sprague's activity index) ranks the elements of a model by how much
power they exchange over a scenario: the activity of element ``i`` over ``[0, T]`` is
``A_i = int_0^T |P_i(t)| dt`` in J, its activity index ``A_i / sum_j A_j``. Elements of low
index are those a reduced model may drop.

Here the model is :mod:`clutch_gateway.plant.hydraulics` with the effects its parameters
switch on (``hydraulics.EFFECTS``; all on in the shipped file, none with
``hydraulics.ideal``), run as the rig runs it (the same parameters, the same settling, the
same ROS2 steps on the scenario's current and oil temperature held over each 1 ms tick, at
the parameters' constant supply) and sampled at every integration step, 0.125 ms: the
finest grid on which the model is defined, 8 samples per tick, and 100-200 over the 15-20
ms of a spool stroke. The powers are formed from the model's own compiled functions at
every sample (:func:`_quantities_into`), and each is the power *into* its element, in W
(the conventions of :data:`ELEMENTS`): positive when a mass gains kinetic energy, a spring
or a chamber stores energy, a damper, friction, orifice, leak or metering edge dissipates it.

:data:`ELEMENTS` is the table of the model's energy elements, one entry each: an element
the model gains is one more entry (and, if it needs a quantity of the model not yet
sampled, one more column of :func:`_quantities_into`). The two sources, the line supply
and the pilot pressure on the spool (:data:`SOURCES`; the solenoid driver, the magnetic
hysteresis and the armature stage only shape that pressure), are not elements of the index:
their power is what the elements exchange in total, and :attr:`ActivityReport.unaccounted`
checks that the table accounts for it (an element of the model missing from the table
shows there).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from clutch_gateway.calib.parameters import ParameterSet
from clutch_gateway.plant import hydraulics
from clutch_gateway.plant.errors import PlantError
from clutch_gateway.plant.integrator import workspace
from clutch_gateway.plant.rig import SETTLE_TIME, TICK
from clutch_gateway.plant.scenario import INPUT_NAMES, Scenario

# The packed parameters' positions are private to hydraulics; the activity needs masses,
# rates, areas and volumes of the model it analyses, so it reads them from the same vector.
_H = hydraulics

#: Sampling step of the trajectory, s: every integration step of the rig's hydraulics.
SAMPLE_STEP = hydraulics.DEFAULT_STEP
_SUB = round(TICK / SAMPLE_STEP)

#: Command column of each clutch's solenoid current in :meth:`Scenario.commands`.
CLUTCH_INPUTS: Mapping[str, int] = {"A": INPUT_NAMES.index("current_a"), "B": INPUT_NAMES.index("current_b")}
_OIL = INPUT_NAMES.index("oil_temperature")

#: What the reduced 4-state model (``gateway/estimators/actuator_model.py``) does with an element.
KEPT, DROPPED, CONSTRAINT = "kept", "dropped", "constraint"

#: Default threshold of the index, a fraction of the total activity (1 %).
DEFAULT_THRESHOLD = 0.01

#: Total activity, J, below which there is nothing to rank. An actuator at rest without
#: the ``leakage`` effect exchanges the rounding of its states, about 1e-14 J over seconds;
#: with it, its lands pass a standing 0.33-0.65 W from the supply to tank (so an actuator at rest
#: is ranked: the leakage takes it all); a sweep of its current, tens to hundreds of J
#: (``docs/activity-index.md``).
MIN_TOTAL = 1e-9

# Columns of the sampled model quantities (:func:`_quantities_into`): the state
# derivatives, then the edge openings, the flows, the bulk moduli and the forces the
# elements carry.
_RATE = 0  # dx/dt, 8 columns: the integrated states, the first 8 of hydraulics.STATE_NAMES
_A_IN = 8  # inlet edge opening, m
_A_EX = 9  # exhaust edge opening, m
_Q_IN = 10  # flow supply -> output through the inlet edge, m^3/s
_Q_EX = 11  # flow output -> tank through the exhaust edge, m^3/s
_Q_1 = 12  # flow output -> feedback chamber through orifice 1, m^3/s
_Q_2 = 13  # flow output -> clutch chamber through orifice 2, m^3/s
_L_IN = 14  # leakage supply -> output across the inlet land, m^3/s
_L_EX = 15  # leakage output -> tank across the exhaust land, m^3/s
_B_O = 16  # bulk modulus of the output chamber at its pressure, Pa
_B_F = 17  # of the feedback chamber, Pa
_B_C = 18  # of the clutch chamber, Pa
_F_FLOW = 19  # flow force on the spool, N, positive opening (towards +x_v)
_F_STOP_V = 20  # spool stop contacts' force on the spool, N, positive towards +x_v
_F_STOP_C = 21  # piston stop contacts' force on the piston, N, positive towards +x_c
_F_PACK = 22  # plate-pack force on the piston, N, positive against the stroke
_F_FR = 23  # spool friction, N, positive against +x_v (0 with the friction effect off)
_F_PS = 24  # its presliding spring's part, N, positive against +x_v
_N_QUANTITIES = 25


@njit(cache=True, error_model="numpy")
def _quantities_into(
    states: np.ndarray, currents: np.ndarray, oil: np.ndarray, params: np.ndarray, out: np.ndarray
) -> None:
    """Row ``k`` of ``out``: the quantities at ``states[k]``, ``currents[k]``, ``oil[k]`` (``_RATE``...).

    They are those of the step the integrator starts at the sample: the operating point
    :func:`hydraulics.set_operating_point` sets for the oil temperature, the pilot target
    the solenoid chain gives for the step (:func:`hydraulics._chain_step`, on a copy of
    the state), the friction level and anchor held over it, then :func:`hydraulics._rhs_into`,
    the function the integrator steps.
    """
    p = params.copy()
    dx = np.empty(8)
    chain = p[_H._ON_CHAIN] != 0.0
    friction = p[_H._ON_FRICTION] != 0.0
    for k in range(states.shape[0]):
        _H.set_operating_point(p, oil[k], p[_H._LINE])
        x = states[k].copy()
        pp, xv, vv, po, pf, xc, vc = x[0], x[1], x[2], x[3], x[4], x[5], x[6]
        anchor = x[_H._ANCHOR]
        if chain:
            phi, decay, dead = _H._chain_constants(p, SAMPLE_STEP)
            target = _H._chain_step(x, currents[k], p, phi, decay, dead)
        else:
            target = _H.pilot_target(currents[k], p)
        level = _H._friction_level(vv, p) if friction else 1.0
        a_in, a_ex, q_in, q_ex, q_1, q_2, b_o, b_f, b_c, fr = _H._rhs_into(x, target, anchor, level, p, dx)
        for j in range(8):
            out[k, _RATE + j] = dx[j]
        out[k, _A_IN] = a_in
        out[k, _A_EX] = a_ex
        out[k, _Q_IN] = q_in
        out[k, _Q_EX] = q_ex
        out[k, _Q_1] = q_1
        out[k, _Q_2] = q_2
        leak_in, leak_ex = _H.leakage_flows(po, p)
        out[k, _L_IN] = leak_in
        out[k, _L_EX] = leak_ex
        out[k, _B_O] = b_o
        out[k, _B_F] = b_f
        out[k, _B_C] = b_c
        # The flow force is the only term of the spool's force that the edge openings
        # enter: the model's acceleration with the edges closed leaves it out.
        closed = _H._spool_acceleration(pp, xv, vv, po, pf, 0.0, 0.0, fr, p)
        out[k, _F_FLOW] = p[_H._MV] * (dx[2] - closed)
        # The stops as _spool_acceleration and _piston_acceleration apply them.
        out[k, _F_STOP_V] = _H._contact(
            -p[_H._XVMAX] - xv, -vv, p[_H._KSV], p[_H._BSV], p[_H._ESV]
        ) - _H._contact(xv - p[_H._XVMAX], vv, p[_H._KSV], p[_H._BSV], p[_H._ESV])
        out[k, _F_STOP_C] = _H._contact(-xc, -vc, p[_H._KSC], p[_H._BSC], p[_H._ESC]) - _H._contact(
            xc - p[_H._XCMAX], vc, p[_H._KSC], p[_H._BSC], p[_H._ESC]
        )
        out[k, _F_PACK] = _H.pack_force(x, p)
        out[k, _F_FR] = fr
        # At zero velocity the presliding contact's damper is silent: what is left is its spring.
        out[k, _F_PS] = _H._presliding(xv, 0.0, anchor, level, p) if friction else 0.0


@njit(cache=True, error_model="numpy")
def _run_into(
    x: np.ndarray,
    currents: np.ndarray,
    oil: np.ndarray,
    p: np.ndarray,
    h: float,
    sub: int,
    rows: np.ndarray,
    piv: np.ndarray,
    states: np.ndarray,
) -> None:
    """Step ``x`` by ``sub`` ROS2 steps of ``h`` per tick, each state into ``states`` (row 0: start).

    Tick ``i`` runs at the current ``currents[i]`` and the oil temperature ``oil[i]`` (K),
    at the supply ``p`` was packed with, as the rig's actuator step does
    (``rig._advance_actuator``).
    """
    n = x.shape[0]
    for j in range(n):
        states[0, j] = x[j]
    k = 0
    # An int64, not the literal 1: numba would compile the step again for a Literal[int](1).
    one = np.int64(1)
    for i in range(currents.size):
        _H.set_operating_point(p, oil[i], p[_H._LINE])
        for _ in range(sub):
            _H.advance_into(x, currents[i], p, h, one, rows, piv)
            k += 1
            for j in range(n):
                states[k, j] = x[j]


@dataclass(frozen=True)
class Trajectory:
    """The full model's run over a scenario, sampled at every integration step.

    Attributes
    ----------
    time : ndarray, shape (n,)
        Sample times, s, from the scenario's start.
    current : ndarray, shape (n,)
        Solenoid current in A held from each sample to the next (the last: the last tick's).
    state : ndarray, shape (n, hydraulics.N_STATES)
        States in the order of ``hydraulics.STATE_NAMES`` (Pa, m, m/s, A).
    p : ndarray
        The packed parameters the model ran with (:func:`hydraulics.pack`), at its supply.
    oil_temperature : ndarray, shape (n,)
        Oil temperature in K held from each sample to the next (the scenario's; it acts only
        with the ``temperature`` effect on).
    """

    time: np.ndarray
    current: np.ndarray
    state: np.ndarray
    p: np.ndarray
    oil_temperature: np.ndarray


@dataclass(frozen=True)
class Quantities:
    """The model's quantities at each sample of a trajectory, from which the powers are formed.

    Attributes
    ----------
    state : ndarray, shape (n, hydraulics.N_STATES)
        State (SI units).
    rate : ndarray, shape (n, 8)
        Time derivative of the eight integrated states (per s).
    a_in, a_ex : ndarray, shape (n,)
        Inlet and exhaust edge openings, m.
    q_in, q_ex, q_1, q_2 : ndarray, shape (n,)
        Flows through the inlet edge (supply to output), the exhaust edge (output to tank),
        orifice 1 (output to feedback chamber) and orifice 2 (output to clutch), m^3/s.
    leak_in, leak_ex : ndarray, shape (n,)
        Land leakage supply to output and output to tank, m^3/s.
    beta_o, beta_f, beta_c : ndarray, shape (n,)
        Bulk modulus of the output, feedback and clutch chamber at its pressure, Pa.
    f_flow, f_stop_v, f_stop_c, f_pack : ndarray, shape (n,)
        Flow force and stop force on the spool (positive towards +x_v), stop force on the
        piston (positive towards +x_c), plate-pack force (positive against the stroke), N.
    f_friction, f_presliding : ndarray, shape (n,)
        Spool friction and the part of it its presliding spring carries, N, positive
        against +x_v.
    deflection_rate : ndarray, shape (n,)
        Rate of the presliding spring's deflection ``x_v - x_a`` (spool position less
        friction anchor), m/s: its change over the step that ends at the sample, over the
        step (0 at the first sample).
    p : ndarray
        Packed parameters (:func:`hydraulics.pack`) at the supply.
    """

    state: np.ndarray
    rate: np.ndarray
    a_in: np.ndarray
    a_ex: np.ndarray
    q_in: np.ndarray
    q_ex: np.ndarray
    q_1: np.ndarray
    q_2: np.ndarray
    leak_in: np.ndarray
    leak_ex: np.ndarray
    beta_o: np.ndarray
    beta_f: np.ndarray
    beta_c: np.ndarray
    f_flow: np.ndarray
    f_stop_v: np.ndarray
    f_stop_c: np.ndarray
    f_pack: np.ndarray
    f_friction: np.ndarray
    f_presliding: np.ndarray
    deflection_rate: np.ndarray
    p: np.ndarray

    def x(self, name: str) -> np.ndarray:
        """State ``name`` (an entry of ``hydraulics.STATE_NAMES``) at every sample."""
        return np.asarray(self.state[:, hydraulics.STATE_NAMES.index(name)])

    def dx(self, name: str) -> np.ndarray:
        """Time derivative of the integrated state ``name`` at every sample."""
        return np.asarray(self.rate[:, hydraulics.STATE_NAMES.index(name)])


def quantities(trajectory: Trajectory) -> Quantities:
    """The model's quantities at the samples of ``trajectory`` (:class:`Quantities`).

    Raises
    ------
    PlantError
        If the states are not ``hydraulics.N_STATES`` wide (a trajectory of the 8-state model).
    """
    state = np.ascontiguousarray(trajectory.state, dtype=np.float64)
    if state.ndim != 2 or state.shape[1] != hydraulics.N_STATES:
        raise PlantError(f"a trajectory's states have {hydraulics.N_STATES} columns, got shape {state.shape}")
    out = np.empty((state.shape[0], _N_QUANTITIES))
    _quantities_into(
        state,
        np.ascontiguousarray(trajectory.current, dtype=np.float64),
        np.ascontiguousarray(trajectory.oil_temperature, dtype=np.float64),
        trajectory.p,
        out,
    )
    # The anchor jumps between steps (a play operator, hydraulics.advance_into), so the
    # spring's deflection has no derivative at a sample: its difference over the step that
    # ends there is the rate whose integral is the deflection's change, jumps included.
    deflection = state[:, 1] - state[:, hydraulics.STATE_NAMES.index("friction_anchor")]
    deflection_rate = np.zeros(len(deflection))
    if len(deflection) > 1:
        deflection_rate[1:] = np.diff(deflection) / np.diff(trajectory.time)
    return Quantities(
        state=state,
        rate=out[:, _RATE : _RATE + 8],
        a_in=out[:, _A_IN],
        a_ex=out[:, _A_EX],
        q_in=out[:, _Q_IN],
        q_ex=out[:, _Q_EX],
        q_1=out[:, _Q_1],
        q_2=out[:, _Q_2],
        leak_in=out[:, _L_IN],
        leak_ex=out[:, _L_EX],
        beta_o=out[:, _B_O],
        beta_f=out[:, _B_F],
        beta_c=out[:, _B_C],
        f_flow=out[:, _F_FLOW],
        f_stop_v=out[:, _F_STOP_V],
        f_stop_c=out[:, _F_STOP_C],
        f_pack=out[:, _F_PACK],
        f_friction=out[:, _F_FR],
        f_presliding=out[:, _F_PS],
        deflection_rate=deflection_rate,
        p=trajectory.p,
    )


@dataclass(frozen=True)
class Element:
    """One energy element of the full model, an entry of :data:`ELEMENTS` (or a source, :data:`SOURCES`).

    Attributes
    ----------
    name : str
        What it is, e.g. ``"orifice 2"``.
    state : str
        The state of ``hydraulics.STATE_NAMES`` it belongs to ("" for the line supply).
    kind : str
        ``inertia``, ``spring``, ``damper``, ``friction``, ``contact``, ``flow force``,
        ``edge``, ``leakage``, ``orifice``, ``chamber`` or ``source``.
    reduction : str
        What the reduced model does with it: :data:`KEPT`, :data:`DROPPED`, or
        :data:`CONSTRAINT` (a contact the reduced model replaces by a clip at the limit).
    definition : str
        Its power in the model's symbols (``docs/models.md`` §2.2), for the tables.
    power : callable
        ``power(quantities) -> ndarray``: the power into the element at every sample, W.
    """

    name: str
    state: str
    kind: str
    reduction: str
    definition: str
    power: Callable[[Quantities], np.ndarray]


def _chamber(
    pressure: str, volume: Callable[[Quantities], np.ndarray], beta: Callable[[Quantities], np.ndarray]
) -> Callable[[Quantities], np.ndarray]:
    """Power into a chamber: pressure times its compressibility flow ``(V/beta(p)) dp/dt``, W.

    ``beta(p)`` is the model's bulk modulus at the chamber's pressure (with the ``air``
    effect pressure dependent), so the energy stored is ``int p (V/beta(p)) dp``: the
    work of compressing the oil and its air.
    """

    def power(q: Quantities) -> np.ndarray:
        return np.asarray(q.x(pressure) * volume(q) / beta(q) * q.dx(pressure))

    return power


#: The energy elements of :mod:`clutch_gateway.plant.hydraulics`, one entry each. Powers
#: into the element, W; a velocity is positive in its coordinate's direction (the spool
#: opening the inlet, the piston stroking), so a force resisting it absorbs ``F v``. The
#: spool friction's force ``F_fr`` (``hydraulics.spool_friction``) is split as the model
#: builds it: its presliding spring ``F_ps`` (the force at zero velocity) stores
#: ``F_ps d(x_v - x_a)/dt`` as its deflection from the anchor ``x_a`` grows; the rest of
#: ``F_fr v_v`` (the anchor's slip and the presliding damper) is dissipated.
ELEMENTS: tuple[Element, ...] = (
    Element(
        "spool inertia",
        "spool_velocity",
        "inertia",
        DROPPED,
        "m_v dv_v/dt v_v",
        lambda q: q.p[_H._MV] * q.dx("spool_velocity") * q.x("spool_velocity"),
    ),
    Element(
        "spool spring",
        "spool_position",
        "spring",
        KEPT,
        "(F_0 + k_v x_v) v_v",
        lambda q: (q.p[_H._F0] + q.p[_H._KV] * q.x("spool_position")) * q.x("spool_velocity"),
    ),
    Element(
        "spool damping",
        "spool_velocity",
        "damper",
        DROPPED,
        "b_v v_v^2",
        lambda q: q.p[_H._BV] * q.x("spool_velocity") ** 2,
    ),
    Element(
        "flow force",
        "spool_position",
        "flow force",
        KEPT,
        "-F_flow v_v",
        lambda q: -q.f_flow * q.x("spool_velocity"),
    ),
    Element(
        "spool stops",
        "spool_position",
        "contact",
        CONSTRAINT,
        "-F_stop,v v_v",
        lambda q: -q.f_stop_v * q.x("spool_velocity"),
    ),
    Element(
        "presliding spring",
        "friction_anchor",
        "spring",
        DROPPED,
        "F_ps d(x_v - x_a)/dt",
        lambda q: q.f_presliding * q.deflection_rate,
    ),
    Element(
        "spool friction",
        "spool_velocity",
        "friction",
        DROPPED,
        "F_fr v_v - F_ps d(x_v - x_a)/dt",
        lambda q: q.f_friction * q.x("spool_velocity") - q.f_presliding * q.deflection_rate,
    ),
    Element(
        "inlet edge",
        "output_pressure",
        "edge",
        KEPT,
        "(p_s - p_o) Q_in",
        lambda q: (q.p[_H._LINE] - q.x("output_pressure")) * q.q_in,
    ),
    Element(
        "exhaust edge",
        "output_pressure",
        "edge",
        KEPT,
        "p_o Q_ex",
        lambda q: q.x("output_pressure") * q.q_ex,
    ),
    Element(
        "land leakage",
        "output_pressure",
        "leakage",
        DROPPED,
        "(p_s - p_o) Q_L,in + p_o Q_L,ex",
        lambda q: (q.p[_H._LINE] - q.x("output_pressure")) * q.leak_in + q.x("output_pressure") * q.leak_ex,
    ),
    Element(
        "output chamber",
        "output_pressure",
        "chamber",
        KEPT,
        "p_o (V_o/beta(p_o)) dp_o/dt",
        _chamber("output_pressure", lambda q: np.full(len(q.state), q.p[_H._VO]), lambda q: q.beta_o),
    ),
    Element(
        "orifice 1",
        "feedback_pressure",
        "orifice",
        DROPPED,
        "(p_o - p_f) Q_1",
        lambda q: (q.x("output_pressure") - q.x("feedback_pressure")) * q.q_1,
    ),
    Element(
        "feedback chamber",
        "feedback_pressure",
        "chamber",
        DROPPED,
        "p_f (V_f(x_v)/beta(p_f)) dp_f/dt",
        _chamber(
            "feedback_pressure",
            lambda q: q.p[_H._VF] - q.p[_H._AF] * q.x("spool_position"),
            lambda q: q.beta_f,
        ),
    ),
    Element(
        "orifice 2",
        "clutch_pressure",
        "orifice",
        KEPT,
        "(p_o - p_c) Q_2",
        lambda q: (q.x("output_pressure") - q.x("clutch_pressure")) * q.q_2,
    ),
    Element(
        "clutch chamber",
        "clutch_pressure",
        "chamber",
        KEPT,
        "p_c ((V_c0 + A_c x_c)/beta(p_c)) dp_c/dt",
        _chamber(
            "clutch_pressure",
            lambda q: q.p[_H._VC0] + q.p[_H._AC] * q.x("piston_position"),
            lambda q: q.beta_c,
        ),
    ),
    Element(
        "piston inertia",
        "piston_velocity",
        "inertia",
        DROPPED,
        "m_c dv_c/dt v_c",
        lambda q: q.p[_H._MC] * q.dx("piston_velocity") * q.x("piston_velocity"),
    ),
    Element(
        "piston damping",
        "piston_velocity",
        "damper",
        KEPT,
        "b_c v_c^2",
        lambda q: q.p[_H._BC] * q.x("piston_velocity") ** 2,
    ),
    Element(
        "return spring",
        "piston_position",
        "spring",
        KEPT,
        "(F_r0 + k_r x_c) v_c",
        lambda q: (q.p[_H._FR0] + q.p[_H._KR] * q.x("piston_position")) * q.x("piston_velocity"),
    ),
    Element(
        "plate pack",
        "piston_position",
        "spring",
        KEPT,
        "F_pack v_c",
        lambda q: q.f_pack * q.x("piston_velocity"),
    ),
    Element(
        "piston stops",
        "piston_position",
        "contact",
        CONSTRAINT,
        "-F_stop,c v_c",
        lambda q: -q.f_stop_c * q.x("piston_velocity"),
    ),
)

#: The power sources: what they deliver, W. The solenoid stage is a signal in the model:
#: the driver (dead time, coil lag) and the magnetic hysteresis act on the current, the
#: map turns it into a pressure, the armature stage (second order, in Pa) and the pilot
#: chamber's lag shape that pressure; none of them has a mass, a volume or a flow at a
#: port in the model, so none stores or dissipates energy of the network. The stage
#: enters it only as the pilot pressure pushing the spool, an ideal pressure source.
SOURCES: tuple[Element, ...] = (
    Element(
        "line supply",
        "",
        "source",
        KEPT,
        "p_s (Q_in + Q_L,in)",
        lambda q: q.p[_H._LINE] * (q.q_in + q.leak_in),
    ),
    Element(
        "pilot stage",
        "pilot_pressure",
        "source",
        KEPT,
        "p_p A_p v_v",
        lambda q: q.x("pilot_pressure") * q.p[_H._AP] * q.x("spool_velocity"),
    ),
)


def simulate(scenario: Scenario, params: ParameterSet, clutch: str, duration: float) -> Trajectory:
    """Run one clutch's full model over a scenario as the rig does, sampled every :data:`SAMPLE_STEP`.

    As :class:`clutch_gateway.plant.rig.Rig`: from the rest state, settled for
    ``SETTLE_TIME`` at the scenario's first current, then each tick's current and oil
    temperature held over its 1 ms, in the rig's ROS2 steps, with the actuator's effects
    that ``params`` switch on. The supply is held at the parameters' ``line_pressure`` and
    the kiss point at their ``kiss_stroke``: the rig's own effects outside the actuator,
    ``line`` (the regulator's droop and the pump's ripple) and ``drift`` (the kiss point's
    wear), do not run, so the states are bit for bit those of a rig built with
    ``effects=ALL_EFFECTS - {"line", "drift"}`` (``plant/effects.py``) and these parameters.

    Parameters
    ----------
    scenario : Scenario
        The scenario whose current drives the valve.
    params : ParameterSet
        The ``hydraulics`` parameters of that clutch, with its effects switched
        (``Rig.hydraulics_a``, ``hydraulics.ideal(...)``).
    clutch : str
        ``"A"`` or ``"B"``: whose current.
    duration : float
        Seconds to simulate, a whole number of ticks (rounded to the nearest).

    Returns
    -------
    Trajectory
        ``round(duration / TICK) * 8 + 1`` samples from t = 0.

    Raises
    ------
    PlantError
        Unknown clutch, or a duration shorter than one tick.
    """
    if clutch not in CLUTCH_INPUTS:
        raise PlantError(f"unknown clutch {clutch!r}; clutches are {', '.join(CLUTCH_INPUTS)}")
    if not (math.isfinite(duration) and duration > 0):
        raise PlantError(f"duration must be positive, got {duration!r} s")
    n_ticks = round(duration / TICK)
    if n_ticks < 1:
        raise PlantError(f"duration must be at least one tick ({TICK * 1e3:g} ms), got {duration!r} s")
    p = hydraulics.pack(params)
    commands = scenario.commands(n_ticks)
    currents = np.ascontiguousarray(commands[:, CLUTCH_INPUTS[clutch]])
    oil = np.ascontiguousarray(commands[:, _OIL])
    hydraulics.set_operating_point(p, oil[0], p[_H._LINE])
    x = hydraulics.advance(
        hydraulics.initial_state(p), currents[0], p, SAMPLE_STEP, round(SETTLE_TIME / SAMPLE_STEP)
    )
    states = np.empty((n_ticks * _SUB + 1, hydraulics.N_STATES))
    _run_into(x, currents, oil, p, SAMPLE_STEP, _SUB, *workspace(8), states)
    return Trajectory(
        time=np.arange(len(states)) * SAMPLE_STEP,
        current=np.append(np.repeat(currents, _SUB), currents[-1]),
        state=states,
        p=p,
        oil_temperature=np.append(np.repeat(oil, _SUB), oil[-1]),
    )


def powers(trajectory: Trajectory, elements: tuple[Element, ...] = ELEMENTS) -> dict[str, np.ndarray]:
    """Power into each element at every sample of ``trajectory``, W, by element name."""
    q = quantities(trajectory)
    return {e.name: np.asarray(e.power(q), dtype=np.float64) for e in elements}


@dataclass(frozen=True)
class ElementActivity:
    """An element's activity over the scenario.

    Attributes
    ----------
    element : Element
        The element (or source).
    activity : float
        ``int |P| dt`` over the scenario, J.
    index : float
        Its share of the elements' total activity (0-1; a source's activity over the same total).
    """

    element: Element
    activity: float
    index: float


@dataclass(frozen=True)
class ActivityReport:
    """The activity index of every element of one clutch's full model over a scenario.

    Attributes
    ----------
    scenario, clutch : str
        Scenario name and clutch (``"A"``/``"B"``).
    duration, step : float
        Seconds analysed and the sampling step, s.
    threshold : float
        Index below which an element is a candidate for dropping (fraction, 0-1).
    elements : tuple of ElementActivity
        The elements, most active first; their indices sum to 1.
    sources : tuple of ElementActivity
        The sources' activities (not in the index).
    total : float
        Sum of the elements' activities, J.
    effects : tuple of str
        The actuator's effects (``hydraulics.EFFECTS``) that were on, in their order.
    unaccounted : float
        ``int |sum of sources - sum of elements| dt``, J: power the sources deliver that no
        element of the table takes (rounding only, unless the model has an element the
        table lacks).
    """

    scenario: str
    clutch: str
    duration: float
    step: float
    threshold: float
    elements: tuple[ElementActivity, ...]
    sources: tuple[ElementActivity, ...]
    total: float
    effects: tuple[str, ...]
    unaccounted: float

    def below_threshold(self, e: ElementActivity) -> bool:
        """The index would drop ``e``: its share is below :attr:`threshold`."""
        return e.index < self.threshold

    def share(self, reduction: str) -> float:
        """Sum of the indices of the elements the reduced model treats as ``reduction`` (0-1)."""
        return float(sum(e.index for e in self.elements if e.element.reduction == reduction))

    def contradicted(self) -> tuple[ElementActivity, ...]:
        """Elements the reduced model drops although their index reaches the threshold."""
        return tuple(
            e for e in self.elements if e.element.reduction == DROPPED and not self.below_threshold(e)
        )

    def to_json(self) -> dict[str, Any]:
        """The report as JSON-ready data (J, %, s)."""

        def row(e: ElementActivity, source: bool) -> dict[str, Any]:
            d: dict[str, Any] = {
                "element": e.element.name,
                "state": e.element.state,
                "kind": e.element.kind,
                "power": e.element.definition,
                "activity_J": e.activity,
            }
            if not source:
                d["index_percent"] = 100.0 * e.index
                d["reduction"] = e.element.reduction
                d["below_threshold"] = self.below_threshold(e)
            return d

        return {
            "scenario": self.scenario,
            "clutch": self.clutch,
            "duration_s": self.duration,
            "step_s": self.step,
            "threshold_percent": 100.0 * self.threshold,
            "effects": list(self.effects),
            "total_activity_J": self.total,
            "unaccounted_J": self.unaccounted,
            "dropped_percent": 100.0 * self.share(DROPPED),
            "contradicted": [e.element.name for e in self.contradicted()],
            "elements": [row(e, False) for e in self.elements],
            "sources": [row(e, True) for e in self.sources],
        }


def check_threshold(threshold: float) -> float:
    """Return ``threshold`` (a fraction of the total activity) if it lies in [0, 1).

    Raises
    ------
    PlantError
        Otherwise (NaN included); the message gives it in %.
    """
    if not (0.0 <= threshold < 1.0):
        raise PlantError(f"threshold must lie in [0, 100) %, got {100.0 * threshold:g} %")
    return threshold


def activity_report(
    trajectory: Trajectory,
    *,
    scenario: str,
    clutch: str,
    threshold: float = DEFAULT_THRESHOLD,
    elements: tuple[Element, ...] = ELEMENTS,
    sources: tuple[Element, ...] = SOURCES,
) -> ActivityReport:
    """The activity and activity index of every element over ``trajectory``.

    The activity ``int |P| dt`` is the trapezoidal rule on the samples.

    Parameters
    ----------
    trajectory : Trajectory
        From :func:`simulate`.
    scenario, clutch : str
        Names for the report.
    threshold : float
        Index below which the method would drop an element, a fraction in [0, 1).
    elements, sources : tuple of Element
        The table (default :data:`ELEMENTS`, :data:`SOURCES`).

    Raises
    ------
    PlantError
        A threshold outside [0, 1), or no element active over the trajectory (a total
        activity of at most :data:`MIN_TOTAL`).
    """
    check_threshold(threshold)
    q = quantities(trajectory)
    t = trajectory.time
    p_el = [np.asarray(e.power(q), dtype=np.float64) for e in elements]
    p_src = [np.asarray(s.power(q), dtype=np.float64) for s in sources]
    a_el = [float(np.trapezoid(np.abs(w), t)) for w in p_el]
    total = float(sum(a_el))
    if not total > MIN_TOTAL:
        raise PlantError(
            f"no element exchanges power over {scenario} ({t[-1]:g} s; {total:.1e} J in all, rounding): "
            f"clutch {clutch}'s current never moves the valve"
        )
    ranked = sorted(
        (ElementActivity(e, a, a / total) for e, a in zip(elements, a_el, strict=True)),
        key=lambda e: -e.activity,
    )
    src = tuple(
        ElementActivity(s, a, a / total)
        for s, a in zip(sources, (float(np.trapezoid(np.abs(w), t)) for w in p_src), strict=True)
    )
    residual = np.sum(p_src, axis=0) - np.sum(p_el, axis=0)
    return ActivityReport(
        scenario=scenario,
        clutch=clutch,
        duration=float(t[-1]),
        step=float(t[1] - t[0]),
        threshold=threshold,
        elements=tuple(ranked),
        sources=src,
        total=total,
        effects=tuple(n for k, n in enumerate(hydraulics.EFFECTS) if trajectory.p[_H._ON_DRIVER + k] != 0.0),
        unaccounted=float(np.trapezoid(np.abs(residual), t)),
    )


def format_report(report: ActivityReport) -> list[str]:
    """The report as text lines: a table sorted by index, the sources, the verdict."""
    effects = "ideal actuator (no effects)"
    if report.effects:
        effects = f"actuator effects {', '.join(report.effects)}"
    lines = [
        f"activity of clutch {report.clutch}'s full model over {report.scenario} "
        f"({report.duration:g} s, sampled every {report.step * 1e3:g} ms); "
        f"threshold {100 * report.threshold:g} %; {effects}",
        f"{'element':18s} {'kind':10s} {'state':18s} {'activity J':>11s} {'index %':>8s}  "
        f"{'reduction':10s} by index",
    ]
    for e in report.elements:
        verdict = "drop" if report.below_threshold(e) else "keep"
        lines.append(
            f"{e.element.name:18s} {e.element.kind:10s} {e.element.state:18s} {e.activity:11.4e} "
            f"{100 * e.index:8.3f}  {e.element.reduction:10s} {verdict}"
        )
    lines.append(
        "sources: "
        + ", ".join(f"{s.element.name} {s.activity:.4e} J" for s in report.sources)
        + f"; elements total {report.total:.4e} J; unaccounted {report.unaccounted:.2e} J"
    )
    dropped = [e for e in report.elements if e.element.reduction == DROPPED]
    lines.append(
        f"the reduced model drops {', '.join(e.element.name for e in dropped)}: "
        f"{100 * report.share(DROPPED):.3f} % of the activity"
    )
    against = report.contradicted()
    lines.append(
        "the index supports dropping each of them"
        if not against
        else "the index does not support dropping "
        + ", ".join(f"{e.element.name} ({100 * e.index:.2f} %)" for e in against)
        + f": at or above the {100 * report.threshold:g} % threshold"
    )
    return lines
