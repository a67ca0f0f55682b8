"""Live broadcast on python-can's in-process virtual bus: periods, counters, CRCs, clean stop."""

from __future__ import annotations

import itertools
import threading
from collections import defaultdict
from typing import cast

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

from ..fake_clock import FakeClock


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


class RecordingBus:
    """Keeps what is sent, with the wall time it was sent at; a send costs ``per_send`` s
    of the wall's; receives nothing."""

    def __init__(self, clock: FakeClock, per_send: float = 0.0) -> None:
        self.clock, self.per_send = clock, per_send
        self.sent: list[tuple[int, bytes, float]] = []
        self.walls: list[float] = []

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append((msg.arbitration_id, bytes(msg.data), msg.timestamp))
        self.walls.append(self.clock.t)
        self.clock.t += self.per_send

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return None


def test_a_paced_broadcast_sends_the_same_frames_spread_over_one_over_the_pace(
    db: cantools.database.can.Database,
) -> None:
    ticks, pace, per_send = 200, 0.05, 1e-5
    runs = {}
    for f in (1.0, pace):
        clock = FakeClock(1000.0)
        bus = RecordingBus(clock, per_send)
        rig = Rig(load_scenario("step"), load_parameter_sets(), seed=3, noiseless=True)
        summary = broadcast(
            rig, RigFramer(db), cast(can.BusABC, bus), ticks * 1e-3, clock=clock, sleep=clock.sleep,
            spin=0.0, pace=f,
        )
        assert summary.ticks == ticks and summary.skipped_ticks == 0 and summary.pace == f
        # The work per tick on the wall, paced or not: most ticks send three frames.
        assert summary.wall_work()[0] == pytest.approx(3 * per_send, abs=1e-7)
        runs[f] = bus
    real, paced = runs[1.0], runs[pace]
    # The same frames (identifiers, payloads with their counters and CRCs, simulated
    # timestamps), in the same order ...
    assert len(real.sent) > 3 * ticks
    assert paced.sent == real.sent
    # ... sent 1 / pace times further apart on the wall: tick 0's first to tick 199's.
    # (Within the last tick's sends.)
    assert real.walls[-1] - real.walls[0] == pytest.approx((ticks - 1) * 1e-3, abs=5 * per_send)
    assert paced.walls[-1] - paced.walls[0] == pytest.approx((ticks - 1) * 1e-3 / pace, abs=5 * per_send)


@pytest.mark.parametrize("bad", [0.0, 1.5, float("nan")])
def test_a_broadcast_refuses_a_pace_outside_zero_to_one(
    db: cantools.database.can.Database, bad: float
) -> None:
    clock = FakeClock(1000.0)
    rig = Rig(load_scenario("step"), load_parameter_sets())
    with pytest.raises(ValueError, match=r"in \(0, 1\]"):
        broadcast(rig, RigFramer(db), cast(can.BusABC, RecordingBus(clock)), 0.01, clock=clock,
                  sleep=clock.sleep, pace=bad)
