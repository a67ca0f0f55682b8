"""Consistency checks of a measurement against the filter that uses it.

:class:`NisMonitor` is the chi-square test of the normalised innovation squared (NIS)
over a sliding window (Bar-Shalom, Li, Kirubarajan, *Estimation with Applications to
Tracking and Navigation*, Wiley 2001, §5.4, the NIS test and its time average):
for a consistent filter and a scalar measurement, NIS_k = nu_k^2 / S_k is chi-square with
one degree of freedom, and the sum over N independent samples chi-square with N. The
monitor compares the sum over the last N samples with ``chi2.ppf(confidence, N)``.

Each sample enters the sum clipped at the one-sample bound ``chi2.ppf(confidence, 1)``.
Under the hypothesis of consistency the clipped sum is smaller than the plain one, so the
false-alarm rate stays below ``1 - confidence``. What the clip buys is that the alarm
needs many inconsistent samples, not one large one: a single spike (which the UKF's
per-sample gate already rejects) or a model error at a transient lasting a few samples
cannot raise it; a sensor that stays wrong does.

:class:`RepeatCounter` is the plausibility check of a noisy transducer: with the rig's
3 kPa noise and 0.5 kPa resolution two successive PS4 readings are equal with
probability about 0.05, so twenty equal readings in a row (about 1e-25) mean a frozen
signal, whatever the filter thinks of the value.

Both are pure bookkeeping on floats, a few operations per sample: the UKF runs them on
every tick.
"""

from __future__ import annotations

import math

#: ``chi2.ppf(confidence, dof)`` of the default configuration's monitors, as scipy gives them
#: (``repr`` of its floats: the same bits): the default confidence over one sample (the
#: clip) and over the default window at 1 kHz and at 100 Hz. A start-up that builds only
#: those then does not import ``scipy.special`` (about 0.1 s of a replay's second); the
#: tests hold each to scipy's value, bit for bit.
_PRECOMPUTED: dict[tuple[float, int], float] = {
    (0.9999, 1): 15.136705226623606,
    (0.9999, 10): 35.564013941952396,
    (0.9999, 100): 161.31865695904807,
}


def chi2_quantile(probability: float, dof: int) -> float:
    """``scipy.stats.chi2.ppf(probability, dof)``, without importing ``scipy.stats``.

    It is the function ``chi2.ppf`` itself evaluates, ``2 gammaincinv(dof / 2, probability)``,
    so the numbers are the same to the bit; ``scipy.stats`` takes about a second to import
    (``scipy.special`` a third of that, and only when a monitor is built). The values of
    the default configuration are :data:`_PRECOMPUTED`, scipy's own.
    """
    known = _PRECOMPUTED.get((probability, dof))
    if known is not None:
        return known
    from scipy.special import gammaincinv

    return float(2.0 * gammaincinv(0.5 * dof, probability))


class NisMonitor:
    """Windowed chi-square test of a scalar measurement's NIS.

    Parameters
    ----------
    window : int
        N, the number of samples summed (at least 1).
    confidence : float
        Probability in (0, 1) that a consistent filter's window stays below the bound.

    Attributes
    ----------
    bound : float
        ``chi2.ppf(confidence, window)`` (:func:`chi2_quantile`), the alarm threshold of the window's sum.
    clip : float
        ``chi2.ppf(confidence, 1)``: a sample at or above it is inconsistent on its own;
        it enters the sum as this value.
    samples : int
        Samples taken since the last :meth:`reset`.
    total : float
        Sum of the clipped NIS over the last ``min(samples, window)`` samples.
    outliers : int
        How many of those samples were inconsistent on their own (at :attr:`clip`).
    """

    def __init__(self, window: int, confidence: float) -> None:
        if window < 1:
            raise ValueError(f"NIS window must hold at least one sample, got {window}")
        if not 0.0 < confidence < 1.0:
            raise ValueError(f"NIS confidence must lie in (0, 1), got {confidence!r}")
        self.window = window
        self.bound = chi2_quantile(confidence, window)
        self.clip = chi2_quantile(confidence, 1)
        self._ring = [0.0] * window
        self._next = 0
        self.samples = 0
        self.total = 0.0
        self.outliers = 0

    def add(self, nis: float) -> bool:
        """Take one sample's NIS; return whether the window's sum now exceeds the bound.

        A NaN counts as fully inconsistent (it enters as :attr:`clip`).
        """
        value = nis if nis < self.clip else self.clip
        i = self._next
        old = self._ring[i]
        self.outliers += int(value == self.clip) - int(old == self.clip)
        self.total += value - old
        self._ring[i] = value
        self._next = i + 1 if i + 1 < self.window else 0
        if self._next == 0:
            # A running sum of add/subtract pairs drifts by rounding: re-sum once per lap.
            self.total = math.fsum(self._ring)
        self.samples += 1
        return self.total > self.bound

    def consistent(self, nis: float) -> bool:
        """Whether one sample is consistent on its own (NIS below :attr:`clip`)."""
        return nis < self.clip

    @property
    def full(self) -> bool:
        """Whether the window holds only samples taken since the last :meth:`reset`."""
        return self.samples >= self.window

    def reset(self) -> None:
        """Forget every sample."""
        self._ring = [0.0] * self.window
        self._next = 0
        self.samples = 0
        self.total = 0.0
        self.outliers = 0


class RepeatCounter:
    """Counts how many successive samples of a signal are exactly equal.

    Parameters
    ----------
    limit : int
        Run length at which the signal counts as frozen; 0 disables the check (for a
        noiseless, simulated transducer, whose steady readings do repeat).
    """

    def __init__(self, limit: int) -> None:
        if limit < 0:
            raise ValueError(f"repeat limit must be non-negative, got {limit}")
        self.limit = limit
        self.run = 0
        self._last = math.nan

    def add(self, value: float) -> bool:
        """Take one sample; return whether the last :attr:`limit` samples were all equal."""
        if value == self._last:
            self.run += 1
        else:
            self.run = 1
            self._last = value
        return 0 < self.limit <= self.run

    def reset(self) -> None:
        """Forget the run."""
        self.run = 0
        self._last = math.nan
