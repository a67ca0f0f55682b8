"""The baseline of the timing benchmarks: an absolute-deadline loop with nothing to do.

Its lateness is what the machine and the sleep-then-spin wait cost by themselves; a
benchmark prints it next to the loop it measures, from the same process.
"""

from __future__ import annotations

import time

from clutch_gateway.dbc.ticker import LatenessRecord, Ticker


def idle_lateness(duration: float, tick: float, spin: float) -> LatenessRecord:
    """Lateness (s) of each tick of an idle loop on the loops' :class:`~clutch_gateway.dbc.ticker.Ticker`."""
    ticker = Ticker(tick, time.monotonic, time.sleep, spin=spin, start_delay=10 * tick,
                    ticks=round(duration / tick))
    for _ in ticker:
        pass
    return ticker.lateness


def describe(late: LatenessRecord) -> str:
    """``p50 … us  p99 … us  max … us`` of a lateness record."""
    p50, p99, worst = late.percentiles()
    return f"p50 {p50 * 1e6:6.0f} us  p99 {p99 * 1e6:6.0f} us  max {worst * 1e6:8.0f} us"
