"""systemd notifications over a real AF_UNIX datagram socket: READY, STATUS, the watchdog's
rule (a stalled or late loop stops pinging), STOPPING, and the real daemon under SIGTERM."""

from __future__ import annotations

import itertools
import os
import signal
import socket
import subprocess
import sys
import threading
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import can
import cantools
import pytest

from clutch_gateway.gateway.cli import main
from clutch_gateway.gateway.config import GatewayConfig
from clutch_gateway.gateway.core import GatewayCore
from clutch_gateway.gateway.live import run_gateway
from clutch_gateway.gateway.sdnotify import (
    MIN_TICK_SHARE,
    NotifyError,
    ServiceNotifier,
    WatchdogRule,
    socket_address,
    watchdog_interval,
)

from ..fake_clock import FakeClock
from .conftest import EchoPS4

RATE = 1000.0
PERIOD = 1.0 / RATE
#: WATCHDOG_USEC of the loop tests: pings due every half second.
WATCHDOG_USEC = 1_000_000


@dataclass(frozen=True)
class Datagram:
    """One notification and the loop time at which the fake bus found it."""

    t: float
    fields: dict[str, str]


class NotifySocket:
    """The receiving end of ``$NOTIFY_SOCKET``, as systemd binds it."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.received: list[Datagram] = []

    def drain(self, t: float) -> None:
        self.sock.setblocking(False)
        while True:
            try:
                data = self.sock.recv(4096)
            except BlockingIOError:
                return
            lines = data.decode().split("\n")
            self.received.append(Datagram(t, dict(line.split("=", 1) for line in lines)))

    def wait_for(self, key: str, timeout: float) -> dict[str, str]:
        """Block until a datagram with ``key`` arrives (``timeout`` s between datagrams)."""
        self.sock.setblocking(True)
        self.sock.settimeout(timeout)
        while True:
            try:
                data = self.sock.recv(4096)
            except TimeoutError as err:
                raise AssertionError(f"no {key}= within {timeout} s; got {self.received}") from err
            fields = dict(line.split("=", 1) for line in data.decode().split("\n"))
            self.received.append(Datagram(0.0, fields))
            if key in fields:
                return fields

    def times(self, key: str) -> list[float]:
        return [d.t for d in self.received if key in d.fields]


@pytest.fixture
def notify_socket() -> Iterator[NotifySocket]:
    # AF_UNIX paths are limited to 108 bytes: pytest's tmp_path can be longer.
    path = Path("/tmp") / f"clutch-notify-{uuid.uuid4().hex[:12]}"
    sock = NotifySocket(path)
    yield sock
    sock.sock.close()
    path.unlink(missing_ok=True)


class TickingBus:
    """Each drain (one per tick) reads the notifications sent so far, stamped with the
    loop's time; drain ``stall_at`` takes ``stall`` s, every drain ``per_tick`` s; the run
    stops after ``ticks`` drains."""

    def __init__(self, clock: FakeClock, stop: threading.Event, sock: NotifySocket, ticks: int,
                 stall_at: int = -1, stall: float = 0.0, per_tick: float = 0.0) -> None:
        self.clock, self.stop, self.sock, self.ticks = clock, stop, sock, ticks
        self.stall_at, self.stall, self.per_tick = stall_at, stall, per_tick
        self.drains = 0
        self.stall_end = 0.0

    def recv(self, timeout: float | None = None) -> can.Message | None:
        self.drains += 1
        self.sock.drain(self.clock.t)
        self.clock.t += self.per_tick
        if self.drains == self.stall_at:
            self.clock.t += self.stall
            self.stall_end = self.clock.t
        if self.drains == self.ticks:
            self.stop.set()
        return None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        pass


def _core(db: cantools.database.can.Database) -> GatewayCore:
    cfg = GatewayConfig(rate_hz=RATE)
    return GatewayCore(db, cfg, estimator_instances={c: EchoPS4(c, RATE, cfg) for c in "AB"})


def _run(db: cantools.database.can.Database, sock: NotifySocket, ticks: int, stall_at: int = -1,
         stall: float = 0.0, per_tick: float = 0.0) -> TickingBus:
    environ = {"NOTIFY_SOCKET": str(sock.path), "WATCHDOG_USEC": str(WATCHDOG_USEC),
               "WATCHDOG_PID": str(os.getpid())}
    notifier = ServiceNotifier.from_environ(environ, os.getpid())
    assert notifier is not None and notifier.watchdog_interval == pytest.approx(1.0)
    clock, stop = FakeClock(), threading.Event()
    bus = TickingBus(clock, stop, sock, ticks, stall_at, stall, per_tick)
    try:
        run_gateway(_core(db), cast(can.BusABC, bus), stop=stop, clock=clock, sleep=clock.sleep, spin=0.0,
                 observers=[notifier])
    finally:
        notifier.close()
    sock.drain(clock.t)
    return bus


def test_ready_status_pings_and_stopping_on_schedule(
    db: cantools.database.can.Database, notify_socket: NotifySocket
) -> None:
    _run(db, notify_socket, ticks=3000)
    first, last = notify_socket.received[0], notify_socket.received[-1]
    assert first.fields["READY"] == "1"
    assert first.fields["STATUS"].startswith("starting: 1 ticks, 0 overruns; frames in 0, out 5;")
    assert last.fields["STOPPING"] == "1"
    assert last.fields["STATUS"].startswith("stopping: ")
    assert "A=model" in last.fields["STATUS"] and "CAN error-active" in last.fields["STATUS"]
    pings = notify_socket.times("WATCHDOG")
    # A ping every half watchdog interval over the 3 s run, none before READY.
    assert len(pings) == 5
    gaps = [b - a for a, b in zip([first.t, *pings], pings, strict=False)]
    assert all(0.5 <= g <= 0.5 + 2 * PERIOD for g in gaps), gaps
    statuses = [d for d in notify_socket.received if "STATUS" in d.fields and "READY" not in d.fields]
    assert len(statuses) == 2 + 1  # once a second (at 1 and 2 s), and the last one with STOPPING


def test_a_stalled_loop_stops_pinging(
    db: cantools.database.can.Database, notify_socket: NotifySocket
) -> None:
    bus = _run(db, notify_socket, ticks=4000, stall_at=2000, stall=3.0)
    pings = notify_socket.times("WATCHDOG")
    before = [t for t in pings if t < bus.stall_end]
    after = [t for t in pings if t >= bus.stall_end]
    assert before and after
    # No ping for longer than the watchdog interval: systemd would have killed it. The
    # tick that ends the stall judges the window it was in (1 tick of 3000 due): no ping.
    assert after[0] - before[-1] > WATCHDOG_USEC * 1e-6
    assert after[0] - bus.stall_end >= 0.5
    # On schedule again, it pings again every half interval.
    assert all(0.5 <= b - a <= 0.5 + 2 * PERIOD for a, b in itertools.pairwise(after))


def test_a_loop_that_keeps_under_half_its_ticks_never_pings(
    db: cantools.database.can.Database, notify_socket: NotifySocket
) -> None:
    # Each tick takes 2.5 periods: the loop runs one tick in three and skips the rest.
    _run(db, notify_socket, ticks=2000, per_tick=2.5 * PERIOD)
    assert notify_socket.times("READY") and notify_socket.times("STOPPING")
    assert notify_socket.times("WATCHDOG") == []


def test_watchdog_rule_judges_each_window() -> None:
    rule = WatchdogRule(1.0, now=10.0)
    assert not rule.due(10.4, scheduled=400, ran=400)  # window not over
    assert rule.due(10.5, scheduled=500, ran=500)
    share = int(MIN_TICK_SHARE * 500)
    assert rule.due(11.0, scheduled=1000, ran=500 + share)  # exactly the share
    assert not rule.due(11.5, scheduled=1500, ran=500 + 2 * share - 1)  # one tick short
    assert not rule.due(12.0, scheduled=1500, ran=500 + 2 * share - 1)  # no tick due, none ran
    assert rule.due(12.5, scheduled=2000, ran=1000 + 2 * share)
    with pytest.raises(ValueError, match="must be positive"):
        WatchdogRule(0.0, now=0.0)


def test_socket_addresses_and_watchdog_variables() -> None:
    assert socket_address("/run/systemd/notify") == "/run/systemd/notify"
    assert socket_address("@/org/freedesktop/systemd1/notify") == b"\0/org/freedesktop/systemd1/notify"
    with pytest.raises(NotifyError, match="absolute path or @name"):
        socket_address("relative")
    assert watchdog_interval({}, 7) is None
    assert watchdog_interval({"WATCHDOG_USEC": "5000000"}, 7) == pytest.approx(5.0)
    assert watchdog_interval({"WATCHDOG_USEC": "5000000", "WATCHDOG_PID": "7"}, 7) == pytest.approx(5.0)
    # A child that inherited its parent's variables must not ping for it.
    assert watchdog_interval({"WATCHDOG_USEC": "5000000", "WATCHDOG_PID": "8"}, 7) is None
    for bad in ("soon", "0", "-1"):
        with pytest.raises(NotifyError, match="WATCHDOG_USEC"):
            watchdog_interval({"WATCHDOG_USEC": bad}, 7)
    assert ServiceNotifier.from_environ({}, 7) is None


def test_abstract_namespace_socket(db: cantools.database.can.Database) -> None:
    name = f"clutch-notify-{uuid.uuid4().hex}"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as server:
        server.bind(b"\0" + name.encode())
        notifier = ServiceNotifier.from_environ({"NOTIFY_SOCKET": "@" + name}, os.getpid())
        assert notifier is not None and notifier.watchdog_interval is None
        try:
            assert notifier.notifier.send(READY=1)
        finally:
            notifier.close()
        server.settimeout(10)
        assert server.recv(100) == b"READY=1"


def test_a_missing_socket_is_logged_once_and_the_loop_goes_on(
    db: cantools.database.can.Database, caplog: pytest.LogCaptureFixture
) -> None:
    gone = f"/tmp/clutch-notify-gone-{uuid.uuid4().hex[:12]}"
    notifier = ServiceNotifier.from_environ({"NOTIFY_SOCKET": gone}, os.getpid())
    assert notifier is not None
    clock, stop = FakeClock(), threading.Event()

    class Bus:
        drains = 0

        def recv(self, timeout: float | None = None) -> None:
            self.drains += 1
            if self.drains == 1500:
                stop.set()

        def send(self, msg: can.Message, timeout: float | None = None) -> None:
            pass

    try:
        summary = run_gateway(_core(db), cast(can.BusABC, Bus()), stop=stop, clock=clock, sleep=clock.sleep,
                           spin=0.0, observers=[notifier])
    finally:
        notifier.close()
    assert summary.ticks == 1500
    warnings = [r for r in caplog.records if r.name == "clutch_gateway.gateway.sdnotify"]
    assert len(warnings) == 1 and "cannot notify systemd" in warnings[0].getMessage()


def test_the_daemon_notifies_ready_and_stopping_on_sigterm(notify_socket: NotifySocket) -> None:
    # The real command on python-can's virtual bus: it sees no rig (that bus spans the
    # threads of one process), which is all READY and STOPPING need.
    gateway = Path(sys.executable).parent / "clutch-gateway"
    env = {**os.environ, "NOTIFY_SOCKET": str(notify_socket.path)}
    proc = subprocess.Popen(
        [str(gateway), "run", "--interface", "virtual", "--channel", f"notify-{uuid.uuid4().hex}",
         "--estimator", "valve", "--rate", "100"],
        env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        ready = notify_socket.wait_for("READY", timeout=300)
        assert ready["READY"] == "1" and ready["STATUS"].startswith("starting: 1 ticks")
        proc.send_signal(signal.SIGTERM)
        stopping = notify_socket.wait_for("STOPPING", timeout=120)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert stopping["STOPPING"] == "1"
    assert proc.returncode == 0, err
    assert "ran " in out


def test_a_malformed_notify_socket_is_one_error_line(
    echo: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("NOTIFY_SOCKET", "relative/notify")
    channel = f"gw-{uuid.uuid4().hex}"
    assert main(["run", "--interface", "virtual", "--channel", channel, "--estimator", "echo"]) == 1
    assert capsys.readouterr().err == (
        "error: NOTIFY_SOCKET='relative/notify': expected an absolute path or @name\n"
    )
