"""Fault injection: the faults of the grammar (:mod:`clutch_gateway.plant.fault_grammar`) applied.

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
move the others. A counter fault's re-seal is the message's
:meth:`clutch_gateway.dbc.transmitter.Transmitter.reseal`.
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Generic, Protocol, TypeVar

import can
import numpy as np
from cantools.database.can import Database

from clutch_gateway.dbc.e2e import COUNTER_MODULO, counter_of
from clutch_gateway.dbc.transmitter import Transmitter
from clutch_gateway.plant.fault_grammar import Fault, FaultError, FaultKind, Layer
from clutch_gateway.plant.frames import SIGNAL_MAP
from clutch_gateway.plant.sensors import CHANNEL_INDEX

#: Window edges are compared with this slack: tick times are ``k * 1e-3`` in floats.
TIME_TOLERANCE = 1e-9

#: The seed's children 0 and 1 are the rig's model error and sensor noise.
_SEED_STREAM = 2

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

#: Message carrying each channel.
_CHANNEL_MESSAGE: Mapping[str, str] = MappingProxyType(
    {ch: m for m, sigs in SIGNAL_MAP.items() for ch, _ in sigs.values()}
)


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
        #: Whether :meth:`on_commands` / :meth:`on_measured` can change anything at all:
        #: without such faults the rig skips the calls (and the views they take).
        self.has_command_faults = any(f.kind.layer is Layer.COMMAND for f in self.faults)
        self.has_sensor_faults = any(f.kind.layer is Layer.SENSOR for f in self.faults)
        #: Whether :meth:`on_frames` can change a frame: without such faults a recording
        #: writes its frames from blocks, never making them messages.
        self.has_frame_faults = bool(self._senders)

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
