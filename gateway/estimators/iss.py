"""Reduced-order ISS clutch-pressure observer of clutch B (source ``ISS``).

Gao, Chen, Zhao and Sanada, "A Reduced-Order Nonlinear Clutch Pressure Observer for
Automatic Transmission", IEEE TCST 18(2) 2010, (16)-(17): with the auxiliary state z,

    P_hat = z + l y,
    dz/dt = (-P_hat + K_v f(u)) / tau_v - l (phi(y, w_e) + g(y) P_hat),

so no measured speed is differentiated and the lookup tables in phi appear in their
original form (:mod:`clutch_gateway.gateway.estimators.driveline_model`). y is the phase's combination
of the measured turbine and output speeds (equivalently the paper's turbine speed and
clutch-B slip, y = [w_t, w_s]); the gain l is designed offline per phase
(:mod:`clutch_gateway.gateway.estimators.iss_design`) for the torque and inertia phases, and before the
shift and after lock-up l = 0, i.e. the pressure comes from the valve model (1c) alone,
as in the paper. The phase is detected from B's current and the speeds
(:mod:`clutch_gateway.gateway.estimators.shift_phase`).

Discretisation: forward Euler at the observer's rate (the paper's 100 Hz by default),
``z_{k+1} = z_k + T_s dz/dt``. At construction the guard ``|1 - T_s (1/tau_v + l g)| < 1``
is checked for each phase's gain over the design polytope at ``T_s = 1 / rate_hz``; a tick
longer than T_s (inputs unusable for a while) is integrated in sub-steps no longer than
T_s, so the guard holds for every step taken. When the phase, and with it l and y,
changes, the tick that sees the change runs on the valve model alone (its speed change
since the previous sample straddles the two phases, and at the inertia phase's start A
still holds part of the torque over it), and z is then re-initialised on that tick's
speeds so that P_hat is continuous. Run it at the speed frames'
period (10 ms): faster, z integrates the predicted speed change between two samples while
l y holds still, and the estimate saw-tooths by l dy (up to 0.05 MPa at 1 kHz).

After lock-up the paper computes the pressure from (1c) alone; here (1c) keeps the
valve model's steady-state error learned while the speeds carried the pressure
(:meth:`SpeedObserver.valve_rate`), because under model mismatch the inertia phase ends
before the window the pressure is judged on, and without it the estimate falls back to the
map's error within tau_v of lock-up. ``carry_offset = false`` gives the paper's behaviour.

Options (``[options.iss]`` of the gateway configuration): ``torque_gain``,
``inertia_gain`` (Pa per rad/s of y) replace the shipped gains; a gain that fails the
guard at the configured rate is a :class:`~clutch_gateway.gateway.errors.ConfigError`;
``carry_offset`` (default true) as above.
"""

from __future__ import annotations

import math
from abc import abstractmethod
from typing import ClassVar

from clutch_gateway.calib.parameters import ParameterSet
from clutch_gateway.gateway.errors import ConfigError
from clutch_gateway.gateway.estimators.base import (
    ClutchInputs,
    Estimator,
    EstimatorContext,
    Source,
    Status,
    StepOutput,
)
from clutch_gateway.gateway.estimators.driveline_model import (
    SPEED_PHASES,
    DrivelineModel,
    Phase,
    SpeedModel,
    default_parameters,
)
from clutch_gateway.gateway.estimators.iss_design import PHASE_KEYS, check_stability, vertices
from clutch_gateway.gateway.estimators.options import ISS_OPTIONS, OptionsSchema
from clutch_gateway.gateway.estimators.shift_phase import PhaseThresholds, ShiftPhaseDetector
from clutch_gateway.gateway.estimators.valve_std import ValveModelStd

#: Largest speed magnitude taken from the bus, rad/s: the DBC's 16383.75 rpm. Finite but
#: absurd readings are clipped to it so that phi (quadratic in w_e) stays finite.
SPEED_LIMIT = 1716.0
#: Largest current taken from the bus, A (the DBC's range of CurrentA/B).
CURRENT_LIMIT = 6.5535
#: Room below 0 and above the gateway's physical pressure range that the observer state
#: may use, Pa: an estimate cannot leave the physical range by more, so the state is held
#: there instead of winding up on inputs the model cannot explain.
STATE_ROOM = 0.5e6


def _std_by_phase(settings: ParameterSet, prefix: str) -> dict[Phase, float]:
    """The std of each phase whose estimate is not the valve model's alone, Pa.

    ``prefix`` names the observer's own calibration of the speed phases (``""`` for the
    ISS observer, ``"smo_large_"`` or ``"smo_small_"`` for the sliding-mode sets).
    """
    return {
        Phase.FILL: settings.scalar("std_fill"),
        Phase.TORQUE: settings.scalar(f"{prefix}std_torque_phase"),
        Phase.INERTIA: settings.scalar(f"{prefix}std_inertia_phase"),
    }


class SpeedObserver(Estimator):
    """What the speed-based observers of clutch B share: inputs, phases, sub-steps, bounds.

    Subclasses implement :meth:`_advance` (one integration step of at most ``1/rate_hz``)
    and :meth:`_enter` (re-initialise on a phase change). Each tick integrates the time
    since the previous one with this tick's inputs held, then reports the estimate.

    Parameters
    ----------
    clutch : str
        ``"B"``: the speed models describe the on-coming clutch of the 1-2 upshift.
    rate_hz : float
        Observer rate; its inverse is the longest integration step.
    context : EstimatorContext
        Pressure range and the ``[options.<name>]`` table, checked against
        :attr:`option_schema`.
    model : DrivelineModel, optional
        Nominal driveline; the shipped ``driveline.toml`` by default.
    settings : ParameterSet, optional
        Observer settings; the shipped ``observers.toml`` by default.
    """

    requires: ClassVar[frozenset[str]] = frozenset(
        {"current", "engine_speed", "turbine_speed", "output_speed"})
    #: Rate the paper discretises at, Hz.
    default_rate_hz: ClassVar[float] = 100.0
    clutches: ClassVar[tuple[str, ...]] = ("B",)
    #: Configuration name of the estimator, for its ``[options.<name>]`` table.
    option_name: ClassVar[str]
    #: The keys of that table (each subclass its own).
    option_schema: ClassVar[OptionsSchema]

    def __init__(self, clutch: str, rate_hz: float, context: EstimatorContext, *,
                 model: DrivelineModel | None = None, settings: ParameterSet | None = None) -> None:
        if clutch != "B":
            raise ConfigError(f"{type(self).__name__} estimates clutch B (the on-coming clutch), "
                              f"not {clutch!r}")
        super().__init__(clutch, rate_hz, context)
        self.model = DrivelineModel.from_parameters() if model is None else model
        self.settings = default_parameters("observers") if settings is None else settings
        self.step_size = 1.0 / rate_hz
        self.detector = ShiftPhaseDetector(PhaseThresholds.from_parameters(self.settings), self.model.i_1)
        self.speed_models: dict[Phase, SpeedModel] = {p: self.model.speed_model(p) for p in SPEED_PHASES}
        self.vertices = {p: vertices(self.model, p, self.settings) for p in SPEED_PHASES}
        self._valve_std = ValveModelStd(self.settings)
        self._low = -STATE_ROOM
        self._high = self.pressure_max + STATE_ROOM
        self.options = self.option_schema.check(self.option_name, context.options)
        self._std = _std_by_phase(self.settings, self.std_prefix())
        self.carry_offset = bool(self.options.get("carry_offset", True))
        self.offset_time_constant = self.settings.scalar("offset_filter_time_constant")
        self.phase = Phase.BEFORE
        self.pressure = math.nan
        self.open_loop = math.nan
        self.offset = 0.0

    def _step(self, inputs: ClutchInputs, dt: float) -> StepOutput:
        u = min(max(inputs.current.value, 0.0), CURRENT_LIMIT)
        w_e, w_t, w_c = (min(max(m.value, -SPEED_LIMIT), SPEED_LIMIT)
                         for m in (inputs.engine_speed, inputs.turbine_speed, inputs.output_speed))
        status = Status.OK
        if not math.isfinite(self.pressure):
            self.pressure = self.open_loop = self.model.valve_target(u)
            self._enter(Phase.BEFORE, w_t, w_c)
        phase = self.detector.update(u, w_t, w_c, dt)
        valve_std = self._valve_std.update(inputs.current.value, dt)
        changed = phase is not self.phase
        if changed:
            # The speeds since the previous sample straddle the change (at the inertia
            # phase's start A still holds part of the torque for some of it): neither
            # phase's speed model explains them, so this tick runs on the valve model
            # alone and the new phase starts from this sample's speeds, below.
            self._enter(None, w_t, w_c)
            self.phase = phase
        if phase in (Phase.BEFORE, Phase.FILL):
            self.offset = 0.0
        before, open_before = self.pressure, self.open_loop
        n = max(1, math.ceil(dt / self.step_size - 1e-9))
        h = dt / n
        learn = phase in SPEED_PHASES and not changed
        for _ in range(n):
            self.open_loop += h * self.model.valve_rate(self.open_loop, u)
            self.pressure = self._advance(u, w_e, w_t, w_c, h)
            if learn:
                weight = min(h / self.offset_time_constant, 1.0)
                self.offset += weight * (self.pressure - self.open_loop - self.offset)
        if changed:
            self._enter(phase, w_t, w_c)
        if not math.isfinite(self.pressure):
            # Only reachable through a model the inputs drove out of its range: restart
            # from the valve model rather than send nothing.
            self.pressure = self.open_loop = self.model.valve_target(u)
            self.offset = 0.0
            self._enter(self.phase, w_t, w_c)
            status = Status.DEGRADED
        if self.phase not in self._std:
            std = self._valve_std.with_lag(valve_std, (self.pressure - before) / dt if dt > 0.0 else 0.0)
        else:
            std = self._std[self.phase]
            if self._valve_std.transient_left > 0.0:
                # The speed phases start from the valve model's estimate: its fill error stays
                # in theirs until the speeds correct it, so the transient's std bounds theirs.
                std = max(std, valve_std)
            if not self.corrected():
                std = max(std, self._valve_std.with_lag(
                    valve_std, (self.open_loop - open_before) / dt if dt > 0.0 else 0.0))
        return StepOutput(self.pressure, std, status)

    def corrected(self) -> bool:
        """Whether the speeds hold the estimate to the phase's calibrated std.

        The ISS observer's error is bounded by its design (the offset bound of
        docs/estimators.md) from the phase's first sample on: always True here.
        """
        return True

    def std_prefix(self) -> str:
        """Prefix of this observer's std parameters of the speed phases (see :func:`_std_by_phase`)."""
        return ""

    def _clip(self, pressure: float) -> float:
        return min(max(pressure, self._low), self._high)

    def valve_rate(self, pressure: float, u: float) -> float:
        """dP/dt of the valve model (1c), after lock-up with the offset learned in the speed phases.

        ``offset`` follows P_hat - P_valve (the estimate minus the open-loop valve model
        from the same current) through a low-pass while the speeds carry the pressure; it is
        the valve model's steady-state error at the shift's operating point (the paper's d_P).
        After lock-up the speeds say nothing more, and (1c) runs with K_v f(u) + offset, so
        the correction is kept instead of decaying back to the map within tau_v.
        """
        shift = self.offset if self.carry_offset and self.phase is Phase.LOCKED else 0.0
        return self.model.valve_rate(pressure - shift, u)

    @abstractmethod
    def _enter(self, phase: Phase | None, w_t: float, w_c: float) -> None:
        """Re-initialise the state for ``phase`` at the speeds given, keeping ``self.pressure``.

        ``None``: no speed model (the valve model alone) whatever the phase, for the tick
        whose speeds straddle a phase change; the speeds are then not used.
        """

    @abstractmethod
    def _advance(self, u: float, w_e: float, w_t: float, w_c: float, h: float) -> float:
        """One integration step of ``h`` s; returns the pressure estimate after it, Pa."""


class IssEstimator(SpeedObserver):
    """The reduced-order ISS observer of Gao et al. (2010), z-form, clutch B only.

    See the module docstring for the equations, options and the stability guard.

    Raises
    ------
    ConfigError
        If a gain fails ``|1 - T_s (1/tau_v + l g)| < 1`` at ``T_s = 1/rate_hz`` on the
        design polytope, or an option is unknown or mistyped.
    """

    source = Source.ISS
    option_name = "iss"
    option_schema: ClassVar[OptionsSchema] = ISS_OPTIONS

    def __init__(self, clutch: str, rate_hz: float, context: EstimatorContext, *,
                 model: DrivelineModel | None = None, settings: ParameterSet | None = None) -> None:
        super().__init__(clutch, rate_hz, context, model=model, settings=settings)
        self.gains: dict[Phase, float] = {p: 0.0 for p in Phase}
        for phase, key in PHASE_KEYS.items():
            gain = float(self.options.get(f"{key}_gain", self.settings.scalar(f"{key}_gain")))
            try:
                check_stability(gain, self.vertices[phase], self.model.valve_time_constant, self.step_size)
            except ValueError as err:
                raise ConfigError(f"iss: {key}-phase gain at {rate_hz:g} Hz: {err}") from err
            self.gains[phase] = gain
        self._z = math.nan
        self._gain = 0.0
        self._ly = 0.0
        self._y: SpeedModel | None = None

    def _output(self, w_t: float, w_c: float) -> float:
        return 0.0 if self._y is None else self._gain * self._y.output(w_t, w_c)

    def _enter(self, phase: Phase | None, w_t: float, w_c: float) -> None:
        self._y = None if phase is None else self.speed_models.get(phase)
        self._gain = 0.0 if phase is None else self.gains[phase]
        self._ly = self._output(w_t, w_c)
        self._z = self.pressure - self._ly

    def _advance(self, u: float, w_e: float, w_t: float, w_c: float, h: float) -> float:
        # Forward Euler of (17): the right-hand side at P_hat_k = z_k + l y_k, the estimate
        # before this step's speeds; they enter through l y_{k+1} below. Evaluating it at
        # z_k + l y_{k+1} instead would bias P_hat by l h g (dy/dt) h l.
        p_hat = self._z + self._ly
        dz = self.valve_rate(p_hat, u)
        if self._y is not None:
            phi, g = self.model.phi_g(self._y, w_e, w_t, w_c)
            dz -= self._gain * (phi + g * p_hat)
        self._ly = self._output(w_t, w_c)
        p_hat = self._clip(self._z + h * dz + self._ly)
        self._z = p_hat - self._ly
        return p_hat

