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
from collections.abc import Mapping, Sequence

import numpy as np
from cantools.database.can import Message

from clutch_gateway.dbc.codec import MessageCodec
from clutch_gateway.dbc.e2e import COUNTER_MODULO, profile2_crc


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
        self._plan = tuple(
            (lo, hi, offset, scale, start)
            for (lo, hi), (start, _, scale, offset) in zip(self._bounds, self.codec.layout, strict=True)
        )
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
        # The common case, every value in range, in one pass: the arithmetic of
        # MessageCodec.encode_values, so the same bytes.
        codec = self.codec
        word = (self.counter % COUNTER_MODULO) << codec.counter_start
        for v, (lo, hi, offset, scale, start) in zip(values, self._plan, strict=True):
            if not lo <= v <= hi:
                return self._pack_clamped(values)
            word |= round((v - offset) / scale) << start
        self.counter = (self.counter + 1) % COUNTER_MODULO
        length = codec.length
        # Byte 0, the CRC's, is still zero: the CRC does not cover it.
        crc = profile2_crc(word.to_bytes(length, "little"), codec.data_id)
        return (word | crc).to_bytes(length, "little")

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
