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

Decoding is a shift-and-mask of the payload as one little-endian integer, compiled from
cantools' signal definitions: about 1 µs a frame against 2 µs for cantools'
``Message.decode`` and 20 µs for a one-row block of :class:`clutch_gateway.dbc.codec.MessageCodec`,
which matters when a replay runs 3 100 frames per simulated second at many times real
time. The tests compare it with cantools on every rig message.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import can
from cantools.database.can import Database

from clutch_gateway.dbc.codec import MessageCodec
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


class _Unpacker:
    """Physical values (SI) of a message's data signals from one payload."""

    def __init__(self, codec: MessageCodec, factors: Mapping[str, float]) -> None:
        self.names = codec.signal_names
        if set(self.names) != set(factors):
            raise ValueError(f"{codec.name}: DBC signals {sorted(self.names)} differ from {sorted(factors)}")
        self._codec = codec
        self._factors = tuple(factors[n] for n in self.names)

    def unpack(self, data: bytes | bytearray) -> list[float]:
        return [v * f for v, f in zip(self._codec.decode_one(data), self._factors, strict=True)]


@dataclass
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
        self._index = {
            (m.name, s): (m, i) for m in self.messages.values() for i, s in enumerate(m.unpacker.names)
        }
        self._clutch_index = {c: tuple(self._index[src] for src in clutch_sources(c)) for c in CLUTCHES}

    def on_frame(self, msg: can.Message, now: float) -> FrameKind:
        """Check one received frame and, if it passes, take its values as the latest."""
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
        st = self._by_id[msg.arbitration_id]
        if st is None:
            self._others.ignored += 1
            return FrameKind.IGNORED
        st.frames += 1
        self._check_timeout(st, now)
        data = msg.data
        if len(data) != st.length:
            st.malformed += 1
            return FrameKind.REJECTED
        status = st.receiver.check(data)
        if status is E2EStatus.WRONG_CRC:
            st.crc_errors += 1
            return FrameKind.REJECTED
        if not status.accepted:
            st.counter_errors += 1
            st.counter_score = min(st.counter_score + 1, self.max_bad_counters)
            return FrameKind.REJECTED
        st.counter_score = max(st.counter_score - 1, 0)
        st.values = st.unpacker.unpack(data)
        st.last_accepted = now
        st.timed_out = False
        st.accepted += 1
        return FrameKind.ACCEPTED

    def poll(self, now: float) -> None:
        """Count the messages that have timed out by ``now`` (once per silence)."""
        for st in self.messages.values():
            self._check_timeout(st, now)

    def _check_timeout(self, st: MessageInput, now: float) -> None:
        if (
            not st.timed_out
            and st.last_accepted is not None
            and now - st.last_accepted >= st.timeout - TIME_TOLERANCE
        ):
            st.timed_out = True
            st.timeouts += 1

    def state(self, st: MessageInput, now: float) -> tuple[InputState, float]:
        """State and age of message ``st`` at ``now``."""
        if st.last_accepted is None:
            return InputState.INVALID, math.inf
        age = now - st.last_accepted
        if age < st.timeout - TIME_TOLERANCE and st.counter_score < self.max_bad_counters:
            return InputState.OK, age
        if age < 2.0 * st.timeout - TIME_TOLERANCE:
            return InputState.STALE, age
        return InputState.INVALID, age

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

    def clutch_inputs(self, clutch: str, now: float) -> ClutchInputs:
        """The zero-order hold of clutch ``clutch``'s inputs at ``now``."""
        ms = []
        for st, i in self._clutch_index[clutch]:
            state, age = self.state(st, now)
            ms.append(Measurement(st.values[i] if state is not InputState.INVALID else math.nan, state, age))
        return ClutchInputs(clutch, *ms)

    def counts(self) -> InputCounts:
        """Totals of the checks so far."""
        ms = self.messages.values()
        o = self._others
        return InputCounts(
            crc_errors=sum(m.crc_errors for m in ms),
            counter_errors=sum(m.counter_errors for m in ms),
            timeouts=sum(m.timeouts for m in ms),
            malformed=sum(m.malformed for m in ms),
            unknown=o.unknown,
            ignored=o.ignored,
            error_frames=o.error_frames,
            remote_frames=o.remote_frames,
            fd_frames=o.fd_frames,
        )
