"""A monotonic clock for loop tests: it moves only by what is slept and a little per reading."""

from __future__ import annotations


class FakeClock:
    """Monotonic time, s, that advances ``per_read`` s a reading and by what is slept.

    Call it as the loop's clock and hand :meth:`sleep` as its sleep: a loop under test
    then runs as fast as it can while seeing the time it would see live. ``per_read``
    keeps two readings distinct, as a real clock's are.
    """

    def __init__(self, start: float = 50.0, per_read: float = 1e-9) -> None:
        self.t = start
        self.per_read = per_read
        #: Every duration slept, in order.
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        self.t += self.per_read
        return self.t

    def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.t += seconds
