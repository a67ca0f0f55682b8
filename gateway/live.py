"""The gateway daemon's loop on a live python-can bus.

The loop owns reception: no Notifier thread that could die silently (python-can
#1039, #1667). Each tick it drains the receive queue without blocking, for at most half
a period (a flood must not stop the estimates: what is left waits for the next tick,
and what the kernel then cannot hold it drops and counts), runs
:meth:`~clutch_gateway.gateway.core.GatewayCore.tick` and sends the frames. The deadlines are a
:class:`clutch_gateway.dbc.ticker.Ticker`'s, absolute, ``t0 + k / rate_hz`` on the monotonic clock.

When a tick ends after the next deadline has passed, the loop runs the newest tick
that is due and skips the ones in between, counting them as overruns: estimates of
instants already past are worth nothing, and a burst of them would only load the bus.
It still runs the skipped ticks first, late, each at its own time and on what it drains,
sending none of their frames (:class:`~clutch_gateway.dbc.ticker.LateTicks`), so that
the estimators step once a period as in a replay; a stall longer than
:data:`~clutch_gateway.dbc.ticker.MAX_LATE_TICKS` ticks, or the one after a stall whose
late ticks cost more than half a period each (a loop that cannot keep up), is passed
over without running.
The core runs on loop time, ``k / rate_hz`` s since the first deadline, as a replay runs
on log time since the first frame: frames received are given to it at the time of the
tick that drains them, and its periodic frames are due on the same grid whatever the
machine's uptime.

Send and receive errors (interface down, transmit buffer full) are counted, reported
at most once per second, and the loop goes on: the interface may come back. On
SocketCAN the frames the kernel dropped from a full receive queue (``SO_RXQ_OVFL``, see
:mod:`clutch_gateway.gateway.kernel_drops`) are reported the same way. Error frames, which the input
checks count, are also decoded here by class and controller state (bus-off,
error-passive, restarted: :mod:`clutch_gateway.gateway.bus_errors`).

Observers (:class:`LoopObserver`: systemd's notifications, the Prometheus exporter) see
the loop's :class:`LoopProgress` after every tick and once when it stops, on the loop's
own thread and time: whatever they do counts against the tick, so they publish at their
own slower rates.

Paced (``pace`` < 1 in the configuration, ``clutch-gateway run --pace F``,
:class:`~clutch_gateway.dbc.ticker.Pacing`) the loop runs on simulated time, ``F``
simulated seconds per wall second: deadlines, the receive budget, the late ticks' cost
and the lateness are simulated, so the core sees the same ticks, inputs and timeouts as
in real time, ``1 / F`` times slower on the wall. What a person or a service manager
reads on its own clock is told the wall time: the observers' ``now`` (systemd's watchdog
must be fed on the wall) and the once-a-second error reports. The frames' timestamps are
loop time already, and a SocketCAN interface stamps what it receives on the wall.
"""

from __future__ import annotations

import gc
import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import can
from cantools.database.can import Database

from clutch_gateway.dbc.ticker import DEFAULT_SPIN, REAL_TIME, LatenessRecord, LateTicks, Pacing, Ticker
from clutch_gateway.gateway.bus_errors import BusErrorCounts, BusErrorTracker
from clutch_gateway.gateway.config import GatewayConfig
from clutch_gateway.gateway.core import GatewayCore, GatewayCounts
from clutch_gateway.gateway.errors import BusError, ConfigError
from clutch_gateway.gateway.inputs import RIG_INPUTS

#: A send or receive failure is reported at most this often, wall s.
ERROR_REPORT_INTERVAL = 1.0
#: Lateness samples kept for the percentiles: the last ten minutes at 1 kHz. A daemon
#: runs for days; the maximum is kept over the whole run.
LATENESS_WINDOW = 600_000
#: Share of a period the loop may spend receiving before it runs the tick.
RECEIVE_BUDGET = 0.5
#: Mask of an 11-bit identifier for the kernel's receive filters.
STANDARD_ID_MASK = 0x7FF
#: Ticks of :func:`warm_up_core`: the estimators leave their start-up and run their filter.
WARM_UP_TICKS = 60
#: What :func:`warm_up_core` sends, in the DBC's units: a clutch at rest, then one being
#: filled (its current and pressures up), so that the estimators run prediction and update.
WARM_UP_INPUTS: Mapping[str, tuple[Mapping[str, float], Mapping[str, float]]] = {
    "RIG_Solenoid": ({"CurrentA": 0.0, "CurrentB": 0.0}, {"CurrentA": 0.3, "CurrentB": 0.3}),
    "RIG_PressuresA": (
        {"PS1": 1.2, "PS2": 0.0, "PS3": 0.0, "PS4": 0.0},
        {"PS1": 1.2, "PS2": 0.6, "PS3": 0.4, "PS4": 0.4},
    ),
    "RIG_PressuresB": (
        {"PS1": 1.2, "PS2": 0.0, "PS3": 0.0, "PS4": 0.0},
        {"PS1": 1.2, "PS2": 0.6, "PS3": 0.4, "PS4": 0.4},
    ),
    "RIG_Speeds": (
        {"EngineSpeed": 800.0, "TurbineSpeed": 750.0, "OutputSpeed": 0.0},
        {"EngineSpeed": 1500.0, "TurbineSpeed": 1200.0, "OutputSpeed": 300.0},
    ),
}


def rig_filters(db: Database) -> list[can.typechecking.CanFilter]:
    """Receive filters passing only the rig's messages (the kernel drops the rest)."""
    return [
        {"can_id": db.get_message_by_name(name).frame_id, "can_mask": STANDARD_ID_MASK, "extended": False}
        for name in RIG_INPUTS
    ]


def bus_config(config: GatewayConfig, extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The python-can bus arguments (``interface``, ``channel``, ...) of ``config``.

    When the gateway's configuration names no interface, python-can's own configuration
    discovery supplies it (:func:`can.util.load_config`: ``$CAN_INTERFACE``,
    ``$CAN_CHANNEL``, ``$CAN_BITRATE``, ``$CAN_CONFIG``, then the ``[default]`` section of
    ``~/can.conf``, ``/etc/can.conf``, ``~/.can`` or ``~/.canrc``), with every other key
    of it (a PCAN ``fd`` flag, a Vector ``app_name``, an slcan ``ttyBaudrate``); the
    gateway's own channel and bitrate, where set, win over python-can's. ``extra`` (the
    command line's other python-can bus options: ``fd``, ``data_bitrate``, ``timing``,
    ``--bus-kwargs``) wins over both.

    Raises
    ------
    ConfigError
        If no interface or no channel is configured anywhere, or python-can's
        configuration names an unknown interface.
    """
    given = {k: getattr(config, k) for k in ("interface", "channel", "bitrate")}
    ours = {k: v for k, v in given.items() if v is not None}
    if config.interface is not None:
        found = dict(ours)
    else:
        try:
            found = dict(can.util.load_config(config=ours))
        except (can.CanInterfaceNotImplementedError, ValueError, TypeError) as err:
            # python-can refuses a missing interface as an unknown one, "None".
            if _python_can_names_an_interface():
                raise ConfigError(f"interface: python-can's configuration: {err}") from err
            found = dict(ours)
    found.update(extra or {})
    for key in ("interface", "channel"):
        if found.get(key) is None:
            raise ConfigError(
                f"{key}: not set (give --{key}, CLUTCH_GATEWAY_{key.upper()} or {key} in the config file, "
                f"or python-can's CAN_{key.upper()} or {key} in its ~/.canrc or /etc/can.conf)"
            )
    return found


def _python_can_names_an_interface() -> bool:
    sources = (can.rc, can.util.load_environment_config(), can.util.load_file_config())
    return any(src.get("interface") or src.get("bustype") for src in sources)


def open_bus(config: GatewayConfig, db: Database, extra: Mapping[str, Any] | None = None) -> can.BusABC:
    """Open the configured bus (:func:`bus_config`, with ``extra``) with the rig's receive filters.

    Raises
    ------
    ConfigError
        If no interface or channel is configured.
    BusError
        If python-can cannot open it.
    """
    kwargs = bus_config(config, extra)
    interface, channel = kwargs.pop("interface"), kwargs.pop("channel")
    try:
        if interface == "socketcan":
            from clutch_gateway.gateway.kernel_drops import DropCountingSocketcanBus

            # The kernel sets a SocketCAN interface's bit rates (ip link), not the socket.
            kwargs.pop("bitrate", None)
            bus: can.BusABC = DropCountingSocketcanBus(channel=channel, can_filters=rig_filters(db), **kwargs)
            return bus
        return can.Bus(interface=interface, channel=channel, can_filters=rig_filters(db), **kwargs)
    except (can.CanError, ValueError, OSError, ImportError) as err:
        raise BusError(f"cannot open bus {interface}:{channel}: {err}") from err


def warm_up_core(db: Database, config: GatewayConfig, ticks: int = WARM_UP_TICKS) -> None:
    """Run a throwaway core of ``config`` over ``ticks`` of sealed rig frames, then drop it.

    Every estimator's compiled code is then loaded from numba's cache (or compiled, on a
    first run), which a loop must not do at its first deadlines (a second or two on a
    small machine); run it under :func:`clutch_gateway.dbc.compiled.warm_up`. The frames
    are :data:`WARM_UP_INPUTS` on the DBC's cycle times, on the loop's time from 0.
    """
    from clutch_gateway.dbc.transmitter import Transmitter

    core = GatewayCore(db, config, channel="warm-up")
    period = 1.0 / config.rate_hz
    senders = []
    for name, phases in WARM_UP_INPUTS.items():
        message = db.get_message_by_name(name)
        # Every input has a cycle time: the input checks refuse a DBC without one.
        every = max(1, round((message.cycle_time or 1) * 1e-3 / period))
        senders.append((Transmitter(message), every, phases))
    for k in range(ticks):
        now = k * period
        for tx, every, phases in senders:
            if k % every == 0:
                payload = tx.pack(phases[2 * k >= ticks])
                msg = can.Message(
                    timestamp=now, arbitration_id=tx.frame_id, is_extended_id=False, data=payload
                )
                core.on_frame(msg, now)
        core.tick(now)


@dataclass
class LoopProgress:
    """The live loop's running counts, updated in place after every tick.

    Attributes
    ----------
    core : GatewayCore
        The gateway's logic (its counts, state and last estimates).
    scheduled : int
        Deadlines reached so far, run or skipped.
    ticks : int
        Ticks run.
    frames_received, frames_sent, send_errors, receive_errors : int
        As in :class:`GatewayRunSummary`.
    kernel_drops : int or None
        Frames the kernel dropped (SocketCAN), None on a bus that does not tell.
    lateness : float
        Start of the last tick minus its deadline, s.
    max_lateness : float
        The largest lateness so far, s.
    bus_errors : BusErrorTracker
        The error frames decoded.
    now : float
        The loop time of the last tick run, s since the first deadline: the time the
        core's inputs are judged at (an observer's own ``now`` is the wall clock's).
    """

    core: GatewayCore
    scheduled: int = 0
    ticks: int = 0
    frames_received: int = 0
    frames_sent: int = 0
    send_errors: int = 0
    receive_errors: int = 0
    kernel_drops: int | None = None
    lateness: float = 0.0
    max_lateness: float = 0.0
    bus_errors: BusErrorTracker = field(default_factory=BusErrorTracker)
    now: float = 0.0


class LoopObserver(Protocol):
    """Something that watches the loop: called on its thread, with its deadline as ``now``
    (on the wall clock, the loop's clock unscaled when it is paced)."""

    def on_tick(self, progress: LoopProgress, now: float) -> None:
        """After each tick has run and its frames were sent."""

    def on_stop(self, progress: LoopProgress, now: float) -> None:
        """Once, when the loop has ended (after the last status frame)."""


@dataclass(frozen=True)
class GatewayRunSummary:
    """Timing and counts of a run of the gateway on a live bus.

    ``lateness`` holds the start of each run tick minus its deadline, s, for the last
    :data:`LATENESS_WINDOW` ticks, and its maximum over the whole run; in simulated time
    when the loop is paced (``pace`` < 1: ``x`` s is ``x / pace`` wall s, the same share
    of a period). ``busy`` holds each run tick's work, from its start to the next wait,
    on the same clock (:meth:`wall_work` gives it on the wall, what a machine's speed sets).
    ``kernel_drops`` is ``None`` on a bus that does not tell them. ``bus_errors`` are
    the error frames decoded by class (:mod:`clutch_gateway.gateway.bus_errors`).
    """

    ticks: int
    overruns: int
    frames_received: int
    frames_sent: int
    send_errors: int
    receive_errors: int
    kernel_drops: int | None
    lateness: LatenessRecord
    counts: GatewayCounts
    bus_errors: BusErrorCounts = field(default_factory=BusErrorCounts)
    #: Of the overruns, the ticks run late with their frames unsent (:class:`LateTicks`).
    ran_late: int = 0
    busy: LatenessRecord = field(default_factory=lambda: LatenessRecord(1))
    #: Simulated s per wall s (1: real time).
    pace: float = REAL_TIME

    @property
    def max_lateness(self) -> float:
        """The largest lateness of the run, s."""
        return self.lateness.maximum

    def percentiles(self) -> tuple[float, float, float]:
        """(p50, p99, max) lateness in s."""
        return self.lateness.percentiles()

    def wall_work(self) -> tuple[float, float, float]:
        """(p50, p99, max) work per run tick in wall s: against ``1 / (rate_hz * pace)``, the margin."""
        return self.busy.wall_percentiles(self.pace)


class _RateLimited:
    """Counts failures of one kind and reports them at most once per interval."""

    def __init__(self, what: str, report: Callable[[str], None]) -> None:
        self.what = what
        self.report = report
        self.count = 0
        self._last = -math.inf

    def __call__(self, err: can.CanError, now: float) -> None:
        self.count += 1
        self.tell(f"{self.what} failed ({self.count} so far): {err}", now)

    def tell(self, line: str, now: float) -> bool:
        """Report ``line`` unless a report went out less than an interval ago; say which."""
        if now - self._last < ERROR_REPORT_INTERVAL:
            return False
        self.report(line)
        self._last = now
        return True


def run_gateway(
    core: GatewayCore,
    bus: can.BusABC,
    *,
    stop: threading.Event,
    report: Callable[[str], None] = lambda line: None,
    spin: float = DEFAULT_SPIN,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
    observers: Sequence[LoopObserver] = (),
) -> GatewayRunSummary:
    """Run the gateway on ``bus`` at ``core.config.rate_hz`` until ``stop`` is set.

    Paced at ``core.config.pace`` (module docstring): 1 is real time.

    Parameters
    ----------
    core : GatewayCore
        The gateway's logic.
    bus : can.BusABC
        An open bus (the caller shuts it down); :func:`open_bus` sets its filters.
    stop : threading.Event
        Set it (from a signal handler, another thread) to end the run; a last status
        frame with state ``stopping`` is sent.
    report : callable
        Receives one line per rate-limited error report.
    spin : float
        Busy-wait margin before each deadline, wall s.
    clock, sleep : callable
        Monotonic clock and sleep, wall s; replaced by fakes in tests.
    observers : sequence of LoopObserver
        Told of the loop's progress after every tick and when it stops.
    """
    period = 1.0 / core.config.rate_hz
    pacing = Pacing(core.config.pace, clock, sleep)
    # From here on the loop's clock is simulated time (the wall clock when not paced).
    clock = pacing.clock
    ticker = Ticker(
        period,
        clock,
        pacing.sleep,
        spin=pacing.simulated(spin),
        stop=stop,
        run_late=True,
        lateness_capacity=LATENESS_WINDOW,
    )
    received = sent = 0
    send_failed = _RateLimited("send", report)
    recv_failed = _RateLimited("receive", report)
    dropped = _RateLimited("receive", report)
    drops_told = overruns_told = 0
    progress = LoopProgress(core, bus_errors=BusErrorTracker(core.channel))

    def update(scheduled: int, now: float) -> None:
        progress.scheduled, progress.ticks, progress.now = scheduled, ticker.ran, now
        progress.frames_received, progress.frames_sent = received, sent
        progress.send_errors, progress.receive_errors = send_failed.count, recv_failed.count
        progress.kernel_drops = getattr(bus, "kernel_drops", None)
        progress.lateness, progress.max_lateness = ticker.lateness.last, ticker.lateness.maximum

    def send(msg: can.Message, now: float) -> None:
        nonlocal sent
        try:
            bus.send(msg)
            sent += 1
        except can.CanError as err:
            send_failed(err, now)

    def count_overruns() -> None:
        nonlocal overruns_told
        core.count_overruns(ticker.skipped - overruns_told)
        overruns_told = ticker.skipped

    def receive(now: float, deadline: float, until: float) -> None:
        nonlocal received
        while True:
            try:
                msg = bus.recv(timeout=0)
            except can.CanError as err:
                recv_failed(err, pacing.wall(deadline))
                break
            if msg is None:
                break
            received += 1
            if msg.is_error_frame:
                progress.bus_errors.on_error_frame(msg, deadline)
            core.on_frame(msg, now)
            if clock() >= until:
                break

    late_ticks = LateTicks(period, clock)

    def run_late(j: int) -> None:
        # A skipped tick, at its own loop time and on what it drains (within the same
        # budget from its start), its frames unsent.
        late = j / core.config.rate_hz
        started = clock()
        receive(late, started, started + RECEIVE_BUDGET * period)
        core.tick(late, send=False)

    deadline: float | None = None
    now = 0.0
    previous = -1
    # What start-up built (the estimators, the DBC, python-can) lives as long as the loop:
    # collected once and frozen out of the collector's view, a full collection during the
    # run scans only what the ticks made instead of pausing a tick for tens of ms.
    gc.collect()
    gc.freeze()
    for k, deadline in ticker:
        # The core runs on loop time, s since the first deadline: the monotonic clock
        # counts from boot, and at 2**22 s (48 days) a float of it no longer resolves the
        # microseconds by which the core's periodic frames are scheduled.
        now = k / core.config.rate_hz
        count_overruns()
        late_ticks.run(range(previous + 1, k), run_late)
        previous = k
        receive(now, deadline, deadline + RECEIVE_BUDGET * period)
        wall = pacing.wall(deadline)
        drops = getattr(bus, "kernel_drops", 0)
        if drops > drops_told:
            told = dropped.tell(f"receive queue full: the kernel dropped {drops - drops_told} frames "
                                f"({drops} so far, SO_RXQ_OVFL)", wall)
            drops_told = drops if told else drops_told
        for out in core.tick(now):
            send(out, wall)
        if observers:
            update(k + 1, now)
            for observer in observers:
                observer.on_tick(progress, wall)
    # Given back for a caller that runs on (a test, an embedding tool); an exception
    # leaving the loop only keeps them out of collection.
    gc.unfreeze()
    count_overruns()
    if deadline is None:
        # Stopped before the first tick: the stop frame carries the first deadline.
        deadline = ticker.t0
    wall = pacing.wall(deadline)
    send(core.stop(now), wall)
    update(ticker.scheduled, now)
    for observer in observers:
        observer.on_stop(progress, wall)
    return GatewayRunSummary(
        ticker.ran,
        core.overruns,
        received,
        sent,
        send_failed.count,
        recv_failed.count,
        getattr(bus, "kernel_drops", None),
        ticker.lateness,
        core.counts(),
        progress.bus_errors.counts(),
        late_ticks.ran,
        ticker.busy,
        pacing.factor,
    )
