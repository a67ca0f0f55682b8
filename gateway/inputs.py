"""Validity of the rig's inputs, as a TCU judges them.

One :class:`InputMonitor` watches every rig message of the DBC (``RIG_Solenoid``,
``RIG_PressuresA/B``, ``RIG_Speeds``) the way opendbc's ``CANParser`` and panda's RX
checks do:

* a frame whose E2E CRC fails or whose counter is not the expected one never updates
  the values (opendbc: "must have good counter and checksum to update data");
* a leaky counter-fault score, +1 per bad counter and -1 per good one, saturating at
  ``max_bad_counters``; the message is invalid while the score is at that limit
  (panda's ``MAX_WRONG_COUNTERS``);
* a timeout ``timeout_periods`` DBC periods after the last accepted frame, counted
  once per transition into timed-out;
* invalid until first seen.

Values are held in SI units (Pa, A, rad/s): the DBC carries MPa, A and rpm, and this is
the one place that converts. Every method takes ``now`` (s); nothing here reads a clock.

Decoding is a shift-and-mask of the payload as one little-endian integer, through the
layout :class:`clutch_gateway.dbc.codec.MessageCodec` precompiles from cantools' signal
definitions, with the unit factor to SI applied after cantools' ``raw * scale + offset``:
under 1 µs a frame against 2 µs for cantools' ``Message.decode`` and 20 µs for a
one-row block of the codec, which matters at 3 100 frames per simulated second, live
at 1 kHz and in a replay at many times real time. The tests compare it, bit for bit,
with cantools on every rig message.

Per tick, :meth:`InputMonitor.clutch_inputs` judges each message's state once for both
clutches (the speeds are inputs of both) and builds only the measurements an estimator
sees.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

import can
import numpy as np
from cantools.database.can import Database

from clutch_gateway.dbc.codec import MessageCodec
from clutch_gateway.dbc.e2e import profile2_crc_block
from clutch_gateway.dbc.units import PA_PER_MPA, RAD_S_PER_RPM
from clutch_gateway.gateway.e2e import E2EReceiver, E2EStatus
from clutch_gateway.gateway.estimators.base import CLUTCHES, ClutchInputs, InputState, Measurement

#: The rig's messages the gateway consumes: message -> signal -> factor from the DBC unit to SI.
RIG_INPUTS: Mapping[str, Mapping[str, float]] = MappingProxyType(
    {
        "RIG_Solenoid": MappingProxyType({"CurrentA": 1.0, "CurrentB": 1.0}),
        "RIG_PressuresA": MappingProxyType({f"PS{k}": PA_PER_MPA for k in range(1, 5)}),
        "RIG_PressuresB": MappingProxyType({f"PS{k}": PA_PER_MPA for k in range(1, 5)}),
        "RIG_Speeds": MappingProxyType(
            {"EngineSpeed": RAD_S_PER_RPM, "TurbineSpeed": RAD_S_PER_RPM, "OutputSpeed": RAD_S_PER_RPM}
        ),
    }
)


def clutch_sources(clutch: str) -> tuple[tuple[str, str], ...]:
    """(message, signal) of each input of ``clutch``, in the order of ``INPUT_NAMES``."""
    return (
        ("RIG_Solenoid", f"Current{clutch}"),
        (f"RIG_Pressures{clutch}", "PS4"),
        ("RIG_Speeds", "EngineSpeed"),
        ("RIG_Speeds", "TurbineSpeed"),
        ("RIG_Speeds", "OutputSpeed"),
    )


#: Timestamps are floats of seconds with µs resolution in logs; without a tolerance,
#: ``(1.0 + 0.005) - 1.0 < 0.005`` and a timeout would fire one tick late.
TIME_TOLERANCE = 1e-9


class FrameKind(enum.Enum):
    """What :meth:`InputMonitor.on_frame` made of a frame."""

    ACCEPTED = "accepted"
    REJECTED = "rejected"
    IGNORED = "ignored"
    UNKNOWN = "unknown"
    ERROR = "error"
    REMOTE = "remote"
    FD = "fd"


_OK, _STALE, _INVALID = InputState.OK, InputState.STALE, InputState.INVALID
_WRONG_CRC = E2EStatus.WRONG_CRC
_E2E_OK, _E2E_INITIAL, _E2E_OK_SOME_LOST = E2EStatus.OK, E2EStatus.INITIAL, E2EStatus.OK_SOME_LOST
_ACCEPTED = FrameKind.ACCEPTED
_NAN = math.nan
_REJECTED = FrameKind.REJECTED
#: Builds a named tuple from a tuple of its fields: what its constructor does, without the call.
_new = tuple.__new__

#: :meth:`InputMonitor.precheck`'s of one frame: whether its CRC holds, and its values (SI).
Prechecked = tuple[bool, list[float]]


class _Unpacker:
    """How to get the physical values (SI) of a message's data signals from one payload."""

    def __init__(self, codec: MessageCodec, factors: Mapping[str, float]) -> None:
        #: The message's codec, whose block decoding :meth:`InputMonitor.precheck` uses.
        self.codec = codec
        self.names = codec.signal_names
        if set(self.names) != set(factors):
            raise ValueError(f"{codec.name}: DBC signals {sorted(self.names)} differ from {sorted(factors)}")
        # cantools' value (raw * scale + offset), then the unit factor: the same two
        # roundings as decoding with cantools and converting, so the values are its own.
        #: First bit, mask, scale, offset and unit factor of each signal (what
        #: :meth:`InputMonitor.on_frame` applies, inlined, to every accepted frame).
        self.layout = tuple(
            (start, mask, scale, offset, factors[n])
            for n, (start, mask, scale, offset) in zip(self.names, codec.layout, strict=True)
        )


@dataclass(slots=True)
class MessageInput:
    """State of one rig message: E2E receiver, latest accepted values, counts."""

    name: str
    frame_id: int
    length: int
    timeout: float
    unpacker: _Unpacker
    receiver: E2EReceiver
    values: list[float]
    last_accepted: float | None = None
    counter_score: int = 0
    timed_out: bool = False
    frames: int = 0
    accepted: int = 0
    crc_errors: int = 0
    counter_errors: int = 0
    timeouts: int = 0
    malformed: int = 0


@dataclass(frozen=True)
class InputCounts:
    """Totals over every rig message, and the frames that were not rig inputs."""

    crc_errors: int = 0
    counter_errors: int = 0
    timeouts: int = 0
    malformed: int = 0
    unknown: int = 0
    ignored: int = 0
    error_frames: int = 0
    remote_frames: int = 0
    fd_frames: int = 0


@dataclass
class _Others:
    unknown: int = 0
    ignored: int = 0
    error_frames: int = 0
    remote_frames: int = 0
    fd_frames: int = 0


class InputMonitor:
    """Validity and latest values of the rig's inputs.

    Parameters
    ----------
    db : cantools Database
        The contract.
    timeout_periods : int
        A message times out this many DBC periods after its last accepted frame.
    max_bad_counters : int
        Counter-fault score (saturating) at which a message is invalid.
    """

    def __init__(self, db: Database, *, timeout_periods: int, max_bad_counters: int) -> None:
        self.max_bad_counters = max_bad_counters
        self.messages: dict[str, MessageInput] = {}
        # Every standard ID of the DBC: None marks a known message that is not a rig input.
        self._by_id: dict[int, MessageInput | None] = {
            m.frame_id: None for m in db.messages if not m.is_extended_frame
        }
        self._others = _Others()
        for name, factors in RIG_INPUTS.items():
            msg = db.get_message_by_name(name)
            if not msg.cycle_time:
                raise ValueError(f"{name}: the DBC gives no cycle time, so no timeout can be set")
            codec = MessageCodec(msg)
            unpacker = _Unpacker(codec, factors)
            state = MessageInput(
                name,
                codec.frame_id,
                codec.length,
                timeout_periods * msg.cycle_time * 1e-3,
                unpacker,
                E2EReceiver(codec.data_id),
                [math.nan] * len(unpacker.names),
            )
            self.messages[name] = state
            self._by_id[codec.frame_id] = state
        self._polled = tuple(self.messages.values())
        self._index = {
            (m.name, s): (m, i) for m in self.messages.values() for i, s in enumerate(m.unpacker.names)
        }
        # What a tick's zero-order hold holds: the inputs of every clutch, each once,
        # grouped by message (its state is judged once), and where each clutch's are in it.
        by_message: dict[str, list[str]] = {}
        for message, signal in dict.fromkeys(src for c in CLUTCHES for src in clutch_sources(c)):
            by_message.setdefault(message, []).append(signal)
        self._hold_plan = tuple(
            (self.messages[m], tuple(self._index[(m, s)][1] for s in signals))
            for m, signals in by_message.items()
        )
        order = [(m, s) for m, signals in by_message.items() for s in signals]
        self._clutch_slots = {c: tuple(order.index(src) for src in clutch_sources(c)) for c in CLUTCHES}
        self._held: list[Measurement] = []
        #: Time of the hold in ``_held``; NaN when a frame may have changed it since.
        self._held_at = math.nan

    def precheck(self, msgs: Sequence[can.Message]) -> list[Prechecked | None]:
        """What :meth:`on_frame` would compute of each of ``msgs`` from its payload alone, for all at once.

        A replay knows its frames ahead: the CRC of every rig frame and the values it
        would give are computed here per message, over arrays (the CRC table-driven, the
        values by :meth:`MessageCodec.decode <clutch_gateway.dbc.codec.MessageCodec.decode>`
        and the unit factor: the same shift, mask and two roundings as :meth:`on_frame`'s,
        so the same floats), and handed to :meth:`on_frame` with each frame. What depends on the
        frames before (the counter, the timeouts, the counts) is still judged there, frame
        by frame in order: the state after each frame is the one :meth:`on_frame` alone
        gives.

        Returns
        -------
        list
            Per frame, ``(crc_ok, values)``, or None for a frame that is not a rig
            message's data frame of its length (:meth:`on_frame` then checks it whole).
        """
        out: list[Prechecked | None] = [None] * len(msgs)
        ids = np.fromiter((m.arbitration_id for m in msgs), dtype=np.int64, count=len(msgs))
        for st in self._polled:
            mine = [
                i
                for i in np.flatnonzero(ids == st.frame_id).tolist()
                if not ((m := msgs[i]).is_error_frame or m.is_remote_frame or m.is_fd or m.is_extended_id)
                and len(m.data) == st.length
            ]
            if not mine:
                continue
            payloads = np.frombuffer(b"".join([msgs[i].data for i in mine]), dtype=np.uint8)
            payloads = payloads.reshape(len(mine), st.length)
            crc_ok = (profile2_crc_block(payloads, st.receiver.data_id) == payloads[:, 0]).tolist()
            unpacker = st.unpacker
            # The codec's raw * scale + offset, then the unit factor: on_frame's two roundings.
            decoded = unpacker.codec.decode(payloads)
            columns = [
                decoded[name] * factor
                for name, (*_, factor) in zip(unpacker.names, unpacker.layout, strict=True)
            ]
            values = np.column_stack(columns).tolist()
            for i, ok, v in zip(mine, crc_ok, values, strict=True):
                out[i] = (ok, v)
        return out

    def on_frame(self, msg: can.Message, now: float, checked: Prechecked | None = None) -> FrameKind:
        """Check one received frame and, if it passes, take its values as the latest.

        ``checked`` is :meth:`precheck`'s of this frame, if it was computed: the CRC's
        verdict and the values, which are then not computed again.
        """
        if msg.is_error_frame or msg.is_remote_frame or msg.is_fd or msg.is_extended_id:
            return self._other(msg)
        st = self._by_id.get(msg.arbitration_id)
        if st is None:
            return self._other(msg)
        self._held_at = _NAN
        st.frames += 1
        # _check_timeout, inlined: this runs on every received frame.
        last = st.last_accepted
        if not st.timed_out and last is not None and now - last >= st.timeout - TIME_TOLERANCE:
            st.timed_out = True
            st.timeouts += 1
        data = msg.data
        if len(data) != st.length:
            st.malformed += 1
            return _REJECTED
        if checked is None:
            status = st.receiver.check(data)
        elif checked[0]:
            status = st.receiver.check_counter(data)
        else:
            status = _WRONG_CRC
        # Identity tests, the common case first: an enum member hashes in Python.
        if status is not _E2E_OK and status is not _E2E_INITIAL and status is not _E2E_OK_SOME_LOST:
            if status is _WRONG_CRC:
                st.crc_errors += 1
            else:
                st.counter_errors += 1
                st.counter_score = min(st.counter_score + 1, self.max_bad_counters)
            return _REJECTED
        if st.counter_score:
            st.counter_score -= 1
        if checked is None:
            word = int.from_bytes(data, "little")
            # A loop, not a list comprehension: Python 3.11 runs a comprehension as a call of
            # its own, 0.4 µs of a 1.3 µs decode of two signals.
            values = []
            for start, mask, scale, offset, factor in st.unpacker.layout:
                values.append((((word >> start) & mask) * scale + offset) * factor)
            st.values = values
        else:
            st.values = checked[1]
        st.last_accepted = now
        st.timed_out = False
        st.accepted += 1
        return _ACCEPTED

    def _other(self, msg: can.Message) -> FrameKind:
        """Count a frame that is not a rig input's data frame, by what it is."""
        if msg.is_error_frame:
            self._others.error_frames += 1
            return FrameKind.ERROR
        if msg.is_remote_frame:
            self._others.remote_frames += 1
            return FrameKind.REMOTE
        if msg.is_fd:
            self._others.fd_frames += 1
            return FrameKind.FD
        if msg.is_extended_id or msg.arbitration_id not in self._by_id:
            self._others.unknown += 1
            return FrameKind.UNKNOWN
        self._others.ignored += 1
        return FrameKind.IGNORED

    def poll(self, now: float) -> None:
        """Count the messages that have timed out by ``now`` (once per silence)."""
        # _check_timeout, inlined: four messages every tick.
        for st in self._polled:
            last = st.last_accepted
            if not st.timed_out and last is not None and now - last >= st.timeout - TIME_TOLERANCE:
                st.timed_out = True
                st.timeouts += 1

    def state(self, st: MessageInput, now: float) -> tuple[InputState, float]:
        """State and age of message ``st`` at ``now``."""
        if st.last_accepted is None:
            return _INVALID, math.inf
        age = now - st.last_accepted
        if age < st.timeout - TIME_TOLERANCE and st.counter_score < self.max_bad_counters:
            return _OK, age
        if age < 2.0 * st.timeout - TIME_TOLERANCE:
            return _STALE, age
        return _INVALID, age

    def measurement(self, message: str, signal: str, now: float) -> Measurement:
        """Latest accepted value of ``message.signal`` (SI), its state and age at ``now``.

        Raises
        ------
        KeyError
            If the gateway does not consume that signal.
        """
        st, i = self._index[(message, signal)]
        state, age = self.state(st, now)
        return Measurement(st.values[i] if state is not InputState.INVALID else math.nan, state, age)

    def value_reader(self, signals: Sequence[tuple[str, str]]) -> Callable[[float], list[float]]:
        """A function of ``now`` giving each ``(message, signal)``'s :meth:`measurement` value at ``now``.

        The values alone, without building a :class:`Measurement` for each (what a
        replay records of every tick): NaN where the measurement's state is invalid.

        Raises
        ------
        KeyError
            If the gateway does not consume one of the signals.
        """
        plan = tuple(self._index[key] for key in signals)

        def read(now: float) -> list[float]:
            # measurement() gives NaN exactly when the state is invalid: never accepted, or
            # accepted two timeouts ago or more (a counter score only makes a message stale).
            out = []
            for st, i in plan:
                last = st.last_accepted
                valid = last is not None and now - last < 2.0 * st.timeout - TIME_TOLERANCE
                out.append(st.values[i] if valid else _NAN)
            return out

        return read

    def clutch_inputs(self, clutch: str, now: float) -> ClutchInputs:
        """The zero-order hold of clutch ``clutch``'s inputs at ``now``."""
        if self._held_at != now:
            self._hold(now)
        held = self._held
        a, b, c, d, e = self._clutch_slots[clutch]
        # tuple.__new__ is what the named tuple's own constructor calls, less its Python frame.
        return _new(ClutchInputs, (clutch, held[a], held[b], held[c], held[d], held[e]))

    def _hold(self, now: float) -> None:
        """Judge every input of the clutches at ``now``, each message once."""
        held: list[Measurement] = []
        append = held.append
        max_bad = self.max_bad_counters
        for st, signals in self._hold_plan:
            # self.state(st, now), inlined: four messages every tick.
            last = st.last_accepted
            if last is None:
                state, age = _INVALID, math.inf
            else:
                age = now - last
                timeout = st.timeout
                if age < timeout - TIME_TOLERANCE and st.counter_score < max_bad:
                    state = _OK
                elif age < 2.0 * timeout - TIME_TOLERANCE:
                    state = _STALE
                else:
                    state = _INVALID
            if state is _INVALID:
                invalid = _new(Measurement, (_NAN, state, age))
                for _ in signals:
                    append(invalid)
            else:
                values = st.values
                for i in signals:
                    append(_new(Measurement, (values[i], state, age)))
        self._held = held
        self._held_at = now

    def counts(self) -> InputCounts:
        """Totals of the checks so far."""
        crc = counter = timeouts = malformed = 0
        for m in self.messages.values():
            crc += m.crc_errors
            counter += m.counter_errors
            timeouts += m.timeouts
            malformed += m.malformed
        o = self._others
        return InputCounts(
            crc_errors=crc,
            counter_errors=counter,
            timeouts=timeouts,
            malformed=malformed,
            unknown=o.unknown,
            ignored=o.ignored,
            error_frames=o.error_frames,
            remote_frames=o.remote_frames,
            fd_frames=o.fd_frames,
        )
