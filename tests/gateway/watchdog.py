"""A time limit on one call, for inputs that could make a reader or the tick loop run for ever."""

from __future__ import annotations

import signal
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType


class HangError(Exception):
    """The call under :func:`watchdog` ran past its time limit."""


@contextmanager
def watchdog(seconds: float) -> Iterator[None]:
    """Raise :class:`HangError` in the main thread if the block runs longer than ``seconds``.

    A hang then fails its test with a traceback of where it was stuck, instead of holding
    CI until its own time limit.
    """

    def expire(signum: int, frame: FrameType | None) -> None:
        raise HangError(f"still running after {seconds:g} s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)
