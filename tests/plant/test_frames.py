"""The rig's compiled framer seals exactly what the contract's transmitters would send."""

from __future__ import annotations

import cantools
import numpy as np
import pytest

from clutch_gateway.dbc.busload import DEFAULT_BITRATE, frame_bits
from clutch_gateway.dbc.transmitter import Transmitter
from clutch_gateway.plant.frames import SIGNAL_MAP, RigFramer
from clutch_gateway.plant.sensors import CHANNEL_INDEX, CHANNELS

SLOT = frame_bits(8, worst_case_stuffing=False) / DEFAULT_BITRATE


def _reference(
    db: cantools.database.can.Database, ticks: np.ndarray, measured: np.ndarray, times: np.ndarray
) -> tuple[list[tuple[float, int, bytes]], int]:
    """Frames of the ticks built one by one with a Transmitter per message, and the clamps counted."""
    txs = [
        (Transmitter(db.get_message_by_name(name)), db.get_message_by_name(name).cycle_time)
        for name in sorted(SIGNAL_MAP, key=lambda n: db.get_message_by_name(n).frame_id)
    ]
    out = []
    for k, tick in enumerate(ticks):
        position = 0
        for tx, cycle in txs:
            if tick % cycle:
                continue
            position += 1
            values = {
                sig: float(measured[k, CHANNEL_INDEX[ch]]) * factor
                for sig, (ch, factor) in SIGNAL_MAP[tx.name].items()
            }
            out.append((float(times[k]) + position * SLOT, tx.frame_id, tx.pack(values)))
    return out, sum(tx.clamped for tx, _ in txs)


def _measured(rng: np.random.Generator, n: int) -> np.ndarray:
    """Channels over and beyond their DBC ranges (negative currents, pressures past full scale)."""
    m = np.empty((n, len(CHANNELS)))
    for name, col in CHANNEL_INDEX.items():
        if name.startswith("current"):
            m[:, col] = rng.uniform(-0.1, 7.0, n)
        elif name.startswith("ps"):
            m[:, col] = rng.uniform(-2.0e5, 4.5e6, n)
        else:
            m[:, col] = rng.uniform(-10.0, 1800.0, n)
    return m


@pytest.mark.parametrize("block", [1, 7, 1000])
def test_frames_are_the_transmitters_bit_for_bit(db: cantools.database.can.Database, block: int) -> None:
    # 2345 ticks: every counter wraps many times, the 10 ms message falls on and off block edges.
    rng = np.random.default_rng(block)
    n = 2345
    ticks = 17 + np.arange(n)
    times = 12.5 + ticks * 1e-3
    measured = _measured(rng, n)
    expected, clamped = _reference(db, ticks, measured, times)
    framer = RigFramer(db, channel="can7")
    got = [
        m
        for s in range(0, n, block)
        for m in framer.frames(ticks[s : s + block], measured[s : s + block], times[s : s + block])
    ]
    assert [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in got] == expected
    assert all(
        m.dlc == 8
        and m.channel == "can7"
        and not (m.is_extended_id or m.is_remote_frame or m.is_error_frame or m.is_fd)
        for m in got
    )
    assert framer.clamped == clamped > 0


def test_a_value_that_is_not_a_number_is_refused_by_name(db: cantools.database.can.Database) -> None:
    measured = np.zeros((3, len(CHANNELS)))
    measured[2, CHANNEL_INDEX["ps2_b"]] = np.nan
    with pytest.raises(ValueError, match=r"RIG_PressuresB\.PS2: nan"):
        RigFramer(db).frames(np.arange(3), measured, np.zeros(3))
