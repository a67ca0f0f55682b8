"""Schemas of the estimators' option tables (``[options.<name>]`` of the configuration).

The registry holds one schema per estimator, so that the configuration checks every
option table at start-up, whether or not its estimator runs, without importing the
estimator (and its numba, filterpy or scipy). An estimator checks its own table against
the same schema when it is built from an :class:`~clutch_gateway.gateway.estimators.base.EstimatorContext`
by hand.

Two kinds: :class:`OptionTable`, a fixed set of keys with a type each (and the strings
a key accepts), and :class:`ParameterOptions`, the scalar parameters of a shipped
parameter file, whose ranges the file gives.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Protocol

from clutch_gateway.calib.parameters import ParameterError, ParameterSet, packaged_parameters
from clutch_gateway.gateway.errors import ConfigError
from clutch_gateway.gateway.estimators.base import Scalar

#: The type an option's value must have.
OptionType = type[float] | type[str] | type[bool]


class OptionsSchema(Protocol):
    """What the registry needs of an estimator's option schema."""

    def check(self, name: str, table: Mapping[str, object]) -> dict[str, Scalar]:
        """``table`` with its values in their types; ConfigError naming the key if one is wrong."""
        ...

    def keys(self) -> tuple[str, ...]:
        """The keys a table may have."""
        ...


@dataclass(frozen=True)
class OptionTable:
    """A fixed set of option keys, each with a type; a string key may list its choices.

    Parameters
    ----------
    types : mapping
        Key -> ``float``, ``str`` or ``bool``. Empty: the estimator takes no options.
    choices : mapping
        Key of a ``str`` option -> the values it accepts.
    """

    types: Mapping[str, OptionType] = field(default_factory=lambda: MappingProxyType({}))
    choices: Mapping[str, tuple[str, ...]] = field(default_factory=lambda: MappingProxyType({}))

    def keys(self) -> tuple[str, ...]:
        """The keys, sorted."""
        return tuple(sorted(self.types))

    def check(self, name: str, table: Mapping[str, object]) -> dict[str, Scalar]:
        """Check ``table`` (the ``[options.<name>]`` of estimator ``name``).

        Raises
        ------
        ConfigError
            If a key is unknown, its value of the wrong type or not one of its choices.
        """
        out: dict[str, Scalar] = {}
        for key, value in table.items():
            kind = self.types.get(key)
            if kind is None:
                known = ", ".join(self.keys()) or "none"
                raise ConfigError(f"options.{name}: unknown key {key!r} (known: {known})")
            if kind is float and isinstance(value, int | float) and not isinstance(value, bool):
                out[key] = float(value)
            elif (kind is str and isinstance(value, str)) or (kind is bool and isinstance(value, bool)):
                out[key] = value
            else:
                raise ConfigError(f"options.{name}.{key}: expected a {kind.__name__}, got {value!r}")
            allowed = self.choices.get(key)
            if allowed is not None and value not in allowed:
                raise ConfigError(f"options.{name}.{key}: {value!r} is not one of {', '.join(allowed)}")
        return out


@dataclass(frozen=True)
class ParameterOptions:
    """Options that override scalar parameters of a shipped parameter file.

    Parameters
    ----------
    package, model : str
        ``<package>/params/<model>.toml``, e.g. ``("clutch_gateway.gateway", "ukf")``.
    """

    package: str
    model: str

    def defaults(self) -> ParameterSet:
        """The shipped parameters."""
        return packaged_parameters(self.package, self.model, (self.model,))

    def keys(self) -> tuple[str, ...]:
        """The parameter names, in the file's order."""
        return tuple(self.defaults().parameters)

    def parameters(self, name: str, table: Mapping[str, object]) -> ParameterSet:
        """The shipped parameters with the values of ``table`` replacing their own.

        Raises
        ------
        ConfigError
            If a key is not a parameter of the file, not a number, or outside the
            parameter's range.
        """
        shipped = self.defaults()
        values: dict[str, float] = {}
        for key, raw in table.items():
            if key not in shipped:
                known = ", ".join(shipped.parameters)
                raise ConfigError(f"options.{name}: unknown option {key!r} (known: {known})")
            if isinstance(raw, bool) or not isinstance(raw, int | float):
                raise ConfigError(f"options.{name}.{key}: expected a number, got {raw!r}")
            values[key] = float(raw)
        try:
            return shipped.with_values(**values)
        except ParameterError as err:
            raise ConfigError(f"options.{name}: {err}") from err

    def check(self, name: str, table: Mapping[str, object]) -> dict[str, Scalar]:
        """Check ``table`` as :meth:`parameters` does; its values as floats."""
        checked = self.parameters(name, table)
        return {key: checked.scalar(key) for key in table}


@dataclass(frozen=True)
class CombinedOptions:
    """The keys of an :class:`OptionTable` next to the parameters of a :class:`ParameterOptions`.

    A key of ``table`` is checked by it, any other as a parameter; an unknown key's error
    lists both kinds.

    Parameters
    ----------
    parameters : ParameterOptions
        The parameter file whose scalars the table may override.
    table : OptionTable
        The keys that are not parameters (strings, booleans).
    """

    parameters_of: ParameterOptions
    table: OptionTable

    def keys(self) -> tuple[str, ...]:
        """The table's keys, then the parameter names."""
        return self.table.keys() + self.parameters_of.keys()

    def _split(self, table: Mapping[str, object]) -> tuple[dict[str, object], dict[str, object]]:
        own = {k: v for k, v in table.items() if k in self.table.types}
        return own, {k: v for k, v in table.items() if k not in self.table.types}

    def parameters(self, name: str, table: Mapping[str, object]) -> ParameterSet:
        """The shipped parameters with the parameter keys of ``table`` replacing their own.

        Raises
        ------
        ConfigError
            As :meth:`ParameterOptions.parameters`; an unknown key's message also names
            the table's own keys.
        """
        _, params = self._split(table)
        try:
            return self.parameters_of.parameters(name, params)
        except ConfigError as err:
            if "unknown option" not in str(err):
                raise
            unknown = next(k for k in params if k not in self.parameters_of.defaults())
            known = ", ".join(self.keys())
            raise ConfigError(f"options.{name}: unknown option {unknown!r} (known: {known})") from err

    def choice(self, name: str, table: Mapping[str, object], key: str, default: str) -> str:
        """The checked string value of ``key`` in ``table``, ``default`` when absent."""
        own, _ = self._split(table)
        value = self.table.check(name, own).get(key, default)
        return str(value)

    def check(self, name: str, table: Mapping[str, object]) -> dict[str, Scalar]:
        """Check ``table``: its own keys by type and choice, the rest as parameters."""
        own, _ = self._split(table)
        out = self.table.check(name, own)
        checked = self.parameters(name, table)
        out.update({key: checked.scalar(key) for key in table if key not in own})
        return out


#: The schema of an estimator that takes no options.
NO_OPTIONS = OptionTable()

#: The gain sets of ``observers.toml`` (the paper's two discrete sliding-mode observers).
GAIN_SETS: tuple[str, ...] = ("large", "small")
#: The SMO's pressure read-outs: its pressure state (the paper's full-order observer) or the
#: filtered equivalent injection divided by g.
SMO_READOUTS: tuple[str, ...] = ("state", "injection")

#: The UKF's backends (docs/estimators.md, "Backends"): the whole tick as one compiled call,
#: or filterpy's filter with the state machines in Python (the reference).
UKF_BACKENDS: tuple[str, ...] = ("compiled", "filterpy")
#: ``[options.ukf]``: ``backend`` (one of :data:`UKF_BACKENDS`, default ``compiled``) and any
#: scalar of ``gateway/params/ukf.toml``, within its range.
UKF_OPTIONS = CombinedOptions(
    ParameterOptions("clutch_gateway.gateway", "ukf"),
    OptionTable(MappingProxyType({"backend": str}), MappingProxyType({"backend": UKF_BACKENDS})))
#: ``[options.iss]``: the two phase gains (Pa per rad/s) and whether to carry the offset.
ISS_OPTIONS = OptionTable(
    MappingProxyType({"carry_offset": bool, "torque_gain": float, "inertia_gain": float}))
#: ``[options.smo]``: the gain set, the pressure read-out and whether to carry the offset.
SMO_OPTIONS = OptionTable(MappingProxyType({"carry_offset": bool, "gains": str, "readout": str}),
                          MappingProxyType({"gains": GAIN_SETS, "readout": SMO_READOUTS}))
