"""Receiver side of the contract's AUTOSAR E2E Profile 2 protection.

One :class:`E2EReceiver` per message keeps the last good counter and classifies each
reception as AUTOSAR's Profile 2 check does: the CRC first (a frame that fails it
changes no state), then the counter delta.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from clutch_gateway.dbc.e2e import COUNTER_MODULO, profile2_crc

#: Largest counter step still accepted as "some frames lost" (AUTOSAR MaxDeltaCounter).
DEFAULT_MAX_DELTA_COUNTER = 1


class E2EStatus(enum.Enum):
    """Outcome of checking one received frame."""

    INITIAL = "initial"
    OK = "ok"
    OK_SOME_LOST = "ok_some_lost"
    REPEATED = "repeated"
    WRONG_SEQUENCE = "wrong_sequence"
    WRONG_CRC = "wrong_crc"

    @property
    def accepted(self) -> bool:
        """Whether the frame's data may be used."""
        return self in (E2EStatus.INITIAL, E2EStatus.OK, E2EStatus.OK_SOME_LOST)


# Named once for the per-frame check (an enum member lookup costs some 0.2 µs).
_INITIAL, _OK, _OK_SOME_LOST = E2EStatus.INITIAL, E2EStatus.OK, E2EStatus.OK_SOME_LOST
_REPEATED, _WRONG_SEQUENCE, _WRONG_CRC = E2EStatus.REPEATED, E2EStatus.WRONG_SEQUENCE, E2EStatus.WRONG_CRC


@dataclass
class E2EReceiver:
    """Counter and CRC state of one received message.

    Parameters
    ----------
    data_id : int
        The message's ``E2EDataID`` from the DBC.
    max_delta_counter : int
        Counter steps from 2 up to this are accepted as lost frames; larger ones are a
        wrong sequence.
    """

    data_id: int
    max_delta_counter: int = DEFAULT_MAX_DELTA_COUNTER
    last_counter: int | None = None

    def check(self, payload: bytes | bytearray) -> E2EStatus:
        """Classify ``payload`` and, if its CRC holds, take its counter as the last one."""
        # crc_ok, inlined: this runs on every received frame.
        if len(payload) < 2 or profile2_crc(payload, self.data_id) != payload[0]:
            return _WRONG_CRC
        return self.check_counter(payload)

    def check_counter(self, payload: bytes | bytearray) -> E2EStatus:
        """:meth:`check` of a payload whose CRC is known to hold: its counter alone."""
        counter = payload[1] & 0x0F
        last, self.last_counter = self.last_counter, counter
        if last is None:
            return _INITIAL
        delta = (counter - last) % COUNTER_MODULO
        if delta == 1:
            return _OK
        if delta == 0:
            return _REPEATED
        if delta <= self.max_delta_counter:
            return _OK_SOME_LOST
        return _WRONG_SEQUENCE
