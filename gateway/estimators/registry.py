"""The estimators the configuration can name: a lazy table and an entry-point group.

Like python-can's ``can.interfaces.BACKENDS``, the built-in estimators are a table of
names to ``"module:Class"`` (:data:`BUILTIN`), with what the configuration needs to know
before one runs: the clutches it serves, its default rate, its option schema and a
description. Nothing is imported until an estimator is built (:meth:`EstimatorSpec.load`),
so validating a configuration, listing the estimators in ``--help`` or importing the
seam types costs no numba, filterpy or scipy.

Another package adds an estimator without editing this one through the entry-point group
:data:`ENTRY_POINT_GROUP`, naming an :class:`~clutch_gateway.gateway.estimators.base.Estimator`
subclass::

    [project.entry-points."clutch_gateway.estimators"]
    mine = "my_package.estimator:MyEstimator"

Its class attributes ``clutches``, ``default_rate_hz`` and ``option_schema`` and the
first line of its docstring describe it; its module is imported when the registry lists
the estimators. A :class:`Registry` of one's own (tests, tools) is passed to
:func:`~clutch_gateway.gateway.config.load_config` and :class:`~clutch_gateway.gateway.core.GatewayCore`; the
global
table is never changed.

The registry holds only real estimators; the DBC's ``Source`` value ``none`` means that
no estimator produced the frame, not an estimator of its own.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from importlib.metadata import EntryPoint, entry_points
from types import MappingProxyType

from clutch_gateway.gateway.errors import ConfigError
from clutch_gateway.gateway.estimators.base import CLUTCHES, Estimator, EstimatorContext
from clutch_gateway.gateway.estimators.options import (
    ISS_OPTIONS,
    NO_OPTIONS,
    SMO_OPTIONS,
    UKF_OPTIONS,
    OptionsSchema,
)

#: Entry-point group through which other packages register estimators.
ENTRY_POINT_GROUP = "clutch_gateway.estimators"

#: Builds the estimator of one clutch: ``factory(clutch, rate_hz, context)``.
EstimatorFactory = Callable[[str, float, EstimatorContext], Estimator]


@dataclass(frozen=True)
class EstimatorSpec:
    """One estimator the configuration can name.

    Attributes
    ----------
    name : str
        Lower-case identifier, e.g. ``"ukf"`` (what ``--estimator`` and the file say).
    target : str or callable
        ``"module:Class"`` imported by :meth:`load`, or the factory itself.
    clutches : frozenset of str
        The clutches it can serve (an input-shaft-speed observer may serve only B).
    rate_hz : float
        Rate the gateway steps it at, Hz, or at the loop rate if that is lower.
    options : OptionsSchema
        The keys its ``[options.<name>]`` table may have.
    description : str
        One line, shown by ``--help`` and when a name is wrong.

    Raises
    ------
    ValueError
        If ``name`` is not a lower-case identifier, ``clutches`` is not a non-empty
        subset of the rig's, or ``rate_hz`` is not positive.
    """

    name: str
    target: str | EstimatorFactory
    clutches: frozenset[str] = frozenset(CLUTCHES)
    rate_hz: float = 1000.0
    options: OptionsSchema = field(default=NO_OPTIONS)
    description: str = ""

    def __post_init__(self) -> None:
        if not (self.name.isidentifier() and self.name == self.name.lower()):
            raise ValueError(f"estimator name {self.name!r} is not a lower-case identifier")
        if not self.clutches or not self.clutches <= set(CLUTCHES):
            raise ValueError(f"estimator {self.name!r}: clutches must be a non-empty subset of {CLUTCHES}, "
                             f"got {sorted(self.clutches)}")
        if not self.rate_hz > 0:
            raise ValueError(f"estimator {self.name!r}: rate must be positive, got {self.rate_hz!r}")

    def load(self) -> EstimatorFactory:
        """The factory: :attr:`target` itself, or the class it names, imported now.

        Raises
        ------
        ConfigError
            If the module cannot be imported or has no such attribute.
        """
        if not isinstance(self.target, str):
            return self.target
        module, _, attr = self.target.partition(":")
        try:
            factory: EstimatorFactory = getattr(importlib.import_module(module), attr)
        except (ImportError, AttributeError) as err:
            raise ConfigError(f"estimator {self.name!r}: cannot load {self.target}: {err}") from err
        return factory


def _spec(name: str, target: str, clutches: Iterable[str], rate_hz: float, options: OptionsSchema,
          description: str) -> EstimatorSpec:
    return EstimatorSpec(name, target, frozenset(clutches), rate_hz, options, description)


#: The built-in estimators, imported only when built.
BUILTIN: Mapping[str, EstimatorSpec] = MappingProxyType({s.name: s for s in (
    _spec("iss", "clutch_gateway.gateway.estimators.iss:IssEstimator", ("B",), 100.0, ISS_OPTIONS,
          "reduced-order ISS observer of clutch B from turbine and slip speed (Gao et al. 2010)"),
    _spec("model", "clutch_gateway.gateway.estimators.model:ModelEstimator", CLUTCHES, 1000.0, NO_OPTIONS,
          "reduced 4-state actuator model open loop from the solenoid current (no correction)"),
    _spec("smo", "clutch_gateway.gateway.estimators.smo:SmoEstimator", ("B",), 100.0, SMO_OPTIONS,
          "boundary-layer sliding-mode observer of clutch B with filtered equivalent injection"),
    _spec("ukf", "clutch_gateway.gateway.estimators.ukf:UkfEstimator", CLUTCHES, 1000.0, UKF_OPTIONS,
          "UKF on the seed's reduced actuator model, learning fill, kiss point, line pressure"),
    _spec("valve", "clutch_gateway.gateway.estimators.valve:ValveEstimator", CLUTCHES, 100.0, NO_OPTIONS,
          "open-loop first-order valve model from the current (the ISS observer with L = 0)"),
)})


def spec_of_class(name: str, cls: type[Estimator]) -> EstimatorSpec:
    """The spec of an estimator class from its attributes (how an entry point registers).

    Raises
    ------
    ValueError
        If the attributes do not make a valid spec.
    """
    doc = (cls.__doc__ or "").strip()
    return EstimatorSpec(name, cls, frozenset(cls.clutches), float(cls.default_rate_hz),
                         cls.option_schema or NO_OPTIONS, doc.splitlines()[0] if doc else "")


def _from_entry_point(ep: EntryPoint) -> EstimatorSpec:
    where = f"entry point {ep.name} = {ep.value!r}"
    if ep.dist is not None:
        where += f" of {ep.dist.name}"
    try:
        cls = ep.load()
    except Exception as err:
        # Whatever a third-party module raises on import is its problem, stated as one line.
        raise ConfigError(f"estimator {ep.name!r}: cannot load {where}: {err}") from err
    if not (isinstance(cls, type) and issubclass(cls, Estimator)):
        raise ConfigError(f"estimator {ep.name!r}: {where} is not an Estimator subclass")
    try:
        return spec_of_class(ep.name, cls)
    except ValueError as err:
        raise ConfigError(f"{err} ({where})") from err


class Registry:
    """Estimators by name: a table of specs plus, optionally, an entry-point group.

    Parameters
    ----------
    specs : iterable of EstimatorSpec
        The table (:data:`BUILTIN` for the gateway's own).
    group : str or None
        Entry-point group read on each look-up (installed packages can change between
        runs of one process, tests put distributions on ``sys.path``); None: none.

    Raises
    ------
    ValueError
        If two specs have the same name.
    """

    def __init__(self, specs: Iterable[EstimatorSpec] = (), *, group: str | None = None) -> None:
        table: dict[str, EstimatorSpec] = {}
        for spec in specs:
            if spec.name in table:
                raise ValueError(f"estimator {spec.name!r} is listed twice")
            table[spec.name] = spec
        self.table: Mapping[str, EstimatorSpec] = MappingProxyType(table)
        self.group = group

    def with_specs(self, *specs: EstimatorSpec) -> Registry:
        """A new registry with ``specs`` added to this one's table."""
        return Registry([*self.table.values(), *specs], group=self.group)

    def without(self, name: str) -> Registry:
        """A new registry without ``name`` in its table."""
        return Registry([s for s in self.table.values() if s.name != name], group=self.group)

    def _entry_points(self) -> list[EntryPoint]:
        if self.group is None:
            return []
        found = [ep for ep in entry_points(group=self.group) if ep.name not in self.table]
        return sorted(found, key=lambda ep: ep.name)

    def lookup(self, name: str) -> EstimatorSpec | None:
        """The estimator registered under ``name``, or None.

        Raises
        ------
        ConfigError
            If an entry point of that name cannot be loaded or is not an estimator.
        """
        spec = self.table.get(name)
        if spec is not None:
            return spec
        for ep in self._entry_points():
            if ep.name == name:
                return _from_entry_point(ep)
        return None

    def names(self) -> list[str]:
        """Every registered name, sorted, without importing anything."""
        return sorted({*self.table, *(ep.name for ep in self._entry_points())})

    def specs(self) -> Mapping[str, EstimatorSpec]:
        """Name -> spec of every estimator (loads the entry points' classes)."""
        out = dict(self.table)
        for ep in self._entry_points():
            out[ep.name] = _from_entry_point(ep)
        return MappingProxyType(dict(sorted(out.items())))


def default_registry() -> Registry:
    """The built-in table and the estimators installed packages register."""
    return Registry(BUILTIN.values(), group=ENTRY_POINT_GROUP)


def lookup(name: str) -> EstimatorSpec | None:
    """The estimator registered under ``name`` in :func:`default_registry`, or None."""
    return default_registry().lookup(name)


def registered() -> Mapping[str, EstimatorSpec]:
    """Name -> spec of every estimator of :func:`default_registry`."""
    return default_registry().specs()
