"""Broadcast the rig's frames on a live CAN bus, tick by tick, in real time.

The loop keeps absolute deadlines ``t0 + k * TICK`` on the monotonic clock, so it
cannot drift. It sleeps until shortly before each deadline and spins the rest, because
``time.sleep`` overshoots by 50-100 µs on a stock kernel. When it falls behind by whole
ticks (a stalled process), the physics still advances through the missed ticks, so the
rig's time stays locked to wall time, but their frames are dropped and counted: a real
rig does not burst-send stale samples to catch up.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import can
import numpy as np

from plant.faults import FaultCount, FaultInjector
from plant.frames import RigFramer
from plant.rig import TICK, Rig, RigBlock

LOG = logging.getLogger(__name__)

#: Margin before a deadline below which the loop spins instead of sleeping, s.
DEFAULT_SPIN = 2e-4

#: A send failure (interface down, buffer full) is logged at most this often, s.
SEND_ERROR_LOG_INTERVAL = 1.0


@dataclass(frozen=True)
class LiveSummary:
    """Timing and counts of a live run.

    ``ticks`` counts the ticks simulated (sent or skipped); ``lateness`` holds, per sent
    tick, send start minus deadline in s; ``drift`` is the median lateness of the last
    second minus that of the first; ``faults`` what each injected fault changed.
    """

    ticks: int
    frames_sent: int
    skipped_ticks: int
    send_errors: int
    lateness: np.ndarray
    drift: float
    faults: tuple[FaultCount, ...] = ()

    def percentiles(self) -> tuple[float, float, float]:
        """(p50, p99, max) lateness in s."""
        if self.lateness.size == 0:
            return (0.0, 0.0, 0.0)
        p50, p99 = np.percentile(self.lateness, [50, 99])
        return float(p50), float(p99), float(self.lateness.max())


def run_live(
    rig: Rig,
    framer: RigFramer,
    bus: can.BusABC,
    duration: float,
    *,
    stop: threading.Event | None = None,
    spin: float = DEFAULT_SPIN,
    clock: Callable[[], float] = time.monotonic,
    faults: FaultInjector | None = None,
) -> LiveSummary:
    """Send ``duration`` s of the rig's frames on ``bus`` at their DBC periods.

    Parameters
    ----------
    stop : threading.Event, optional
        Set it (from a signal handler, another thread) to end the run cleanly.
    spin : float
        Busy-wait margin before each deadline, s.
    clock : callable
        Monotonic clock in s; only this loop reads it.
    faults : FaultInjector, optional
        The injector the rig was built with: disturbs the sealed frames; a delayed
        frame is held back to the first tick at or after its later time.
    """
    n_total = round(duration / TICK)
    lateness = np.empty(n_total)
    n_sent = frames_sent = skipped = send_errors = 0
    last_error_log = -np.inf
    stop = stop or threading.Event()

    def frames_of(block: RigBlock) -> list[can.Message]:
        msgs = framer.frames(block.ticks, block.measured, block.times)
        if faults is None:
            return msgs
        return faults.on_frames(msgs, origin=0.0, horizon=float(block.times[-1]) + TICK)

    pending = frames_of(rig.run(1))
    t0 = clock() + 10 * TICK
    k = 0
    while k < n_total and not stop.is_set():
        deadline = t0 + k * TICK
        remaining = deadline - clock()
        if remaining > spin:
            time.sleep(remaining - spin)
        while clock() < deadline:
            pass
        now = clock()
        lateness[n_sent] = now - deadline
        n_sent += 1
        for msg in pending:
            try:
                bus.send(msg)
                frames_sent += 1
            except can.CanError as err:
                send_errors += 1
                if now - last_error_log >= SEND_ERROR_LOG_INTERVAL:
                    LOG.warning("send failed (%d so far): %s", send_errors, err)
                    last_error_log = now
        # The next tick to send is the first whose deadline has not passed; the ones
        # in between are simulated but not sent.
        next_k = min(max(k + 1, int((clock() - t0) / TICK) + 1), n_total)
        if next_k > k + 1:
            rig.run(next_k - k - 1)
            skipped += next_k - k - 1
        k = next_k
        if k < n_total:
            pending = frames_of(rig.run(1))
    late = lateness[:n_sent]
    # With absolute deadlines the schedule itself cannot drift; what is measured is
    # whether the send instants moved against it from the first to the last second.
    window = min(n_sent, round(1.0 / TICK))
    drift = float(np.median(late[-window:]) - np.median(late[:window])) if n_sent else 0.0
    return LiveSummary(
        k, frames_sent, skipped, send_errors, late, drift, faults.counts() if faults is not None else ()
    )
