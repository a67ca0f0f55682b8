"""Open-loop model estimator (source ``MODEL``): the baseline the UKF must beat.

The reduced 4-state actuator model of :mod:`clutch_gateway.gateway.estimators.actuator_model` (seed
paper: SAGE *Advances in Mechanical Engineering*, 2024, DOI 10.1177/16878132241278409,
"Model reduction of the hydraulic system") run from the measured solenoid current i
alone, with the nominal calibration and no correction: what a TCU without the PS4
feedback would believe the clutch pressure p_c to be.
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


class ModelEstimator(Estimator):
    """Open-loop reduced model of one clutch, started at rest (zero current, all at tank).

    Each tick advances the model over ``dt`` with the previous tick's current (the rig
    applies a command over the millisecond after it reports it). Without a measurement
    there is no covariance to report: the std is the configured ``model_std``.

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
    #: Reported standard deviation, Pa: the open-loop RMS error on the seed's step at
    #: exact parameters (docs/estimators.md, UKF results), a model cannot know its own.
    model_std: ClassVar[float] = 4.0e4
    option_schema: ClassVar[OptionsSchema | None] = NO_OPTIONS

    def __init__(self, clutch: str, rate_hz: float, context: EstimatorContext, *,
                 actuator: ParameterSet | None = None) -> None:
        super().__init__(clutch, rate_hz, context)
        NO_OPTIONS.check("model", context.options)
        self.model = ActuatorModel(actuator or default_parameters("actuator"), self.pressure_max)
        self.state = rest_state()[np.newaxis, :]
        self._previous_current: float | None = None

    def _step(self, inputs: ClutchInputs, dt: float) -> StepOutput:
        current = inputs.current.value
        held = current if self._previous_current is None else self._previous_current
        self._previous_current = current
        self.state = self.model.propagate(self.state, held, dt)
        return StepOutput(float(self.state[0, CLUTCH]), self.model_std)

