"""The clutch-pressure tracking controller of the TCU: feedforward plus PI feedback on the estimate.

Per clutch, at the gateway's tick (1 kHz), with ``p*`` the trajectory's target and ``p^``
the *estimated* clutch pressure (``TCU_EstimateA/B``; never PS3, which a production TCU
does not have)::

    e    = p* - p^
    u    = i_ff(p*) + K_p e + I                       (A)
    i    = clamp(u, i_min, i_max)
    I   += K_p / T_i * dt * e   unless that drives u further past a limit it is at (anti-windup)
    |I| <= I_max

``i_ff`` inverts the nominal static map of ``gateway/params/actuator.toml``
(:class:`StaticMap`); the gains come from lambda (IMC) tuning of a first-order plus dead
time model on that map's gain and the solenoid lag (:func:`design`, ``docs/control.md``).

States (``TCU_SolenoidCommand.ControlStateA/B``):

* ``off``: no target (before the trajectory, after it, a clutch it does not name) or a
  target of 0 Pa (vent): 0 A, the integrator reset.
* ``active``: the law above, on an estimate whose status is ``ok``.
* ``hold``: the estimate is not ``ok`` (``init``, ``degraded``, ``invalid``): the
  controller does not act on it. It commands the feedforward plus the integral frozen at
  its last value (the static-map correction it had learned, so that the return to
  ``active`` is bumpless), no proportional action.

Time is the tick's ``now``; the trajectory's 0 is the first tick's, and tick ``k`` takes
the target at ``k / rate``. The target is followed segment by segment (the time only
moves on), so a tick costs a few float operations per clutch and nothing is tabulated: a
trajectory of an hour takes no more memory than one of a second.
"""

from __future__ import annotations

import bisect
import enum
import math
from array import array
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from clutch_gateway.calib.parameters import ParameterSet, packaged_parameters
from clutch_gateway.gateway.control.trajectory import Trajectory
from clutch_gateway.gateway.errors import ConfigError
from clutch_gateway.gateway.estimators.base import CLUTCHES, Estimate, Status

#: The command message and its data signals, in the DBC's order (checked by the core).
COMMAND_MESSAGE = "TCU_SolenoidCommand"
COMMAND_SIGNALS: tuple[str, ...] = ("ControlStateA", "ControlStateB", "CurrentCmdA", "CurrentCmdB")
#: Model of ``gateway/params/control.toml``.
CONTROL_MODEL = "control"

_OK = Status.OK


class ControlState(enum.IntEnum):
    """State of one clutch's controller: the DBC's ``ControlStateA/B`` value table."""

    OFF = 0
    ACTIVE = 1
    HOLD = 2


_OFF, _ACTIVE, _HOLD = ControlState.OFF, ControlState.ACTIVE, ControlState.HOLD


def control_parameters() -> ParameterSet:
    """The shipped ``gateway/params/control.toml``."""
    return packaged_parameters("clutch_gateway.gateway", CONTROL_MODEL, (CONTROL_MODEL,))


class StaticMap:
    """The nominal static map current -> clutch pressure of the TCU's actuator calibration, and its inverse.

    At rest no oil flows, so the clutch pressure is the valve's output pressure and the
    quasi-static spool sits inside its overlap: ``p A_f = f(i) A_p - F_0`` (the spring
    force at the centred spool; docs/control.md), between 0 and the line pressure, with
    ``f`` the solenoid map (linear between its breakpoints).

    Parameters
    ----------
    actuator : ParameterSet
        The ``actuator`` parameters (``gateway/params/actuator.toml``).

    Raises
    ------
    ConfigError
        If the solenoid map does not rise strictly over the part the valve regulates on.
    """

    def __init__(self, actuator: ParameterSet) -> None:
        current = actuator.table("solenoid_map_current")
        pilot = actuator.table("solenoid_map_pressure")
        self.pilot_area = actuator.scalar("pilot_area")
        self.feedback_area = actuator.scalar("feedback_area")
        self.preload = actuator.scalar("spool_spring_preload")
        self.line_pressure = actuator.scalar("line_pressure")
        # The rising part of f: from the last breakpoint at the lowest pilot pressure to the
        # first at the highest.
        lo = int(np.flatnonzero(pilot == pilot.min())[-1])
        hi = int(np.flatnonzero(pilot == pilot.max())[0])
        if hi <= lo or np.any(np.diff(pilot[lo : hi + 1]) <= 0):
            raise ConfigError(f"{actuator.origin}: the solenoid map must rise strictly between its flat ends")
        self._current = current[lo : hi + 1]
        clutch = (pilot[lo : hi + 1] * self.pilot_area - self.preload) / self.feedback_area
        self._pressure = clutch
        self._current_list: list[float] = self._current.tolist()
        self._pressure_list: list[float] = clutch.tolist()
        #: Steepest slope of the map, Pa/A: the static gain the gains are designed on.
        self.gain = float(np.max(np.diff(clutch) / np.diff(self._current)))

    def pressure(self, current: NDArray[np.float64]) -> NDArray[np.float64]:
        """Static clutch pressure (Pa) at ``current`` (A)."""
        p = np.interp(current, self._current, self._pressure)
        return np.asarray(np.clip(p, 0.0, self.line_pressure))

    def current(self, pressure: NDArray[np.float64]) -> NDArray[np.float64]:
        """Feedforward current (A) for ``pressure`` (Pa): the inverse map, held at its ends."""
        p = np.clip(pressure, 0.0, self.line_pressure)
        return np.asarray(np.interp(p, self._pressure, self._current))

    def segment_of(self, pressure: float) -> tuple[float, float, float, float]:
        """The piece of the inverse map that holds ``pressure`` (Pa): ``(p0, p1, i0, di/dp)``.

        :meth:`current` is ``i0 + (p - p0) di/dp`` for ``p0 <= p < p1`` (A); outside the
        map's ends the piece is flat.
        """
        xs, ys = self._pressure_list, self._current_list
        # Held at 0 and at the line pressure, as :meth:`current` clamps them.
        lo, hi = max(xs[0], 0.0), min(xs[-1], self.line_pressure)
        if pressure < lo:
            return (-math.inf, lo, float(self.current(np.array(lo))), 0.0)
        if pressure >= hi:
            return (hi, math.inf, float(self.current(np.array(hi))), 0.0)
        j = bisect.bisect_right(xs, pressure)
        slope = (ys[j] - ys[j - 1]) / (xs[j] - xs[j - 1])
        p0 = max(xs[j - 1], lo)
        return (p0, min(xs[j], hi), ys[j - 1] + (p0 - xs[j - 1]) * slope, slope)


@dataclass(frozen=True)
class ControlDesign:
    """The controller's gains and limits, and what they were designed from.

    Attributes
    ----------
    static_gain : float
        K, Pa/A: the steepest slope of the nominal static map.
    time_constant : float
        tau, s: the solenoid lag of the actuator calibration.
    closed_loop_time_constant, loop_delay : float
        lambda and theta of the design, s.
    kp : float
        K_p = tau / (K (lambda + theta)), A/Pa.
    ti : float
        T_i = tau, s.
    current_min, current_max : float
        Current limits, A.
    integral_limit : float
        Largest |I|, A.
    """

    static_gain: float
    time_constant: float
    closed_loop_time_constant: float
    loop_delay: float
    kp: float
    ti: float
    current_min: float
    current_max: float
    integral_limit: float


def design(static_map: StaticMap, actuator: ParameterSet, control: ParameterSet) -> ControlDesign:
    """Lambda (IMC) tuning of a PI controller on the nominal actuator (docs/control.md).

    Raises
    ------
    ConfigError
        If the current limits are inverted.
    """
    tau = actuator.scalar("solenoid_time_constant")
    lam = control.scalar("closed_loop_time_constant")
    theta = control.scalar("loop_delay")
    lo, hi = control.scalar("current_min"), control.scalar("current_max")
    if not lo < hi:
        raise ConfigError(f"{control.origin}: current_min {lo:g} A must be below current_max {hi:g} A")
    kp = tau / (static_map.gain * (lam + theta))
    return ControlDesign(static_map.gain, tau, lam, theta, kp, tau, lo, hi, control.scalar("integral_limit"))


@dataclass
class _Clutch:
    """One clutch's target breakpoints (None: not in the trajectory), the piece it is on, its state.

    ``[start, end)`` is the window of trajectory time where the target is
    ``p0 + (tt - t0) * slope`` (a segment, or NaN before and after); ``[ff_lo, ff_hi)``
    the window of pressure where the feedforward is ``i0 + (p - ff_p0) * ff_slope``. A
    tick inside both, nearly every one, costs a few float operations.
    """

    t: tuple[float, ...] | None
    p: tuple[float, ...]
    integral: float = 0.0
    state: ControlState = ControlState.OFF
    current: float = 0.0
    last_target: float = math.nan
    start: float = math.inf
    end: float = -math.inf
    t0: float = 0.0
    p0: float = math.nan
    slope: float = 0.0
    ff_lo: float = math.inf
    ff_hi: float = -math.inf
    ff_p0: float = 0.0
    i0: float = 0.0
    ff_slope: float = 0.0

    def locate(self, tt: float) -> float:
        """Move to the piece of the target that holds ``tt`` (s) and return the target there, Pa.

        Right-continuous at a step (a time given twice); NaN outside the trajectory.
        """
        t, p = self.t, self.p
        if t is None:
            self.start, self.end, self.p0, self.slope = -math.inf, math.inf, math.nan, 0.0
        elif tt < 0.0:
            self.start, self.end, self.p0, self.slope = -math.inf, 0.0, math.nan, 0.0
        elif tt > t[-1]:
            # The last breakpoint itself belongs to the trajectory: the window opens after it.
            self.start, self.end, self.p0, self.slope = (
                math.nextafter(t[-1], math.inf),
                math.inf,
                math.nan,
                0.0,
            )
        else:
            j = bisect.bisect_right(t, tt) - 1
            if j == len(t) - 1:
                # At the last breakpoint: its value, for this instant only.
                self.start, self.end, self.t0, self.p0, self.slope = tt, tt, tt, p[j], 0.0
                return p[j]
            self.start, self.end, self.t0, self.p0 = t[j], t[j + 1], t[j], p[j]
            self.slope = (p[j + 1] - p[j]) / (t[j + 1] - t[j])
        return self.p0 + (tt - self.t0) * self.slope

    def feedforward(self, target: float, static_map: StaticMap) -> float:
        """Move to the piece of the inverse map that holds ``target`` (Pa); its current, A."""
        self.ff_lo, self.ff_hi, self.i0, self.ff_slope = static_map.segment_of(target)
        self.ff_p0 = self.ff_lo if math.isfinite(self.ff_lo) else 0.0
        return self.i0 + (target - self.ff_p0) * self.ff_slope


class ControlHistory:
    """What the controller did at each step, per clutch (for reports and tests).

    Attributes
    ----------
    time : array of float
        Step times, s (the core's ``now``).
    target, current, integral : mapping of arrays
        Clutch -> target (Pa, NaN when off), commanded current (A), integral term (A).
    state : mapping of arrays
        Clutch -> :class:`ControlState` value.
    """

    def __init__(self, clutches: Sequence[str]) -> None:
        self.time: array[float] = array("d")
        self.target = {c: array("d") for c in clutches}
        self.current = {c: array("d") for c in clutches}
        self.integral = {c: array("d") for c in clutches}
        self.state = {c: array("b") for c in clutches}

    def arrays(self, clutch: str) -> dict[str, NDArray[np.float64]]:
        """The columns of ``clutch`` as numpy arrays (time, target, current, integral, state)."""
        return {
            "time": np.frombuffer(self.time, dtype=np.float64),
            "target": np.frombuffer(self.target[clutch], dtype=np.float64),
            "current": np.frombuffer(self.current[clutch], dtype=np.float64),
            "integral": np.frombuffer(self.integral[clutch], dtype=np.float64),
            "state": np.frombuffer(self.state[clutch], dtype=np.int8).astype(np.float64),
        }


class PressureController:
    """Tracks a trajectory on both clutches, one :meth:`step` per gateway tick.

    Parameters
    ----------
    trajectory : Trajectory
        The targets.
    rate_hz : float
        The gateway's tick rate, Hz (the tables' step).
    gains : ControlDesign
        Gains and limits (:func:`design`).
    static_map : StaticMap
        The feedforward's map.
    keep_history : bool
        Record every step in :attr:`history`.
    """

    def __init__(
        self,
        trajectory: Trajectory,
        rate_hz: float,
        gains: ControlDesign,
        static_map: StaticMap,
        *,
        keep_history: bool = False,
    ) -> None:
        self.trajectory = trajectory
        self.rate_hz = rate_hz
        self.gains = gains
        self.dt = 1.0 / rate_hz
        self.static_map = static_map
        self._clutches: dict[str, _Clutch] = {}
        for c in CLUTCHES:
            profile = trajectory.clutches.get(c)
            self._clutches[c] = (
                _Clutch(profile.t, profile.pressure) if profile is not None else _Clutch(None, ())
            )
        self._t0: float | None = None
        self._ki_dt = gains.kp / gains.ti * self.dt
        self.history = ControlHistory(CLUTCHES) if keep_history else None

    def command(self, clutch: str) -> tuple[ControlState, float, float]:
        """(state, current in A, target in Pa or NaN) of ``clutch`` at the last step."""
        s = self._clutches[clutch]
        return s.state, s.current, s.last_target

    def step(self, now: float, estimates: Mapping[str, Estimate]) -> tuple[float, float, float, float]:
        """One tick at ``now`` (s) on the latest estimates.

        Returns the frame's values in :data:`COMMAND_SIGNALS` order (states, currents in A).
        """
        if self._t0 is None:
            self._t0 = now
        # The tick's own time on the trajectory, k / rate: the same in a replay of the capture.
        tt = round((now - self._t0) * self.rate_hz) / self.rate_hz
        g = self.gains
        lo, hi, kp, ki_dt, limit = g.current_min, g.current_max, g.kp, self._ki_dt, g.integral_limit
        static_map = self.static_map
        for clutch, s in self._clutches.items():
            target = s.p0 + (tt - s.t0) * s.slope if s.start <= tt < s.end else s.locate(tt)
            if not target > 0.0:
                # No target, or 0 Pa (vent): off.
                s.last_target = math.nan
                s.state, s.current, s.integral = _OFF, 0.0, 0.0
                continue
            s.last_target = target
            if s.ff_lo <= target < s.ff_hi:
                ff = s.i0 + (target - s.ff_p0) * s.ff_slope
            else:
                ff = s.feedforward(target, static_map)
            ff = lo if ff < lo else hi if ff > hi else ff
            est = estimates.get(clutch)
            if est is None or est.status is not _OK or not math.isfinite(est.pressure):
                # Not acting on an estimate that is not ok: feedforward and the frozen integral.
                u = ff + s.integral
                s.state = _HOLD
            else:
                e = target - est.pressure
                p_part = ff + kp * e
                integral = min(max(s.integral + ki_dt * e, -limit), limit)
                u = p_part + integral
                # Conditional integration: no integrating further into a limit the output is at.
                if not ((u > hi and e > 0.0) or (u < lo and e < 0.0)):
                    s.integral = integral
                u = p_part + s.integral
                s.state = _ACTIVE
            s.current = lo if u < lo else hi if u > hi else u
        a, b = self._clutches["A"], self._clutches["B"]
        h = self.history
        if h is not None:
            h.time.append(now)
            for clutch, s in self._clutches.items():
                h.target[clutch].append(s.last_target)
                h.current[clutch].append(s.current)
                h.integral[clutch].append(s.integral)
                h.state[clutch].append(int(s.state))
        return (float(a.state), float(b.state), a.current, b.current)


def build_controller(
    trajectory: Trajectory,
    rate_hz: float,
    *,
    actuator: ParameterSet | None = None,
    control: ParameterSet | None = None,
    keep_history: bool = False,
) -> PressureController:
    """The controller of ``trajectory`` designed on the shipped (or given) calibration."""
    from clutch_gateway.gateway.estimators.actuator_model import default_parameters

    actuator = actuator if actuator is not None else default_parameters("actuator")
    control = control if control is not None else control_parameters()
    static_map = StaticMap(actuator)
    return PressureController(
        trajectory, rate_hz, design(static_map, actuator, control), static_map, keep_history=keep_history
    )
