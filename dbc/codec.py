"""Block encoding and decoding of the contract's messages, compiled from cantools' definitions.

cantools parses the DBC and stays the reference codec (the tests compare every message
against ``Message.encode(strict=True)`` and ``Message.decode``). Its per-frame cost
(about 9 µs to encode strictly, 2 µs to decode) is fine for a frame now and then but
not for recording 3 100 frames per simulated second at 10x real time, or replaying a
log at 50x, so this module packs and unpacks whole blocks of frames with numpy.

Only what the contract uses is supported: little-endian, unsigned, linear signals in
frames of up to 8 bytes. Anything else is refused when the codec is built.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from cantools.database.can import Message

from clutch_gateway.dbc.e2e import (
    COUNTER_MODULO,
    COUNTER_SIGNAL,
    CRC_SIGNAL,
    data_id,
    profile2_crc,
    profile2_crc_block,
)


@dataclass(frozen=True)
class _Field:
    name: str
    start: int
    length: int
    scale: float
    offset: float
    minimum: float
    maximum: float

    @property
    def mask(self) -> int:
        """Bit mask of the raw value."""
        return (1 << self.length) - 1


class MessageCodec:
    """Vectorised, E2E-sealing codec of one DBC message.

    Parameters
    ----------
    message : cantools Message
        A message of the contract: CRC and Counter signals, the rest little-endian,
        unsigned and linear.

    Raises
    ------
    ValueError
        If the message uses a layout this codec does not implement.
    """

    def __init__(self, message: Message) -> None:
        if message.length > 8 or message.is_container or message.is_multiplexed():
            raise ValueError(f"{message.name}: only plain frames of up to 8 bytes are supported")
        fields = []
        for sig in message.signals:
            if sig.byte_order != "little_endian" or sig.is_signed or sig.is_float or sig.is_multiplexer:
                raise ValueError(
                    f"{message.name}.{sig.name}: only little-endian unsigned integers are supported"
                )
            scale, offset = float(sig.scale), float(sig.offset)
            # A signal without a declared range may take every value its bits hold.
            lo = offset if sig.minimum is None else float(sig.minimum)
            hi = offset + scale * ((1 << sig.length) - 1) if sig.maximum is None else float(sig.maximum)
            fields.append(_Field(sig.name, sig.start, sig.length, scale, offset, lo, hi))
        self.message = message
        self.name: str = message.name
        self.frame_id: int = message.frame_id
        self.length: int = message.length
        self.data_id = data_id(message)
        self._fields = {f.name: f for f in fields}
        self.signal_names = tuple(f.name for f in fields if f.name not in (CRC_SIGNAL, COUNTER_SIGNAL))
        self._data_fields = tuple(self._fields[n] for n in self.signal_names)
        self._data_names = frozenset(self.signal_names)
        #: The precompiled layout of the data signals, in :attr:`signal_names` order: first
        #: bit, bit mask, scale and offset of each, so that a frame is one integer and a
        #: shift, a mask and a multiply-add per signal (no dictionary, no per-signal object).
        self.layout: tuple[tuple[int, int, float, float], ...] = tuple(
            (f.start, f.mask, f.scale, f.offset) for f in self._data_fields
        )
        self._limits = tuple(
            (f.name, f.start, f.scale, f.offset, f.minimum, f.maximum) for f in self._data_fields
        )
        #: First bit of the E2E counter in the payload (little-endian bit numbering).
        self.counter_start: int = self._fields[COUNTER_SIGNAL].start

    def ranges(self) -> dict[str, tuple[float, float]]:
        """The DBC range [min, max] of each data signal (physical units)."""
        return {n: (self._fields[n].minimum, self._fields[n].maximum) for n in self.signal_names}

    def encode(self, values: Mapping[str, np.ndarray], counters: np.ndarray) -> np.ndarray:
        """Encode and seal a block of frames.

        Parameters
        ----------
        values : mapping
            Every data signal -> array of physical values, all of one length ``n``.
            Values must lie inside the signal's DBC range (clamp and count before).
        counters : ndarray
            E2E counter of each frame (taken modulo 16).

        Returns
        -------
        ndarray, shape (n, length), uint8
            The payloads, CRC in byte 0.

        Raises
        ------
        ValueError
            If a signal is missing or unknown, or a value is outside its DBC range or
            not finite (cantools' ``strict`` encoding, for a block).
        """
        if set(values) != set(self.signal_names):
            raise ValueError(
                f"{self.name}: expected signals {sorted(self.signal_names)}, got {sorted(values)}"
            )
        n = len(counters)
        word = (np.asarray(counters, dtype=np.uint64) % np.uint64(COUNTER_MODULO)) << np.uint64(
            self._fields[COUNTER_SIGNAL].start
        )
        for name in self.signal_names:
            f = self._fields[name]
            v = np.asarray(values[name], dtype=np.float64)
            if v.shape != (n,):
                raise ValueError(f"{self.name}.{name}: expected {n} values, got shape {v.shape}")
            if not np.all((v >= f.minimum) & (v <= f.maximum)):
                bad = v[~((v >= f.minimum) & (v <= f.maximum))][0]
                raise ValueError(f"{self.name}.{name}: {float(bad)!r} outside [{f.minimum:g}, {f.maximum:g}]")
            raw = np.round((v - f.offset) / f.scale).astype(np.uint64)
            word |= raw << np.uint64(f.start)
        payloads = word.astype("<u8").view(np.uint8).reshape(n, 8)[:, : self.length].copy()
        payloads[:, 0] = profile2_crc_block(payloads, self.data_id)
        return payloads

    def encode_one(self, values: Mapping[str, float], counter: int) -> bytes:
        """Encode and seal one frame, strictly as :meth:`encode` does for a block.

        The same arithmetic on one Python integer: a few µs a frame with its CRC, against
        some 60 µs for a one-row block (numpy's per-call overhead).
        """
        if values.keys() != self._data_names:
            raise ValueError(
                f"{self.name}: expected signals {sorted(self.signal_names)}, got {sorted(values)}"
            )
        return self.encode_values([values[n] for n in self.signal_names], counter)

    def encode_values(self, values: Sequence[float], counter: int) -> bytes:
        """:meth:`encode_one` of the data signals' values given in :attr:`signal_names` order.

        What a sender that fills the same message every tick calls: no mapping to build
        and check, the same strict range check and the same bytes.

        Raises
        ------
        ValueError
            If there is not one value per data signal, or a value is outside its DBC
            range or not finite.
        """
        if len(values) != len(self._limits):
            raise ValueError(
                f"{self.name}: expected {len(self._limits)} values ({', '.join(self.signal_names)}), "
                f"got {len(values)}"
            )
        word = (counter % COUNTER_MODULO) << self.counter_start
        for v, (name, start, scale, offset, lo, hi) in zip(values, self._limits, strict=True):
            if not lo <= v <= hi:
                raise ValueError(f"{self.name}.{name}: {float(v)!r} outside [{lo:g}, {hi:g}]")
            word |= round((v - offset) / scale) << start
        # Byte 0, the CRC's, is still zero: the CRC does not cover it.
        return (word | profile2_crc(word.to_bytes(self.length, "little"), self.data_id)).to_bytes(
            self.length, "little"
        )

    def decode_one(self, data: bytes | bytearray) -> list[float]:
        """Physical values of the data signals of one payload, in :attr:`signal_names` order."""
        word = int.from_bytes(data, "little")
        return [((word >> start) & mask) * scale + offset for start, mask, scale, offset in self.layout]

    def decode(self, payloads: np.ndarray) -> dict[str, np.ndarray]:
        """Physical values of every signal of a block of payloads ``(n, length)`` uint8."""
        if payloads.ndim != 2 or payloads.shape[1] != self.length:
            raise ValueError(
                f"{self.name}: expected payloads of shape (n, {self.length}), got {payloads.shape}"
            )
        padded = np.zeros((payloads.shape[0], 8), dtype=np.uint8)
        padded[:, : self.length] = payloads
        word = padded.view("<u8").reshape(-1)
        out = {}
        for f in self._fields.values():
            raw = (word >> np.uint64(f.start)) & np.uint64((1 << f.length) - 1)
            out[f.name] = raw.astype(np.float64) * f.scale + f.offset
        return out
