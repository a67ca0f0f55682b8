"""Bus load of the contract's schedule, computed from the DBC.

A classic CAN data frame with an 11-bit identifier and ``n`` data bytes has
``47 + 8 n`` bits between start of frame and the end of interframe space
(SOF 1, ID 11, RTR 1, IDE 1, r0 1, DLC 4, data 8n, CRC 15, CRC delimiter 1, ACK 2,
EOF 7, IFS 3). Bit stuffing adds one bit after five equal bits, over the
``34 + 8 n`` bits from SOF to the CRC; the worst case is ``floor((34 + 8 n - 1) / 4)``
stuff bits (Davis, Burns, Bril, Lukkien, "Controller Area Network (CAN) schedulability
analysis: refuted, revisited and revised", Real-Time Systems 35, 2007).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from cantools.database.can import Database

#: Nominal bit rate of the rig bus, bit/s (the DBC's ``Baudrate`` attribute default).
DEFAULT_BITRATE = 1_000_000


def frame_bits(data_bytes: int, *, worst_case_stuffing: bool) -> int:
    """Bits on the wire of one classic 11-bit data frame, interframe space included."""
    bits = 47 + 8 * data_bytes
    if worst_case_stuffing:
        bits += (34 + 8 * data_bytes - 1) // 4
    return bits


@dataclass(frozen=True)
class BusLoad:
    """Load of a schedule: frames per second and fraction of the bit rate."""

    frames_per_second: float
    bits_per_second_nominal: float
    bits_per_second_worst: float
    bitrate: int

    @property
    def nominal(self) -> float:
        """Fraction of the bit rate without stuff bits."""
        return self.bits_per_second_nominal / self.bitrate

    @property
    def worst_case(self) -> float:
        """Fraction of the bit rate with worst-case stuffing of every frame."""
        return self.bits_per_second_worst / self.bitrate


def bus_load(
    db: Database,
    *,
    periods_ms: Mapping[str, float] | None = None,
    bitrate: int = DEFAULT_BITRATE,
) -> BusLoad:
    """Load of every cyclic message at its ``GenMsgCycleTime`` (or the period given).

    Parameters
    ----------
    db : cantools Database
        The contract.
    periods_ms : mapping, optional
        Message name -> period in ms, replacing the DBC's cycle time (for example the
        estimate frames at a lower estimator rate).
    bitrate : int
        Bus bit rate in bit/s.
    """
    periods = dict(periods_ms or {})
    unknown = periods.keys() - {m.name for m in db.messages}
    if unknown:
        raise KeyError(f"unknown message(s): {', '.join(sorted(unknown))}")
    fps = nominal = worst = 0.0
    for msg in db.messages:
        period = periods.get(msg.name, msg.cycle_time)
        if not period:
            continue
        rate = 1000.0 / period
        fps += rate
        nominal += rate * frame_bits(msg.length, worst_case_stuffing=False)
        worst += rate * frame_bits(msg.length, worst_case_stuffing=True)
    return BusLoad(fps, nominal, worst, bitrate)
