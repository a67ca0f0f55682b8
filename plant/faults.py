"""Fault injection: what a broken rig, transducer or bus does to the gateway's inputs.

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
a channel one of :data:`plant.sensors.CHANNELS` (``ps4_a``, ``current_b``,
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

The layers: the dropout changes the command before the physics (the valve really loses
its current, so the measured current falls too); sensor faults change the measured
channels after the physics and before framing; frame faults change the sealed frames,
after the E2E protection, as a bus or a faulty sender would. Counter faults shift the
sender's counter for the rest of the run (a freeze is a step of -1 per frozen frame,
a jump a step of ``+K``) and re-seal the frame with a valid CRC, so each faulted frame
is exactly one counter error at a receiver; several frame faults on one frame apply in
the order counter, crc, dlc, delay, drop.

:class:`FaultInjector` applies a set of faults and counts, per fault, the frames or
ticks it changed. Random choices (``rate=``, the bit a CRC fault flips) come from a
generator seeded by the run's seed, one stream per fault, so adding a fault does not
move the others.
"""

from __future__ import annotations

import enum
import heapq
import itertools
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Generic, Protocol, TypeVar

import can
import numpy as np
from cantools.database.can import Database

from dbc.e2e import COUNTER_MODULO, counter_of
from dbc.transmitter import Transmitter
from plant.errors import PlantError
from plant.frames import RAD_S_PER_RPM, SIGNAL_MAP
from plant.sensors import CHANNEL_INDEX, CHANNELS

#: Window edges are compared with this slack: tick times are ``k * 1e-3`` in floats.
TIME_TOLERANCE = 1e-9

#: The seed's children 0 and 1 are the rig's model error and sensor noise.
_SEED_STREAM = 2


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


#: Order of the frame faults on one frame: the sender's counter first, then what the
#: bus does to the sealed frame.
_FRAME_ORDER = (
    FaultKind.COUNTER_FREEZE,
    FaultKind.COUNTER_JUMP,
    FaultKind.CRC,
    FaultKind.DLC,
    FaultKind.DELAY,
    FaultKind.DROP,
)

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
#: Message carrying each channel.
_CHANNEL_MESSAGE: Mapping[str, str] = MappingProxyType(
    {ch: m for m, sigs in SIGNAL_MAP.items() for ch, _ in sigs.values()}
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


@dataclass(frozen=True)
class FaultCount:
    """How many frames (frame faults) or ticks (sensor and command faults) a fault changed."""

    fault: Fault
    count: int

    @property
    def unit(self) -> str:
        """``frame(s)`` or ``tick(s)``, agreeing with :attr:`count`."""
        noun = "frame" if self.fault.kind.layer is Layer.FRAME else "tick"
        return noun if self.count == 1 else noun + "s"

    def __str__(self) -> str:
        return f"{self.fault}: {self.count} {self.unit}"


def _in_window(start: float, end: float, t: float) -> bool:
    return start - TIME_TOLERANCE <= t < end - TIME_TOLERANCE


@dataclass
class _FrameFault:
    fault: Fault
    rng: np.random.Generator
    end: float
    remaining: int | None
    bits: int
    count: int = 0

    def hits(self, t: float) -> bool:
        """Whether the frame at bus time ``t`` is one this fault acts on."""
        w = self.fault.window
        if not _in_window(w.start, self.end, t):
            return False
        if self.remaining is not None:
            if self.remaining == 0:
                return False
            self.remaining -= 1
        elif w.rate is not None and not self.rng.random() < w.rate:
            return False
        self.count += 1
        return True

    def spent(self, t: float) -> bool:
        """Whether no frame at or after ``t`` can be hit."""
        return t >= self.end - TIME_TOLERANCE or self.remaining == 0


class _Scheduled(Protocol):
    fault: Fault

    def spent(self, t: float) -> bool: ...


_F = TypeVar("_F", bound=_Scheduled)


class _Schedule(Generic[_F]):
    """Faults by start time, so that a frame or block of ticks looks only at those that can
    act on it: a long schedule (a fault every second for hours) would otherwise cost every
    frame a look at every fault. Times asked about must not decrease."""

    def __init__(self) -> None:
        self._pending: list[tuple[float, int, _F]] = []
        self._active: list[tuple[int, _F]] = []
        self._order = itertools.count()

    def add(self, fault: _F) -> None:
        heapq.heappush(self._pending, (fault.fault.window.start, next(self._order), fault))

    def active(self, first: float, last: float) -> list[_F]:
        """The faults that can act in ``[first, last]``, in the order they were added."""
        added = False
        while self._pending and self._pending[0][0] - TIME_TOLERANCE <= last:
            _, order, fault = heapq.heappop(self._pending)
            self._active.append((order, fault))
            added = True
        if added:
            self._active.sort(key=lambda item: item[0])
        if any(f.spent(first) for _, f in self._active):
            self._active = [(order, f) for order, f in self._active if not f.spent(first)]
        return [f for _, f in self._active]


@dataclass
class _Sender:
    """What the frame faults need of one message, and its counter shift."""

    tx: Transmitter
    faults: _Schedule[_FrameFault] = field(default_factory=_Schedule)
    counter_shift: int = 0


@dataclass
class _TickFault:
    fault: Fault
    column: int
    end: float
    held: float | None = None
    count: int = 0

    def spent(self, t: float) -> bool:
        """Whether no tick at or after ``t`` lies in the window."""
        return t >= self.end - TIME_TOLERANCE


class FaultInjector:
    """Applies faults in their layers and counts what each one changed.

    The rig calls :meth:`on_commands` and :meth:`on_measured` for every block of ticks;
    the recorder and the live loop pass every block of frames through :meth:`on_frames`
    (and the recorder, at the end, writes what :meth:`flush` still holds back).

    Parameters
    ----------
    faults : sequence of Fault
        The faults; none makes every hook a pass-through.
    db : cantools Database
        The contract: frame IDs, lengths, E2E data IDs and cycle times of the messages.
    seed : int
        The run's seed; each fault draws from its own stream of it.

    Raises
    ------
    FaultError
        If a DLC fault gives the message's own length (no fault at all), or a spike
        without duration is on a message the DBC gives no cycle time.
    """

    def __init__(self, faults: Sequence[Fault], db: Database, *, seed: int = 0) -> None:
        self.faults = tuple(faults)
        streams = np.random.SeedSequence(seed).spawn(_SEED_STREAM + 1)[_SEED_STREAM].spawn(len(self.faults))
        rngs = [np.random.default_rng(s) for s in streams]
        self._senders: dict[int, _Sender] = {}
        self._sensor: _Schedule[_TickFault] = _Schedule()
        self._command: _Schedule[_TickFault] = _Schedule()
        self._appliers: list[_FrameFault | _TickFault] = []
        for f, rng in zip(self.faults, rngs, strict=True):
            w = f.window
            if f.kind.layer is Layer.FRAME:
                msg = db.get_message_by_name(f.target)
                if f.kind is FaultKind.DLC and f.value == msg.length:
                    raise FaultError(f"fault {f.text!r}: {msg.length} bytes is {f.target}'s own length")
                end = math.inf if w.duration is None else w.start + w.duration
                ff = _FrameFault(f, rng, end, w.count, 8 * msg.length)
                self._appliers.append(ff)
                self._senders.setdefault(msg.frame_id, _Sender(Transmitter(msg))).faults.add(ff)
                continue
            if w.duration is None:
                message = _CHANNEL_MESSAGE[f.target]
                cycle = db.get_message_by_name(message).cycle_time
                if not cycle:
                    raise FaultError(f"fault {f.text!r}: {message} has no cycle time: give a duration")
                duration = cycle * 1e-3
            else:
                duration = w.duration
            tf = _TickFault(f, CHANNEL_INDEX[f.target], w.start + duration)
            self._appliers.append(tf)
            (self._command if f.kind.layer is Layer.COMMAND else self._sensor).add(tf)
        self._last_row: np.ndarray | None = None
        self._held: list[tuple[float, int, can.Message]] = []
        self._sequence = itertools.count()

    def _rows(self, tf: _TickFault, times: np.ndarray) -> np.ndarray:
        start = tf.fault.window.start
        rows: np.ndarray = (times >= start - TIME_TOLERANCE) & (times < tf.end - TIME_TOLERANCE)
        tf.count += int(np.count_nonzero(rows))
        return rows

    def on_commands(self, times: np.ndarray, columns: Mapping[str, np.ndarray]) -> None:
        """Apply the dropouts to the command inputs of a block of ticks, in place.

        Parameters
        ----------
        times : ndarray, shape (n,)
            Scenario time of each tick, s.
        columns : mapping
            Input name -> writable view of its column of the block's commands.
        """
        if not len(times):
            return
        for tf in self._command.active(float(times[0]), float(times[-1])):
            columns[tf.fault.target][self._rows(tf, times)] = 0.0

    def on_measured(self, times: np.ndarray, measured: np.ndarray) -> None:
        """Apply the sensor faults to a block of measured channels (SI), in place.

        Parameters
        ----------
        times : ndarray, shape (n,)
            Scenario time of each tick, s.
        measured : ndarray, shape (n, len(CHANNELS))
            What the transducers report.
        """
        active = self._sensor.active(float(times[0]), float(times[-1])) if len(times) else []
        for tf in active:
            rows = self._rows(tf, times)
            if not rows.any():
                continue
            column = measured[:, tf.column]
            f = tf.fault
            if f.kind is FaultKind.STUCK:
                if tf.held is None:
                    first = int(np.argmax(rows))
                    if f.value is not None:
                        tf.held = f.value
                    elif first > 0:
                        tf.held = float(column[first - 1])
                    elif self._last_row is not None:
                        tf.held = float(self._last_row[tf.column])
                    else:
                        tf.held = float(column[first])
                column[rows] = tf.held
            elif f.kind is FaultKind.DRIFT:
                assert f.value is not None
                column[rows] += f.value * (times[rows] - f.window.start)
            else:
                assert f.value is not None
                column[rows] += f.value
        if len(measured):
            # A sensor that sticks at a block's first tick holds what it last reported.
            self._last_row = measured[-1].copy()

    def on_frames(self, frames: Sequence[can.Message], *, origin: float, horizon: float) -> list[can.Message]:
        """Apply the frame faults to a block of sealed frames.

        Parameters
        ----------
        frames : sequence of can.Message
            The framer's frames of a block of ticks, in bus order.
        origin : float
            Timestamp of scenario time 0 in the frames, s.
        horizon : float
            Timestamp of the end of the block: delayed frames stamped before it are
            released with this block, the others held for a later one.

        Returns
        -------
        list of can.Message
            The frames to send or write, ordered by timestamp.
        """
        if not self._senders and not self._held:
            return list(frames)
        out: list[can.Message] = []
        for msg in frames:
            sender = self._senders.get(msg.arbitration_id)
            faulted = msg if sender is None else self._disturb(msg, sender, msg.timestamp - origin)
            if faulted is None:
                continue
            if faulted.timestamp > msg.timestamp:
                heapq.heappush(self._held, (faulted.timestamp, next(self._sequence), faulted))
            else:
                out.append(faulted)
        released = False
        while self._held and self._held[0][0] < horizon:
            out.append(heapq.heappop(self._held)[2])
            released = True
        if released:
            out.sort(key=lambda m: m.timestamp)
        return out

    def flush(self) -> list[can.Message]:
        """The delayed frames still held back, in time order (the end of a recording)."""
        return [heapq.heappop(self._held)[2] for _ in range(len(self._held))]

    def _disturb(self, msg: can.Message, sender: _Sender, t: float) -> can.Message | None:
        hits = [ff for ff in sender.faults.active(t, t) if ff.hits(t)]
        if len(hits) > 1:
            hits.sort(key=lambda ff: _FRAME_ORDER.index(ff.fault.kind))
        if not hits and sender.counter_shift % COUNTER_MODULO == 0:
            return msg
        data = bytearray(msg.data)
        stamp = msg.timestamp
        for ff in hits:
            kind = ff.fault.kind
            if kind is FaultKind.COUNTER_FREEZE:
                sender.counter_shift -= 1
            elif kind is FaultKind.COUNTER_JUMP:
                assert ff.fault.value is not None
                sender.counter_shift += int(ff.fault.value)
        if sender.counter_shift % COUNTER_MODULO:
            data = sender.tx.reseal(data, counter_of(data) + sender.counter_shift)
        for ff in hits:
            kind = ff.fault.kind
            if kind is FaultKind.CRC:
                # Any payload bit but the CRC byte and the counter nibble: a corrupted
                # value the CRC (Hamming distance >= 2) is certain to catch.
                bit = int(ff.rng.integers(12, ff.bits))
                data[bit // 8] ^= 1 << (bit % 8)
            elif kind is FaultKind.DLC:
                assert ff.fault.value is not None
                n = int(ff.fault.value)
                data = data[:n].ljust(n, b"\0")
            elif kind is FaultKind.DELAY:
                assert ff.fault.value is not None
                stamp += ff.fault.value
            elif kind is FaultKind.DROP:
                return None
        return can.Message(
            timestamp=stamp,
            arbitration_id=msg.arbitration_id,
            is_extended_id=msg.is_extended_id,
            dlc=len(data),
            data=bytes(data),
            channel=msg.channel,
        )

    def counts(self) -> tuple[FaultCount, ...]:
        """Frames or ticks changed so far by each fault, in the order given."""
        return tuple(FaultCount(a.fault, a.count) for a in self._appliers)
