"""The live loop: absolute deadlines, overruns skipped, send errors survived, clean stop, no leaks."""

from __future__ import annotations

import gc
import itertools
import os
import signal
import threading
import uuid
from typing import Any, cast

import can
import cantools
import numpy as np
import pytest

from clutch_gateway.dbc.ticker import MAX_LATE_TICKS
from clutch_gateway.gateway.cli import main
from clutch_gateway.gateway.config import GatewayConfig
from clutch_gateway.gateway.core import GatewayCore, GatewayState
from clutch_gateway.gateway.estimators.base import Status
from clutch_gateway.gateway.live import open_bus, run_gateway

from ..fake_clock import FakeClock
from .conftest import EchoPS4, RigFrames

RATE = 1000.0
PERIOD = 1.0 / RATE


class FakeBus:
    """Records the drain times and sent frames; one drain takes ``stall`` s; stops after ``ticks`` drains."""

    def __init__(
        self,
        clock: FakeClock,
        stop: threading.Event,
        ticks: int,
        stall_at: int = -1,
        stall: float = 0.0,
        fail_sends: bool = False,
    ) -> None:
        self.clock, self.stop, self.ticks = clock, stop, ticks
        self.stall_at, self.stall, self.fail_sends = stall_at, stall, fail_sends
        self.drains: list[float] = []
        self.sent: list[can.Message] = []

    def recv(self, timeout: float | None = None) -> can.Message | None:
        self.drains.append(self.clock.t)
        if len(self.drains) == self.stall_at:
            self.clock.t += self.stall
        if len(self.drains) == self.ticks:
            self.stop.set()
        return None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.fail_sends:
            raise can.CanOperationError("Failed to transmit: No buffer space available", 105)
        self.sent.append(msg)


def _core(db: cantools.database.can.Database, **kw: Any) -> GatewayCore:
    cfg = GatewayConfig(rate_hz=RATE, **kw)
    return GatewayCore(db, cfg, estimator_instances={c: EchoPS4(c, RATE, cfg) for c in "AB"})


def test_overruns_are_skipped_not_burst(db: cantools.database.can.Database) -> None:
    clock, stop = FakeClock(), threading.Event()
    # Ten drains: eight ticks sent, and the two skipped ones run late (each drains too).
    bus = FakeBus(clock, stop, ticks=10, stall_at=4, stall=3.5 * PERIOD)
    core = _core(db)
    summary = run_gateway(core, cast(can.BusABC, bus), stop=stop, clock=clock, sleep=clock.sleep, spin=0.0)
    # Tick 3 ends 3.5 periods late: tick 6 is the newest due, so it runs at once and
    # ticks 4 and 5 are skipped (run late, nothing sent).
    t0 = bus.sent[0].timestamp
    est_a = db.get_message_by_name("TCU_EstimateA").frame_id
    ran = [round((m.timestamp - t0) / PERIOD) for m in bus.sent if m.arbitration_id == est_a]
    assert ran == [0, 1, 2, 3, 6, 7, 8, 9]
    assert summary.overruns == core.counts().overruns == 2
    assert summary.ticks == 8
    p50, _, worst = summary.percentiles()
    assert worst == pytest.approx(0.5 * PERIOD, abs=1e-6)
    assert p50 < 1e-6
    final = db.get_message_by_name("TCU_GatewayStatus").decode(bus.sent[-1].data)
    assert final["State"] == "stopping" and final["Overruns"] == 2


class RecordingCore(GatewayCore):
    """A core noting the loop time of every tick it runs."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.times: list[float] = []

    def tick(self, now: float, *, send: bool = True) -> list[can.Message]:
        self.times.append(now)
        return super().tick(now, send=send)


def test_skipped_ticks_run_late_in_order_their_frames_unsent(db: cantools.database.can.Database) -> None:
    # As above, ticks 4 and 5 are skipped; they used to be not run at all, so the
    # estimators stepped 3 periods at tick 6 where a replay steps one at a time.
    clock, stop = FakeClock(), threading.Event()
    bus = FakeBus(clock, stop, ticks=10, stall_at=4, stall=3.5 * PERIOD)
    cfg = GatewayConfig(rate_hz=RATE)
    core = RecordingCore(db, cfg, estimator_instances={c: EchoPS4(c, RATE, cfg) for c in "AB"})
    summary = run_gateway(core, cast(can.BusABC, bus), stop=stop, clock=clock, sleep=clock.sleep, spin=0.0)
    assert [round(t / PERIOD) for t in core.times] == list(range(10))
    est_a = db.get_message_by_name("TCU_EstimateA").frame_id
    t0 = bus.sent[0].timestamp
    sent = [round((m.timestamp - t0) / PERIOD) for m in bus.sent if m.arbitration_id == est_a]
    assert sent == [0, 1, 2, 3, 6, 7, 8, 9]
    assert summary.overruns == 2 and summary.ran_late == 2
    # Nothing of the late ticks was sealed: the counters sent run on without a gap.
    est_msg = db.get_message_by_name("TCU_EstimateA")
    counters = [est_msg.decode(m.data)["Counter"] for m in bus.sent if m.arbitration_id == est_a]
    assert {(b - a) % 16 for a, b in itertools.pairwise(counters)} == {1}


def test_a_stall_beyond_the_late_ticks_run_is_skipped_without_running(
    db: cantools.database.can.Database,
) -> None:
    clock, stop = FakeClock(), threading.Event()
    bus = FakeBus(clock, stop, ticks=8, stall_at=4, stall=(MAX_LATE_TICKS + 2.5) * PERIOD)
    cfg = GatewayConfig(rate_hz=RATE)
    core = RecordingCore(db, cfg, estimator_instances={c: EchoPS4(c, RATE, cfg) for c in "AB"})
    summary = run_gateway(core, cast(can.BusABC, bus), stop=stop, clock=clock, sleep=clock.sleep, spin=0.0)
    skipped = MAX_LATE_TICKS + 1
    assert summary.overruns == skipped and summary.ran_late == 0
    assert [round(t / PERIOD) for t in core.times][:5] == [0, 1, 2, 3, 4 + skipped]


class FreezeWatch:
    """An observer noting how many objects the collector had frozen at each tick."""

    def __init__(self) -> None:
        self.frozen: list[int] = []

    def on_tick(self, progress: object, now: float) -> None:
        self.frozen.append(gc.get_freeze_count())

    def on_stop(self, progress: object, now: float) -> None:
        """Nothing to publish."""


def test_the_loop_runs_with_start_up_frozen_out_of_the_collector(db: cantools.database.can.Database) -> None:
    clock, stop = FakeClock(), threading.Event()
    bus, watch = FakeBus(clock, stop, ticks=3), FreezeWatch()
    core = _core(db)
    bus_abc = cast(can.BusABC, bus)
    run_gateway(core, bus_abc, stop=stop, clock=clock, sleep=clock.sleep, spin=0.0, observers=[watch])
    # Everything start-up built (the core among it) is frozen: a full collection during
    # the run does not scan it; afterwards it is given back.
    assert len(watch.frozen) == 3 and min(watch.frozen) > 1000
    assert gc.get_freeze_count() == 0


@pytest.mark.parametrize("uptime", [50.0, 4.2e6, 3.0e7])
def test_the_core_runs_on_loop_time_whatever_the_uptime(
    db: cantools.database.can.Database, uptime: float
) -> None:
    # The monotonic clock counts from boot: 4.2e6 s is 49 days, where a float of it resolves
    # only 0.9 us, and once the core ran on it the 100 ms status frames came 42 times in 3 s.
    clock, stop = FakeClock(uptime), threading.Event()
    bus = FakeBus(clock, stop, ticks=3000)
    summary = run_gateway(
        _core(db), cast(can.BusABC, bus), stop=stop, clock=clock, sleep=clock.sleep, spin=0.0
    )
    status = db.get_message_by_name("TCU_GatewayStatus").frame_id
    # 30 periodic frames in 3000 ticks, and the stop frame.
    assert sum(m.arbitration_id == status for m in bus.sent) == 31
    assert summary.ticks == 3000 and summary.overruns == 0


def test_send_errors_are_counted_and_reported_once_per_second(db: cantools.database.can.Database) -> None:
    clock, stop = FakeClock(), threading.Event()
    bus = FakeBus(clock, stop, ticks=2500, fail_sends=True)
    reports: list[str] = []
    summary = run_gateway(
        _core(db),
        cast(can.BusABC, bus),
        stop=stop,
        clock=clock,
        sleep=clock.sleep,
        spin=0.0,
        report=reports.append,
    )
    assert summary.ticks == 2500
    # Estimates, status and its two health frames every 0.1 s, the final status.
    assert summary.send_errors == 2 * 2500 + 3 * 25 + 1
    assert len(reports) == 3
    assert reports[0].startswith("send failed (1 so far): Failed to transmit")


class FloodingBus(FakeBus):
    """A receive queue that never empties: a frame per read, each read taking ``per_frame`` s;
    the run stops at read number ``reads_until_stop``."""

    def __init__(
        self, clock: FakeClock, stop: threading.Event, reads_until_stop: int, per_frame: float
    ) -> None:
        super().__init__(clock, stop, ticks=0)
        self.per_frame, self.reads_until_stop = per_frame, reads_until_stop
        self.reads = 0

    def recv(self, timeout: float | None = None) -> can.Message | None:
        self.reads += 1
        self.clock.t += self.per_frame
        if self.reads == self.reads_until_stop:
            self.stop.set()
            return None
        return can.Message(arbitration_id=0x7FF, is_extended_id=False, data=bytes(8))


def test_a_flood_of_frames_cannot_stop_the_ticks(db: cantools.database.can.Database) -> None:
    clock, stop = FakeClock(), threading.Event()
    # 10 us per frame: a full drain of this queue would never end; the loop reads for half
    # a period (50 frames) and runs its tick, on time.
    bus = FloodingBus(clock, stop, reads_until_stop=20_001, per_frame=10e-6)
    core = _core(db)
    summary = run_gateway(core, cast(can.BusABC, bus), stop=stop, clock=clock, sleep=clock.sleep, spin=0.0)
    assert summary.frames_received == core.counts().inputs.unknown == 20_000
    assert summary.ticks == 20_000 // 50 + 1  # and the one whose read ended the run
    assert summary.overruns == 0
    est_a = db.get_message_by_name("TCU_EstimateA").frame_id
    assert sum(1 for m in bus.sent if m.arbitration_id == est_a) == summary.ticks
    assert summary.kernel_drops is None  # a bus that does not count them


def _pump_until(
    rig_bus: can.BusABC, rig: RigFrames, db: cantools.database.can.Database, wanted: Status
) -> dict[str, Any]:
    est_a = db.get_message_by_name("TCU_EstimateA")
    for k in range(2000):
        for msg in rig.tick(k, 0.0):
            rig_bus.send(msg)
        rig_bus.send(can.Message(arbitration_id=0x7FF, is_extended_id=False, data=bytes(8)))
        got = rig_bus.recv(timeout=0.005)
        while got is not None:
            if got.arbitration_id == est_a.frame_id:
                decoded = est_a.decode(got.data, decode_choices=False)
                if decoded["Status"] == int(wanted):
                    return decoded
            got = rig_bus.recv(timeout=0)
    raise AssertionError(f"no estimate with status {wanted.name} in 2000 rig ticks")


def test_live_on_two_virtual_buses_stops_cleanly(db: cantools.database.can.Database, rig: RigFrames) -> None:
    channel = f"gw-live-{uuid.uuid4().hex}"
    # A generous timeout: this test is about the plumbing, not about the host's scheduling.
    cfg = GatewayConfig(interface="virtual", channel=channel, rate_hz=RATE, timeout_periods=500)
    core = GatewayCore(db, cfg, estimator_instances={c: EchoPS4(c, RATE, cfg) for c in "AB"})
    gw_bus = open_bus(cfg, db)
    rig_bus = can.Bus(interface="virtual", channel=channel)
    stop = threading.Event()
    result: dict[str, Any] = {}
    thread = threading.Thread(target=lambda: result.update(summary=run_gateway(core, gw_bus, stop=stop)))
    try:
        thread.start()
        decoded = _pump_until(rig_bus, rig, db, Status.OK)
        assert decoded["ClutchPressure"] == pytest.approx(0.8, abs=1e-4)
    finally:
        stop.set()
        thread.join(timeout=10)
        gw_bus.shutdown()
    try:
        assert not thread.is_alive()
        summary = result["summary"]
        assert summary.frames_sent > 0 and summary.send_errors == 0
        assert summary.counts.inputs.unknown == 0  # 0x7FF is not let through by the receive filters
        status_id = db.get_message_by_name("TCU_GatewayStatus").frame_id
        last_status = None
        got = rig_bus.recv(timeout=0)
        while got is not None:
            if got.arbitration_id == status_id:
                last_status = got
            got = rig_bus.recv(timeout=0)
        assert last_status is not None
        state = db.get_message_by_name("TCU_GatewayStatus").decode(last_status.data, decode_choices=False)[
            "State"
        ]
        assert state == int(GatewayState.STOPPING)
    finally:
        rig_bus.shutdown()


@pytest.mark.parametrize(
    ("extra", "paced"),
    [([], ""), (["--pace", "0.5"], "; paced at 0.5 simulated s per wall s, 2x slower than real time")],
)
def test_cli_run_stops_on_sigterm_and_prints_a_summary(
    db: cantools.database.can.Database,
    rig: RigFrames,
    echo: str,
    capsys: pytest.CaptureFixture[str],
    extra: list[str],
    paced: str,
) -> None:
    channel = f"gw-cli-{uuid.uuid4().hex}"
    rig_bus = can.Bus(interface="virtual", channel=channel)
    seen = threading.Event()

    def watch() -> None:
        # The handlers are installed before the loop sends its first frame, so a frame
        # seen means SIGTERM will reach the handler, not the default action.
        for _ in range(1000):
            if rig_bus.recv(timeout=0.01) is not None:
                seen.set()
                os.kill(os.getpid(), signal.SIGTERM)
                return

    watcher = threading.Thread(target=watch)
    watcher.start()
    try:
        code = main(["run", "--interface", "virtual", "--channel", channel, "--estimator", "echo", *extra])
    finally:
        watcher.join(timeout=20)
        rig_bus.shutdown()
    assert seen.is_set() and not watcher.is_alive()
    assert code == 0
    out = capsys.readouterr().out
    assert f"gateway on virtual:{channel} at 1000 Hz (A=echo, B=echo){paced}\n" in out
    assert "ran " in out and "lateness p50" in out
    # A paced run's lateness is simulated time, and says so.
    assert ("us (simulated time); work per tick p50 " in out) == bool(paced)
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL


def test_run_without_a_bus_is_one_error_line(echo: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "--estimator", "echo"]) == 1
    assert capsys.readouterr().err.startswith("error: interface: not set")


class WallWatch:
    """An observer noting the ``now`` it is told at every tick and at the stop."""

    def __init__(self) -> None:
        self.now: list[float] = []

    def on_tick(self, progress: object, now: float) -> None:
        self.now.append(now)

    def on_stop(self, progress: object, now: float) -> None:
        self.now.append(now)


def test_a_paced_loop_sends_the_same_frames_one_over_the_pace_apart_on_the_wall(
    db: cantools.database.can.Database,
) -> None:
    pace, ticks = 0.05, 300
    runs = {}
    for f in (1.0, pace):
        clock, stop = FakeClock(), threading.Event()
        bus, watch = FakeBus(clock, stop, ticks=ticks), WallWatch()
        summary = run_gateway(_core(db, pace=f), cast(can.BusABC, bus), stop=stop, clock=clock,
                              sleep=clock.sleep, spin=0.0, observers=[watch])
        assert summary.ticks == ticks and summary.overruns == 0
        runs[f] = (bus, watch)
    (real, real_watch), (paced, paced_watch) = runs[1.0], runs[pace]
    # The same frames, stamped with the same loop (simulated) time: estimates, status and
    # health every 0.1 s, the stop frame.
    assert [(m.arbitration_id, bytes(m.data), m.timestamp) for m in paced.sent] == [
        (m.arbitration_id, bytes(m.data), m.timestamp) for m in real.sent
    ]
    # The drains, a tick's start, come 1 / pace periods apart on the wall ...
    np.testing.assert_allclose(np.diff(real.drains), PERIOD, rtol=0, atol=1e-7)
    np.testing.assert_allclose(np.diff(paced.drains), PERIOD / pace, rtol=0, atol=1e-7)
    # ... and the observers are told wall time (systemd's watchdog is fed on the wall).
    np.testing.assert_allclose(np.diff(paced_watch.now[:-1]), PERIOD / pace, rtol=0, atol=1e-7)
    np.testing.assert_allclose(np.diff(real_watch.now[:-1]), PERIOD, rtol=0, atol=1e-7)


class RigOnTheWall:
    """A bus on which the rig's tick n arrives at wall time ``start + n * every`` (the frames
    of a rig paced so that its ticks are ``every`` apart); the loop stops after ``ticks`` drains."""

    def __init__(
        self, clock: FakeClock, stop: threading.Event, rig: RigFrames, every: float, ticks: int
    ) -> None:
        self.clock, self.stop, self.rig, self.every, self.ticks = clock, stop, rig, every, ticks
        self.start = clock.t
        self.next = 0
        self.pending: list[can.Message] = []
        self.drains = 0
        self.sent: list[can.Message] = []

    def recv(self, timeout: float | None = None) -> can.Message | None:
        while self.start + self.next * self.every <= self.clock.t:
            self.pending.extend(self.rig.tick(self.next, 0.0))
            self.next += 1
        if self.pending:
            return self.pending.pop(0)
        self.drains += 1
        if self.drains == self.ticks:
            self.stop.set()
        return None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append(msg)


@pytest.mark.parametrize("pace", [1.0, 0.05])
def test_a_loop_paced_as_its_rig_keeps_its_inputs_fresh_in_simulated_time(
    db: cantools.database.can.Database, rig: RigFrames, pace: float
) -> None:
    # The rig is paced at 0.05: its 1 ms ticks come 20 ms apart on the wall, as in the
    # emulated guest. A gateway paced as it is sees a frame of every input each tick, as
    # in real time; one running in real time times them out (5 ms) between two of them.
    clock, stop = FakeClock(), threading.Event()
    bus = RigOnTheWall(clock, stop, rig, every=PERIOD / 0.05, ticks=200)
    summary = run_gateway(_core(db, pace=pace), cast(can.BusABC, bus), stop=stop, clock=clock,
                          sleep=clock.sleep, spin=0.0)
    est_a = db.get_message_by_name("TCU_EstimateA")
    statuses = [est_a.decode(m.data, decode_choices=False)["Status"] for m in bus.sent
                if m.arbitration_id == est_a.frame_id]
    assert summary.ticks == 200 and len(statuses) == 200
    ok = statuses.count(int(Status.OK))
    if pace == 0.05:
        # Every tick after the first drained the rig tick due at it.
        assert ok == len(statuses) and summary.counts.inputs.timeouts == 0
    else:
        # Five ticks in twenty, after each rig tick, before PS4 times out.
        assert ok <= len(statuses) // 3 and summary.counts.inputs.timeouts > 0


def test_a_pace_out_of_range_is_one_error_line_before_the_bus_opens(
    echo: str, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["run", "--interface", "virtual", "--channel", "x", "--estimator", "echo", "--pace", "0"]
    assert main(args) == 1
    assert capsys.readouterr().err.strip().splitlines() == [
        "error: pace: 0.0 must be a number of simulated seconds per wall second in (0, 1] (1 = real time) "
        "(from option --pace)"
    ]


def test_a_pace_that_is_not_a_number_is_a_usage_error(echo: str) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["run", "--interface", "virtual", "--channel", "x", "--estimator", "echo", "--pace", "slow"])
    assert exc.value.code == 2
