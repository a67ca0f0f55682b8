"""Clutch-pressure estimators: the seam types and the registry the configuration names them by.

Importing this package imports no estimator: the seam (:mod:`clutch_gateway.gateway.estimators.base`),
the option schemas (:mod:`clutch_gateway.gateway.estimators.options`) and the lazy registry
(:mod:`clutch_gateway.gateway.estimators.registry`) need neither numba, filterpy nor scipy. An
estimator's module is imported when the gateway builds it.
"""

from __future__ import annotations

from clutch_gateway.gateway.estimators.base import (
    CLUTCHES,
    INPUT_NAMES,
    ClutchInputs,
    Estimate,
    Estimator,
    EstimatorContext,
    EstimatorStats,
    InputState,
    Measurement,
    Source,
    Status,
    StepOutput,
)
from clutch_gateway.gateway.estimators.registry import (
    BUILTIN,
    ENTRY_POINT_GROUP,
    EstimatorFactory,
    EstimatorSpec,
    Registry,
    default_registry,
    lookup,
    registered,
)

__all__ = [
    "BUILTIN",
    "CLUTCHES",
    "ENTRY_POINT_GROUP",
    "INPUT_NAMES",
    "ClutchInputs",
    "Estimate",
    "Estimator",
    "EstimatorContext",
    "EstimatorFactory",
    "EstimatorSpec",
    "EstimatorStats",
    "InputState",
    "Measurement",
    "Registry",
    "Source",
    "Status",
    "StepOutput",
    "default_registry",
    "lookup",
    "registered",
]
