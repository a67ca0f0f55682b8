"""The valve-model clutch-pressure estimator (source ``VALVE``): the ISS observer with l = 0.

Gao, Chen, Zhao and Sanada, "A Reduced-Order Nonlinear Clutch Pressure Observer for
Automatic Transmission", IEEE TCST 18(2) 2010, compare their observer with its gain set to
zero, which leaves the "simplified control valve dynamics" (1c)

    dP_B/dt = (-P_B + K_v f(u)) / tau_v

driven by the measured valve current u alone: the open-loop model a TCU has without speed
feedback (the paper reports 35 % lower peak and 31 % lower mean error with the gain). With
l = 0 the z-form of :class:`~clutch_gateway.gateway.estimators.iss.IssEstimator` is exactly this, so the
estimator shares its valve model (:meth:`DrivelineModel.valve_rate`) and discretisation
(forward Euler, sub-steps no longer than ``1/rate_hz``; stable while T_s < 2 tau_v).

It needs only the current, so it serves both clutches: the static map and tau_v of
``gateway/params/driveline.toml`` were identified on the rig's nominal actuator, and
clutches A and B share that actuator design.
"""

from __future__ import annotations

import math
from typing import ClassVar

from clutch_gateway.calib.parameters import ParameterSet
from clutch_gateway.gateway.errors import ConfigError
from clutch_gateway.gateway.estimators.base import (
    ClutchInputs,
    Estimator,
    EstimatorContext,
    Source,
    StepOutput,
)
from clutch_gateway.gateway.estimators.driveline_model import DrivelineModel, default_parameters
from clutch_gateway.gateway.estimators.iss import CURRENT_LIMIT
from clutch_gateway.gateway.estimators.options import NO_OPTIONS, OptionsSchema
from clutch_gateway.gateway.estimators.valve_std import ValveModelStd


class ValveEstimator(Estimator):
    """Open-loop first-order valve model (1c) of Gao et al. (2010), the paper's l = 0 baseline.

    Parameters
    ----------
    clutch : str
        ``"A"`` or ``"B"``.
    rate_hz : float
        Estimator rate; its inverse is the longest Euler step.
    context : EstimatorContext
        Pressure range and options (``[options.valve]`` takes no keys).
    model : DrivelineModel, optional
        Nominal model with the valve map; the shipped one by default.
    settings : ParameterSet, optional
        Observer settings (the reported std, :class:`ValveModelStd`); the shipped
        ``observers.toml`` by default.

    Raises
    ------
    ConfigError
        If ``T_s = 1/rate_hz`` is not below ``2 tau_v`` (Euler would be unstable), or an
        option is given.
    """

    source = Source.VALVE
    requires: ClassVar[frozenset[str]] = frozenset({"current"})
    #: Rate the paper discretises at, Hz.
    default_rate_hz: ClassVar[float] = 100.0
    option_schema: ClassVar[OptionsSchema | None] = NO_OPTIONS

    def __init__(self, clutch: str, rate_hz: float, context: EstimatorContext, *,
                 model: DrivelineModel | None = None, settings: ParameterSet | None = None) -> None:
        super().__init__(clutch, rate_hz, context)
        NO_OPTIONS.check("valve", context.options)
        self.model = DrivelineModel.from_parameters() if model is None else model
        settings = default_parameters("observers") if settings is None else settings
        self.step_size = 1.0 / rate_hz
        if not abs(1.0 - self.step_size / self.model.valve_time_constant) < 1.0:
            raise ConfigError(f"valve: {rate_hz:g} Hz is too slow for tau_v = "
                              f"{self.model.valve_time_constant:g} s (forward Euler needs T_s < 2 tau_v)")
        self.std_model = ValveModelStd(settings)
        self.pressure = math.nan

    def _step(self, inputs: ClutchInputs, dt: float) -> StepOutput:
        u = min(max(inputs.current.value, 0.0), CURRENT_LIMIT)
        if not math.isfinite(self.pressure):
            self.pressure = self.model.valve_target(u)
        before = self.pressure
        n = max(1, math.ceil(dt / self.step_size - 1e-9))
        for _ in range(n):
            self.pressure += dt / n * self.model.valve_rate(self.pressure, u)
        base = self.std_model.update(inputs.current.value, dt)
        rate = (self.pressure - before) / dt if dt > 0.0 else 0.0
        return StepOutput(self.pressure, self.std_model.with_lag(base, rate))

