"""Live broadcast on python-can's in-process virtual bus: periods, counters, CRCs, clean stop."""

from __future__ import annotations

import itertools
import threading
from collections import defaultdict

import can
import cantools
import pytest
from cantools.autosar.end_to_end import check_profile2_crc

from clutch_gateway.dbc.e2e import counter_of, data_id
from clutch_gateway.plant.frames import RigFramer
from clutch_gateway.plant.parameters import load_parameter_sets
from clutch_gateway.plant.realtime import broadcast
from clutch_gateway.plant.rig import Rig
from clutch_gateway.plant.scenario import load_scenario


@pytest.fixture
def buses() -> tuple[can.BusABC, can.BusABC]:
    tx = can.Bus(interface="virtual", channel="live-test")
    rx = can.Bus(interface="virtual", channel="live-test")
    yield tx, rx
    tx.shutdown()
    rx.shutdown()


def test_live_frames_arrive_with_valid_e2e(buses, db: cantools.database.can.Database) -> None:  # type: ignore[no-untyped-def]
    tx, rx = buses
    rig = Rig(load_scenario("step"), load_parameter_sets(), seed=2)
    summary = broadcast(rig, RigFramer(db), tx, 0.3)
    received = []
    while (msg := rx.recv(timeout=0)) is not None:
        received.append(msg)
    assert summary.ticks == 300 and summary.send_errors == 0
    assert len(received) == summary.frames_sent
    sent_ticks = 300 - summary.skipped_ticks
    assert summary.frames_sent >= 3 * sent_ticks
    counters: dict[int, list[int]] = defaultdict(list)
    for msg in received:
        m = db.get_message_by_frame_id(msg.arbitration_id)
        assert check_profile2_crc(bytes(msg.data), data_id(m))
        counters[msg.arbitration_id].append(counter_of(msg.data))
    for seq in counters.values():
        # Skipped ticks send nothing, so the counters stay continuous.
        assert all((b - a) % 16 == 1 for a, b in itertools.pairwise(seq))
    assert summary.lateness.count == sent_ticks


def test_stop_event_ends_the_run_early(buses, db: cantools.database.can.Database) -> None:  # type: ignore[no-untyped-def]
    tx, _ = buses
    rig = Rig(load_scenario("step"), load_parameter_sets())
    rig.run(1)  # compiles the physics before the clock starts (a fresh clone has no numba cache)
    stop = threading.Event()
    timer = threading.Timer(0.2, stop.set)
    timer.start()
    summary = broadcast(rig, RigFramer(db), tx, 30.0, stop=stop)
    timer.join()
    assert 0 < summary.ticks < 5000
