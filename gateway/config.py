"""The gateway's configuration: one frozen dataclass, one documented precedence.

Each key is taken from the first of these that sets it:

1. the command line (``--rate 500``);
2. the environment, ``CLUTCH_GATEWAY_<KEY>`` (``CLUTCH_GATEWAY_RATE_HZ=500``);
3. the TOML file given by ``--config`` or ``CLUTCH_GATEWAY_CONFIG`` (``rate_hz = 500``);
4. the defaults below.

The estimators merge clutch by clutch: ``--estimator B=iss`` replaces clutch B's
estimator and keeps clutch A's from the lower layers. Every value is validated at
start-up; a bad one is a :class:`~clutch_gateway.gateway.errors.ConfigError` naming the key and where
it came from (option, environment variable, or file). Unknown keys and unknown
``CLUTCH_GATEWAY_*`` variables are errors too: a misspelt key silently ignored would
leave the default in force.

Example file::

    interface = "socketcan"
    channel = "vcan0"
    rate_hz = 1000
    estimator = "ukf"            # or a table:  [estimator]  A = "ukf"  B = "iss"
    control = "engage-disengage" # optional: track this trajectory (docs/control.md)
    pace = 1.0                   # run only: simulated s per wall s, 0 < pace <= 1 (1 = real time)

    [options.ukf]                # handed to the estimator named, checked at start-up
    measurement_noise = 0.01

Every ``[options.<name>]`` table is checked against the option schema its estimator
registered (:mod:`clutch_gateway.gateway.estimators.registry`), whether or not that estimator runs: a
misspelt option names the key and the file.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from types import MappingProxyType
from typing import Any

from clutch_gateway.dbc.ticker import PACE_RULE, REAL_TIME, check_pace
from clutch_gateway.gateway.errors import ConfigError
from clutch_gateway.gateway.estimators.base import (
    CLUTCHES,
    DEFAULT_LINE_PRESSURE,
    DEFAULT_NIS_CONFIDENCE,
    DEFAULT_NIS_WINDOW,
    DEFAULT_PRESSURE_MARGIN,
    Scalar,
)
from clutch_gateway.gateway.estimators.registry import Registry, default_registry

#: Prefix of the environment variables read.
ENV_PREFIX = "CLUTCH_GATEWAY_"
#: Environment variable naming the TOML file when ``--config`` is not given.
ENV_CONFIG_FILE = ENV_PREFIX + "CONFIG"

#: Default estimator rate, Hz: the DBC's 1 ms cycle of ``TCU_EstimateA/B``.
DEFAULT_RATE_HZ = 1000.0
#: Estimator of every clutch unless configured otherwise.
DEFAULT_ESTIMATOR = "ukf"
#: An input times out after this many of its DBC periods. opendbc and openpilot use 10,
#: for controllers at 100 Hz; an estimator at 1 kHz would then run 10 ms on a stale
#: pressure, a good part of a clutch fill, so the gateway gives up after 5 ms (50 ms for
#: the 10 ms speed frame), while one or two lost frames still pass unnoticed.
DEFAULT_TIMEOUT_PERIODS = 5
#: Leaky counter-fault score at which an input is invalid (panda's MAX_WRONG_COUNTERS).
DEFAULT_MAX_BAD_COUNTERS = 5
#: Settling window the replay report leaves out after each transient, s.
DEFAULT_SETTLE = 0.2
#: ``run``'s pace, simulated s per wall s: real time.
DEFAULT_PACE = REAL_TIME
# DEFAULT_LINE_PRESSURE, DEFAULT_PRESSURE_MARGIN, DEFAULT_NIS_WINDOW and
# DEFAULT_NIS_CONFIDENCE are the estimator context's (clutch_gateway.gateway.estimators.base).

#: Command-line option of each key that has one (for error messages).
CLI_OPTIONS: Mapping[str, str] = MappingProxyType(
    {
        "interface": "--interface",
        "channel": "--channel",
        "bitrate": "--bitrate",
        "rate_hz": "--rate",
        "estimator": "--estimator",
        "skip_bad": "--skip-bad",
        "control": "--control",
        "pace": "--pace",
    }
)



def _default_estimators() -> Mapping[str, str]:
    return MappingProxyType(dict.fromkeys(CLUTCHES, DEFAULT_ESTIMATOR))


@dataclass(frozen=True)
class GatewayConfig:
    """The validated configuration of one gateway run.

    Attributes
    ----------
    interface, channel : str or None
        python-can bus (``socketcan``/``vcan0``); required by ``run`` only.
    bitrate : int or None
        Bit rate for interfaces that take one.
    rate_hz : float
        Estimator loop rate, Hz.
    estimators : mapping
        Clutch -> registered estimator name (key ``estimator`` in files, variables and
        options).
    timeout_periods : int
        An input times out this many of its DBC periods after its last accepted frame.
    max_bad_counters : int
        Leaky counter-fault score at which an input is invalid.
    status_period : float or None
        Period of ``TCU_GatewayStatus``, s; None means the DBC's cycle time (0.1 s).
    skip_bad : bool
        Replay: skip and count unreadable log records instead of stopping.
    settle : float
        Replay report: seconds after a transient excluded from steady-state metrics.
    line_pressure, pressure_margin : float
        Estimates are clamped to ``[0, line_pressure + pressure_margin]``, Pa.
    nis_window : float
        Sliding window of the innovation monitor of estimators that have one (``ukf``), s.
    nis_confidence : float
        Confidence of the monitor's chi-square bound, in (0, 1).
    options : mapping
        Estimator name -> its own option table (TOML ``[options.<name>]`` only).
    control : str or None
        Trajectory the clutch-pressure controller tracks: a shipped name
        (``engage-disengage``) or a TOML file (:mod:`clutch_gateway.gateway.control.trajectory`);
        None runs no controller and sends no ``TCU_SolenoidCommand``.
    pace : float
        ``run``: simulated s per wall s, in (0, 1]; below 1 the loop runs slower than real
        time (:class:`clutch_gateway.dbc.ticker.Pacing`), its periods, timeouts and
        estimator steps unchanged in simulated time. A replay runs on log time and ignores it.
    origins : mapping
        Key -> where its value came from (``default``, ``file gw.toml``,
        ``environment CLUTCH_GATEWAY_RATE_HZ``, ``option --rate``); per clutch for the
        estimators (``estimator.A``).
    """

    interface: str | None = None
    channel: str | None = None
    bitrate: int | None = None
    rate_hz: float = DEFAULT_RATE_HZ
    estimators: Mapping[str, str] = field(default_factory=_default_estimators)
    timeout_periods: int = DEFAULT_TIMEOUT_PERIODS
    max_bad_counters: int = DEFAULT_MAX_BAD_COUNTERS
    status_period: float | None = None
    skip_bad: bool = False
    settle: float = DEFAULT_SETTLE
    line_pressure: float = DEFAULT_LINE_PRESSURE
    pressure_margin: float = DEFAULT_PRESSURE_MARGIN
    nis_window: float = DEFAULT_NIS_WINDOW
    nis_confidence: float = DEFAULT_NIS_CONFIDENCE
    options: Mapping[str, Mapping[str, Scalar]] = field(default_factory=lambda: MappingProxyType({}))
    control: str | None = None
    pace: float = DEFAULT_PACE
    origins: Mapping[str, str] = field(default_factory=lambda: MappingProxyType({}), compare=False)


#: Keys whose values are single scalars, with their kind; ``estimator`` and ``options``
#: have their own syntax.
_SCALAR_KEYS: Mapping[str, str] = MappingProxyType(
    {
        "interface": "str",
        "channel": "str",
        "bitrate": "int",
        "rate_hz": "float",
        "timeout_periods": "int",
        "max_bad_counters": "int",
        "status_period": "float",
        "skip_bad": "bool",
        "settle": "float",
        "line_pressure": "float",
        "pressure_margin": "float",
        "nis_window": "float",
        "nis_confidence": "float",
        "control": "str",
        "pace": "float",
    }
)

_TRUE = {"1", "true", "yes", "on"}
_FALSE = {"0", "false", "no", "off"}


def _where(origin: str) -> str:
    return f" (from {origin})"


def _coerce(key: str, kind: str, raw: object, origin: str) -> Scalar:
    """``raw`` as a value of ``kind``; strings (environment, options) are parsed."""
    bad = ConfigError(f"{key}: expected {'a' if kind != 'int' else 'an'} {kind}, got {raw!r}{_where(origin)}")
    if kind == "str":
        if not isinstance(raw, str) or not raw.strip():
            raise bad
        return raw.strip()
    if kind == "bool":
        if isinstance(raw, bool):
            return raw
        if isinstance(raw, str) and raw.strip().lower() in _TRUE | _FALSE:
            return raw.strip().lower() in _TRUE
        raise bad
    if isinstance(raw, bool):
        raise bad
    if kind == "int":
        if isinstance(raw, int):
            return raw
        if isinstance(raw, str):
            try:
                return int(raw.strip())
            except ValueError as err:
                raise bad from err
        raise bad
    if isinstance(raw, int | float):
        return float(raw)
    if isinstance(raw, str):
        try:
            return float(raw.strip())
        except ValueError as err:
            raise bad from err
    raise bad


def _parse_estimators(raw: object, origin: str) -> dict[str, str]:
    """``"ukf"`` (every clutch), ``"A=ukf,B=iss"``, or a TOML table ``{A = "ukf"}``."""
    pairs: dict[str, object]
    if isinstance(raw, Mapping):
        pairs = {str(k): v for k, v in raw.items()}
    elif isinstance(raw, str) and "=" not in raw:
        pairs = dict.fromkeys(CLUTCHES, raw)
    elif isinstance(raw, str):
        pairs = {}
        for item in raw.split(","):
            clutch, sep, given = item.partition("=")
            if not sep:
                raise ConfigError(
                    f"estimator: {item.strip()!r} is not CLUTCH=NAME in {raw!r}{_where(origin)}"
                )
            pairs[clutch.strip()] = given
    else:
        raise ConfigError(
            f"estimator: expected a name, CLUTCH=NAME,... or a table, got {raw!r}{_where(origin)}"
        )
    out: dict[str, str] = {}
    for clutch, name in pairs.items():
        if clutch not in CLUTCHES:
            raise ConfigError(
                f"estimator: unknown clutch {clutch!r} (the rig has "
                f"{', '.join(CLUTCHES)}){_where(origin)}"
            )
        if not isinstance(name, str) or not name.strip():
            raise ConfigError(f"estimator.{clutch}: expected an estimator name, got {name!r}{_where(origin)}")
        out[clutch] = name.strip()
    return out


def _parse_options(raw: object, origin: str) -> dict[str, Mapping[str, Scalar]]:
    if not isinstance(raw, Mapping):
        raise ConfigError(f"options: expected tables [options.<estimator>], got {raw!r}{_where(origin)}")
    out: dict[str, Mapping[str, Scalar]] = {}
    for name, table in raw.items():
        if not isinstance(table, Mapping) or not all(isinstance(v, Scalar) for v in table.values()):
            raise ConfigError(
                f"options.{name}: expected a table of numbers, strings or booleans{_where(origin)}"
            )
        out[str(name)] = MappingProxyType(dict(table))
    return out


class _Layers:
    """Values and their origins, lowest precedence first; later layers win."""

    def __init__(self) -> None:
        self.values: dict[str, Any] = {}
        self.origins: dict[str, str] = {}

    def put(self, key: str, raw: object, origin: str) -> None:
        if key == "estimator":
            for clutch, name in _parse_estimators(raw, origin).items():
                self.values[f"estimator.{clutch}"] = name
                self.origins[f"estimator.{clutch}"] = origin
        elif key == "options":
            self.values[key] = _parse_options(raw, origin)
            self.origins[key] = origin
        elif key in _SCALAR_KEYS:
            self.values[key] = _coerce(key, _SCALAR_KEYS[key], raw, origin)
            self.origins[key] = origin
        else:
            raise ConfigError(f"unknown key {key!r}{_where(origin)}")


def _read_file(path: Path, origin_hint: str) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(
            f"cannot read config file {path}{_where(origin_hint)}: {err.strerror or err}"
        ) from err
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"config file {path}: {err}") from err


def _is_pace(v: float) -> bool:
    try:
        check_pace(v)
    except ValueError:
        return False
    return True


_CHECKS: Mapping[str, tuple[Callable[[Any], bool], str]] = MappingProxyType(
    {
        "bitrate": (lambda v: v > 0, "must be positive"),
        "rate_hz": (lambda v: math.isfinite(v) and v > 0, "must be a positive number of Hz"),
        "timeout_periods": (lambda v: v >= 1, "must be at least 1"),
        "max_bad_counters": (lambda v: v >= 1, "must be at least 1"),
        "status_period": (lambda v: math.isfinite(v) and v > 0, "must be a positive number of seconds"),
        "settle": (lambda v: math.isfinite(v) and v >= 0, "must be a non-negative number of seconds"),
        "line_pressure": (lambda v: math.isfinite(v) and v > 0, "must be a positive pressure in Pa"),
        "pressure_margin": (lambda v: math.isfinite(v) and v >= 0, "must be a non-negative pressure in Pa"),
        "nis_window": (lambda v: math.isfinite(v) and v > 0, "must be a positive number of seconds"),
        "nis_confidence": (lambda v: 0 < v < 1, "must be a probability strictly between 0 and 1"),
        "pace": (_is_pace, PACE_RULE),
    }
)


def _check_estimators(
    chosen: Mapping[str, str],
    origins: Mapping[str, str],
    options: Mapping[str, Mapping[str, Scalar]],
    options_origin: str,
    registry: Registry,
) -> None:
    available = ", ".join(registry.names()) or "none"
    for clutch, name in chosen.items():
        where = _where(origins[f"estimator.{clutch}"])
        spec = registry.lookup(name)
        if spec is None:
            raise ConfigError(
                f"estimator.{clutch}: unknown estimator {name!r} (registered: {available}){where}"
            )
        if clutch not in spec.clutches:
            raise ConfigError(
                f"estimator.{clutch}: {name!r} cannot serve clutch {clutch} "
                f"(it serves {', '.join(sorted(spec.clutches))}){where}"
            )
    for name, table in options.items():
        spec = registry.lookup(name)
        if spec is None:
            raise ConfigError(
                f"options.{name}: unknown estimator {name!r} (registered: {available})"
                f"{_where(options_origin)}"
            )
        try:
            spec.options.check(name, table)
        except ConfigError as err:
            raise ConfigError(f"{err}{_where(options_origin)}") from err


def _check_control(trajectory: str, origin: str) -> None:
    """Load the trajectory ``control`` names, so that a bad one fails at start-up."""
    from clutch_gateway.gateway.control.trajectory import TrajectoryError, load_trajectory

    try:
        load_trajectory(trajectory)
    except TrajectoryError as err:
        raise ConfigError(f"control: {err}{_where(origin)}") from err


def load_config(
    options: Mapping[str, object] | None = None,
    environ: Mapping[str, str] | None = None,
    config_file: Path | None = None,
    *,
    registry: Registry | None = None,
) -> GatewayConfig:
    """Merge and validate the configuration (command line > environment > file > defaults).

    Parameters
    ----------
    options : mapping, optional
        Command-line values by key (``rate_hz``, ``estimator``, ...); None values are
        options not given.
    environ : mapping, optional
        The environment (``os.environ``); only ``CLUTCH_GATEWAY_*`` variables are read.
    config_file : Path, optional
        The TOML file from ``--config``; when None, ``CLUTCH_GATEWAY_CONFIG`` names it,
        and without either no file is read.
    registry : Registry, optional
        The estimators names are checked against; :func:`default_registry` by default.

    Raises
    ------
    ConfigError
        If a value is malformed or out of range, a key is unknown, the file cannot be
        read or parsed, an estimator is unknown or cannot serve its clutch, or an
        ``[options.<name>]`` table (of any estimator, running or not) fails its schema.
    """
    options = options or {}
    environ = environ or {}
    layers = _Layers()
    for f in fields(GatewayConfig):
        if f.name in _SCALAR_KEYS:
            layers.origins[f.name] = "default"
    for clutch in CLUTCHES:
        layers.values[f"estimator.{clutch}"] = DEFAULT_ESTIMATOR
        layers.origins[f"estimator.{clutch}"] = "default"
    layers.origins["options"] = "default"

    if config_file is None and environ.get(ENV_CONFIG_FILE):
        config_file = Path(environ[ENV_CONFIG_FILE])
        file_hint = f"environment {ENV_CONFIG_FILE}"
    else:
        file_hint = "option --config"
    if config_file is not None:
        for key, raw in _read_file(config_file, file_hint).items():
            layers.put(key, raw, f"file {config_file}")
    for var, raw in sorted(environ.items()):
        if not var.startswith(ENV_PREFIX) or var == ENV_CONFIG_FILE:
            continue
        key = var[len(ENV_PREFIX) :].lower()
        if key == "options":
            raise ConfigError(f"options: set them in the config file, not in {var}")
        layers.put(key, raw, f"environment {var}")
    for key, raw in options.items():
        if raw is not None:
            layers.put(key, raw, f"option {CLI_OPTIONS.get(key, key)}")

    values = layers.values
    for key, (ok, what) in _CHECKS.items():
        if key in values and not ok(values[key]):
            raise ConfigError(f"{key}: {values[key]!r} {what}{_where(layers.origins[key])}")
    chosen = {c: values[f"estimator.{c}"] for c in CLUTCHES}
    opts = values.get("options", {})
    _check_estimators(chosen, layers.origins, opts, layers.origins["options"],
                      default_registry() if registry is None else registry)
    if "control" in values:
        _check_control(values["control"], layers.origins["control"])
    scalars = {k: values[k] for k in _SCALAR_KEYS if k in values}
    return GatewayConfig(
        **scalars,
        estimators=MappingProxyType(chosen),
        options=MappingProxyType(opts),
        origins=MappingProxyType(dict(layers.origins)),
    )
