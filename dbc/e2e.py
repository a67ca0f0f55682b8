"""AUTOSAR E2E Profile 2 protection of the contract's frames.

Layout (declared in ``clutch_rig.dbc``): ``CRC`` in byte 0, a 4-bit ``Counter`` in the
low nibble of byte 1, and the CRC-8H2F (polynomial 0x2F, initial value and final XOR
0xFF) over bytes 1..7 followed by the message's data ID, which the DBC declares in the
message attribute ``E2EDataID``. This is what
:func:`cantools.autosar.end_to_end.compute_profile2_crc` computes for an integer data ID.

The CRC here is table-driven and vectorised over blocks of frames: cantools' version
(through ``crccheck``) costs about 8 µs a frame, which alone would use a third of the
time budget of recording at 10x real time (3 100 frames per simulated second) and more
than the whole budget of a 50x log replay. The tests check the two against each other.
"""

from __future__ import annotations

import numpy as np
from cantools.database.can import Message

#: The counter runs 0..15 and wraps.
COUNTER_MODULO = 16

CRC_SIGNAL = "CRC"
COUNTER_SIGNAL = "Counter"

_POLY = 0x2F
#: Initial value of the CRC.
CRC_INIT = 0xFF
#: Final XOR of the CRC.
CRC_XOR_OUT = 0xFF


def _crc8h2f_table() -> np.ndarray:
    table = np.empty(256, dtype=np.uint8)
    for i in range(256):
        c = i
        for _ in range(8):
            c = ((c << 1) ^ _POLY) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        table[i] = c
    return table


#: The CRC-8H2F table, one entry per byte value.
CRC_TABLE = _crc8h2f_table()
_CRC_LIST = [int(v) for v in CRC_TABLE]


def data_id(message: Message) -> int:
    """Return the E2E data ID that the DBC declares for ``message``.

    Raises
    ------
    KeyError
        If the message carries no ``E2EDataID`` attribute.
    """
    assert message.dbc is not None
    return int(message.dbc.attributes["E2EDataID"].value)


def profile2_crc(payload: bytes | bytearray, data_id_: int) -> int:
    """Profile 2 CRC of one frame (byte 0 is not covered)."""
    crc = CRC_INIT
    for b in payload[1:]:
        crc = _CRC_LIST[crc ^ b]
    return _CRC_LIST[crc ^ data_id_] ^ CRC_XOR_OUT


def profile2_crc_block(payloads: np.ndarray, data_id_: int) -> np.ndarray:
    """Profile 2 CRCs of a block of frames, ``payloads`` of shape ``(n, length)`` uint8."""
    crc = np.full(payloads.shape[0], CRC_INIT, dtype=np.uint8)
    for col in range(1, payloads.shape[1]):
        crc = CRC_TABLE[crc ^ payloads[:, col]]
    out: np.ndarray = CRC_TABLE[crc ^ np.uint8(data_id_)] ^ np.uint8(CRC_XOR_OUT)
    return out


def crc_ok(payload: bytes | bytearray, data_id_: int) -> bool:
    """True when byte 0 of ``payload`` holds its Profile 2 CRC."""
    return len(payload) >= 2 and profile2_crc(payload, data_id_) == payload[0]


def counter_of(payload: bytes | bytearray) -> int:
    """The E2E counter of ``payload`` (low nibble of byte 1)."""
    return payload[1] & 0x0F
