"""SocketCAN error frames: decoded by class and controller state, counted, logged on each
change of state; the loop goes on through a bus-off and recovers when frames come again."""

from __future__ import annotations

import logging
import threading
from typing import cast

import can
import cantools
import pytest

from clutch_gateway.gateway.bus_errors import BusErrorTracker, ControllerState, decode_error_frame
from clutch_gateway.gateway.config import GatewayConfig
from clutch_gateway.gateway.core import GatewayCore
from clutch_gateway.gateway.estimators.base import Status
from clutch_gateway.gateway.live import run_gateway

from .conftest import EchoPS4, RigFrames

RATE = 1000.0


def error_frame(classes: int, data: bytes = bytes(8)) -> can.Message:
    """An error frame as python-can's SocketCAN bus delivers it."""
    return can.Message(arbitration_id=classes, is_error_frame=True, is_extended_id=False, data=data)


def test_error_classes_and_states_are_decoded() -> None:
    busoff = decode_error_frame(error_frame(0x040))
    assert busoff.classes == ("bus-off",) and busoff.state is ControllerState.BUS_OFF
    # Controller problem: TX error-passive, with the error counters (CAN_ERR_CNT).
    passive = decode_error_frame(error_frame(0x004 | 0x200, bytes([0, 0x20, 0, 0, 0, 0, 135, 12])))
    assert passive.classes == ("controller", "error-counters")
    assert passive.state is ControllerState.PASSIVE
    assert (passive.tx_errors, passive.rx_errors) == (135, 12)
    warning = decode_error_frame(error_frame(0x004, bytes([0, 0x04, 0, 0, 0, 0, 0, 0])))
    assert warning.state is ControllerState.WARNING and warning.tx_errors is None
    overflow = decode_error_frame(error_frame(0x004, bytes([0, 0x01, 0, 0, 0, 0, 0, 0])))
    assert overflow.state is None and overflow.rx_overflow and not overflow.tx_overflow
    assert decode_error_frame(error_frame(0x100)).state is ControllerState.ACTIVE
    active = decode_error_frame(error_frame(0x004, bytes([0, 0x40, 0, 0, 0, 0, 0, 0])))
    assert active.state is ControllerState.ACTIVE
    protocol = decode_error_frame(error_frame(0x008 | 0x020 | 0x080))
    assert protocol.classes == ("protocol", "no-ack", "bus-error") and protocol.state is None
    # A short payload (a log written by a tool that trims it) decodes as zeros.
    assert decode_error_frame(error_frame(0x004, bytes([0, 0x10]))).state is ControllerState.PASSIVE


def test_tracker_counts_entries_into_each_state_and_logs_the_changes(
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.INFO, logger="clutch_gateway.gateway.bus_errors")
    tracker = BusErrorTracker("can0")
    for t, frame in enumerate([
        error_frame(0x004, bytes([0, 0x08, 0, 0, 0, 0, 0, 0])),  # warning
        error_frame(0x004, bytes([0, 0x20, 0, 0, 0, 0, 0, 0])),  # passive
        error_frame(0x004, bytes([0, 0x20, 0, 0, 0, 0, 0, 0])),  # still passive: no line
        error_frame(0x040),  # bus-off
        error_frame(0x100),  # restarted
        error_frame(0x040),
        error_frame(0x100),
    ]):
        tracker.on_error_frame(frame, float(t))
    c = tracker.counts()
    assert (c.frames, c.error_warning, c.error_passive, c.bus_off) == (7, 1, 1, 2)
    assert c.classes["restarted"] == 2 and c.classes["controller"] == 3
    assert c.state is ControllerState.ACTIVE
    lines = [(r.levelno, r.getMessage()) for r in caplog.records]
    assert len(lines) == 6
    assert lines[0] == (logging.WARNING, "can0: CAN controller error-active -> error-warning at t=0.000 s; "
                                         "error frames so far 1")
    assert lines[2][1].startswith("can0: CAN controller error-passive -> bus-off at t=3.000 s")
    assert lines[3] == (logging.INFO, "can0: CAN controller bus-off -> error-active (controller restarted) "
                                      "at t=4.000 s; error frames so far 5")


class BusOffBus:
    """Rig frames on every drain; from tick 20 the controller is bus-off (an error frame,
    sends fail, no frames) until tick 70 brings the restart and frames again."""

    def __init__(self, stop: threading.Event, rig: RigFrames, ticks: int) -> None:
        self.stop, self.rig, self.ticks = stop, rig, ticks
        self.n = 0
        self.queue: list[can.Message] = []
        self.pending = True
        self.sent: list[can.Message] = []

    @property
    def bus_off(self) -> bool:
        return 20 <= self.n < 70

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self.pending:
            self.pending = False
            self.n += 1
            if self.n == 20:
                self.queue = [error_frame(0x040)]
            elif self.n == 70:
                self.queue = [error_frame(0x100), *self.rig.tick(self.n, 0.0)]
            elif not self.bus_off:
                self.queue = self.rig.tick(self.n, 0.0)
            if self.n == self.ticks:
                self.stop.set()
        if not self.queue:
            self.pending = True
            return None
        return self.queue.pop(0)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.bus_off:
            raise can.CanOperationError("Failed to transmit: Network is down", 100)
        self.sent.append(msg)


class Clock:
    def __init__(self) -> None:
        self.t = 10.0

    def __call__(self) -> float:
        self.t += 1e-9
        return self.t

    def sleep(self, d: float) -> None:
        self.t += d


def test_the_loop_goes_on_through_bus_off_and_recovers(
    db: cantools.database.can.Database, rig: RigFrames
) -> None:
    cfg = GatewayConfig(rate_hz=RATE)
    core = GatewayCore(db, cfg, estimator_instances={c: EchoPS4(c, RATE, cfg) for c in "AB"})
    clock, stop = Clock(), threading.Event()
    bus = BusOffBus(stop, rig, ticks=200)
    summary = run_gateway(core, cast(can.BusABC, bus), stop=stop, clock=clock, sleep=clock.sleep, spin=0.0)
    assert summary.ticks == 200
    assert summary.bus_errors.bus_off == 1 and summary.bus_errors.classes["restarted"] == 1
    assert summary.bus_errors.state is ControllerState.ACTIVE
    assert summary.counts.inputs.error_frames == 2
    assert summary.send_errors == 50 * 2  # both estimates of the 50 ticks bus-off (no status slot in them)
    assert summary.counts.inputs.timeouts > 0  # the inputs went stale while the bus was off
    est_a = db.get_message_by_name("TCU_EstimateA")
    last = [m for m in bus.sent if m.arbitration_id == est_a.frame_id][-1]
    assert est_a.decode(last.data, decode_choices=False)["Status"] == int(Status.OK)
