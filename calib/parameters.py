"""Versioned, source-marked parameter files.

The rig's models (``plant/params/``) and the gateway's nominal calibration
(``gateway/params/``) are each one TOML file per model. A file looks like::

    [meta]
    model = "hydraulics"
    version = "1.0.0"
    title = "Electro-hydraulic clutch actuator, full-order model"

    [parameters.line_pressure]
    value = 1.2e6          # float, or an array for a lookup table
    unit = "Pa"            # SI
    min = 0.3e6            # physical range; the value must lie inside it
    max = 3.0e6
    source = "S"           # confidence mark, see SOURCE_MARKS
    note = "seed paper (a), test rig: line pressure 1.2 MPa"
    mismatch = true        # perturbed by --mismatch (default true)

Every value is checked against its range when loaded, so a wrong file fails at start-up
with a message that names the file and the parameter, not later as a NaN in the physics.
"""

from __future__ import annotations

import functools
import math
import tomllib
from collections.abc import Collection, Iterable, Mapping
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path
from types import MappingProxyType

import numpy as np


class ParameterError(ValueError):
    """A parameter file is unreadable, malformed, or holds a value outside its range.

    Example scenarios: the TOML does not parse; a parameter lacks its ``source`` mark;
    ``orifice_2_diameter`` is negative; ``--mismatch 2`` is asked for.
    """


#: Confidence marks of every parameter value, defined in ``docs/models.md`` §1.3.
SOURCE_MARKS: Mapping[str, str] = MappingProxyType(
    {
        "P": "found in the seed paper itself",
        "R": "from a related paper or public reference code (named in the note)",
        "S": "stated in the seed texts",
        "T": "plausible engineering-typical value, not from the papers",
        "X": "reconstructed structure or value",
        "C": "calibrated here against the seeds' reported behaviour (docs/calibration.md)",
    }
)

#: Largest model error ``--mismatch`` accepts: beyond 50 % a plant is another machine.
MAX_MISMATCH = 0.5

_REQUIRED_KEYS = frozenset({"value", "unit", "min", "max", "source", "note"})
_OPTIONAL_KEYS = frozenset({"mismatch"})


@dataclass(frozen=True)
class Parameter:
    """One physical parameter with its unit, range and provenance."""

    name: str
    value: float | tuple[float, ...]
    unit: str
    minimum: float
    maximum: float
    source: str
    note: str
    mismatch: bool = True

    @property
    def is_table(self) -> bool:
        """True when the value is a lookup table rather than a scalar."""
        return isinstance(self.value, tuple)


@dataclass(frozen=True)
class ParameterSet:
    """The validated parameters of one model, as read from one file."""

    model: str
    version: str
    title: str
    origin: str
    parameters: Mapping[str, Parameter]

    def __contains__(self, name: object) -> bool:
        return name in self.parameters

    def parameter(self, name: str) -> Parameter:
        """Return the parameter ``name``; raise :class:`ParameterError` if absent."""
        try:
            return self.parameters[name]
        except KeyError:
            raise ParameterError(
                f"{self.origin}: missing parameter '{name}' of model '{self.model}'"
            ) from None

    def scalar(self, name: str) -> float:
        """Return the scalar value of ``name``."""
        par = self.parameter(name)
        if isinstance(par.value, tuple):
            raise ParameterError(f"{self.origin}: parameter '{name}' must be a scalar, not a table")
        return par.value

    def table(self, name: str) -> np.ndarray:
        """Return the lookup table ``name`` as a float64 array."""
        par = self.parameter(name)
        if not isinstance(par.value, tuple):
            raise ParameterError(f"{self.origin}: parameter '{name}' must be a table, not a scalar")
        return np.asarray(par.value, dtype=np.float64)

    def perturbed(self, fraction: float, rng: np.random.Generator) -> ParameterSet:
        """Return a copy with every ``mismatch`` parameter scaled by ``1 + U(-f, f)``.

        A table is scaled by one factor, so that its shape (and monotonicity) is kept.
        Parameters are drawn in file order, so a seed gives the same plant every time.
        The perturbed value is clipped to the parameter's physical range.
        """
        check_mismatch(fraction)
        if fraction == 0.0:
            return self
        changed: dict[str, Parameter] = {}
        for name, par in self.parameters.items():
            if not par.mismatch:
                changed[name] = par
                continue
            factor = 1.0 + float(rng.uniform(-fraction, fraction))
            if isinstance(par.value, tuple):
                new: float | tuple[float, ...] = tuple(
                    min(max(v * factor, par.minimum), par.maximum) for v in par.value
                )
            else:
                new = min(max(par.value * factor, par.minimum), par.maximum)
            changed[name] = replace(par, value=new)
        return replace(
            self,
            origin=f"{self.origin} (mismatch {fraction:g})",
            parameters=MappingProxyType(changed),
        )

    def with_values(self, **values: float) -> ParameterSet:
        """Return a copy with some scalar values replaced and range-checked."""
        changed = dict(self.parameters)
        for name, value in values.items():
            par = self.parameter(name)
            changed[name] = replace(par, value=float(value))
            _check_range(self.origin, changed[name])
        return replace(self, parameters=MappingProxyType(changed))


def check_mismatch(fraction: float) -> None:
    """Raise :class:`ParameterError` unless ``0 <= fraction <= MAX_MISMATCH``."""
    if not (math.isfinite(fraction) and 0.0 <= fraction <= MAX_MISMATCH):
        raise ParameterError(f"mismatch fraction must lie in [0, {MAX_MISMATCH}], got {fraction!r}")


def _check_range(origin: str, par: Parameter) -> None:
    values = par.value if isinstance(par.value, tuple) else (par.value,)
    for v in values:
        if not (math.isfinite(v) and par.minimum <= v <= par.maximum):
            raise ParameterError(
                f"{origin}: parameter '{par.name}' = {v:g} {par.unit} is outside its "
                f"physical range [{par.minimum:g}, {par.maximum:g}] {par.unit}"
            )


def _number(origin: str, name: str, key: str, raw: object) -> float:
    if isinstance(raw, bool) or not isinstance(raw, int | float):
        raise ParameterError(f"{origin}: parameter '{name}': '{key}' must be a number, got {raw!r}")
    return float(raw)


def _parse_parameter(origin: str, name: str, raw: object) -> Parameter:
    if not isinstance(raw, dict):
        raise ParameterError(f"{origin}: parameter '{name}' must be a table of value, unit, ...")
    missing = _REQUIRED_KEYS - raw.keys()
    if missing:
        raise ParameterError(f"{origin}: parameter '{name}' lacks {', '.join(sorted(missing))}")
    unknown = raw.keys() - _REQUIRED_KEYS - _OPTIONAL_KEYS
    if unknown:
        raise ParameterError(f"{origin}: parameter '{name}' has unknown key(s) {', '.join(sorted(unknown))}")
    source = raw["source"]
    if source not in SOURCE_MARKS:
        raise ParameterError(
            f"{origin}: parameter '{name}': source {source!r} is not one of {', '.join(SOURCE_MARKS)}"
        )
    rawval = raw["value"]
    value: float | tuple[float, ...]
    if isinstance(rawval, list):
        if len(rawval) < 2:
            raise ParameterError(f"{origin}: parameter '{name}': a table needs at least two values")
        value = tuple(_number(origin, name, "value", v) for v in rawval)
    else:
        value = _number(origin, name, "value", rawval)
    mismatch = raw.get("mismatch", True)
    if not isinstance(mismatch, bool):
        raise ParameterError(f"{origin}: parameter '{name}': 'mismatch' must be true or false")
    for key in ("unit", "note"):
        if not isinstance(raw[key], str):
            raise ParameterError(f"{origin}: parameter '{name}': '{key}' must be a string")
    par = Parameter(
        name=name,
        value=value,
        unit=raw["unit"],
        minimum=_number(origin, name, "min", raw["min"]),
        maximum=_number(origin, name, "max", raw["max"]),
        source=source,
        note=raw["note"],
        mismatch=mismatch,
    )
    _check_range(origin, par)
    return par


def parse_parameters(text: str, origin: str, models: Collection[str]) -> ParameterSet:
    """Parse and validate the TOML ``text`` of a parameter file named ``origin``.

    ``models`` are the model names the reader knows; ``[meta] model`` must be one.
    """
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ParameterError(f"{origin}: not valid TOML: {err}") from err
    meta = doc.get("meta")
    if not isinstance(meta, dict):
        raise ParameterError(f"{origin}: lacks the [meta] table (model, version, title)")
    for key in ("model", "version", "title"):
        if not isinstance(meta.get(key), str):
            raise ParameterError(f"{origin}: [meta] lacks the string '{key}'")
    if meta["model"] not in models:
        raise ParameterError(f"{origin}: [meta] model {meta['model']!r} is not one of {', '.join(models)}")
    raw_pars = doc.get("parameters")
    if not isinstance(raw_pars, dict) or not raw_pars:
        raise ParameterError(f"{origin}: lacks the [parameters.*] tables")
    pars = {name: _parse_parameter(origin, name, raw) for name, raw in raw_pars.items()}
    return ParameterSet(
        model=meta["model"],
        version=meta["version"],
        title=meta["title"],
        origin=origin,
        parameters=MappingProxyType(pars),
    )


def load_parameter_file(path: str | Path, models: Collection[str]) -> ParameterSet:
    """Read and validate the parameter file at ``path`` (of one of ``models``).

    Raises
    ------
    ParameterError
        If the file cannot be read, is not valid TOML, or fails validation.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise ParameterError(f"cannot read parameter file {path}: {err}") from err
    return parse_parameters(text, str(path), models)


def packaged_parameters(package: str, model: str, models: Collection[str]) -> ParameterSet:
    """Return the parameters of ``model`` shipped as ``<package>/params/<model>.toml``.

    ``package`` is the installed name (``clutch_gateway.plant``); the origin that messages
    and ``clutch-plant params`` show is the file's place in the repository
    (``plant/params/hydraulics.toml``), where a user finds and edits it.
    """
    if model not in models:
        raise ParameterError(f"no shipped parameter file for model {model!r}")
    return _packaged(package, model, tuple(models))


@functools.cache
def _packaged(package: str, model: str, models: tuple[str, ...]) -> ParameterSet:
    # Parsed once per process: a replay's start read the same files eight times, and the
    # accuracy table's every log twenty times. The installed files do not change under a
    # running process, and a ParameterSet is immutable.
    res = resources.files(package) / "params" / f"{model}.toml"
    folder = package.rpartition(".")[2]
    return parse_parameters(res.read_text(encoding="utf-8"), f"{folder}/params/{model}.toml", models)


def load_parameter_sets(
    package: str, models: Collection[str], overrides: Iterable[str | Path] = ()
) -> dict[str, ParameterSet]:
    """Every model's parameters: the shipped files, each replaced by an override.

    An override file names its model in ``[meta] model``; naming a model twice is an error.
    """
    sets = {model: packaged_parameters(package, model, models) for model in models}
    seen: set[str] = set()
    for path in overrides:
        ps = load_parameter_file(path, models)
        if ps.model in seen:
            raise ParameterError(f"{path}: a second parameter file for model '{ps.model}'")
        seen.add(ps.model)
        sets[ps.model] = ps
    return sets
