"""The daemon's loop with a controller: a command frame every tick it sends, none on a late one (issue 15)."""

from __future__ import annotations

import itertools
import threading
from typing import cast

import can
import cantools
from cantools.autosar.end_to_end import check_profile2_crc

from clutch_gateway.dbc.e2e import counter_of, data_id
from clutch_gateway.gateway.config import load_config
from clutch_gateway.gateway.core import GatewayCore
from clutch_gateway.gateway.live import run_gateway

from .conftest import EchoPS4

PERIOD = 1e-3


class _Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        self.t += 1e-9
        return self.t

    def sleep(self, d: float) -> None:
        self.t += d


class _Bus:
    """Sends recorded; the 4th drain stalls 3.5 periods; stops after ``ticks`` drains."""

    def __init__(self, clock: _Clock, stop: threading.Event, ticks: int) -> None:
        self.clock, self.stop, self.ticks = clock, stop, ticks
        self.drains = 0
        self.sent: list[can.Message] = []

    def recv(self, timeout: float | None = None) -> can.Message | None:
        self.drains += 1
        if self.drains == 4:
            self.clock.t += 3.5 * PERIOD
        if self.drains == self.ticks:
            self.stop.set()
        return None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append(msg)


def test_the_loop_sends_the_command_on_every_tick_it_sends(db: cantools.database.can.Database) -> None:
    config = load_config({"control": "engage-disengage"})
    core = GatewayCore(db, config, estimator_instances={c: EchoPS4(c, 1000.0, config) for c in "AB"})
    clock, stop = _Clock(), threading.Event()
    bus = _Bus(clock, stop, ticks=12)
    run_gateway(core, cast(can.BusABC, bus), stop=stop, clock=clock, sleep=clock.sleep, spin=0.0)
    msg = db.get_message_by_name("TCU_SolenoidCommand")
    commands = [m for m in bus.sent if m.arbitration_id == msg.frame_id]
    t0 = commands[0].timestamp
    # Ticks 4 and 5 were skipped and run late: the controller stepped, nothing was sealed.
    assert [round((m.timestamp - t0) / PERIOD) for m in commands] == [0, 1, 2, 3, 6, 7, 8, 9, 10, 11]
    counters = [counter_of(bytes(m.data)) for m in commands]
    assert all((b - a) % 16 == 1 for a, b in itertools.pairwise(counters))
    assert all(check_profile2_crc(bytes(m.data), data_id(msg)) for m in commands)
