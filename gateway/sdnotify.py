"""systemd's service notifications (``sd_notify(3)``), spoken directly.

The protocol is one ``AF_UNIX`` datagram of newline-separated ``KEY=VALUE`` lines to the
socket named by ``$NOTIFY_SOCKET`` (a path, or ``@name`` in the abstract namespace),
about fifteen lines of Python: no library (systemd-python needs libsystemd's headers to
build, the ``sdnotify`` package is unmaintained) earns its place for it.

:class:`ServiceNotifier` watches the gateway's loop (:func:`clutch_gateway.gateway.live.run_gateway` calls
it after every tick) and tells systemd:

* ``READY=1`` once the bus is open and the first tick has run;
* ``STATUS=`` once a second: ticks, overruns, frames, the input checks' error counts, the
  controller state and each clutch's estimator and estimate status (``systemctl status``
  shows it);
* ``WATCHDOG=1`` only while the loop keeps its deadlines (:class:`WatchdogRule`);
* ``STOPPING=1`` when the loop ends (SIGTERM, SIGINT).

Without ``$NOTIFY_SOCKET`` (not run by systemd, or ``Type=simple``) nothing is sent.
Every method takes ``now``; nothing here reads a clock.
"""

from __future__ import annotations

import logging
import math
import socket
from collections.abc import Mapping
from typing import TYPE_CHECKING

from clutch_gateway.gateway.errors import GatewayError

if TYPE_CHECKING:
    from clutch_gateway.gateway.live import LoopProgress

_log = logging.getLogger(__name__)

#: A watchdog ping goes out at most this fraction of ``WATCHDOG_USEC`` after the last
#: one, so that one late window still leaves a ping inside the limit.
PING_FRACTION = 0.5
#: Share of the ticks due in a ping window that must have run for the ping to go out:
#: a loop that falls further behind than skipping every other tick is not keeping its
#: deadlines, and two such windows in a row (``WatchdogSec=``) get it restarted.
MIN_TICK_SHARE = 0.5
#: ``STATUS=`` is refreshed this often, s.
STATUS_INTERVAL = 1.0


class NotifyError(GatewayError, OSError):
    """``$NOTIFY_SOCKET`` or ``$WATCHDOG_USEC`` cannot be used.

    Example scenarios: ``NOTIFY_SOCKET=relative/path``; ``WATCHDOG_USEC=soon``.
    """


def socket_address(value: str) -> str | bytes:
    """The ``AF_UNIX`` address of a ``$NOTIFY_SOCKET`` value (``@`` = abstract namespace).

    Raises
    ------
    NotifyError
        If it is neither an absolute path nor ``@name``.
    """
    if value.startswith("@") and len(value) > 1:
        return b"\0" + value[1:].encode()
    if value.startswith("/"):
        return value
    raise NotifyError(f"NOTIFY_SOCKET={value!r}: expected an absolute path or @name")


def watchdog_interval(environ: Mapping[str, str], pid: int) -> float | None:
    """The watchdog's limit, s, from ``$WATCHDOG_USEC``; None when it is not for process ``pid``.

    systemd sets ``WATCHDOG_PID`` to the process it watches: a child that inherited the
    variables must not ping for its parent.

    Raises
    ------
    NotifyError
        If ``WATCHDOG_USEC`` is not a positive integer or ``WATCHDOG_PID`` not an integer.
    """
    usec = environ.get("WATCHDOG_USEC")
    if not usec:
        return None
    watched = environ.get("WATCHDOG_PID")
    try:
        if watched and int(watched) != pid:
            return None
        value = int(usec)
    except ValueError as err:
        raise NotifyError(f"WATCHDOG_USEC={usec!r}, WATCHDOG_PID={watched!r}: expected integers") from err
    if value <= 0:
        raise NotifyError(f"WATCHDOG_USEC={usec!r}: expected a positive number of microseconds")
    return value * 1e-6


class Notifier:
    """Sends notification datagrams to one ``$NOTIFY_SOCKET``.

    A send that fails (systemd gone, socket removed) is logged once and otherwise
    ignored: the gateway's job is the bus, not its supervisor.
    """

    def __init__(self, address: str | bytes) -> None:
        self.address = address
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
        self._sock.setblocking(False)
        self._failed = False

    @classmethod
    def from_environ(cls, environ: Mapping[str, str]) -> Notifier | None:
        """The notifier of ``$NOTIFY_SOCKET``, or None when it is not set."""
        value = environ.get("NOTIFY_SOCKET")
        return cls(socket_address(value)) if value else None

    def send(self, **fields: object) -> bool:
        """Send ``KEY=VALUE`` lines (``send(READY=1, STATUS="...")``); whether it went."""
        text = "\n".join(f"{k}={str(v).replace(chr(10), ' ')}" for k, v in fields.items())
        try:
            self._sock.sendto(text.encode(), self.address)
        except OSError as err:
            if not self._failed:
                _log.warning("cannot notify systemd on %r: %s", self.address, err)
                self._failed = True
            return False
        return True

    def close(self) -> None:
        self._sock.close()


class WatchdogRule:
    """When to ping the watchdog: a pure decision on the loop's progress.

    Every ``PING_FRACTION * interval`` the window since the last decision is judged: the
    ping goes out if at least :data:`MIN_TICK_SHARE` of the ticks due in it ran. A loop
    that stalls makes no decision at all (it is the loop that calls :meth:`due`), and
    one that runs too late to keep half its ticks decides against pinging, so that
    systemd restarts it after ``WatchdogSec=``.

    Parameters
    ----------
    interval : float
        The watchdog limit, s (``WatchdogSec=``).
    now : float
        Start of the first window, s.
    """

    def __init__(self, interval: float, now: float) -> None:
        if not (math.isfinite(interval) and interval > 0):
            raise ValueError(f"watchdog interval {interval!r} s: must be positive")
        self.window = PING_FRACTION * interval
        self._start = now
        self._scheduled = 0
        self._ran = 0

    def due(self, now: float, scheduled: int, ran: int) -> bool:
        """Whether to ping at ``now``, with ``scheduled`` ticks due and ``ran`` run since the start.

        Returns False until a window has passed; at the end of each window, whether the
        loop ran enough of its ticks in it.
        """
        if now - self._start < self.window:
            return False
        due, done = scheduled - self._scheduled, ran - self._ran
        self._start, self._scheduled, self._ran = now, scheduled, ran
        return done > 0 and done >= MIN_TICK_SHARE * due


def status_line(progress: LoopProgress) -> str:
    """What ``systemctl status`` shows: the counts a person wants at a glance."""
    core = progress.core
    c = core.inputs.counts()
    clutches = ", ".join(
        f"{clutch}={e.source.name.lower()} {e.status.name.lower()}"
        + (" (out of service)" if clutch in core.faults else "")
        for clutch, e in core.last_estimates.items()
    )
    bus = progress.bus_errors
    return (
        f"{core.state.name.lower()}: {progress.ticks} ticks, {core.overruns} overruns; "
        f"frames in {progress.frames_received}, out {progress.frames_sent}; "
        f"crc {c.crc_errors}, counter {c.counter_errors}, timeouts {c.timeouts}, malformed {c.malformed}; "
        f"CAN {bus.state.value}, error frames {bus.frames}; {clutches}"
    )


class ServiceNotifier:
    """The loop observer that tells systemd about the gateway (see the module docstring).

    Parameters
    ----------
    notifier : Notifier
        Where the notifications go.
    watchdog : float or None
        ``WatchdogSec=``, s (:func:`watchdog_interval`); None for no pings.
    """

    def __init__(self, notifier: Notifier, watchdog: float | None) -> None:
        self.notifier = notifier
        self.watchdog_interval = watchdog
        self._rule: WatchdogRule | None = None
        self._ready = False
        self._last_status = -math.inf

    @classmethod
    def from_environ(cls, environ: Mapping[str, str], pid: int) -> ServiceNotifier | None:
        """The observer systemd's variables ask for, or None without ``$NOTIFY_SOCKET``."""
        notifier = Notifier.from_environ(environ)
        return None if notifier is None else cls(notifier, watchdog_interval(environ, pid))

    def on_tick(self, progress: LoopProgress, now: float) -> None:
        """After each tick: READY once, STATUS once a second, WATCHDOG by the rule."""
        if not self._ready:
            self._ready = True
            self._last_status = now
            self.notifier.send(READY=1, STATUS=status_line(progress))
            if self.watchdog_interval is not None:
                self._rule = WatchdogRule(self.watchdog_interval, now)
            return
        if now - self._last_status >= STATUS_INTERVAL:
            self._last_status = now
            self.notifier.send(STATUS=status_line(progress))
        if self._rule is not None and self._rule.due(now, progress.scheduled, progress.ticks):
            self.notifier.send(WATCHDOG=1)

    def on_stop(self, progress: LoopProgress, now: float) -> None:
        """The loop has ended."""
        self.notifier.send(STOPPING=1, STATUS="stopping: " + status_line(progress))

    def close(self) -> None:
        self.notifier.close()
