"""Open-loop model estimator (source ``MODEL``): the baseline the UKF must beat.

The reduced 4-state actuator model of :mod:`clutch_gateway.gateway.estimators.actuator_model` (seed
paper: SAGE *Advances in Mechanical Engineering*, 2024, DOI 10.1177/16878132241278409,
"Model reduction of the hydraulic system") run from the measured solenoid current i
alone, with the nominal calibration and no correction: what a TCU without the PS4
feedback would believe the clutch pressure p_c to be.

The std it reports is what such a TCU can know of its model's error from the model's own
inputs and state, never from a measurement: wider for a while after the current crosses the
solenoid's dead band (the fill, whose kiss the rig makes some milliseconds off the model's,
and the release), plus the rig's lag behind the model times how fast the model's pressure
moves (:class:`~clutch_gateway.gateway.estimators.valve_std.ValveModelStd` with
:data:`~clutch_gateway.gateway.estimators.valve_std.MODEL_STD_NAMES`, values in
``gateway/params/actuator.toml``).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from clutch_gateway.calib.parameters import ParameterSet
from clutch_gateway.gateway.estimators.actuator_model import (
    CLUTCH,
    ActuatorModel,
    default_parameters,
    rest_state,
)
from clutch_gateway.gateway.estimators.base import (
    ClutchInputs,
    Estimator,
    EstimatorContext,
    Source,
    StepOutput,
)
from clutch_gateway.gateway.estimators.options import NO_OPTIONS, OptionsSchema
from clutch_gateway.gateway.estimators.valve_std import MODEL_STD_NAMES, ValveModelStd


class ModelEstimator(Estimator):
    """Open-loop reduced model of one clutch, started at rest (zero current, all at tank).

    Each tick advances the model over ``dt`` with the previous tick's current (the rig
    applies a command over the millisecond after it reports it). Without a measurement
    there is no covariance to report: the std is the calibrated model error of
    :class:`~clutch_gateway.gateway.estimators.valve_std.ValveModelStd` on this tick's
    current and the model's rate over the tick (module docstring).

    Parameters
    ----------
    clutch, rate_hz, context
        As :class:`~clutch_gateway.gateway.estimators.base.Estimator`; ``[options.model]`` takes no keys.
    actuator : ParameterSet, optional
        The actuator calibration; ``gateway/params/actuator.toml`` when omitted.
    """

    source: ClassVar[Source] = Source.MODEL
    requires: ClassVar[frozenset[str]] = frozenset({"current"})
    #: Rate the gateway steps this estimator at, Hz, or at the loop rate if that is lower.
    default_rate_hz: ClassVar[float] = 1000.0
    #: Std the UKF's open-loop fallback reports, Pa: the open-loop RMS error on the seed's
    #: step at exact parameters (docs/estimators.md, UKF results). That fallback is a
    #: degraded state its Status and Source flag; this estimator reports its own std.
    model_std: ClassVar[float] = 4.0e4
    option_schema: ClassVar[OptionsSchema | None] = NO_OPTIONS

    def __init__(self, clutch: str, rate_hz: float, context: EstimatorContext, *,
                 actuator: ParameterSet | None = None) -> None:
        super().__init__(clutch, rate_hz, context)
        NO_OPTIONS.check("model", context.options)
        params = actuator or default_parameters("actuator")
        self.model = ActuatorModel(params, self.pressure_max)
        self.std_model = ValveModelStd(params, MODEL_STD_NAMES)
        self.state = rest_state()[np.newaxis, :]
        self._previous_current: float | None = None

    def _step(self, inputs: ClutchInputs, dt: float) -> StepOutput:
        current = inputs.current.value
        held = current if self._previous_current is None else self._previous_current
        self._previous_current = current
        before = float(self.state[0, CLUTCH])
        self.state = self.model.propagate(self.state, held, dt)
        pressure = float(self.state[0, CLUTCH])
        base = self.std_model.update(current, dt)
        rate = (pressure - before) / dt if dt > 0.0 else 0.0
        return StepOutput(pressure, self.std_model.with_lag(base, rate))

