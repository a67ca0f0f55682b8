"""Compiled code and its cache: the first run's note, and the warm-up before a loop's first deadline.

The rig's model and the estimators are numba functions compiled with ``cache=True``:
numba compiles each for this machine's CPU at its first call and keeps the machine code
in its cache, where every later process loads it instead. The cache is
``$NUMBA_CACHE_DIR`` when that is set, else ``__pycache__`` next to the installed
module, else (that directory not writable) numba's user-wide cache (``~/.cache/numba``).
A service user can write none of the last two: the systemd units set ``NUMBA_CACHE_DIR``
to their cache directory (``CacheDirectory=``).

A first run compiles for tens of seconds, then later runs load in a second or two.
:func:`compile_notice` says so: numba announces each compilation (a cache miss, its
``numba:compile`` event; a function found in the cache raises none), and the first one
inside the block logs one note saying what is compiled and where it will be kept, the end
of the block one more with the time it took; a run that finds everything cached says
nothing. :func:`warm_up` runs a package's warm-ups (calls of its compiled code on
throwaway inputs) and the caller's set-up inside it, so that a real-time loop neither
compiles nor loads code at its first deadlines: a package adds its own with
:func:`register_warm_up`.

It lives in ``dbc`` because this is the one package both sides import, and the two must
not import each other.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

from clutch_gateway.dbc.kernels import on_numba_import

#: Package -> its warm-ups, run by :func:`warm_up` in the order registered.
_WARM_UPS: dict[str, list[Callable[[], object]]] = {}


def register_warm_up(package: str, warm_up: Callable[[], object]) -> None:
    """Have :func:`warm_up` of ``package`` call ``warm_up()`` (once per registration).

    Parameters
    ----------
    package : str
        The package whose compiled code it exercises, e.g. ``"plant"`` or ``"gateway"``.
    warm_up : callable
        Calls compiled functions on throwaway inputs; its result is ignored. It must leave
        no state behind that a later computation would see.
    """
    _WARM_UPS.setdefault(package, []).append(warm_up)


def cache_location() -> str:
    """Where numba keeps compiled code by default here, for a message: the directory or a description."""
    return os.environ.get("NUMBA_CACHE_DIR") or "__pycache__ next to the installed modules (numba's default)"


class _CompileWatch:
    """Listens to numba's ``numba:compile`` events: a note at the first, the seconds spent in all."""

    def __init__(self, what: str, log: logging.Logger, clock: Callable[[], float]) -> None:
        self.what = what
        self.log = log
        self.clock = clock
        #: Functions compiled (top-level compilations; the callees they compile are inside).
        self.compiled = 0
        #: Seconds spent compiling.
        self.seconds = 0.0
        self._depth = 0
        self._started = 0.0

    def on_start(self, event: Any) -> None:
        if self._depth == 0:
            if self.compiled == 0:
                self.log.info(
                    "compiling %s for this machine (first run; cached in %s) ...",
                    self.what,
                    _cache_path(event.data.get("dispatcher")),
                )
            self._started = self.clock()
        self._depth += 1

    def on_end(self, event: Any) -> None:
        self._depth -= 1
        if self._depth == 0:
            self.compiled += 1
            self.seconds += self.clock() - self._started

    def notify(self, event: Any) -> None:
        if event.is_start:
            self.on_start(event)
        elif event.is_end:
            self.on_end(event)


def _cache_path(dispatcher: object) -> str:
    # Without NUMBA_CACHE_DIR, the directory numba chose for this function (__pycache__,
    # or its user-wide cache when that is not writable); numba exposes it only on the
    # dispatcher's cache object.
    if os.environ.get("NUMBA_CACHE_DIR"):
        return cache_location()
    path = getattr(getattr(dispatcher, "_cache", None), "_cache_path", None)
    return str(path) if path else cache_location()


@contextmanager
def compile_notice(
    what: str, log: logging.Logger, clock: Callable[[], float] = time.perf_counter
) -> Iterator[_CompileWatch]:
    """Log a note when numba compiles inside the block, and at its end how long it took.

    Nothing is logged when every function the block calls was found in numba's cache.

    Parameters
    ----------
    what : str
        What is compiled, for the note (``"the estimators"``).
    log : logging.Logger
        Where the two notes go (INFO).
    clock : callable
        Seconds, for the compile time.

    Yields
    ------
    watch
        ``compiled`` (functions compiled so far) and ``seconds`` (time spent compiling).
    """
    watch = _CompileWatch(what, log, clock)
    listening: list[Any] = []

    def listen() -> None:
        from numba.core import event

        # A virtual subclass of numba's listener base: defined as one, this module would
        # import numba for every command that imports it.
        event.Listener.register(_CompileWatch)
        if not listening:
            event.register("numba:compile", watch)  # type: ignore[no-untyped-call]
            listening.append(event)

    # numba is not imported for a process that runs on kernels compiled ahead of time
    # (clutch_gateway.dbc.kernels): listen from the moment a kernel imports it, if one does.
    active = True
    if "numba" in sys.modules:
        listen()
    else:
        on_numba_import(lambda: listen() if active else None)
    try:
        yield watch
    finally:
        active = False
        for event in listening:
            event.unregister("numba:compile", watch)
    if watch.compiled:
        log.info("... compiled %s in %.1f s", what, watch.seconds)


@contextmanager
def warm_up(packages: Sequence[str], what: str, log: logging.Logger) -> Iterator[_CompileWatch]:
    """Run the registered warm-ups of ``packages``, then the block, under :func:`compile_notice`.

    The block builds what the caller will run and exercises its compiled code on
    throwaway inputs, so that all compilation (or loading from the cache) happens here.

    Yields
    ------
    watch
        As :func:`compile_notice`'s.
    """
    with compile_notice(what, log) as watch:
        for package in packages:
            for step in _WARM_UPS.get(package, ()):
                step()
        yield watch
