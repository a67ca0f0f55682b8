"""The rig's CAN frames: measured channels -> sealed ``can.Message`` objects.

Which channel feeds which DBC signal, and the unit conversion at the interface
(SI inside the plant; MPa, A and rpm on the bus, as the DBC says), live here and only
here. Cycle times come from the DBC's ``GenMsgCycleTime``. Frames are built a block of
ticks at a time (:meth:`clutch_gateway.dbc.transmitter.Transmitter.pack_block`, which also clamps to
the DBC range, counts on and seals), which is what lets ``record`` run far faster than
real time.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import can
import numpy as np
from cantools.database.can import Database

from clutch_gateway.dbc.busload import DEFAULT_BITRATE, frame_bits
from clutch_gateway.dbc.transmitter import Transmitter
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


@dataclass(frozen=True)
class _Outgoing:
    tx: Transmitter
    period_ticks: int
    signals: tuple[tuple[str, int, float], ...]  # name, column, factor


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
        self._out: list[_Outgoing] = []
        for name in sorted(SIGNAL_MAP, key=lambda n: db.get_message_by_name(n).frame_id):
            tx = Transmitter(db.get_message_by_name(name))
            if not tx.codec.message.cycle_time:
                raise ValueError(f"{name}: the DBC gives no GenMsgCycleTime")
            period = tx.codec.message.cycle_time * 1e-3
            period_ticks = round(period / tick)
            if period_ticks < 1 or abs(period_ticks * tick - period) > 1e-9:
                raise ValueError(f"{name}: cycle time {period * 1e3:g} ms is not a multiple of the tick")
            if set(tx.ranges) != set(SIGNAL_MAP[name]):
                raise ValueError(f"{name}: DBC signals {sorted(tx.ranges)} differ from the rig's map")
            sigs = tuple((sig, CHANNEL_INDEX[ch], factor) for sig, (ch, factor) in SIGNAL_MAP[name].items())
            self._out.append(_Outgoing(tx, period_ticks, sigs))
        self._slot = frame_bits(8, worst_case_stuffing=False) / bitrate

    @property
    def clamped(self) -> int:
        """Values clamped to their DBC range so far."""
        return sum(item.tx.clamped for item in self._out)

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
        """
        ticks = np.asarray(ticks)
        if len(ticks) == 1:
            # The live loop's case: numpy's per-call overhead (tens of µs per message) would
            # cost a third of the 1 ms tick, one integer per frame costs a few µs.
            return self._frames_of_tick(int(ticks[0]), measured[0], float(times[0]))
        due_before = np.zeros(len(ticks), dtype=np.int64)
        parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, int]] = []
        for item in self._out:
            due = ticks % item.period_ticks == 0
            rows = np.flatnonzero(due)
            # Position of this frame among the tick's frames, in ID (arbitration) order.
            position = due_before[rows] + 1
            due_before += due
            if rows.size == 0:
                continue
            values = {sig: measured[rows, col] * factor for sig, col, factor in item.signals}
            parts.append((rows, position, item.tx.pack_block(values), item.tx.frame_id))
        order_keys = [
            (int(r), int(p), payload, fid)
            for rows, pos, payloads, fid in parts
            for r, p, payload in zip(rows, pos, payloads, strict=True)
        ]
        order_keys.sort(key=lambda e: (e[0], e[1]))
        return [
            can.Message(
                timestamp=float(times[r]) + p * self._slot,
                arbitration_id=fid,
                is_extended_id=False,
                dlc=8,
                data=payload.tobytes(),
                channel=self.channel,
            )
            for r, p, payload, fid in order_keys
        ]

    def _frames_of_tick(self, tick: int, row: np.ndarray, time: float) -> list[can.Message]:
        out: list[can.Message] = []
        for item in self._out:
            if tick % item.period_ticks:
                continue
            payload = item.tx.pack({sig: float(row[col]) * factor for sig, col, factor in item.signals})
            out.append(
                can.Message(
                    timestamp=time + (len(out) + 1) * self._slot,
                    arbitration_id=item.tx.frame_id,
                    is_extended_id=False,
                    dlc=8,
                    data=payload,
                    channel=self.channel,
                )
            )
        return out
