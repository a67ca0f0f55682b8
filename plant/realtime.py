"""Broadcast the rig's frames on a live CAN bus, tick by tick, in real time.

The deadlines are a :class:`clutch_gateway.dbc.ticker.Ticker`'s, absolute, ``t0 + k * TICK`` on the
monotonic clock. When the loop falls behind by whole ticks (a stalled process), the
physics still advances through the missed ticks, so the rig's time stays locked to wall
time, but their frames are dropped and counted: a real rig does not burst-send stale
samples to catch up.

In HIL mode (``command``, ``clutch-plant run --command bus``) the solenoid currents come
from the TCU's ``TCU_SolenoidCommand`` instead of the scenario: before simulating each
tick the loop drains the bus into a
:class:`~clutch_gateway.plant.command_input.CommandInput`, each frame taken as received
at that tick's time, and applies what it gives (0 A, the safe state, for a command
missing, stale or failing E2E). Ticks skipped in a stall apply what it gives at their
own times: the command ages through them and the rig vents, as a valve driver would.

Paced (``pace`` < 1, ``clutch-plant run --pace F``, :class:`~clutch_gateway.dbc.ticker.Pacing`)
the rig runs the same ticks on simulated time, ``F`` simulated seconds per wall second:
its deadlines are ``TICK / F`` apart on the wall clock, so a machine that cannot simulate
a tick in 1 ms (an emulated guest) still sends every one. Its frames, their order and
its HIL mode's bounds (in ticks) are those of a real-time run; only the bus sees them
``1 / F`` times further apart.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import can
import numpy as np

from clutch_gateway.dbc.ticker import DEFAULT_SPIN, REAL_TIME, LatenessRecord, Pacing, Ticker
from clutch_gateway.plant.command_input import CommandCounts, CommandInput
from clutch_gateway.plant.fault_injector import FaultCount, FaultInjector
from clutch_gateway.plant.frames import RigFramer
from clutch_gateway.plant.rig import TICK, Rig, RigBlock

LOG = logging.getLogger(__name__)

#: A send failure (interface down, buffer full) is logged at most this often, wall s.
SEND_ERROR_LOG_INTERVAL = 1.0
#: The first deadline comes this long after the start, s: time to frame the first tick.
START_DELAY = 10 * TICK


def frames_to_send(framer: RigFramer, faults: FaultInjector | None, block: RigBlock) -> list[can.Message]:
    """The sealed frames of a block of ticks, through the injector's frame faults if any.

    Frames a fault delays beyond the block are held back by the injector and come out
    with the first block that ends after their later time.
    """
    msgs = framer.frames(block.ticks, block.measured, block.times)
    if faults is None:
        return msgs
    return faults.on_frames(msgs, origin=0.0, horizon=float(block.times[-1]) + TICK)


@dataclass(frozen=True)
class BroadcastSummary:
    """Timing and counts of a broadcast of the rig's frames.

    ``ticks`` counts the ticks simulated (sent or skipped); ``lateness`` holds, per sent
    tick, send start minus deadline in s; ``drift`` is the median lateness of the last
    second minus that of the first; ``faults`` what each injected fault changed;
    ``busy`` the work of each sent tick, from its send to the next wait (the ticks
    skipped before it simulated, the next one framed). Times are simulated: in a paced
    run (``pace`` < 1) ``x`` s is ``x / pace`` s of wall time, the same share of a tick
    (:meth:`wall_work` gives the work on the wall, what a machine's speed sets).
    """

    ticks: int
    frames_sent: int
    skipped_ticks: int
    send_errors: int
    lateness: LatenessRecord
    drift: float
    faults: tuple[FaultCount, ...] = ()
    #: HIL mode: what the command receiver saw and did; None when the scenario gave the currents.
    commands: CommandCounts | None = None
    #: Simulated s per wall s (1: real time).
    pace: float = REAL_TIME
    busy: LatenessRecord = field(default_factory=lambda: LatenessRecord(1))

    def percentiles(self) -> tuple[float, float, float]:
        """(p50, p99, max) lateness in s."""
        return self.lateness.percentiles()

    def wall_work(self) -> tuple[float, float, float]:
        """(p50, p99, max) work per sent tick in wall s: against ``TICK / pace``, the margin."""
        return self.busy.wall_percentiles(self.pace)


def broadcast(
    rig: Rig,
    framer: RigFramer,
    bus: can.BusABC,
    duration: float,
    *,
    stop: threading.Event | None = None,
    spin: float = DEFAULT_SPIN,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
    faults: FaultInjector | None = None,
    command: CommandInput | None = None,
    pace: float = REAL_TIME,
) -> BroadcastSummary:
    """Send ``duration`` s of the rig's frames on ``bus`` at their DBC periods.

    Parameters
    ----------
    stop : threading.Event, optional
        Set it (from a signal handler, another thread) to end the run cleanly.
    spin : float
        Busy-wait margin before each deadline, wall s.
    clock, sleep : callable
        Monotonic clock and sleep, wall s; replaced by fakes in tests.
    faults : FaultInjector, optional
        The injector the rig was built with: disturbs the sealed frames; a delayed
        frame is held back to the first tick at or after its later time.
    command : CommandInput, optional
        HIL mode: the solenoid currents come from ``TCU_SolenoidCommand`` frames read
        from ``bus`` (module docstring), not from the scenario.
    pace : float
        Simulated s per wall s, in (0, 1] (module docstring); ``duration`` is simulated.

    Raises
    ------
    ValueError
        If ``pace`` is not in (0, 1].
    """
    pacing = Pacing(pace, clock, sleep)
    ticker = Ticker(
        TICK,
        pacing.clock,
        pacing.sleep,
        spin=pacing.simulated(spin),
        start_delay=START_DELAY,
        ticks=round(duration / TICK),
        stop=stop,
    )
    frames_sent = send_errors = 0
    last_error_log = -np.inf

    def run(n: int) -> RigBlock:
        if command is None:
            return rig.run(n)
        if n == 1:
            # What came in since the last tick, taken as received at this tick's time.
            while (msg := bus.recv(timeout=0)) is not None:
                command.on_frame(msg, rig.time)
        return rig.run(n, command.currents_at(rig.time + np.arange(n) * TICK))

    pending = frames_to_send(framer, faults, run(1))
    for _, deadline in ticker:
        for msg in pending:
            try:
                bus.send(msg)
                frames_sent += 1
            except can.CanError as err:
                send_errors += 1
                # At most once a wall second: the log is read by a person, paced or not.
                if (wall := pacing.wall(deadline)) - last_error_log >= SEND_ERROR_LOG_INTERVAL:
                    LOG.warning("send failed (%d so far): %s", send_errors, err)
                    last_error_log = wall
        # The ticks the ticker skips are simulated but not sent.
        skipped_before = ticker.skipped
        next_k = ticker.plan_next()
        if ticker.skipped > skipped_before:
            run(ticker.skipped - skipped_before)
        if ticker.ticks is not None and next_k < ticker.ticks:
            pending = frames_to_send(framer, faults, run(1))
    late = ticker.lateness.samples()
    # With absolute deadlines the schedule itself cannot drift; what is measured is
    # whether the send instants moved against it from the first to the last second.
    window = min(late.size, round(1.0 / TICK))
    drift = float(np.median(late[-window:]) - np.median(late[:window])) if late.size else 0.0
    return BroadcastSummary(
        ticker.scheduled,
        frames_sent,
        ticker.skipped,
        send_errors,
        ticker.lateness,
        drift,
        faults.counts() if faults is not None else (),
        command.counts() if command is not None else None,
        pacing.factor,
        ticker.busy,
    )
