"""The baseline of the timing benchmarks: an absolute-deadline loop with nothing to do.

Its lateness is what the machine and the sleep-then-spin wait cost by themselves; a
benchmark prints it next to the loop it measures, from the same process.
"""

from __future__ import annotations

import time

import numpy as np


def idle_lateness(duration: float, tick: float, spin: float) -> np.ndarray:
    """Lateness (s) of each tick of an idle loop on absolute deadlines ``t0 + k * tick``."""
    n = round(duration / tick)
    late = np.empty(n)
    t0 = time.monotonic() + 10 * tick
    for k in range(n):
        deadline = t0 + k * tick
        remaining = deadline - time.monotonic()
        if remaining > spin:
            time.sleep(remaining - spin)
        while time.monotonic() < deadline:
            pass
        late[k] = time.monotonic() - deadline
    return late


def describe(late: np.ndarray) -> str:
    """``p50 … us  p99 … us  max … us`` of a lateness array."""
    p50, p99 = np.percentile(late, [50, 99]) * 1e6
    return f"p50 {p50:6.0f} us  p99 {p99:6.0f} us  max {late.max() * 1e6:8.0f} us"
