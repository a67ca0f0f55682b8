"""The fault grammar: what a broken rig, transducer or bus does, written as one line of text.

A fault is one line of text (``clutch-plant record/run --fault``, repeatable) or one
table of a scenario's ``[[faults]]`` array; both become the same frozen :class:`Fault`.

Grammar::

    FAULT  := KIND ":" TARGET ["=" VALUE] "@" WHEN
    WHEN   := START ["+" DURATION | "x" COUNT] ["," "rate=" P]  |  "rate=" P

``START`` and ``DURATION`` are scenario time in s, optionally suffixed ``s`` or ``ms``
(``2.0``, ``2s``, ``150ms``); ``COUNT`` is a number of frames; ``P`` a probability in
(0, 1]. The kinds, by the layer they act in:

==========================  ==============================  ===================================
kind (TARGET)               VALUE                           effect
==========================  ==============================  ===================================
``drop`` (message)          none                            frames removed
``delay`` (message)         time: ``5ms``, ``200us``        frames sent later (record: stamped
                                                            later; live: held back)
``crc`` (message)           none                            one payload bit flipped, CRC kept
``dlc`` (message)           bytes 0..8                      payload truncated / zero-padded
``counter-freeze`` (msg)    none                            counter does not advance; re-sealed
``counter-jump`` (msg)      steps: ``+3``, ``-2``           counter skips; re-sealed
``stuck`` (channel)         optional value                  holds the value (default: the last
                                                            one reported before START)
``offset`` (channel)        value: ``0.05MPa``              adds the value
``drift`` (channel)         value per s: ``0.1MPa/s``       adds value * (t - START)
``spike`` (channel)         value: ``0.3MPa``               adds the value
``dropout`` (current_a/b)   none                            the valve's command falls to 0 A
==========================  ==============================  ===================================

A message is ``RIG_Solenoid``, ``RIG_PressuresA``, ``RIG_PressuresB`` or ``RIG_Speeds``;
a channel one of :data:`clutch_gateway.plant.sensors.CHANNELS` (``ps4_a``, ``current_b``,
``engine_speed``...) or its signal as ``MESSAGE.SIGNAL`` (``RIG_PressuresA.PS4``).
Values carry a unit: ``MPa kPa bar Pa`` for pressures, ``A mA`` for currents, ``rpm
rad/s`` for speeds.

``WHEN`` selects what a fault acts on. A frame fault acts on frames by their bus time:
``@T`` the first frame at or after ``T``, ``@TxN`` the ``N`` frames from ``T``,
``@T+D`` every frame in ``[T, T + D)``; ``rate=P`` picks each frame of the window (the
whole run without ``T``, the rest of it after ``@T``) with probability ``P``, seeded.
A sensor or command fault acts on ticks: ``@T+D`` the ticks in ``[T, T + D)``; ``@T``
from ``T`` to the end, except a spike, which then lasts one period of its channel's
message (one sample on the bus).

Where and how each kind acts, and the order of several on one frame, is
:mod:`clutch_gateway.plant.fault_injector`'s.
"""


from __future__ import annotations

import enum
import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

from clutch_gateway.dbc.e2e import COUNTER_MODULO
from clutch_gateway.dbc.units import RAD_S_PER_RPM
from clutch_gateway.plant.errors import PlantError
from clutch_gateway.plant.frames import SIGNAL_MAP
from clutch_gateway.plant.sensors import CHANNEL_INDEX, CHANNELS


class FaultError(PlantError, ValueError):
    """A fault specification is malformed or names something the rig does not have.

    Example scenarios: ``--fault dorp:RIG_Speeds@1``; ``--fault offset:ps4_a=0.05@1``
    (no unit).
    """


class Layer(enum.Enum):
    """Where in the rig a fault acts."""

    COMMAND = "command"
    SENSOR = "sensor"
    FRAME = "frame"


class FaultKind(enum.Enum):
    """The kinds of fault, by their name in the grammar."""

    DROP = "drop"
    DELAY = "delay"
    CRC = "crc"
    DLC = "dlc"
    COUNTER_FREEZE = "counter-freeze"
    COUNTER_JUMP = "counter-jump"
    STUCK = "stuck"
    OFFSET = "offset"
    DRIFT = "drift"
    SPIKE = "spike"
    DROPOUT = "dropout"

    @property
    def layer(self) -> Layer:
        """The layer the kind acts in."""
        if self is FaultKind.DROPOUT:
            return Layer.COMMAND
        if self in (FaultKind.STUCK, FaultKind.OFFSET, FaultKind.DRIFT, FaultKind.SPIKE):
            return Layer.SENSOR
        return Layer.FRAME


_NO_VALUE = frozenset({FaultKind.DROP, FaultKind.CRC, FaultKind.COUNTER_FREEZE, FaultKind.DROPOUT})
_OPTIONAL_VALUE = frozenset({FaultKind.STUCK})

_PRESSURE_UNITS: Mapping[str, float] = MappingProxyType({"MPa": 1e6, "kPa": 1e3, "bar": 1e5, "Pa": 1.0})
_CURRENT_UNITS: Mapping[str, float] = MappingProxyType({"A": 1.0, "mA": 1e-3})
_SPEED_UNITS: Mapping[str, float] = MappingProxyType({"rpm": RAD_S_PER_RPM, "rad/s": 1.0})
_TIME_UNITS: Mapping[str, float] = MappingProxyType({"s": 1.0, "ms": 1e-3, "us": 1e-6})

_NUMBER = r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?"
_SPEC = re.compile(r"(?P<kind>[^:=@]+):(?P<target>[^:=@]+)(?:=(?P<value>[^@]*))?@(?P<when>.*)")
_QUANTITY = re.compile(rf"(?P<number>{_NUMBER})\s*(?P<unit>.*)")
_TIME = re.compile(r"(?P<number>(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?)(?P<unit>ms|s)?")
_TIMING = re.compile(r"(?P<start>[^+x]+)(?:\+(?P<duration>.+)|x(?P<count>.+))?")

#: Channel of each ``MESSAGE.SIGNAL`` the rig sends.
_SIGNAL_CHANNELS: Mapping[str, str] = MappingProxyType(
    {f"{m}.{s}": ch for m, sigs in SIGNAL_MAP.items() for s, (ch, _) in sigs.items()}
)
_DROPOUT_CHANNELS = ("current_a", "current_b")


@dataclass(frozen=True)
class Window:
    """When a fault acts (scenario time, s).

    Attributes
    ----------
    start : float
        First instant of the window.
    duration : float or None
        Length of the window; ``inf`` to the end of the run; None for a spike's default,
        one period of its channel's message.
    count : int or None
        Frame faults: act on this many frames from ``start`` (``duration`` is then inf).
    rate : float or None
        Frame faults: act on each frame of the window with this probability.
    """

    start: float = 0.0
    duration: float | None = math.inf
    count: int | None = None
    rate: float | None = None


@dataclass(frozen=True)
class Fault:
    """One parsed fault.

    Attributes
    ----------
    kind : FaultKind
        What goes wrong.
    target : str
        Message name (frame faults) or channel name (sensor and command faults).
    window : Window
        When.
    value : float or None
        In SI: delay in s, offset/spike/stuck value in Pa, A or rad/s, drift in those
        per s; a DLC in bytes; a counter jump in steps. None for kinds without a value
        (and a stuck fault that holds the last reported value).
    text : str
        The specification it was parsed from, for reports (not part of equality).
    """

    kind: FaultKind
    target: str
    window: Window
    value: float | None = None
    text: str = field(default="", compare=False)

    def __str__(self) -> str:
        return self.text or f"{self.kind.value}:{self.target}"


def _error(text: str, problem: str) -> FaultError:
    return FaultError(f"fault {text!r}: {problem}")


def _parse_time(text: str, raw: str, what: str) -> float:
    m = _TIME.fullmatch(raw.strip())
    if m is None:
        raise _error(text, f"bad {what} {raw!r}: expected seconds, e.g. 2.0, 2.5s or 150ms")
    value = float(m["number"]) * (1e-3 if m["unit"] == "ms" else 1.0)
    if not math.isfinite(value):
        raise _error(text, f"bad {what} {raw!r}: not finite")
    return value


def _parse_quantity(text: str, raw: str, units: Mapping[str, float], per_second: bool) -> float:
    m = _QUANTITY.fullmatch(raw.strip())
    suffix = "/s" if per_second else ""
    names = ", ".join(u + suffix for u in units)
    if m is None:
        raise _error(text, f"bad value {raw!r}: expected a number and a unit ({names})")
    unit = m["unit"].strip()
    if per_second:
        if not unit.endswith("/s"):
            raise _error(text, f"bad value {raw!r}: a drift is a rate, in {names}")
        unit = unit.removesuffix("/s")
    if unit not in units:
        raise _error(text, f"bad unit {m['unit'].strip() or '(none)'!r} in {raw!r}: expected {names}")
    value = float(m["number"]) * units[unit]
    if not math.isfinite(value):
        raise _error(text, f"bad value {raw!r}: not finite")
    return value


def _channel_units(channel: str) -> Mapping[str, float]:
    if channel.startswith("current"):
        return _CURRENT_UNITS
    if channel.startswith("ps"):
        return _PRESSURE_UNITS
    return _SPEED_UNITS


def _parse_target(text: str, kind: FaultKind, raw: str) -> str:
    if kind.layer is Layer.FRAME:
        if raw not in SIGNAL_MAP:
            raise _error(text, f"unknown message {raw!r}; the rig sends {', '.join(SIGNAL_MAP)}")
        return raw
    channel = _SIGNAL_CHANNELS.get(raw, raw)
    if kind is FaultKind.DROPOUT and channel not in _DROPOUT_CHANNELS:
        currents = ", ".join(_DROPOUT_CHANNELS)
        raise _error(text, f"a dropout acts on a solenoid current ({currents}), not {raw!r}")
    if channel not in CHANNEL_INDEX:
        raise _error(text, f"unknown channel {raw!r}; channels are {', '.join(CHANNELS)} (or MESSAGE.SIGNAL)")
    return channel


def _parse_value(text: str, kind: FaultKind, target: str, raw: str | None) -> float | None:
    if raw is None:
        if kind in _NO_VALUE or kind in _OPTIONAL_VALUE:
            return None
        raise _error(text, f"{kind.value} needs a value: {kind.value}:{target}=VALUE@...")
    if kind in _NO_VALUE:
        raise _error(text, f"{kind.value} takes no value")
    if kind is FaultKind.DELAY:
        delay = _parse_quantity(text, raw, _TIME_UNITS, per_second=False)
        if delay <= 0:
            raise _error(text, f"a delay must be positive, got {raw!r}")
        return delay
    if kind is FaultKind.DLC:
        if not re.fullmatch(r"\d", raw.strip()) or int(raw) > 8:
            raise _error(text, f"a DLC is a whole number of bytes 0..8, got {raw!r}")
        return float(int(raw))
    if kind is FaultKind.COUNTER_JUMP:
        if not re.fullmatch(r"[+-]?\d+", raw.strip()):
            raise _error(text, f"a counter jump is a whole number of steps (+3, -2), got {raw!r}")
        if int(raw) % COUNTER_MODULO == 0:
            raise _error(text, f"a jump by a multiple of {COUNTER_MODULO} leaves the counter where it was")
        return float(int(raw))
    return _parse_quantity(text, raw, _channel_units(target), per_second=kind is FaultKind.DRIFT)


def _parse_window(text: str, kind: FaultKind, raw: str) -> Window:
    if not raw.strip():
        raise _error(text, "no time after '@'")
    timing: str | None = None
    rate: float | None = None
    for part in raw.split(","):
        part = part.strip()
        if part.startswith("rate="):
            if rate is not None:
                raise _error(text, "rate= given twice")
            try:
                rate = float(part.removeprefix("rate="))
            except ValueError:
                raise _error(text, f"bad rate {part!r}: expected a probability, e.g. rate=0.01") from None
            if not 0.0 < rate <= 1.0:
                raise _error(text, f"a rate is a probability in (0, 1], got {rate:g}")
        elif timing is None and part:
            timing = part
        else:
            raise _error(text, f"bad time {raw!r}: expected START[+DURATION|xCOUNT][,rate=P]")
    if rate is not None and kind.layer is not Layer.FRAME:
        raise _error(text, "rate= picks frames: it applies to frame faults only")
    if timing is None:
        return Window(rate=rate)
    m = _TIMING.fullmatch(timing)
    if m is None:
        raise _error(text, f"bad time {timing!r}: expected START[+DURATION|xCOUNT]")
    start = _parse_time(text, m["start"], "start time")
    if m["count"] is not None:
        if kind.layer is not Layer.FRAME:
            raise _error(text, "xCOUNT counts frames: give a sensor or command fault a duration (+D)")
        if rate is not None:
            raise _error(text, "xCOUNT and rate= exclude each other")
        if not m["count"].isdigit() or int(m["count"]) < 1:
            raise _error(text, f"bad count {m['count']!r}: expected a whole number of frames >= 1")
        return Window(start, count=int(m["count"]))
    if m["duration"] is not None:
        duration = _parse_time(text, m["duration"], "duration")
        if duration <= 0:
            raise _error(text, f"a duration must be positive, got {m['duration']!r}")
        return Window(start, duration, rate=rate)
    if kind.layer is Layer.FRAME and rate is None:
        return Window(start, count=1)
    return Window(start, None if kind is FaultKind.SPIKE else math.inf, rate=rate)


def parse_fault(text: str) -> Fault:
    """Parse one fault specification (grammar in the module docstring).

    Raises
    ------
    FaultError
        With one line naming the problem: unknown kind, message or channel, a missing,
        superfluous or malformed value, or a bad time.
    """
    m = _SPEC.fullmatch(text.strip())
    if m is None:
        raise _error(text, "expected KIND:TARGET[=VALUE]@WHEN, e.g. drop:RIG_PressuresA@2.0+0.05")
    try:
        kind = FaultKind(m["kind"].strip())
    except ValueError:
        kinds = ", ".join(k.value for k in FaultKind)
        raise _error(text, f"unknown kind {m['kind'].strip()!r}; kinds are {kinds}") from None
    target = _parse_target(text, kind, m["target"].strip())
    value = _parse_value(text, kind, target, m["value"])
    window = _parse_window(text, kind, m["when"])
    return Fault(kind, target, window, value, text.strip())


def check_within(faults: Iterable[Fault], duration: float) -> None:
    """Reject a fault that starts at or after the end of a run of ``duration`` s.

    Raises
    ------
    FaultError
        Naming the first such fault.
    """
    for f in faults:
        if f.window.start >= duration:
            raise FaultError(f"fault {f.text!r} starts at or after the end of the run ({duration:g} s)")


def parse_faults(texts: Iterable[str]) -> tuple[Fault, ...]:
    """Parse several specifications (the repeated ``--fault`` options)."""
    return tuple(parse_fault(t) for t in texts)


_TABLE_KEYS = ("kind", "target", "value", "start", "duration", "count", "rate")


def fault_from_table(raw: object) -> Fault:
    """The fault of one ``[[faults]]`` table of a scenario.

    Keys: ``kind`` and ``target`` (strings), ``value`` (a string with its unit, or an
    integer for ``dlc`` and ``counter-jump``), ``start``, ``duration``, ``rate``
    (numbers, s) and ``count`` (an integer), with the meanings of the text grammar,
    into which the table is written before it is parsed: both forms mean the same.

    Raises
    ------
    FaultError
        If a key is unknown or of the wrong type, or the fault is invalid.
    """
    if not isinstance(raw, dict):
        raise FaultError("a [[faults]] entry must be a table")
    unknown = raw.keys() - set(_TABLE_KEYS)
    if unknown:
        raise FaultError(f"unknown key(s) {', '.join(sorted(unknown))}; keys are {', '.join(_TABLE_KEYS)}")
    for key in ("kind", "target"):
        if not isinstance(raw.get(key), str):
            raise FaultError(f"{key} must be a string, got {raw.get(key)!r}")
    for key in ("start", "duration", "rate"):
        v = raw.get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int | float)):
            raise FaultError(f"{key} must be a number, got {v!r}")
    count, value = raw.get("count"), raw.get("value")
    if count is not None and (isinstance(count, bool) or not isinstance(count, int)):
        raise FaultError(f"count must be an integer, got {count!r}")
    if value is not None and (isinstance(value, bool) or not isinstance(value, str | int)):
        raise FaultError(f"value must be a string with its unit (or an integer), got {value!r}")
    when = "" if raw.get("start") is None else repr(float(raw["start"]))
    if raw.get("duration") is not None:
        when += f"+{float(raw['duration'])!r}"
    if count is not None:
        when += f"x{count}"
    if raw.get("rate") is not None:
        when += f"{',' if when else ''}rate={float(raw['rate'])!r}"
    value_text = "" if value is None else f"={value}"
    return parse_fault(f"{raw['kind']}:{raw['target']}{value_text}@{when}")
