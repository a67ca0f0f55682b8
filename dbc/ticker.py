"""The deadline scheduler of every real-time loop: the rig's broadcast, the gateway, the demo.

A :class:`Ticker` keeps absolute deadlines ``t0 + k * period`` on a monotonic clock it is
given, so its schedule cannot drift, and yields ``(k, deadline)`` once each deadline is
reached. It sleeps until shortly before a deadline and spins the rest, because
``time.sleep`` overshoots by 50-100 µs on a stock kernel. When a tick ends after the
next deadline has passed, the ticks in between are skipped and counted, never run in a
burst to catch up: samples and estimates of instants already past are worth nothing on a
bus. Every wait is recorded in one :class:`LatenessRecord`.

A :class:`Pacing` slows a loop down for a machine that cannot keep its real period (an
emulated guest), as a HIL tool's slower-than-real-time run or Simulink's simulation
pacing does: it gives the ticker a clock on which simulated time runs at ``factor``
simulated seconds per wall second, and a sleep that waits the wall time a simulated wait
takes. The loop's logic, periods, timeouts and the estimators' steps are unchanged in
simulated time; only the wall time between ticks grows, by ``1 / factor``.

It lives in ``dbc`` because this is the one package both sides already import (the rig
sends the contract's frames on its cycle times, the gateway answers on its own) and the
two must not import each other; a package of its own would be a sixth generic top-level
name for one module.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Iterator

import numpy as np
from numpy.typing import NDArray

#: Margin before a deadline below which a loop spins instead of sleeping, s.
DEFAULT_SPIN = 2e-4
#: Most ticks of one stall that a gateway loop still runs late, its frames unsent
#: (:class:`LateTicks`): 0.1 s at 1 kHz, a few ms of catching up at the gateway's tens of
#: microseconds a tick.
MAX_LATE_TICKS = 100
#: Share of a period that a late tick may take for a loop to go on running them.
LATE_TICK_BUDGET = 0.5
#: Real time: one simulated second per wall second.
REAL_TIME = 1.0
#: What a pace must be (:func:`check_pace`), for the errors that refuse one.
PACE_RULE = "must be a number of simulated seconds per wall second in (0, 1] (1 = real time)"


def check_pace(factor: float) -> float:
    """``factor`` if it is a pace a loop can run at: finite, in (0, 1]; else ValueError.

    Faster than real time is refused: a live loop cannot run ahead of the bus it is on.
    """
    if not (math.isfinite(factor) and 0 < factor <= REAL_TIME):
        raise ValueError(f"{PACE_RULE}, got {factor!r}")
    return float(factor)


def describe_pace(factor: float) -> str:
    """What a paced run's start says, so that nobody takes it for real time."""
    return f"paced at {factor:g} simulated s per wall s, {1 / factor:.3g}x slower than real time"


class Pacing:
    """A loop's clock and sleep, scaled: simulated time runs at ``factor`` s per wall second.

    :attr:`clock` reads ``origin + (wall - origin) * factor``, ``origin`` being the wall
    clock when the pacing was made, so that simulated and wall time agree there;
    :attr:`sleep` sleeps ``seconds / factor`` of wall time. Handed to a :class:`Ticker`
    with the loop's period in simulated s, the deadlines fall on the wall clock at
    ``t0 + k * period / factor``. At ``factor`` 1 they are the given clock and sleep
    themselves, so that a real-time run is the unpaced one.

    Parameters
    ----------
    factor : float
        Simulated s per wall s, in (0, 1] (:func:`check_pace`).
    clock : callable
        The wall (monotonic) clock, s.
    sleep : callable
        Sleeps the given wall s.

    Raises
    ------
    ValueError
        If ``factor`` is not a pace (:func:`check_pace`).
    """

    def __init__(self, factor: float, clock: Callable[[], float], sleep: Callable[[float], None]) -> None:
        self.factor = check_pace(factor)
        self.paced = self.factor != REAL_TIME
        self._wall_clock = clock
        self._wall_sleep = sleep
        #: The wall clock's reading at which simulated time equals it, s (read only when
        #: paced: a real-time loop reads its clock exactly as an unpaced one).
        self.origin = clock() if self.paced else 0.0
        #: Simulated time, s: the loop's clock.
        self.clock: Callable[[], float] = self._clock if self.paced else clock
        #: Sleeps the given simulated s.
        self.sleep: Callable[[float], None] = self._sleep if self.paced else sleep

    def _clock(self) -> float:
        return self.origin + (self._wall_clock() - self.origin) * self.factor

    def _sleep(self, seconds: float) -> None:
        self._wall_sleep(seconds / self.factor)

    def simulated(self, seconds: float) -> float:
        """A wall duration in simulated s: a spin margin, which is about the wall's sleep."""
        return seconds * self.factor

    def wall(self, t: float) -> float:
        """The wall clock's reading at simulated instant ``t``, s (for what runs on wall time:
        systemd's watchdog, a metrics scrape, how often an error is reported)."""
        return self.origin + (t - self.origin) / self.factor if self.paced else t


class LatenessRecord:
    """Lateness of a loop's ticks (start of the tick minus its deadline, s).

    Keeps the last ``capacity`` samples for the percentiles, and the largest over the
    whole run: a daemon runs for days, a bounded run can keep all of them.

    Parameters
    ----------
    capacity : int
        Samples kept (8 bytes each, allocated up front), at least 1.
    """

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"a lateness record keeps at least one sample, got capacity {capacity}")
        self._samples = np.empty(capacity)
        #: Samples recorded so far (kept or not).
        self.count = 0
        #: The largest lateness so far, s (0 before any).
        self.maximum = 0.0
        #: The latest lateness, s (0 before any).
        self.last = 0.0

    def add(self, late: float) -> None:
        """Record one tick's lateness, s."""
        self._samples[self.count % self._samples.size] = late
        self.count += 1
        self.maximum = max(self.maximum, late)
        self.last = late

    def samples(self) -> NDArray[np.float64]:
        """The kept samples in the order they were recorded, s (a copy)."""
        n = self._samples.size
        if self.count <= n:
            return self._samples[: self.count].copy()
        split = self.count % n
        return np.concatenate((self._samples[split:], self._samples[:split]))

    def percentiles(self) -> tuple[float, float, float]:
        """(p50, p99) of the kept samples and the run's maximum, s; zeros before any tick."""
        if self.count == 0:
            return (0.0, 0.0, 0.0)
        kept = self._samples[: min(self.count, self._samples.size)]
        p50, p99 = np.percentile(kept, [50, 99])
        return float(p50), float(p99), self.maximum

    def wall_percentiles(self, pace: float) -> tuple[float, float, float]:
        """:meth:`percentiles` of durations kept in simulated s, in wall s at ``pace`` (:class:`Pacing`)."""
        p50, p99, worst = self.percentiles()
        return (p50 / pace, p99 / pace, worst / pace)


class Ticker:
    """Absolute deadlines on an injected clock, skipped ticks counted, no burst after a stall.

    Iterating yields ``(k, deadline)`` when deadline ``k`` has been reached (the first
    one ``start_delay`` s after iteration starts). After the loop's body, the next tick
    is chosen from the clock: the next one if its deadline is still ahead, otherwise, by
    ``run_late``, either the newest tick whose deadline has passed, run at once (the
    gateway: an estimate a fraction of a period late still describes the present), or
    the first tick whose deadline is ahead (the rig: a sample is sent on its time or not
    at all). The ticks passed over are counted in :attr:`skipped`. A body that must
    prepare the next tick before the wait (the rig frames it ahead) calls
    :meth:`plan_next` itself.

    Parameters
    ----------
    period : float
        Time between deadlines, s.
    clock : callable
        Monotonic clock, s.
    sleep : callable
        Sleeps the given s.
    spin : float
        Busy-wait margin before each deadline, s.
    start_delay : float
        First deadline after the clock's reading when iteration starts, s.
    ticks : int, optional
        Length of the run in ticks (run or skipped); unbounded when None.
    stop : threading.Event, optional
        Checked before each wait: once set, iteration ends (:attr:`stopped` then says so).
    run_late : bool
        After a stall, run the newest tick already due (True) or wait for the first one
        still ahead (False).
    lateness_capacity : int, optional
        Lateness samples kept; by default ``ticks`` (all of a bounded run).
    """

    def __init__(
        self,
        period: float,
        clock: Callable[[], float],
        sleep: Callable[[float], None],
        *,
        spin: float = DEFAULT_SPIN,
        start_delay: float | None = None,
        ticks: int | None = None,
        stop: threading.Event | None = None,
        run_late: bool = False,
        lateness_capacity: int | None = None,
    ) -> None:
        if not (math.isfinite(period) and period > 0):
            raise ValueError(f"a ticker's period must be a number of seconds > 0, got {period!r}")
        capacity = ticks if lateness_capacity is None else lateness_capacity
        if capacity is None:
            raise ValueError("an unbounded ticker needs a lateness_capacity")
        self.period = period
        self.clock = clock
        self.sleep = sleep
        self.spin = spin
        self.start_delay = period if start_delay is None else start_delay
        self.ticks = ticks
        self.stop = stop
        self.run_late = run_late
        self.lateness = LatenessRecord(max(1, capacity))
        #: How long each tick's body took, s (from its start to the next wait): the loop's
        #: work per tick, whose distribution says how close it runs to its period.
        self.busy = LatenessRecord(max(1, capacity))
        #: Ticks passed over because the loop was late.
        self.skipped = 0
        #: Deadlines reached so far, run or skipped (the next tick's index once planned).
        self.scheduled = 0
        #: Whether iteration ended because ``stop`` was set before the run's end.
        self.stopped = False
        #: The first deadline on the clock, s (set when iteration starts).
        self.t0 = 0.0
        self._k = 0
        self._planned: int | None = None

    @property
    def ran(self) -> int:
        """Ticks run so far."""
        return self.lateness.count

    def plan_next(self) -> int:
        """Choose the tick after the current one from the clock, count what it skips, return it.

        Called by the iteration itself when the body has not called it. Returns the
        run's length in ticks when the run is over.
        """
        if self._planned is None:
            due = math.floor((self.clock() - self.t0) / self.period)
            k = max(self._k + 1, due if self.run_late else due + 1)
            if self.ticks is not None:
                k = min(k, self.ticks)
            self.skipped += k - self._k - 1
            self._planned = self.scheduled = k
        return self._planned

    def __iter__(self) -> Iterator[tuple[int, float]]:
        clock = self.clock
        self.t0 = clock() + self.start_delay
        self._k = 0
        while self.ticks is None or self._k < self.ticks:
            if self.stop is not None and self.stop.is_set():
                self.stopped = True
                return
            deadline = self.t0 + self._k * self.period
            remaining = deadline - clock()
            if remaining > self.spin:
                self.sleep(remaining - self.spin)
            while clock() < deadline:
                pass
            started = clock()
            self.lateness.add(started - deadline)
            self._planned = None
            yield self._k, deadline
            self.busy.add(clock() - started)
            self._k = self.plan_next()


class LateTicks:
    """Runs the ticks a stall made a loop miss, late and unsent, while that stays cheap.

    A gateway's estimators then step once a period whatever the machine did, as a replay
    of the loop's inputs does, and give the same estimates; the frames of those ticks are
    not sent (a late estimate is worth nothing on the bus) and the ticks stay counted as
    skipped. A stall longer than ``max_ticks`` is passed over without running, as a plain
    :class:`Ticker` does; so is the stall after one whose late ticks cost more than
    ``budget`` of a period each (a loop that cannot keep up, whose catching up would only
    make its next stall longer), and the one after that is tried again (the cost may
    have been a preemption in the middle of catching up).

    Parameters
    ----------
    period : float
        The loop's period, s.
    clock : callable
        Monotonic clock, s: the cost of the late ticks.
    max_ticks : int
        Longest stall run, ticks.
    budget : float
        Share of ``period`` one late tick may cost, measured over the last stall run.
    """

    def __init__(
        self,
        period: float,
        clock: Callable[[], float],
        *,
        max_ticks: int = MAX_LATE_TICKS,
        budget: float = LATE_TICK_BUDGET,
    ) -> None:
        self.period = period
        self.clock = clock
        self.max_ticks = max_ticks
        self.budget = budget
        #: Late ticks run so far.
        self.ran = 0
        #: Late ticks passed over without running.
        self.passed = 0
        #: Cost of one late tick in the last stall run, s (0 after a stall passed over).
        self.cost = 0.0

    def run(self, ticks: range, step: Callable[[int], object]) -> bool:
        """Call ``step(j)`` for each tick ``j`` of ``ticks`` in order, or for none; say which."""
        n = len(ticks)
        if n == 0:
            return True
        if n > self.max_ticks or self.cost > self.budget * self.period:
            self.passed += n
            self.cost = 0.0
            return False
        started = self.clock()
        for j in ticks:
            step(j)
        self.cost = (self.clock() - started) / n
        self.ran += n
        return True
