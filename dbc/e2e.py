"""AUTOSAR E2E Profile 2 protection of the contract's frames.

Layout (declared in ``clutch_rig.dbc``): ``CRC`` in byte 0, a 4-bit ``Counter`` in the
low nibble of byte 1, the CRC computed by
:func:`cantools.autosar.end_to_end.compute_profile2_crc` over bytes 1..7 and the
message's data ID, which the DBC declares in the message attribute ``E2EDataID``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from cantools.autosar.end_to_end import compute_profile2_crc
from cantools.database.can import Message

#: The counter runs 0..15 and wraps.
COUNTER_MODULO = 16

CRC_SIGNAL = "CRC"
COUNTER_SIGNAL = "Counter"


def data_id(message: Message) -> int:
    """Return the E2E data ID that the DBC declares for ``message``.

    Raises
    ------
    KeyError
        If the message carries no ``E2EDataID`` attribute.
    """
    assert message.dbc is not None
    return int(message.dbc.attributes["E2EDataID"].value)


def protect(payload: bytes | bytearray, data_id_: int) -> bytes:
    """Return ``payload`` with its Profile 2 CRC written into byte 0."""
    crc = compute_profile2_crc(bytes(payload), data_id_)
    assert crc is not None
    out = bytearray(payload)
    out[0] = crc
    return bytes(out)


def crc_ok(payload: bytes | bytearray, data_id_: int) -> bool:
    """True when byte 0 of ``payload`` holds its Profile 2 CRC."""
    return len(payload) >= 2 and compute_profile2_crc(bytes(payload), data_id_) == payload[0]


def counter_of(payload: bytes | bytearray) -> int:
    """The E2E counter of ``payload`` (low nibble of byte 1)."""
    return payload[1] & 0x0F


@dataclass(frozen=True)
class Sealer:
    """Encodes one message strictly and seals it with counter and CRC.

    Parameters
    ----------
    message : cantools Message
        The DBC message; its ``E2EDataID`` attribute gives the data ID.
    """

    message: Message

    @property
    def data_id(self) -> int:
        """The message's E2E data ID."""
        return data_id(self.message)

    def seal(self, values: Mapping[str, float], counter: int) -> bytes:
        """Encode ``values`` (strict: every signal, inside its DBC range) with ``counter``."""
        signals = dict(values)
        signals[CRC_SIGNAL] = 0
        signals[COUNTER_SIGNAL] = counter % COUNTER_MODULO
        raw = self.message.encode(signals, strict=True)
        return protect(raw, self.data_id)
