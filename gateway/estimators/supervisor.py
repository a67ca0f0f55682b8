"""The consistency supervisor of a filter: NIS window, rollback point, fallback and recovery.

A filter that takes in a faulty measurement follows it. The supervisor watches the
filter's innovations with a :class:`~clutch_gateway.gateway.estimators.monitor.NisMonitor` and the
measurement itself with a :class:`~clutch_gateway.gateway.estimators.monitor.RepeatCounter`, keeps the
last state it still trusts (the rollback point) with the inputs of every tick since, and
on an alarm runs the open-loop model from that point instead of the filter until the
measurement agrees with the model for a whole window (docs/estimators.md, "Faults").

It knows nothing of the model but a ``propagate(states, dt, current)`` callable and the
index of the measured state, so that its logic is tested on its own
(``tests/gateway/test_supervisor.py``); the UKF (:mod:`clutch_gateway.gateway.estimators.ukf`) owns the
filter and says when it converged, diverged or restarts.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Mapping

import numpy as np
from numpy.typing import NDArray

from clutch_gateway.gateway.estimators.base import Status
from clutch_gateway.gateway.estimators.monitor import NisMonitor, RepeatCounter

#: ``propagate(states, dt, current) -> states`` on arrays of shape (k, n), filter units.
Propagate = Callable[[NDArray[np.float64], float, float], NDArray[np.float64]]


class Mode(enum.Enum):
    """What a supervised filter is doing (docs/estimators.md, "Faults").

    ``STARTING``: the filter converges from its unknown initial state (status ``init``).
    ``FILTER``: the filter runs and the innovation monitor watches the measurement (``ok``).
    ``FALLBACK``: the measurement is inconsistent; the open-loop model runs from the
    filter's last consistent state on the inputs alone (``degraded``, source ``model``).
    ``RECOVERING``: the measurement is consistent again; the filter restarted from the
    model's state and converges (``degraded``). ``SETTLING``: the filter diverged and was
    re-initialised; it converges from its initial state (``invalid``).
    """

    STARTING = "starting"
    FILTER = "filter"
    FALLBACK = "fallback"
    RECOVERING = "recovering"
    SETTLING = "settling"


#: Status of the modes in which the filter has not yet converged.
_UNSETTLED: Mapping[Mode, Status] = {
    Mode.STARTING: Status.INIT,
    Mode.RECOVERING: Status.DEGRADED,
    Mode.SETTLING: Status.INVALID,
}
#: Modes in which the innovation monitor can raise an alarm: not while the filter
#: converges from an initial state it does not know.
_ARMED = frozenset({Mode.FILTER, Mode.RECOVERING})


class ConsistencySupervisor:
    """NIS window, frozen-signal check, rollback point and open-loop fallback of one filter.

    Parameters
    ----------
    monitor : NisMonitor
        The windowed chi-square test of the innovations.
    repeats : RepeatCounter
        The frozen-signal check of the measurement.
    model_variance : float
        The model's own measurement error squared, added to the filter's innovation
        variance S (which ignores it) before the NIS is judged.
    output : int
        Index of the measured state (filter units).
    x0 : ndarray, shape (n,)
        The filter's initial state: the first rollback point.

    Attributes
    ----------
    mode : Mode
        What the filter is doing.
    model_state : ndarray, shape (1, n)
        The open-loop model's state during the fallback.
    fallback_variance : float
        The innovation variance the fallback judges the measurement with (that of the
        last consistent state, or the measurement noise before the filter's first update).
    """

    def __init__(self, monitor: NisMonitor, repeats: RepeatCounter, model_variance: float, output: int,
                 x0: NDArray[np.float64]) -> None:
        self.monitor = monitor
        self.repeats = repeats
        self.mode = Mode.STARTING
        self._model_variance = model_variance
        self._output = output
        # The rollback point of a fallback: the filter state before the first sample the
        # window holds as inconsistent, with the inputs of every tick since. A fault's
        # first samples are taken in before the window fills up; the fallback must not
        # start from the state they have pulled away.
        self._trusted = x0.copy()
        self._trusted_variance = math.nan
        self._pending: list[tuple[float, float]] = []
        # Outliers that never add up to an alarm cannot hold the rollback point back for
        # ever: after two windows their effect is taken as the filter's own.
        self._max_pending = 2 * monitor.window
        self.model_state = self._trusted[np.newaxis, :]
        self.fallback_variance = math.nan

    def nis(self, innovation: float, variance: float) -> float:
        """The NIS the monitor judges: ``y^2 / (S + model error^2)``."""
        # y * y, not y**2: a Python float's power raises OverflowError where the product is inf.
        return innovation * innovation / (variance + self._model_variance)

    def frozen(self, z: float | None) -> bool:
        """Take in this tick's measurement (None: none); whether it has been frozen for long enough."""
        return z is not None and self.repeats.add(z)

    def converged(self) -> None:
        """The filter's estimate has converged: a mode that waited for it ends."""
        if self.mode in _UNSETTLED:
            self.mode = Mode.FILTER

    def status(self, flagged: bool) -> Status:
        """Status of a filter tick: the mode's while unsettled, else ``degraded`` if ``flagged``."""
        return _UNSETTLED.get(self.mode, Status.DEGRADED if flagged else Status.OK)

    def watch(self, innovation: float, variance: float, x: NDArray[np.float64], held: float, dt: float,
              sampled: bool, frozen: bool) -> bool:
        """Judge a filter tick and move the rollback point; True on an alarm.

        Parameters
        ----------
        innovation, variance : float
            The tick's innovation and its predicted variance S (filter units).
        x : ndarray
            The filter's posterior state.
        held, dt : float
            The tick's input and interval, replayed from the rollback point on an alarm.
        sampled : bool
            Whether the tick had a measurement.
        frozen : bool
            What :meth:`frozen` said of it.
        """
        alarm = False
        if sampled and self.mode in _ARMED:
            alarm = self.monitor.add(self.nis(innovation, variance)) or frozen
        if self.monitor.outliers == 0 or len(self._pending) >= self._max_pending:
            self._trusted = x.copy()
            self._trusted_variance = variance
            self._pending.clear()
        else:
            self._pending.append((held, dt))
        return alarm

    def enter_fallback(self, propagate: Propagate, noise_variance: float) -> None:
        """Start the open-loop model at the rollback point and run it up to now (mode FALLBACK).

        ``noise_variance`` is the measurement noise, judged by until the filter has an S.
        """
        m = self._trusted[np.newaxis, :]
        for held, dt in self._pending:
            m = propagate(m, dt, held)
        self._pending.clear()
        self.model_state = m
        variance = self._trusted_variance
        self.fallback_variance = variance if math.isfinite(variance) else noise_variance
        self.monitor.reset()
        self.mode = Mode.FALLBACK

    def fallback_step(self, propagate: Propagate, held: float, dt: float, z: float | None,
                      frozen: bool) -> tuple[float | None, bool]:
        """One tick of the open-loop model: its innovation (None without a measurement),
        and whether the measurement has agreed with it for a whole window (restart the filter
        from :attr:`model_state`)."""
        self.model_state = propagate(self.model_state, dt, held)
        if z is None:
            return None, False
        innovation = float(z - self.model_state[0][self._output])
        inconsistent = self.monitor.add(self.nis(innovation, self.fallback_variance))
        return innovation, self.monitor.full and not inconsistent and not frozen

    def reset(self, mode: Mode, x: NDArray[np.float64]) -> None:
        """The filter restarts from ``x`` in ``mode``: a fresh window, ``x`` the rollback point."""
        self.mode = mode
        self.monitor.reset()
        self._trusted = x.copy()
        self._pending.clear()
