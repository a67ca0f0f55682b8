"""The rig emulator: two clutch actuators and the powertrain, stepped on the 1 ms tick.

The hydraulics of clutches A and B (:mod:`clutch_gateway.plant.hydraulics`, 8 states each) drive the
powertrain (:mod:`clutch_gateway.plant.powertrain`) through the normal force on each plate pack; the
powertrain does not act back on the hydraulics, so the three models are stepped in turn
inside each powertrain step (hydraulics first, with its finer step if it has one).
All of a block of ticks runs in one compiled call, so Python costs nothing per substep.

A tick ``k`` reports the state at ``t_k = k * TICK`` and then applies command ``k`` over
``[t_k, t_k + TICK)``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numba import njit

from clutch_gateway.calib.parameters import ParameterSet, check_mismatch
from clutch_gateway.plant import hydraulics, powertrain
from clutch_gateway.plant.fault_injector import FaultInjector
from clutch_gateway.plant.integrator import workspace
from clutch_gateway.plant.scenario import INPUT_NAMES, Scenario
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

_N_TRUTH = len(CHANNELS)

#: Ticks of commands and sensor noise made at a time (:meth:`Rig.run` slices them).
AHEAD_TICKS = 1000


@njit(cache=True, error_model="numpy")
def _same(a: float, b: float) -> bool:
    """``a`` and ``b`` are the same float, to the sign of a zero (NaN is never the same)."""
    return a == b and math.copysign(1.0, a) == math.copysign(1.0, b)


@njit(cache=True, error_model="numpy")
def _advance_actuator(x, current, p, wh, wh_piv, still, i):  # type: ignore[no-untyped-def]
    """One powertrain step's worth of hydraulic steps of actuator ``i``, in place.

    The step is a deterministic map of state and current: once it returns the state it
    was given, bit for bit, it returns it for as long as the current stays the same, so
    ``still[i]`` remembers that current (NaN: none) and the steps are skipped. An
    actuator held at line pressure (clutch A for the 7.5 s before the upshift) is such a
    fixed point within a few hundred milliseconds; one that is still settling is not.
    """
    if _same(current, still[i]):
        return
    before = x.copy()
    hydraulics.advance_into(x, current, p, hydraulics.DEFAULT_STEP, _H_PER_P, wh, wh_piv)
    fixed = True
    for j in range(x.shape[0]):
        if not _same(x[j], before[j]):
            fixed = False
    still[i] = current if fixed else np.nan


@njit(cache=True, error_model="numpy")
def _simulate(xa, xb, y, commands, pa, pb, pp, truth, wh, wh_piv, wp, wp_piv, still):  # type: ignore[no-untyped-def]
    """Run ``len(commands)`` ticks on the states in place; fill ``truth`` (SI, :data:`CHANNELS` order).

    ``wh, wh_piv`` and ``wp, wp_piv`` are the scratch arrays
    (:func:`clutch_gateway.plant.integrator.workspace`) of the hydraulic and powertrain steps;
    ``still`` the currents at which actuators A and B rest (:func:`_advance_actuator`).
    """
    u = np.zeros(5)
    for k in range(commands.shape[0]):
        ps_a = hydraulics.sensor_pressures(xa)
        ps_b = hydraulics.sensor_pressures(xb)
        w = powertrain.sensor_speeds(y, pp)
        truth[k, 0] = commands[k, 0]
        truth[k, 1] = commands[k, 1]
        for j in range(4):
            truth[k, 2 + j] = ps_a[j]
            truth[k, 6 + j] = ps_b[j]
        for j in range(3):
            truth[k, 10 + j] = w[j]
        u[2] = commands[k, 2]
        u[3] = commands[k, 3]
        u[4] = commands[k, 4]
        for _ in range(_P_SUB):
            _advance_actuator(xa, commands[k, 0], pa, wh, wh_piv, still, 0)
            _advance_actuator(xb, commands[k, 1], pb, wh, wh_piv, still, 1)
            u[0] = hydraulics.pack_force(xa, pa)
            u[1] = hydraulics.pack_force(xb, pb)
            powertrain.advance_into(y, u, pp, powertrain.DEFAULT_STEP, 1, wp, wp_piv)


@njit(cache=True, error_model="numpy")
def _simulate_and_measure(  # type: ignore[no-untyped-def]
    xa,
    xb,
    y,
    commands,
    pa,
    pb,
    pp,
    truth,
    wh,
    wh_piv,
    wp,
    wp_piv,
    still,
    normals,
    noise,
    offset,
    resolution,
    measured,
):
    """:func:`_simulate`, then the sensors' readings of ``truth`` into ``measured``, in one call."""
    _simulate(xa, xb, y, commands, pa, pb, pp, truth, wh, wh_piv, wp, wp_piv, still)
    measure_into(truth, normals, noise, offset, resolution, measured)


@dataclass(frozen=True)
class RigBlock:
    """Output of a block of ticks: times, true and measured channels (SI)."""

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
    ) -> None:
        check_mismatch(mismatch)
        model_rng, noise_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
        self.scenario = scenario
        self.hydraulics_a = params["hydraulics"].perturbed(mismatch, model_rng)
        self.hydraulics_b = params["hydraulics"].perturbed(mismatch, model_rng)
        self.powertrain = params["powertrain"].perturbed(mismatch, model_rng)
        self._pa = hydraulics.pack(self.hydraulics_a)
        self._pb = hydraulics.pack(self.hydraulics_b)
        self._pp = powertrain.pack(self.powertrain)
        self.sensors = SensorModel.from_parameters(params["sensors"], noiseless=noiseless)
        self._noise_rng = noise_rng
        self.faults = faults
        first = scenario.commands(1)[0]
        n_settle = round(SETTLE_TIME / hydraulics.DEFAULT_STEP)
        self._xa = hydraulics.advance(
            hydraulics.initial_state(self._pa), first[0], self._pa, hydraulics.DEFAULT_STEP, n_settle
        )
        self._xb = hydraulics.advance(
            hydraulics.initial_state(self._pb), first[1], self._pb, hydraulics.DEFAULT_STEP, n_settle
        )
        self._y = powertrain.initial_state(self._pp, scenario.vehicle_speed, scenario.gear)
        self._wh, self._wh_piv = workspace(hydraulics.STATE_SCALE.size)
        self._wp, self._wp_piv = workspace(powertrain.STATE_SCALE.size)
        self._still = np.full(2, np.nan)
        self.tick = 0
        # Ticks, times, commands and noise made ahead; row self._next is tick self.tick.
        self._ahead: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] = (
            np.empty(0, dtype=np.int64),
            np.empty(0),
            np.empty((0, len(INPUT_NAMES))),
            np.empty((0, _N_TRUTH)),
        )
        self._next = 0

    @property
    def time(self) -> float:
        """Scenario time of the next tick, s."""
        return self.tick * TICK

    def run(self, n_ticks: int) -> RigBlock:
        """Advance ``n_ticks`` ticks and return what they reported."""
        ticks, times, commands, normals = self._take(n_ticks)
        faults = self.faults
        if faults is not None and faults.has_command_faults:
            faults.on_commands(times, {name: commands[:, j] for j, name in enumerate(INPUT_NAMES)})
        truth = np.empty((n_ticks, _N_TRUTH))
        measured = np.empty((n_ticks, _N_TRUTH))
        sensors = self.sensors
        _simulate_and_measure(
            self._xa,
            self._xb,
            self._y,
            commands,
            self._pa,
            self._pb,
            self._pp,
            truth,
            self._wh,
            self._wh_piv,
            self._wp,
            self._wp_piv,
            self._still,
            normals,
            sensors.noise,
            sensors.offset,
            sensors.resolution,
            measured,
        )
        self.tick += n_ticks
        if faults is not None and faults.has_sensor_faults:
            faults.on_measured(times, measured)
        return RigBlock(ticks, times, commands, truth, measured)

    def _take(self, n_ticks: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Tick indices, times, commands and standard normals of the next ``n_ticks`` ticks.

        They are made :data:`AHEAD_TICKS` (or ``n_ticks``) at a time, so that the live loop's
        one-tick blocks do not pay numpy's per-call overhead for each; all are elementwise
        in the tick (the noise one stream drawn in tick order), so the values do not
        depend on how the ticks are grouped.
        """
        ticks, times, commands, normals = self._ahead
        start = self._next
        if start + n_ticks > len(ticks):
            first = self.tick + len(ticks) - start
            more = max(AHEAD_TICKS, n_ticks - (len(ticks) - start))
            new_ticks = first + np.arange(more)
            self._ahead = ticks, times, commands, normals = (
                np.concatenate((ticks[start:], new_ticks)),
                np.concatenate((times[start:], new_ticks * TICK)),
                np.concatenate((commands[start:], self.scenario.commands(more, first))),
                np.concatenate((normals[start:], self._noise_rng.standard_normal((more, _N_TRUTH)))),
            )
            start = 0
        end = start + n_ticks
        self._next = end
        return ticks[start:end], times[start:end], commands[start:end], normals[start:end]
