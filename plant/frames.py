"""The rig's CAN frames: measured channels -> sealed ``can.Message`` objects.

Which channel feeds which DBC signal, and the unit conversion at the interface
(SI inside the plant; MPa, A and rpm on the bus, as the DBC says), live here and only
here. Cycle times come from the DBC's ``GenMsgCycleTime``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import can
import numpy as np
from cantools.database.can import Database

from dbc.busload import DEFAULT_BITRATE, frame_bits
from dbc.e2e import COUNTER_MODULO, COUNTER_SIGNAL, CRC_SIGNAL, Sealer
from plant.sensors import CHANNEL_INDEX

PA_PER_MPA = 1.0e6
RAD_S_PER_RPM = 2.0 * math.pi / 60.0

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


@dataclass
class _Outgoing:
    sealer: Sealer
    period_ticks: int
    signals: tuple[tuple[str, int, float, float, float], ...]  # name, column, factor, min, max
    counter: int = 0


class RigFramer:
    """Builds the rig's frames tick by tick, with per-message E2E counters.

    Parameters
    ----------
    db : cantools Database
        The contract (``dbc.load_database()``).
    tick : float
        The rig's tick in s; every cycle time must be a whole number of ticks.
    channel : str
        Channel name written into each ``can.Message`` (what a log shows, e.g. ``vcan0``).
    bitrate : int
        Bus bit rate, to stamp the frames of one tick one after another as they would
        leave the controller.
    """

    def __init__(self, db: Database, *, tick: float = 1e-3, channel: str = "vcan0",
                 bitrate: int = DEFAULT_BITRATE) -> None:
        self.channel = channel
        self._out: list[_Outgoing] = []
        for name in sorted(SIGNAL_MAP, key=lambda n: db.get_message_by_name(n).frame_id):
            msg = db.get_message_by_name(name)
            period_ticks = round(msg.cycle_time * 1e-3 / tick)
            if period_ticks < 1 or abs(period_ticks * tick - msg.cycle_time * 1e-3) > 1e-9:
                raise ValueError(f"{name}: cycle time {msg.cycle_time} ms is not a multiple of the tick")
            carried = {s.name for s in msg.signals} - {CRC_SIGNAL, COUNTER_SIGNAL}
            if carried != set(SIGNAL_MAP[name]):
                raise ValueError(f"{name}: DBC signals {sorted(carried)} differ from the rig's map")
            sigs = tuple(
                (sig, CHANNEL_INDEX[ch], factor,
                 float(msg.get_signal_by_name(sig).minimum), float(msg.get_signal_by_name(sig).maximum))
                for sig, (ch, factor) in SIGNAL_MAP[name].items()
            )
            self._out.append(_Outgoing(Sealer(msg), period_ticks, sigs))
        self._slot = frame_bits(8, worst_case_stuffing=False) / bitrate
        self.clamped = 0

    def frames(self, tick: int, measured: np.ndarray, time: float) -> list[can.Message]:
        """Frames due at ``tick``, carrying the ``measured`` row (SI), stamped from ``time``.

        Values outside a signal's DBC range are clamped to it (and counted in
        :attr:`clamped`): a transducer reports its full scale, it does not wrap.
        """
        out: list[can.Message] = []
        for item in self._out:
            if tick % item.period_ticks:
                continue
            values = {}
            for sig, col, factor, lo, hi in item.signals:
                v = float(measured[col]) * factor
                if v < lo or v > hi:
                    self.clamped += 1
                    v = min(max(v, lo), hi)
                values[sig] = v
            data = item.sealer.seal(values, item.counter)
            item.counter = (item.counter + 1) % COUNTER_MODULO
            out.append(
                can.Message(
                    timestamp=time + (len(out) + 1) * self._slot,
                    arbitration_id=item.sealer.message.frame_id,
                    is_extended_id=False,
                    dlc=8,
                    data=data,
                    channel=self.channel,
                )
            )
        return out
