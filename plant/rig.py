"""The rig emulator: two clutch actuators and the powertrain, stepped on the 1 ms tick.

The hydraulics of clutches A and B (:mod:`clutch_gateway.plant.hydraulics`, 8 states each) drive the
powertrain (:mod:`clutch_gateway.plant.powertrain`) through the normal force on each plate pack; the
powertrain does not act back on the hydraulics, so the three models are stepped in turn
inside each powertrain step (hydraulics first, with its finer step if it has one).
All of a block of ticks runs in one compiled call, so Python costs nothing per substep.

A tick ``k`` reports the state at ``t_k = k * TICK`` and then applies command ``k`` over
``[t_k, t_k + TICK)``.

The rig's non-idealities (:mod:`clutch_gateway.plant.effects`) are on by default: the
line pressure of :mod:`clutch_gateway.plant.line_pressure` fed to both valves each
powertrain step, the clutch friction at the scenario's oil temperature, the slow drift
of :mod:`clutch_gateway.plant.drift`. ``effects=IDEAL`` switches them all off and is the
rig without them bit for bit: the operating point of the hydraulics is then never
written.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import NamedTuple, NoReturn

import numpy as np
from numba import njit

from clutch_gateway.calib.parameters import ParameterSet, check_mismatch
from clutch_gateway.plant import drift, hydraulics, line_pressure, powertrain
from clutch_gateway.plant.effects import (
    ALL_EFFECTS,
    EFFECTS,
    HYDRAULIC_TEMPERATURE_EFFECTS,
    NOMINAL,
    DrivingCondition,
)
from clutch_gateway.plant.errors import PlantError, SimulationError
from clutch_gateway.plant.fault_injector import FaultInjector
from clutch_gateway.plant.integrator import workspace
from clutch_gateway.plant.scenario import INPUT_NAMES, INPUT_RANGES, Scenario
from clutch_gateway.plant.sensors import CHANNELS, SensorModel, measure_into

#: The rig's tick: command and pressure-frame period, s.
TICK = 1e-3

#: Time the hydraulics are settled at the first command before t = 0, s.
SETTLE_TIME = 1.0

_H_SUB = round(TICK / hydraulics.DEFAULT_STEP)
_P_SUB = round(TICK / powertrain.DEFAULT_STEP)
if _H_SUB * hydraulics.DEFAULT_STEP != TICK or _P_SUB * powertrain.DEFAULT_STEP != TICK or _H_SUB % _P_SUB:
    raise ImportError("the model steps must divide the 1 ms tick, the hydraulic one the powertrain one")
_H_PER_P = _H_SUB // _P_SUB
# Step counts and indices go to compiled callees as np.int64: numba types a global or literal int
# argument as a Literal and compiles the callee once more for it, and the hydraulic step
# took 35 s to compile (the powertrain's 6 s) beside the int64 one the Python callers have.

_N_TRUTH = len(CHANNELS)

#: Ticks of commands and sensor noise made at a time (:meth:`Rig.run` slices them).
AHEAD_TICKS = 1000

# Entries of the effects' scalars (the rig's buffer, "scalars"): switches (1 on, 0 off), then values.
_E_OPERATING = 0  # the hydraulics' operating point is written (any effect on)
_E_LINE = 1
_E_FRICTION = 2
_E_DRIFT = 3
_E_SET_A = 4  # set line pressures of the valves, Pa
_E_SET_B = 5
_E_AREA_A = 6  # piston areas, m^2
_E_AREA_B = 7
_E_OIL_REF = 8  # reference oil temperature, K
_E_DRIFT_TAU = 9  # drift time constant, s
_E_OIL_HYD = 10  # the hydraulics see the scenario's oil temperature (else the reference)
_E_SIZE = 11

_GRADE = INPUT_NAMES.index("grade")
_OIL = INPUT_NAMES.index("oil_temperature")


@njit(cache=True, error_model="numpy")
def _same(a: float, b: float) -> bool:
    """``a`` and ``b`` are the same float, to the sign of a zero (NaN is never the same)."""
    return a == b and math.copysign(1.0, a) == math.copysign(1.0, b)


@njit(cache=True, error_model="numpy")
def _advance_actuator(x, current, oil, line, operating, p, wh, wh_piv, still, i, before):  # type: ignore[no-untyped-def]
    """One powertrain step's worth of hydraulic steps of actuator ``i``, in place.

    The step is a deterministic map of state, current and operating point (oil
    temperature ``oil`` in K and line pressure ``line`` in Pa, which
    :func:`clutch_gateway.plant.hydraulics.set_operating_point` writes into ``p`` when
    ``operating``): once it returns the state it was given, bit for bit, it returns it
    for as long as all three stay the same, so row ``still[i]`` remembers them (current
    NaN: none) and the steps are skipped. An actuator held at a constant line pressure
    (clutch A for the 7.5 s before the upshift, on the ideal rig) is such a fixed point
    within a few hundred milliseconds; one that is still settling, or fed a rippling
    line, is not. ``before`` (``N_STATES`` entries) is scratch for the state the steps
    start from: the test runs every powertrain step, and a copy each time would be eight
    allocations a tick.
    """
    if _same(current, still[i, 0]) and _same(oil, still[i, 1]) and _same(line, still[i, 2]):
        return
    if operating:
        hydraulics.set_operating_point(p, oil, line)
    before[:] = x
    hydraulics.advance_into(x, current, p, hydraulics.DEFAULT_STEP, np.int64(_H_PER_P), wh, wh_piv)
    fixed = True
    for j in range(x.shape[0]):
        if not _same(x[j], before[j]):
            fixed = False
    still[i, 0] = current if fixed else np.nan
    still[i, 1] = oil
    still[i, 2] = line


@njit(cache=True, error_model="numpy")
def _simulate(xa, xb, y, commands, tick0, pa, pb, pp, truth, wh, wh_piv, wp, wp_piv, still, effects):  # type: ignore[no-untyped-def]
    """Run ``len(commands)`` ticks on the states in place; fill ``truth`` (SI, :data:`CHANNELS` order).

    ``wh, wh_piv`` and ``wp, wp_piv`` are the scratch arrays
    (:func:`clutch_gateway.plant.integrator.workspace`) of the hydraulic and powertrain steps;
    ``still`` the currents and operating points at which actuators A and B rest
    (:func:`_advance_actuator`). ``effects`` is the tuple :func:`_run_packed` gathers:
    the switches and scalars (:data:`_E_OPERATING` ...), the line's state and parameters
    and the drift's tables; ``tick0`` is the index of the first tick.
    """
    scalars, line_state, lp, drift_a, drift_b = effects
    operating = scalars[_E_OPERATING] != 0.0
    line_on = scalars[_E_LINE] != 0.0
    friction_on = scalars[_E_FRICTION] != 0.0
    drift_on = scalars[_E_DRIFT] != 0.0
    set_a = scalars[_E_SET_A]
    set_b = scalars[_E_SET_B]
    area_a = scalars[_E_AREA_A]
    area_b = scalars[_E_AREA_B]
    oil_ref = scalars[_E_OIL_REF]
    drift_tau = scalars[_E_DRIFT_TAU]
    oil_hyd = scalars[_E_OIL_HYD] != 0.0
    u = np.zeros(5)
    before = np.empty(xa.shape[0])
    h_p = powertrain.DEFAULT_STEP
    one, a, b = np.int64(1), np.int64(0), np.int64(1)
    line_a = set_a
    line_b = set_b
    for k in range(commands.shape[0]):
        oil = commands[k, _OIL] if operating else oil_ref
        oil_h = oil if oil_hyd else oil_ref
        if drift_on:
            time = (tick0 + k) * TICK
            drift.apply(pa, drift_a, drift_tau, time)
            drift.apply(pb, drift_b, drift_tau, time)
            # New parameters: neither actuator is at rest on the old ones.
            still[0, 0] = np.nan
            still[1, 0] = np.nan
        if friction_on:
            powertrain.set_oil_temperature(pp, oil)
        ps_a = hydraulics.sensor_pressures(xa)
        ps_b = hydraulics.sensor_pressures(xb)
        w = powertrain.sensor_speeds(y, pp)
        # The rig's current sense reads the coil (the command itself without the driver).
        truth[k, 0] = hydraulics.solenoid_current(xa, commands[k, 0], pa)
        truth[k, 1] = hydraulics.solenoid_current(xb, commands[k, 1], pb)
        for j in range(4):
            truth[k, 2 + j] = ps_a[j]
            truth[k, 6 + j] = ps_b[j]
        for j in range(3):
            truth[k, 10 + j] = w[j]
        u[2] = commands[k, 2]
        u[3] = commands[k, 3]
        u[4] = commands[k, 4]
        for _ in range(_P_SUB):
            if line_on:
                demand = line_pressure.flow_demand(xa, area_a) + line_pressure.flow_demand(xb, area_b)
                line_pressure.advance(line_state, demand, y[0], h_p, lp)
                line_a = line_pressure.line_pressure(line_state, set_a, lp)
                line_b = line_pressure.line_pressure(line_state, set_b, lp)
            _advance_actuator(xa, commands[k, 0], oil_h, line_a, operating, pa, wh, wh_piv, still, a, before)
            _advance_actuator(xb, commands[k, 1], oil_h, line_b, operating, pb, wh, wh_piv, still, b, before)
            u[0] = hydraulics.pack_force(xa, pa)
            u[1] = hydraulics.pack_force(xb, pb)
            powertrain.advance_into(y, u, pp, powertrain.DEFAULT_STEP, one, wp, wp_piv)


@njit(cache=True, error_model="numpy")
def _simulate_and_measure(  # type: ignore[no-untyped-def]
    xa,
    xb,
    y,
    commands,
    tick0,
    pa,
    pb,
    pp,
    truth,
    wh,
    wh_piv,
    wp,
    wp_piv,
    still,
    effects,
    normals,
    noise,
    offset,
    resolution,
    measured,
):
    """:func:`_simulate`, then the sensors' readings of ``truth`` into ``measured``, in one call.

    Returns the first row of ``truth`` outside :data:`SOUND_PRESSURE` or not finite, or -1.
    """
    _simulate(xa, xb, y, commands, tick0, pa, pb, pp, truth, wh, wh_piv, wp, wp_piv, still, effects)
    measure_into(truth, normals, noise, offset, resolution, measured)
    return _first_unsound(truth)


#: The rig's float arrays the compiled tick works on, in the order of its buffer (:class:`_Packed`).
_PACKED = (
    "xa", "xb", "y", "pa", "pb", "pp", "wh", "wp", "still",
    "scalars", "line_state", "line_params", "drift_a", "drift_b",
    "noise", "offset", "resolution",
)  # fmt: skip
(
    _XA, _XB, _Y, _PA, _PB, _PP, _WH, _WP, _STILL, _SCALARS, _LINE_STATE, _LINE_PARAMS,
    _DRIFT_A, _DRIFT_B, _NOISE, _OFFSET, _RESOLUTION,
) = range(len(_PACKED))  # fmt: skip


class _Packed(NamedTuple):
    """Float arrays held one after another in one buffer, each then a view of it.

    numba's dispatcher types and unboxes every argument of a call, about 0.1 µs an array:
    the rig's 24 arrays were a fifth of a live tick's Python. The compiled tick now takes
    the buffer and ``layout`` (per array: offset, rows, columns; rows 0 for a vector), and
    the rig works on the views, so that both see one state.
    """

    buffer: np.ndarray
    layout: np.ndarray
    #: Name in :data:`_PACKED` -> the view of that array.
    views: Mapping[str, np.ndarray]

    @classmethod
    def of(cls, arrays: Mapping[str, np.ndarray]) -> _Packed:
        """The arrays named in :data:`_PACKED` (every one, no other), copied into one buffer in its order."""
        if set(arrays) != set(_PACKED):
            raise ValueError(f"expected the arrays {list(_PACKED)}, got {list(arrays)}")
        sizes = [arrays[name].size for name in _PACKED]
        buffer = np.empty(sum(sizes))
        layout = np.zeros((len(_PACKED), 3), dtype=np.int64)
        views = {}
        at = 0
        for i, (name, size) in enumerate(zip(_PACKED, sizes, strict=True)):
            a = arrays[name]
            if a.ndim not in (1, 2) or a.dtype != np.float64:
                raise ValueError(f"{name}: not a float64 vector or matrix ({a.dtype}, {a.shape})")
            view = buffer[at : at + size].reshape(a.shape)
            view[...] = a
            layout[i] = (at, a.shape[0] if a.ndim == 2 else 0, a.shape[-1])
            views[name] = view
            at += size
        return cls(buffer, layout, views)


@njit(cache=True, error_model="numpy", inline="always")
def _vector(buffer, layout, i):  # type: ignore[no-untyped-def]
    return buffer[layout[i, 0] : layout[i, 0] + layout[i, 2]]


@njit(cache=True, error_model="numpy", inline="always")
def _matrix(buffer, layout, i):  # type: ignore[no-untyped-def]
    at, rows, cols = layout[i, 0], layout[i, 1], layout[i, 2]
    return buffer[at : at + rows * cols].reshape((rows, cols))


@njit(cache=True, error_model="numpy")
def _run_packed(buffer, layout, wh_piv, wp_piv, commands, tick0, truth, normals, measured):  # type: ignore[no-untyped-def]
    """:func:`_simulate_and_measure` on the arrays of a :class:`_Packed` buffer (in place)."""
    v, m = _vector, _matrix
    effects = (
        v(buffer, layout, _SCALARS),
        v(buffer, layout, _LINE_STATE),
        v(buffer, layout, _LINE_PARAMS),
        m(buffer, layout, _DRIFT_A),
        m(buffer, layout, _DRIFT_B),
    )
    return _simulate_and_measure(
        v(buffer, layout, _XA), v(buffer, layout, _XB), v(buffer, layout, _Y), commands, tick0,
        v(buffer, layout, _PA), v(buffer, layout, _PB), v(buffer, layout, _PP), truth,
        m(buffer, layout, _WH), wh_piv, m(buffer, layout, _WP), wp_piv, m(buffer, layout, _STILL), effects,
        normals, v(buffer, layout, _NOISE), v(buffer, layout, _OFFSET), v(buffer, layout, _RESOLUTION),
        measured,
    )  # fmt: skip


#: Pressures, Pa, the rig's model can reach while its integration is sound: a fifth of
#: the way to vacuum below the tank and twice the supply above it. A diverging
#: integration passes them within a tick (-52 MPa in the one seen).
SOUND_PRESSURE = (-0.2e6, 10.0e6)


@njit(cache=True, error_model="numpy")
def _first_unsound(truth):  # type: ignore[no-untyped-def]
    lo, hi = SOUND_PRESSURE
    for k in range(truth.shape[0]):
        for j in range(truth.shape[1]):
            v = truth[k, j]
            if not math.isfinite(v):
                return k
            # Columns 2-9 are the eight pressures, where _simulate writes them.
            if 2 <= j < 10 and not (lo <= v <= hi):
                return k
    return -1


class RigBlock(NamedTuple):
    """Output of a block of ticks: times, true and measured channels (SI).

    A named tuple, not a frozen dataclass: the live loop makes one a tick, and a frozen
    dataclass's ``__init__`` costs a microsecond more.
    """

    ticks: np.ndarray
    times: np.ndarray
    commands: np.ndarray
    truth: np.ndarray
    measured: np.ndarray


class Rig:
    """The emulated rig running one scenario.

    Parameters
    ----------
    scenario : Scenario
        Command inputs and initial condition.
    params : mapping
        ``{"hydraulics", "powertrain", "sensors"}`` -> validated parameter set.
    seed : int
        Seeds both the model error (``mismatch``) and the sensor noise, independently.
    mismatch : float
        Each physical parameter of each clutch's hydraulics and of the powertrain is
        scaled by ``1 + U(-mismatch, mismatch)``: the rig is not the TCU's nominal model.
    noiseless : bool
        Ideal sensors (offset and quantisation kept, no noise).
    faults : FaultInjector, optional
        Applies its command faults before the physics and its sensor faults after it.
    effects : frozenset of str
        The non-idealities that run (:data:`clutch_gateway.plant.effects.EFFECTS`); by
        default all, :data:`clutch_gateway.plant.effects.IDEAL` none.
    condition : DrivingCondition, optional
        The vehicle emulated; by default the scenario's (``[condition]``), else nominal.
        Its mass and factors replace the powertrain's nominal values before ``mismatch``
        perturbs them; its grade is added to the scenario's.

    Raises
    ------
    PlantError
        For an unknown effect name.
    ParameterError
        For a condition outside the powertrain parameters' ranges.
    """

    def __init__(
        self,
        scenario: Scenario,
        params: Mapping[str, ParameterSet],
        *,
        seed: int = 0,
        mismatch: float = 0.0,
        noiseless: bool = False,
        faults: FaultInjector | None = None,
        effects: frozenset[str] = ALL_EFFECTS,
        condition: DrivingCondition | None = None,
    ) -> None:
        check_mismatch(mismatch)
        #: What the rig was built with, for its messages.
        self.seed, self.mismatch = seed, mismatch
        unknown = sorted(set(effects) - set(EFFECTS))
        if unknown:
            raise PlantError(f"unknown effect(s) {', '.join(unknown)}; effects are {', '.join(EFFECTS)}")
        model_rng, noise_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
        self.scenario = scenario
        self.effects = frozenset(effects)
        self.condition = scenario.condition if condition is None else condition
        nominal = params["powertrain"]
        if self.condition != NOMINAL:
            nominal = nominal.with_values(**self.condition.powertrain_values())
        # The actuator's effects are switches of its parameters: those not selected are
        # switched off (mismatch = false, so the draws do not move).
        actuator = hydraulics.without(
            params["hydraulics"], *(e for e in hydraulics.EFFECTS if e not in self.effects)
        )
        self.hydraulics_a = actuator.perturbed(mismatch, model_rng)
        self.hydraulics_b = actuator.perturbed(mismatch, model_rng)
        self.powertrain = nominal.perturbed(mismatch, model_rng)
        self._pa = hydraulics.pack(self.hydraulics_a)
        self._pb = hydraulics.pack(self.hydraulics_b)
        self._pp = powertrain.pack(self.powertrain)
        self.sensors = SensorModel.from_parameters(params["sensors"], noiseless=noiseless)
        self._noise_rng = noise_rng
        self.faults = faults
        self.drift = (
            drift.Drift(self.hydraulics_a, self.powertrain),
            drift.Drift(self.hydraulics_b, self.powertrain),
        )
        set_a = self.hydraulics_a.scalar("line_pressure")
        set_b = self.hydraulics_b.scalar("line_pressure")
        oil_ref = self.powertrain.scalar("reference_oil_temperature")
        scalars = np.zeros(_E_SIZE)
        scalars[_E_OPERATING] = bool(self.effects)
        scalars[_E_LINE] = "line" in self.effects
        scalars[_E_FRICTION] = "friction-temperature" in self.effects
        scalars[_E_DRIFT] = "drift" in self.effects
        scalars[_E_SET_A] = set_a
        scalars[_E_SET_B] = set_b
        scalars[_E_AREA_A] = self.hydraulics_a.scalar("piston_area")
        scalars[_E_AREA_B] = self.hydraulics_b.scalar("piston_area")
        scalars[_E_OIL_REF] = oil_ref
        scalars[_E_DRIFT_TAU] = self.drift[0].time_constant
        scalars[_E_OIL_HYD] = bool(self.effects & HYDRAULIC_TEMPERATURE_EFFECTS)
        first = self._commands(1, 0)[0]
        if self.effects:
            # Settled at the first tick's operating point, the regulator's set pressure.
            oil = first[_OIL] if scalars[_E_OIL_HYD] else oil_ref
            hydraulics.set_operating_point(self._pa, oil, set_a)
            hydraulics.set_operating_point(self._pb, oil, set_b)
        n_settle = round(SETTLE_TIME / hydraulics.DEFAULT_STEP)
        self._xa = hydraulics.advance(
            hydraulics.initial_state(self._pa), first[0], self._pa, hydraulics.DEFAULT_STEP, n_settle
        )
        self._xb = hydraulics.advance(
            hydraulics.initial_state(self._pb), first[1], self._pb, hydraulics.DEFAULT_STEP, n_settle
        )
        self._y = powertrain.initial_state(self._pp, scenario.vehicle_speed, scenario.gear)
        wh, self._wh_piv = workspace(hydraulics.STATE_SCALE.size)
        wp, self._wp_piv = workspace(powertrain.STATE_SCALE.size)
        sensors = self.sensors
        # The scratch and the effects' arrays live in the buffer alone: the compiled tick
        # gathers them (_run_packed); the rig keeps views of what it reads itself.
        self._packed = _Packed.of({
            "xa": self._xa, "xb": self._xb, "y": self._y, "pa": self._pa, "pb": self._pb, "pp": self._pp,
            "wh": wh, "wp": wp, "still": np.full((2, 3), np.nan), "scalars": scalars,
            "line_state": line_pressure.initial_state(), "line_params": line_pressure.pack(self.powertrain),
            "drift_a": self.drift[0].table(), "drift_b": self.drift[1].table(),
            "noise": sensors.noise, "offset": sensors.offset, "resolution": sensors.resolution,
        })  # fmt: skip
        views = self._packed.views
        self._xa, self._xb, self._y = views["xa"], views["xb"], views["y"]
        self._pa, self._pb, self._pp, self._still = views["pa"], views["pb"], views["pp"], views["still"]
        self.sensors = SensorModel(views["noise"], views["offset"], views["resolution"])
        self.tick = 0
        # Ticks, times, commands and noise made ahead, and the rows truth and measured
        # go to; row self._next is tick self.tick.
        self._ahead: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] = (
            np.empty(0, dtype=np.int64),
            np.empty(0),
            np.empty((0, len(INPUT_NAMES))),
            np.empty((0, _N_TRUTH)),
            np.empty((0, _N_TRUTH)),
            np.empty((0, _N_TRUTH)),
        )
        self._ahead_length = 0
        self._next = 0

    @property
    def time(self) -> float:
        """Scenario time of the next tick, s."""
        return self.tick * TICK

    def shaft_torque(self) -> float:
        """Drive-shaft torque at the wheels now (before the next tick), N m: the output torque.

        The powertrain's truth, not a measured channel (the rig has no torque sensor on
        the bus); the closed-loop benchmark's shift quality is judged on it.
        """
        return float(powertrain.shaft_torque(self._y, self._pp))

    def run(self, n_ticks: int, currents: np.ndarray | None = None) -> RigBlock:
        """Advance ``n_ticks`` ticks and return what they reported.

        ``currents``, shape ``(n_ticks, 2)`` (A), replaces the scenario's solenoid currents
        of clutches A and B over these ticks (HIL mode: the TCU's commands); the scenario
        still gives the other inputs.
        """
        ticks, times, commands, normals, truth, measured = self._take(n_ticks)
        if currents is not None:
            commands = commands.copy()
            commands[:, :2] = currents
        faults = self.faults
        if faults is not None and faults.has_command_faults:
            faults.on_commands(times, {name: commands[:, j] for j, name in enumerate(INPUT_NAMES)})
        packed = self._packed
        unsound = _run_packed(
            packed.buffer, packed.layout, self._wh_piv, self._wp_piv, commands, self.tick, truth, normals,
            measured,
        )  # fmt: skip
        if unsound >= 0:
            self._diverged(float(times[unsound]), truth[unsound])
        self.tick += n_ticks
        if faults is not None and faults.has_sensor_faults:
            faults.on_measured(times, measured)
        return RigBlock(ticks, times, commands, truth, measured)

    def _diverged(self, time: float, truth: np.ndarray) -> NoReturn:
        values = ", ".join(f"{name} {v / 1e6:.3g} MPa" if name.startswith("ps") else f"{name} {v:.3g}"
                           for name, v in zip(CHANNELS, truth.tolist(), strict=True)
                           if not math.isfinite(v) or name.startswith("ps"))
        raise SimulationError(
            f"the rig's model diverged at t = {time:.3f} s ({values}): its numerical integration failed "
            f"(scenario {self.scenario.name}, seed {self.seed}, mismatch {self.mismatch:g}; "
            "docs/rig-realism.md, integration soundness)"
        )

    def _commands(self, n_ticks: int, first: int) -> np.ndarray:
        """The scenario's commands of ticks ``first ..``, with the driving condition's grade added."""
        commands = self.scenario.commands(n_ticks, first)
        grade = self.condition.grade
        if grade != 0.0:
            lo, hi = INPUT_RANGES["grade"]
            commands[:, _GRADE] = np.clip(commands[:, _GRADE] + grade, lo, hi)
        return commands

    def _take(
        self, n_ticks: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Tick indices, times, commands, standard normals and rows for truth and measured of the next ticks.

        They are made :data:`AHEAD_TICKS` (or ``n_ticks``) at a time, so that the live loop's
        one-tick blocks do not pay numpy's per-call overhead for each; all are elementwise
        in the tick (the noise one stream drawn in tick order), so the values do not
        depend on how the ticks are grouped. The rows of truth and measured are each
        handed out once (views of a block no later call writes), so a block a caller keeps
        stays what it was.
        """
        ticks, times, commands, normals, truth, measured = self._ahead
        start = self._next
        end = start + n_ticks
        if end > self._ahead_length:
            first = self.tick + self._ahead_length - start
            more = max(AHEAD_TICKS, n_ticks - (self._ahead_length - start))
            new_ticks = first + np.arange(more)
            rows = self._ahead_length - start + more
            self._ahead = ticks, times, commands, normals, truth, measured = (
                np.concatenate((ticks[start:], new_ticks)),
                np.concatenate((times[start:], new_ticks * TICK)),
                np.concatenate((commands[start:], self._commands(more, first))),
                np.concatenate((normals[start:], self._noise_rng.standard_normal((more, _N_TRUTH)))),
                np.empty((rows, _N_TRUTH)),
                np.empty((rows, _N_TRUTH)),
            )
            self._ahead_length = rows
            start, end = 0, n_ticks
        self._next = end
        return (
            ticks[start:end],
            times[start:end],
            commands[start:end],
            normals[start:end],
            truth[start:end],
            measured[start:end],
        )
