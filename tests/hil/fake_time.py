"""An injected clock for the demo's loop: time passes only when the loop reads it or sleeps."""

from __future__ import annotations

import threading


class FakeTime:
    """A monotonic clock that advances 1 us per reading and by what the loop sleeps.

    ``stalls`` maps the n-th call of :meth:`sleep` (from 1) to extra seconds lost in it,
    as a machine that takes the CPU away; ``stop_at`` sets ``stop`` in that call.
    """

    def __init__(self, stalls: dict[int, float] | None = None, stop_at: int | None = None) -> None:
        self.t = 0.0
        self.sleeps = 0
        self.stalls = stalls or {}
        self.stop_at = stop_at
        self.stop = threading.Event()

    def clock(self) -> float:
        self.t += 1e-6
        return self.t

    def sleep(self, seconds: float) -> None:
        self.sleeps += 1
        self.t += seconds + self.stalls.get(self.sleeps, 0.0)
        if self.sleeps == self.stop_at:
            self.stop.set()
