"""Clutch-pressure estimators and the registry the configuration names them by.

An estimator module registers itself with :func:`register`: a name (what
``--estimator`` and the config file say), a factory ``(clutch, rate_hz, config) ->
Estimator`` (the class itself, when its constructor has that signature) and the
clutches it can serve. The gateway validates its configuration against this registry at
start-up, so an unknown name or an estimator asked for a clutch it cannot serve is a
:class:`~gateway.errors.ConfigError` before any frame is sent.

The registry holds only real estimators; the DBC's ``Source`` value ``none`` means that
no estimator produced the frame, not an estimator of its own.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING

from gateway.estimators.base import (
    CLUTCHES,
    INPUT_NAMES,
    ClutchInputs,
    Estimate,
    Estimator,
    EstimatorStats,
    InputState,
    Measurement,
    Source,
    Status,
    StepOutput,
)

if TYPE_CHECKING:
    from gateway.config import GatewayConfig

__all__ = [
    "CLUTCHES",
    "INPUT_NAMES",
    "ClutchInputs",
    "Estimate",
    "Estimator",
    "EstimatorFactory",
    "EstimatorSpec",
    "EstimatorStats",
    "InputState",
    "Measurement",
    "Source",
    "Status",
    "StepOutput",
    "lookup",
    "register",
    "registered",
    "unregister",
]

#: Builds the estimator of one clutch: ``factory(clutch, rate_hz, config)``.
EstimatorFactory = Callable[[str, float, "GatewayConfig"], Estimator]


@dataclass(frozen=True)
class EstimatorSpec:
    """A registered estimator: its name, factory, the clutches it serves, a one-line description."""

    name: str
    factory: EstimatorFactory
    clutches: frozenset[str]
    description: str


_REGISTRY: dict[str, EstimatorSpec] = {}


def register(
    name: str, factory: EstimatorFactory, *, clutches: Iterable[str] = CLUTCHES, description: str = ""
) -> EstimatorSpec:
    """Make an estimator available under ``name``.

    Parameters
    ----------
    name : str
        Lower-case identifier, e.g. ``"ukf"``.
    factory : callable
        ``factory(clutch, rate_hz, config) -> Estimator``.
    clutches : iterable of str
        The clutches it can serve (an input-shaft-speed observer may serve only B).
    description : str
        Shown by the CLI when a name is wrong.

    Raises
    ------
    ValueError
        If ``name`` is taken, not a lower-case identifier, or ``clutches`` names a clutch
        the rig does not have.
    """
    if not (name.isidentifier() and name == name.lower()):
        raise ValueError(f"estimator name {name!r} is not a lower-case identifier")
    if name in _REGISTRY:
        raise ValueError(f"estimator {name!r} is already registered")
    served = frozenset(clutches)
    if not served or not served <= set(CLUTCHES):
        raise ValueError(
            f"estimator {name!r}: clutches must be a non-empty subset of {CLUTCHES}, got {sorted(served)}"
        )
    spec = EstimatorSpec(name, factory, served, description)
    _REGISTRY[name] = spec
    return spec


def unregister(name: str) -> None:
    """Remove ``name`` from the registry.

    Raises
    ------
    KeyError
        If nothing is registered under ``name``.
    """
    del _REGISTRY[name]


def lookup(name: str) -> EstimatorSpec | None:
    """The estimator registered under ``name``, or None."""
    return _REGISTRY.get(name)


def registered() -> Mapping[str, EstimatorSpec]:
    """A read-only view of the registry, name -> spec."""
    return MappingProxyType(_REGISTRY)


# The built-in estimators register themselves on import; imported last, once the
# registry above exists, so that their modules can import it.
from gateway.estimators import iss, model, smo, ukf, valve  # noqa: E402, F401
