"""The rig's CAN frames: measured channels -> sealed ``can.Message`` objects.

Which channel feeds which DBC signal, and the unit conversion at the interface
(SI inside the plant; MPa, A and rpm on the bus, as the DBC says), live here and only
here. Cycle times come from the DBC's ``GenMsgCycleTime``.

The framer does for each message what a :class:`clutch_gateway.dbc.transmitter.Transmitter`
does (clamp to the DBC range and count, run the E2E counter on, seal with the Profile 2
CRC), for all the messages of a block of ticks in one compiled call: the layouts are the
contract's (:class:`clutch_gateway.dbc.codec.MessageCodec` and cantools' signals), read once.
``record`` frames 1000 ticks a call and the live loop one, at a few microseconds per
tick instead of the tens a ``Transmitter.pack`` per frame costs;
``tests/plant/test_frames.py`` checks every payload against the transmitter's bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from types import MappingProxyType

import can
import numpy as np
from cantools.database.can import Database
from numba import njit

from clutch_gateway.dbc.busload import DEFAULT_BITRATE, frame_bits
from clutch_gateway.dbc.codec import MessageCodec
from clutch_gateway.dbc.e2e import COUNTER_MODULO, profile2_crc
from clutch_gateway.dbc.frame_block import FrameBlock
from clutch_gateway.dbc.units import PA_PER_MPA, RAD_S_PER_RPM
from clutch_gateway.plant.sensors import CHANNEL_INDEX

#: message -> signal -> (channel, factor from SI to the DBC unit).
SIGNAL_MAP: Mapping[str, Mapping[str, tuple[str, float]]] = MappingProxyType(
    {
        "RIG_Solenoid": {"CurrentA": ("current_a", 1.0), "CurrentB": ("current_b", 1.0)},
        "RIG_PressuresA": {f"PS{k}": (f"ps{k}_a", 1.0 / PA_PER_MPA) for k in range(1, 5)},
        "RIG_PressuresB": {f"PS{k}": (f"ps{k}_b", 1.0 / PA_PER_MPA) for k in range(1, 5)},
        "RIG_Speeds": {
            "EngineSpeed": ("engine_speed", 1.0 / RAD_S_PER_RPM),
            "TurbineSpeed": ("turbine_speed", 1.0 / RAD_S_PER_RPM),
            "OutputSpeed": ("output_speed", 1.0 / RAD_S_PER_RPM),
        },
    }
)


# Columns of the layout arrays the compiled framer reads.
_PERIOD, _COUNTER_START, _DATA_ID, _FIRST_SIGNAL, _LENGTH = range(5)  # per message (int)
_COLUMN, _START = range(2)  # per signal (int)
_FACTOR, _SCALE, _OFFSET, _MIN, _MAX = range(5)  # per signal (float)

#: Returned by :func:`_frame_block` for a value that is not a number (as the codec refuses it).
_NAN = -1


def _crc_table() -> np.ndarray:
    """The CRC-8H2F table of :mod:`clutch_gateway.dbc.e2e`, read through its public CRC.

    A one-byte payload covers no byte, so ``profile2_crc`` returns ``T[0xFF ^ id] ^ 0xFF``.
    """
    return np.array([profile2_crc(b"\0", v ^ 0xFF) ^ 0xFF for v in range(256)], dtype=np.int64)


@njit(cache=True, error_model="numpy")
def _frame_block(ticks, measured, messages, signals_int, signals_float, crc, state, data, meta):  # type: ignore[no-untyped-def]
    """Frame the messages due at ``ticks`` from ``measured``; return the number of frames.

    Frame ``n`` goes to ``data[n]`` (payload, CRC in byte 0) and ``meta[n]`` (row of
    ``measured``, message index, position among its tick's frames from 1), in bus order:
    by tick, then by frame ID. ``state[m]`` holds message ``m``'s next counter and its
    clamp count, updated. A value that is not a number returns :data:`_NAN` with
    ``meta[0]`` naming the message and signal.
    """
    n = 0
    for k in range(ticks.shape[0]):
        position = 0
        # The last row only closes the signal ranges.
        for m in range(messages.shape[0] - 1):
            if ticks[k] % messages[m, _PERIOD] != 0:
                continue
            position += 1
            # Signed 64-bit words: a signal in the top bits sets the sign bit, and the
            # bytes are read back masked, so the bit pattern is what counts.
            word = (state[m, 0] % COUNTER_MODULO) << messages[m, _COUNTER_START]
            for s in range(messages[m, _FIRST_SIGNAL], messages[m + 1, _FIRST_SIGNAL]):
                v = measured[k, signals_int[s, _COLUMN]] * signals_float[s, _FACTOR]
                if v < signals_float[s, _MIN]:
                    v = signals_float[s, _MIN]
                    state[m, 1] += 1
                elif v > signals_float[s, _MAX]:
                    v = signals_float[s, _MAX]
                    state[m, 1] += 1
                elif v != v:
                    meta[0, 0] = m
                    meta[0, 1] = s
                    return _NAN
                raw = np.int64(np.rint((v - signals_float[s, _OFFSET]) / signals_float[s, _SCALE]))
                word |= raw << signals_int[s, _START]
            length = messages[m, _LENGTH]
            for b in range(length):
                data[n, b] = (word >> (8 * b)) & 0xFF
            c = 0xFF
            for b in range(1, length):
                c = crc[c ^ data[n, b]]
            data[n, 0] = crc[c ^ messages[m, _DATA_ID]] ^ 0xFF
            state[m, 0] = (state[m, 0] + 1) % COUNTER_MODULO
            meta[n, 0] = k
            meta[n, 1] = m
            meta[n, 2] = position
            n += 1
    return n


class RigFramer:
    """Builds the rig's frames for blocks of ticks, with per-message E2E counters.

    Parameters
    ----------
    db : cantools Database
        The contract (``clutch_gateway.dbc.load_database()``).
    tick : float
        The rig's tick in s; every cycle time must be a whole number of ticks.
    channel : str
        Channel name written into each ``can.Message`` (what a log shows, e.g. ``vcan0``).
    bitrate : int
        Bus bit rate: the frames of one tick are stamped one after another, each when its
        last bit would have left the controller.
    """

    def __init__(
        self, db: Database, *, tick: float = 1e-3, channel: str = "vcan0", bitrate: int = DEFAULT_BITRATE
    ) -> None:
        self.channel = channel
        messages: list[list[int]] = []
        signals_int: list[list[int]] = []
        signals_float: list[list[float]] = []
        self._names: list[tuple[str, tuple[str, ...]]] = []
        for name in sorted(SIGNAL_MAP, key=lambda n: db.get_message_by_name(n).frame_id):
            codec = MessageCodec(db.get_message_by_name(name))
            if not codec.message.cycle_time:
                raise ValueError(f"{name}: the DBC gives no GenMsgCycleTime")
            period = codec.message.cycle_time * 1e-3
            period_ticks = round(period / tick)
            if period_ticks < 1 or abs(period_ticks * tick - period) > 1e-9:
                raise ValueError(f"{name}: cycle time {period * 1e3:g} ms is not a multiple of the tick")
            ranges = codec.ranges()
            if set(ranges) != set(SIGNAL_MAP[name]):
                raise ValueError(f"{name}: DBC signals {sorted(ranges)} differ from the rig's map")
            messages.append(
                [period_ticks, codec.counter_start, codec.data_id, len(signals_int), codec.length]
            )
            for sig, (ch, factor) in SIGNAL_MAP[name].items():
                signal = codec.message.get_signal_by_name(sig)
                signals_int.append([CHANNEL_INDEX[ch], signal.start])
                signals_float.append([factor, float(signal.scale), float(signal.offset), *ranges[sig]])
            self._names.append((name, tuple(SIGNAL_MAP[name])))
        messages.append([0, 0, 0, len(signals_int), 0])
        self._messages = np.array(messages, dtype=np.int64)
        self._signals_int = np.array(signals_int, dtype=np.int64)
        self._signals_float = np.array(signals_float, dtype=np.float64)
        self._crc = _crc_table()
        self._frame_ids = [db.get_message_by_name(name).frame_id for name, _ in self._names]
        self._lengths = [int(row[_LENGTH]) for row in messages[:-1]]
        #: Per message: next E2E counter, values clamped so far.
        self._state = np.zeros((len(self._names), 2), dtype=np.int64)
        self._slot = frame_bits(8, worst_case_stuffing=False) / bitrate
        # The frames of a tick depend only on its phase in the messages' common period:
        # per phase, each due frame's row in the tick's data, ID, length and delay, in the
        # order _frame_block writes them (by frame ID, its tick a multiple of its period).
        periods = [row[_PERIOD] for row in messages[:-1]]
        self._hyper = math.lcm(*periods)
        self._due = [
            tuple(
                (8 * i, self._frame_ids[m], self._lengths[m], (i + 1) * self._slot)
                for i, m in enumerate(m for m, period in enumerate(periods) if phase % period == 0)
            )
            for phase in range(self._hyper)
        ]
        # One tick's output, reused by the live loop's one-tick calls.
        self._tick_data = np.zeros((len(self._names), 8), dtype=np.uint8)
        self._tick_meta = np.zeros((len(self._names), 3), dtype=np.int64)
        self._tick = np.zeros(1, dtype=np.int64)

    @property
    def clamped(self) -> int:
        """Values clamped to their DBC range so far."""
        return int(self._state[:, 1].sum())

    def frames(self, ticks: np.ndarray, measured: np.ndarray, times: np.ndarray) -> list[can.Message]:
        """Frames due in a block of ticks, in bus order.

        Parameters
        ----------
        ticks : ndarray of int, shape (n,)
            Tick indices; a message is due at the ticks that are multiples of its period.
        measured : ndarray, shape (n, len(CHANNELS))
            Measured channels (SI) at those ticks.
        times : ndarray, shape (n,)
            Timestamp of each tick, s.

        Values outside a signal's DBC range are clamped to it and counted in
        :attr:`clamped`: a transducer reports its full scale, it does not wrap.

        Raises
        ------
        ValueError
            If a value is not a number (the contract's encoder refuses it too).
        """
        measured = np.ascontiguousarray(measured, dtype=np.float64)
        if len(ticks) == 1:
            return self._tick_frames(int(ticks[0]), measured, float(times[0]))
        return self.block(ticks, measured, times).messages()

    def block(self, ticks: np.ndarray, measured: np.ndarray, times: np.ndarray) -> FrameBlock:
        """The frames of :meth:`frames` as one :class:`~clutch_gateway.dbc.frame_block.FrameBlock`.

        The same frames, E2E counters and clamps as :meth:`frames`, which this advances
        in the same way: a block of ticks is framed by one or the other.
        """
        measured = np.ascontiguousarray(measured, dtype=np.float64)
        ticks = np.ascontiguousarray(ticks, dtype=np.int64)
        cap = len(ticks) * len(self._names)
        data = np.zeros((cap, 8), dtype=np.uint8)
        meta = np.zeros((cap, 3), dtype=np.int64)
        n = self._frame(ticks, measured, data, meta)
        stamps = (np.asarray(times)[meta[:n, 0]] + meta[:n, 2] * self._slot).tolist()
        index = meta[:n, 1].tolist()
        return FrameBlock(self.channel, stamps, [self._frame_ids[m] for m in index],
                          [self._lengths[m] for m in index], data[:n].tobytes())

    def _tick_frames(self, tick: int, measured: np.ndarray, time: float) -> list[can.Message]:
        """:meth:`frames` of one tick (the live loop's case): no allocation but the messages'."""
        self._tick[0] = tick
        self._frame(self._tick, measured, self._tick_data, self._tick_meta)
        blob = self._tick_data.tobytes()
        channel = self.channel
        out = []
        for offset, frame_id, length, delay in self._due[tick % self._hyper]:
            # Positional, as in FrameBlock.messages; the delay is the position's, as block() adds it.
            data = bytearray(blob[offset : offset + length])
            out.append(can.Message(time + delay, frame_id, False, False, False, channel, length, data))
        return out

    def _frame(self, ticks: np.ndarray, measured: np.ndarray, data: np.ndarray, meta: np.ndarray) -> int:
        n = int(
            _frame_block(
                ticks,
                measured,
                self._messages,
                self._signals_int,
                self._signals_float,
                self._crc,
                self._state,
                data,
                meta,
            )
        )
        if n == _NAN:
            name, signals = self._names[int(meta[0, 0])]
            signal = signals[int(meta[0, 1]) - int(self._messages[int(meta[0, 0]), _FIRST_SIGNAL])]
            raise ValueError(f"{name}.{signal}: nan is not a number it can encode")
        return n
