"""The one deadline scheduler: absolute deadlines, skipped ticks counted, no burst after a stall.

Every test runs on an injected clock that moves only when slept on or read, so the
schedule is exactly the one each test gives it, on any machine.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

from clutch_gateway.dbc.ticker import (
    LATE_TICK_BUDGET,
    LatenessRecord,
    LateTicks,
    Pacing,
    Ticker,
    check_pace,
    describe_pace,
)

from ..fake_clock import FakeClock

PERIOD = 1e-3


def _run(ticker: Ticker, clock: FakeClock, stalls: dict[int, float]) -> list[tuple[int, float, float]]:
    """(k, deadline, clock when the tick started) of each tick run; ``stalls`` k -> s lost in tick k."""
    out = []
    for k, deadline in ticker:
        out.append((k, deadline, clock.t))
        clock.t += stalls.get(k, 0.0)
    return out


def test_deadlines_are_absolute_and_do_not_drift_with_slow_ticks() -> None:
    clock = FakeClock(100.0)
    ticker = Ticker(PERIOD, clock, clock.sleep, spin=0.0, ticks=1000)
    # Each tick works 0.6 periods: a loop that slept a period after its work would end
    # 600 periods late; absolute deadlines keep every one on t0 + k * period.
    runs = [(k, d) for k, d, _ in _run(ticker, clock, {k: 0.6 * PERIOD for k in range(1000)})]
    assert [k for k, _ in runs] == list(range(1000))
    deadlines = np.array([d for _, d in runs])
    np.testing.assert_allclose(deadlines - deadlines[0], np.arange(1000) * PERIOD, rtol=0, atol=1e-9)
    assert ticker.skipped == 0 and ticker.lateness.maximum < 1e-6


def test_a_stall_skips_the_ticks_it_covers_and_waits_for_the_next_deadline() -> None:
    clock = FakeClock(100.0)
    ticker = Ticker(PERIOD, clock, clock.sleep, spin=0.0, ticks=20)
    runs = _run(ticker, clock, {4: 3.5 * PERIOD})
    ks = [k for k, _, _ in runs]
    # Tick 4 ends half-way between deadlines 7 and 8: 5, 6 and 7 are past and skipped,
    # 8 is waited for. No burst: no tick starts before its deadline, and none runs twice.
    assert ks == [0, 1, 2, 3, 4, *range(8, 20)]
    assert ticker.skipped == 3 and ticker.scheduled == 20 and ticker.ran == 17
    assert all(started >= deadline for _, deadline, started in runs)
    assert ticker.lateness.maximum < 1e-6


def test_run_late_runs_the_newest_due_tick_at_once() -> None:
    clock = FakeClock(100.0)
    ticker = Ticker(PERIOD, clock, clock.sleep, spin=0.0, ticks=20, run_late=True)
    runs = _run(ticker, clock, {4: 3.5 * PERIOD})
    ks = [k for k, _, _ in runs]
    # Deadline 7 has passed half a period ago: it runs at once, 5 and 6 are skipped.
    assert ks == [0, 1, 2, 3, 4, *range(7, 20)]
    assert ticker.skipped == 2
    assert ticker.lateness.maximum == pytest.approx(0.5 * PERIOD, abs=1e-6)


def test_sleeps_until_the_spin_margin_then_spins() -> None:
    clock = FakeClock(100.0)
    spin = 2e-4
    ticker = Ticker(PERIOD, clock, clock.sleep, spin=spin, start_delay=10 * PERIOD, ticks=3)
    _run(ticker, clock, {})
    # Each wait sleeps to ``spin`` before its deadline (never past it) and spins the rest.
    assert len(clock.sleeps) == 3
    assert clock.sleeps[0] == pytest.approx(10 * PERIOD - spin, abs=1e-6)
    assert all(s == pytest.approx(PERIOD - spin, abs=1e-6) for s in clock.sleeps[1:])


def test_the_run_ends_at_its_length_even_after_a_stall_past_it() -> None:
    clock = FakeClock(100.0)
    ticker = Ticker(PERIOD, clock, clock.sleep, spin=0.0, ticks=10)
    ks = [k for k, _, _ in _run(ticker, clock, {8: 50 * PERIOD})]
    assert ks == list(range(9))
    assert ticker.scheduled == 10 and ticker.skipped == 1 and not ticker.stopped


def test_a_body_may_plan_the_next_tick_before_the_wait() -> None:
    clock = FakeClock(100.0)
    ticker = Ticker(PERIOD, clock, clock.sleep, spin=0.0, ticks=10)
    planned, ran = [], []
    for k, _ in ticker:
        ran.append(k)
        if k == 2:
            clock.t += 2.5 * PERIOD
        planned.append(ticker.plan_next())
        # A second call, and the iteration itself, keep the plan (and count its skips once).
        assert ticker.plan_next() == planned[-1]
    assert ran == [0, 1, 2, 5, 6, 7, 8, 9]
    assert planned == [1, 2, 5, 6, 7, 8, 9, 10]
    assert ticker.skipped == 2


def test_stop_ends_the_iteration_before_the_next_wait() -> None:
    clock, stop = FakeClock(100.0), threading.Event()
    ticker = Ticker(PERIOD, clock, clock.sleep, spin=0.0, stop=stop, lateness_capacity=8)
    ks = []
    for k, _ in ticker:
        ks.append(k)
        if k == 4:
            stop.set()
    assert ks == [0, 1, 2, 3, 4] and ticker.stopped
    before = Ticker(PERIOD, clock, clock.sleep, spin=0.0, stop=stop, lateness_capacity=8)
    assert list(before) == [] and before.stopped and before.ran == 0


def test_an_unbounded_ticker_needs_a_lateness_capacity() -> None:
    clock = FakeClock(100.0)
    with pytest.raises(ValueError, match="lateness_capacity"):
        Ticker(PERIOD, clock, clock.sleep)
    with pytest.raises(ValueError, match="period"):
        Ticker(0.0, clock, clock.sleep, ticks=1)


def test_the_lateness_record_keeps_the_last_samples_and_the_whole_run_maximum() -> None:
    record = LatenessRecord(4)
    assert record.percentiles() == (0.0, 0.0, 0.0)
    for late in (5.0, 1.0, 2.0, 3.0, 4.0, 6.0):
        record.add(late * 1e-6)
    np.testing.assert_allclose(record.samples(), np.array([2.0, 3.0, 4.0, 6.0]) * 1e-6)
    p50, p99, worst = record.percentiles()
    assert p50 == pytest.approx(3.5e-6)
    assert p99 == pytest.approx(np.percentile([2.0, 3.0, 4.0, 6.0], 99) * 1e-6)
    assert worst == 6e-6 and record.last == 6e-6 and record.count == 6
    # The first sample, 5 us, has left the window but 6 us is the maximum either way; a
    # record whose largest sample left the window still reports it.
    early = LatenessRecord(2)
    for late in (9.0, 1.0, 2.0):
        early.add(late)
    assert early.percentiles()[2] == 9.0
    with pytest.raises(ValueError, match="at least one"):
        LatenessRecord(0)


def test_the_work_of_each_tick_is_recorded_from_its_start_to_the_next_wait() -> None:
    clock = FakeClock(100.0, per_read=0.0)
    ticker = Ticker(PERIOD, clock, clock.sleep, spin=0.0, ticks=5)
    _run(ticker, clock, {1: 0.3 * PERIOD, 3: 2.5 * PERIOD})
    # Tick 3 took 2.5 periods: tick 4, the last, is skipped; each tick that ran is recorded.
    np.testing.assert_allclose(ticker.busy.samples(), [0.0, 0.3 * PERIOD, 0.0, 2.5 * PERIOD], atol=1e-12)
    assert ticker.busy.maximum == pytest.approx(2.5 * PERIOD)


class _Clock:
    """Advances by ``cost`` s each tick stepped, 1 us per reading."""

    def __init__(self, cost: float) -> None:
        self.t, self.cost = 0.0, cost

    def __call__(self) -> float:
        self.t += 1e-6
        return self.t


def test_late_ticks_run_in_order_while_they_are_cheap_and_the_stall_short() -> None:
    clock = _Clock(1e-4)
    late = LateTicks(1e-3, clock, max_ticks=5)
    stepped: list[int] = []

    def step(j: int) -> None:
        stepped.append(j)
        clock.t += clock.cost

    assert late.run(range(3, 3), step) and stepped == []
    assert late.run(range(10, 13), step) and stepped == [10, 11, 12]
    # Longer than max_ticks: passed over, none run.
    assert not late.run(range(20, 26), step) and stepped == [10, 11, 12]
    assert late.run(range(30, 35), step) and stepped[-5:] == [30, 31, 32, 33, 34]
    assert (late.ran, late.passed) == (8, 6)


def test_late_ticks_stop_running_once_they_cost_more_than_their_budget() -> None:
    # A loop whose ticks take 0.6 of a period: the first stall is run, and shows it;
    # catching up on the next would only make the one after longer. The one after that
    # is tried again: a preemption while catching up costs one stall, not the run's.
    clock = _Clock(6e-4)
    late = LateTicks(1e-3, clock)
    stepped: list[int] = []

    def step(j: int) -> None:
        stepped.append(j)
        clock.t += clock.cost

    assert late.run(range(1, 3), step)
    assert late.cost > LATE_TICK_BUDGET * 1e-3
    assert not late.run(range(5, 6), step)
    assert stepped == [1, 2] and (late.ran, late.passed) == (2, 1)
    clock.cost = 1e-4
    assert late.run(range(8, 10), step) and stepped == [1, 2, 8, 9]
    assert late.run(range(12, 13), step) and (late.ran, late.passed) == (5, 1)


@pytest.mark.parametrize("pace", [0.5, 0.02])
def test_a_paced_tickers_deadlines_fall_on_the_wall_at_t0_plus_k_period_over_the_pace(pace: float) -> None:
    clock = FakeClock(100.0)
    pacing = Pacing(pace, clock, clock.sleep)
    spin = 5e-6
    ticker = Ticker(PERIOD, pacing.clock, pacing.sleep, spin=pacing.simulated(spin), ticks=50)
    runs = _run(ticker, clock, {k: 0.6 * PERIOD for k in range(50)})
    walls = np.array([started for _, _, started in runs])
    deadlines = np.array([d for _, d, _ in runs])
    assert [k for k, _, _ in runs] == list(range(50))
    # Simulated time keeps the period; the wall clock 1 / pace of it, from the first deadline on.
    np.testing.assert_allclose(deadlines - deadlines[0], np.arange(50) * PERIOD, rtol=0, atol=1e-9)
    np.testing.assert_allclose(walls - walls[0], np.arange(50) * PERIOD / pace, rtol=0, atol=1e-8)
    np.testing.assert_allclose(walls, [pacing.wall(d) for d in deadlines], rtol=0, atol=1e-8)
    # The spin margin stays a wall margin: each wait sleeps the rest of the wall period
    # after the tick's 0.6 ms of wall work, less the same margin as in real time.
    assert all(s == pytest.approx(PERIOD / pace - 0.6 * PERIOD - spin, abs=1e-8) for s in clock.sleeps[1:])
    # A wall stall of 0.6 ms is 0.6 * pace ms of simulated time: no tick is skipped, and
    # the lateness is in simulated time.
    assert ticker.skipped == 0 and ticker.lateness.maximum < 1e-9


def test_a_wall_stall_costs_a_paced_ticker_pace_times_the_ticks() -> None:
    # A 50 ms stall skips 50 ticks of a 1 ms real-time loop, and 2 at a pace of 0.05
    # (2.5 ms of simulated time): a machine whose ticks cost more than a millisecond of
    # wall time keeps its schedule once paced.
    skipped = {}
    for pace in (1.0, 0.05):
        clock = FakeClock(100.0)
        pacing = Pacing(pace, clock, clock.sleep)
        ticker = Ticker(PERIOD, pacing.clock, pacing.sleep, spin=0.0, ticks=100)
        _run(ticker, clock, {10: 50 * PERIOD})
        skipped[pace] = ticker.skipped
    assert skipped == {1.0: 50, 0.05: 2}


def test_real_time_pacing_is_the_clock_and_sleep_themselves() -> None:
    clock = FakeClock(100.0)
    pacing = Pacing(1.0, clock, clock.sleep)
    assert pacing.clock is clock and pacing.sleep == clock.sleep
    assert not pacing.paced and pacing.wall(123.456) == 123.456 and pacing.simulated(2e-4) == 2e-4


def test_paced_simulated_time_starts_at_the_wall_clock_and_converts_back() -> None:
    clock = FakeClock(100.0, per_read=0.0)
    pacing = Pacing(0.25, clock, clock.sleep)
    assert pacing.clock() == pytest.approx(100.0)
    pacing.sleep(1.0)
    # One simulated second slept is four of the wall's.
    assert clock.t == pytest.approx(104.0) and pacing.clock() == pytest.approx(101.0)
    assert pacing.wall(101.0) == pytest.approx(104.0)


@pytest.mark.parametrize("bad", [0.0, -0.5, 1.5, float("nan"), float("inf")])
def test_a_pace_outside_zero_to_one_is_refused(bad: float) -> None:
    with pytest.raises(ValueError, match=r"in \(0, 1\]"):
        check_pace(bad)
    clock = FakeClock(100.0)
    with pytest.raises(ValueError, match=r"in \(0, 1\]"):
        Pacing(bad, clock, clock.sleep)


def test_a_paced_run_says_how_much_slower_than_real_time_it_is() -> None:
    assert describe_pace(0.02) == "paced at 0.02 simulated s per wall s, 50x slower than real time"
