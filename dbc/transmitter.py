"""The sending side of one DBC message: running E2E counter, clamp-and-count, seal.

As opendbc's ``CANPacker`` owns the counter and checksum of each message it packs, one
:class:`Transmitter` per message owns what every sender of the contract does to a frame
before it leaves: a value outside its signal's DBC range is clamped to the range and
counted (a transmitter reports its full scale; it does not wrap or refuse to send), the
4-bit counter runs on from frame to frame, and the AUTOSAR E2E Profile 2 CRC seals the
payload (:mod:`clutch_gateway.dbc.e2e`, the same CRC as
:func:`cantools.autosar.end_to_end.compute_profile2_crc`).
The rig frames blocks of ticks (:meth:`Transmitter.pack_block`), the gateway one frame at
a time (:meth:`Transmitter.pack`, or :meth:`Transmitter.pack_values` for the values in
signal order, what its 1 kHz estimate frames take); the fault injector re-seals a frame
whose counter it shifted (:meth:`Transmitter.reseal`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

import numpy as np
from cantools.database.can import Message

from clutch_gateway.dbc.codec import MessageCodec
from clutch_gateway.dbc.e2e import COUNTER_MODULO, CRC_INIT, CRC_TABLE, CRC_XOR_OUT, profile2_crc
from clutch_gateway.dbc.kernels import compiled, is_ahead_of_time, njit

#: Longest payload :func:`_seal_in_range` packs: its word is 64 bits.
_WORD_BYTES = 8
#: Values :func:`_seal_in_range` takes, the unused ones zero: one tuple type, so one
#: compiled specialisation for every message (numba's cache loads each of them at start-up,
#: some 10 ms apiece), where a tuple of each message's own length needs one per length.
_SEAL_WIDTH = 8


@njit(cache=True, error_model="numpy")
def _seal_in_range(plan, values, counter_word, length, data_id_):  # type: ignore[no-untyped-def]
    """``(True, word)``: the sealed payload of ``values`` by ``plan``; ``(False, 0)`` if one is out of range.

    ``plan`` holds one row ``(min, max, offset, scale, start bit)`` per data signal,
    ``values`` their physical values (the first ``len(plan)`` of them: the tuple is
    padded to :data:`_SEAL_WIDTH`), ``counter_word`` the counter in place. The
    arithmetic is :meth:`~clutch_gateway.dbc.codec.MessageCodec.encode_values`' (numba's
    ``round`` rounds half to even, as Python's does), so the same bytes; a value outside
    its range, or NaN, leaves the clamping and the refusal to the caller.
    """
    word = np.uint64(counter_word)
    for i in range(plan.shape[0]):
        v = values[i]
        if not plan[i, 0] <= v <= plan[i, 1]:
            return False, np.uint64(0)
        word |= np.uint64(round((v - plan[i, 2]) / plan[i, 3])) << np.uint64(plan[i, 4])
    crc = np.uint64(CRC_INIT)
    for j in range(1, length):
        crc = np.uint64(CRC_TABLE[crc ^ ((word >> np.uint64(8 * j)) & np.uint64(0xFF))])
    return True, word | np.uint64(CRC_TABLE[crc ^ np.uint64(data_id_)] ^ np.uint64(CRC_XOR_OUT))


class Transmitter:
    """Counter, range clamp and E2E seal of one message.

    Parameters
    ----------
    message : cantools Message
        A message of the contract (see :class:`clutch_gateway.dbc.codec.MessageCodec`).

    Attributes
    ----------
    counter : int
        E2E counter of the next frame, 0..15.
    clamped : int
        Values clamped to their DBC range so far.
    """

    def __init__(self, message: Message) -> None:
        self.codec = MessageCodec(message)
        self.name = self.codec.name
        self.frame_id = self.codec.frame_id
        self.length = self.codec.length
        #: Data signal -> its DBC range [min, max], physical units.
        self.ranges = self.codec.ranges()
        #: The data signals, in the order :meth:`pack_values` takes their values.
        self.signal_names = self.codec.signal_names
        self._bounds = tuple(self.ranges[n] for n in self.signal_names)
        # Range, offset, scale and first bit of each data signal, in signal order: what one
        # in-range frame needs, in one tuple per signal (the 1 kHz estimate frames).
        self._plan = np.array(
            [
                (lo, hi, offset, scale, start)
                for (lo, hi), (start, _, scale, offset) in zip(self._bounds, self.codec.layout, strict=True)
            ],
            dtype=np.float64,
        ).reshape(-1, 5)
        # A signal whose raw value could be negative (offset above its minimum) or a
        # payload wider than the word takes the codec's path for every frame.
        self._compiled = (
            self.length <= _WORD_BYTES
            and len(self._plan) <= _SEAL_WIDTH
            and bool(np.all(self._plan[:, 0] >= self._plan[:, 2]))
        )
        self._pad = (0.0,) * (_SEAL_WIDTH - len(self._plan))
        # The ahead-of-time build when the command loaded one (clutch_gateway.dbc.kernels).
        self._seal: Callable[..., tuple[bool, int]] = compiled(_seal_in_range)
        # numba's dispatcher would type values with an int among them (an IntEnum: Source,
        # Status) as another tuple, of mixed types; the ahead-of-time build converts each.
        self._as_floats = not is_ahead_of_time(self._seal)
        self._counter_start = self.codec.counter_start
        self._data_id = self.codec.data_id
        self.counter = 0
        self.clamped = 0

    def clamp(self, name: str, value: float) -> float:
        """``value`` clamped to the DBC range of signal ``name``, counted when it was outside.

        A NaN is returned as it is: it has no nearest value, and the encoder refuses it.
        """
        lo, hi = self.ranges[name]
        if lo <= value <= hi or math.isnan(value):
            return value
        self.clamped += 1
        return lo if value < lo else hi

    def pack(self, values: Mapping[str, float]) -> bytes:
        """One frame of ``values`` (every data signal), clamped, with the next counter, sealed.

        Raises
        ------
        ValueError
            If a signal is missing or unknown, or a value is NaN.
        """
        if values.keys() != self.ranges.keys():
            raise ValueError(
                f"{self.name}: expected signals {sorted(self.signal_names)}, got {sorted(values)}"
            )
        return self.pack_values([values[n] for n in self.signal_names])

    def pack_values(self, values: Sequence[float]) -> bytes:
        """:meth:`pack` of the values of the data signals in :attr:`signal_names` order.

        Raises
        ------
        ValueError
            If there is not one value per data signal, or a value is NaN.
        """
        if len(values) != len(self._plan):
            raise ValueError(
                f"{self.name}: expected {len(self._plan)} values ({', '.join(self.signal_names)}), "
                f"got {len(values)}"
            )
        if not self._compiled:
            return self._pack_clamped(values)
        # The common case, every value in range, in one compiled call (the 1 kHz estimate
        # frames: a third of the cost of the same in Python).
        sealed, word = self._seal(
            self._plan,
            (*map(float, values), *self._pad) if self._as_floats else (*values, *self._pad),
            (self.counter % COUNTER_MODULO) << self._counter_start,
            self.length,
            self._data_id,
        )
        if not sealed:
            return self._pack_clamped(values)
        self.counter = (self.counter + 1) % COUNTER_MODULO
        return int(word).to_bytes(self.length, "little")

    def _pack_clamped(self, values: Sequence[float]) -> bytes:
        """:meth:`pack_values` of values of which one at least is out of range or NaN."""
        for v, (lo, hi) in zip(values, self._bounds, strict=True):
            # A NaN is left for the encoder to refuse: it has no nearest value.
            if not lo <= v <= hi and not math.isnan(v):
                values = [self.clamp(n, x) for n, x in zip(self.signal_names, values, strict=True)]
                break
        payload = self.codec.encode_values(values, self.counter)
        self.counter = (self.counter + 1) % COUNTER_MODULO
        return payload

    def pack_block(self, values: Mapping[str, np.ndarray]) -> np.ndarray:
        """A block of ``n`` frames, one per row of ``values``, clamped, counted on, sealed.

        Parameters
        ----------
        values : mapping
            Every data signal -> array of ``n`` physical values.

        Returns
        -------
        ndarray, shape (n, length), uint8
            The payloads, with consecutive counters from :attr:`counter`.

        Raises
        ------
        ValueError
            If a signal is missing or unknown, or a value is NaN.
        """
        clamped = {}
        for name, v in values.items():
            if name in self.ranges:
                lo, hi = self.ranges[name]
                self.clamped += int(np.count_nonzero((v < lo) | (v > hi)))
                v = np.clip(v, lo, hi)
            clamped[name] = v
        n = len(next(iter(values.values()))) if values else 0
        counters = self.counter + np.arange(n)
        payloads = self.codec.encode(clamped, counters)
        if n:
            self.counter = int(counters[-1] + 1) % COUNTER_MODULO
        return payloads

    def reseal(self, payload: bytes | bytearray, counter: int) -> bytearray:
        """``payload`` with its counter set to ``counter`` (modulo 16) and its CRC recomputed.

        What a sender whose counter misbehaves puts on the bus: a frame that passes the
        CRC check and fails only the counter's.
        """
        start = self.codec.counter_start
        word = int.from_bytes(payload, "little") & ~((COUNTER_MODULO - 1) << start)
        word |= (counter % COUNTER_MODULO) << start
        data = bytearray(word.to_bytes(len(payload), "little"))
        data[0] = profile2_crc(data, self.codec.data_id)
        return data
