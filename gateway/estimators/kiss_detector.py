"""Kiss-point detection from the valve output pressure PS4 (UKF, fills the valve regulates).

When the clutch piston meets the plates (the kiss point) the fill flow stops. While the
pressure control valve regulates, its output pressure then loses the droop that flow
made across the metering edge: PS4 steps up by 10-20 kPa within 1-2 ms, on top of the
ramp the solenoid current sets. Nothing in PS4 tells the kiss before it happens (the
fill flow does not depend on the stroke), so where the fill volume is off the model's
the UKF cannot predict the kiss and has to see it (docs/estimators.md, "Kiss-point
detection").

:class:`KissStepDetector` fits, by least squares, a line plus a step at a fixed place to
the last ``fit_samples + step_samples`` accepted PS4 samples, and reports the step's
height: a generalised-likelihood-ratio test for a step of unknown height on a ramp of
unknown slope (Basseville and Nikiforov, *Detection of Abrupt Changes*, 1993).
A single sample far off (a spike the innovation gate let through) moves that height as
much as a step does. So a step is also required to be in every step sample (each stands
above the ramp the fit samples extrapolate by half the threshold) and to explain the
window (no sample off the fitted ramp and step by 1.5 thresholds, 5 std of the rig's
3 kPa noise at the UKF's 10 kPa): a step is in all of them, a spike in one.

:class:`KissWatch` is the filter's side of it: when a fill is one whose kiss must be
seen rather than predicted, how far ahead of the piston the kiss point is held until
then, the filter states to go back to, and the kiss taken in as a measurement at the
step's onset (docs/estimators.md, "Kiss-point detection").
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

#: Fraction of ``watch_from`` below which a piston is back from its fill: the next
#: fill's kiss is watched for again (hysteresis, so that a stroke does not re-arm).
REARM_FRACTION = 0.5
#: One tick the filter may have to run again: prior state and covariance, the held
#: current, the interval and the sample (filter units).
Tick = tuple[NDArray[np.float64], NDArray[np.float64], float, float, float]


def step_test_matrices(fit_samples: int, step_samples: int) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                                                    NDArray[np.float64]]:
    """The fixed matrices of the step test over ``fit_samples + step_samples`` samples.

    The design has columns 1, k and the step (k >= ``fit_samples``); with its pseudo-inverse
    fixed, each sample costs three small products.

    Returns
    -------
    height_row : ndarray, shape (n,)
        The step's row of the pseudo-inverse: the least-squares step height of a window.
    residual : ndarray, shape (n, n)
        ``I - A pinv(A)``: the window's residuals from the fitted ramp and step.
    extrapolate : ndarray, shape (step_samples, fit_samples)
        The ramp fitted to the fit samples alone, extrapolated over the step samples.
    """
    n = fit_samples + step_samples
    k = np.arange(n, dtype=np.float64)
    design = np.column_stack([np.ones(n), k, (k >= fit_samples).astype(np.float64)])
    fitted = np.linalg.pinv(design)
    ramp = design[:fit_samples, :2]
    return fitted[2], np.eye(n) - design @ fitted, design[fit_samples:, :2] @ np.linalg.pinv(ramp)


class KissStepDetector:
    """Least-squares height of a step in PS4 after a ramp, over a sliding window.

    Parameters
    ----------
    fit_samples : int
        Samples before the step, which fix the ramp (at least 3).
    step_samples : int
        Samples from the step on (at least 1): the detection's delay, in samples.
    threshold : float
        Step height (the unit of the samples, MPa in the UKF) above which :meth:`add`
        reports a kiss (with the two checks against a spike above).
    """

    def __init__(self, fit_samples: int, step_samples: int, threshold: float) -> None:
        if fit_samples < 3 or step_samples < 1:
            raise ValueError(f"need at least 3 fit samples and 1 step sample, got {fit_samples} and "
                             f"{step_samples}")
        if not (math.isfinite(threshold) and threshold > 0.0):
            raise ValueError(f"threshold must be positive and finite, got {threshold}")
        self._height_row, self._residual, self._extrapolate = step_test_matrices(fit_samples, step_samples)
        self._fit_samples = fit_samples
        self._samples: deque[float] = deque(maxlen=fit_samples + step_samples)
        self.step_samples = step_samples
        self.threshold = threshold
        #: Height of the last full window (NaN until the window is full).
        self.height = math.nan
        #: Smallest rise of a step sample above the extrapolated ramp, same window (NaN
        #: when the height is under the threshold).
        self.rise = math.nan
        #: Largest distance of a sample from the fitted ramp and step, same window (ditto).
        self.misfit = math.nan

    def clear(self) -> None:
        """Forget every sample: the next test needs a full window of new ones."""
        self._samples.clear()
        self.height = self.rise = self.misfit = math.nan

    def add(self, sample: float) -> bool:
        """Take in one accepted sample; whether the window now shows a step above the threshold."""
        self._samples.append(sample)
        if len(self._samples) < self._samples.maxlen:  # type: ignore[operator]
            return False
        window = np.fromiter(self._samples, np.float64, len(self._samples))
        self.height = float(self._height_row @ window)
        t = self.threshold
        if self.height <= t:
            # The checks against a spike only matter for a step: most ticks skip them.
            self.rise = self.misfit = math.nan
            return False
        fit, step = window[:self._fit_samples], window[self._fit_samples:]
        self.rise = float(np.min(step - self._extrapolate @ fit))
        self.misfit = float(np.max(np.abs(self._residual @ window)))
        return self.rise > 0.5 * t and self.misfit < 1.5 * t


class KissWatch:
    """Watches a regulated fill for its kiss and says where the filter has to take it in.

    The filter state is in filter units (mm, MPa); ``piston`` and ``kiss`` index the
    piston position x_c and xi, the factor on the kiss stroke.

    Parameters
    ----------
    detector : KissStepDetector
        The step test on the measured valve output pressure.
    stroke : float
        The nominal stroke to the kiss point, mm.
    watch_from : float
        Fraction of ``stroke`` past which a regulated fill is watched.
    lead : float
        How far ahead of the piston (plus 3 std) the kiss point is held while watched, mm.
    gain_max : float
        Largest xi: where a kiss the detector missed comes after all.
    detection_std : float
        Standard deviation of the kiss as a measurement of xi - x_c / stroke.
    prior_variance : float
        xi's prior variance, to which each fill's kiss resets it.
    piston, kiss : int
        Indices of x_c and xi in the state.

    Attributes
    ----------
    seen : bool
        Whether this fill's kiss has been seen (or the model kissed on its own).
    hold : float
        The factor on the kiss stroke below which no sigma point kisses: raised while the
        filter watches a fill, in force until the kiss is seen or the piston is back.
    """

    def __init__(self, detector: KissStepDetector, *, stroke: float, watch_from: float, lead: float,
                 gain_max: float, detection_std: float, prior_variance: float, piston: int,
                 kiss: int) -> None:
        self.detector = detector
        self._stroke = stroke
        self._watch_from = watch_from * stroke
        self._rearm_below = REARM_FRACTION * self._watch_from
        self._lead = lead
        self._gain_max = gain_max
        self._variance = detection_std**2
        self._prior_variance = prior_variance
        self._piston, self._kiss = piston, kiss
        # The filter before each of the detector's step samples, with that tick's inputs:
        # where a kiss seen now began.
        self._recent: deque[Tick] = deque(maxlen=detector.step_samples)
        self.seen = False
        self.hold = 0.0

    def arm(self, x: NDArray[np.float64], P: NDArray[np.float64], wide_open: Callable[[], bool]) -> bool:
        """Start a tick from prior ``(x, P)``: whether its fill is one whose kiss must be seen.

        It is while the valve regulates (``wide_open()`` False), the piston is past
        ``watch_from`` of the stroke and no kiss has been seen since it was last back near
        its stop. With the inlet wide open the measurement shows the fill flow itself.
        While watched the kiss point is held ahead of the piston, never lowered within a
        fill: a kiss point that fell back behind the piston (the watch ending, the inlet
        opening wide) would compress the pack at once.
        """
        if x[self._piston] < self._rearm_below:
            self.seen = False
            self.hold = 0.0
        watching = not self.seen and x[self._piston] > self._watch_from and not wide_open()
        if watching:
            self.hold = max(self.hold, self._ahead(x, P))
        return watching

    def _ahead(self, x: NDArray[np.float64], P: NDArray[np.float64]) -> float:
        """The factor on the kiss stroke that keeps every sigma point's kiss ahead of its piston.

        While the measurement has not shown the kiss, the piston has not reached it: the
        kiss point is held ``lead`` plus 3 std ahead of the piston, up to ``gain_max``.
        Held to xi plus 3 std instead, a false kiss that had put xi low would have ended
        the watch early in every later fill.
        """
        p = self._piston
        ahead = (x[p] + 3.0 * math.sqrt(P[p, p]) + self._lead) / self._stroke
        return min(float(ahead), self._gain_max)

    def remember(self, x: NDArray[np.float64], P: NDArray[np.float64], held: float, dt: float,
                 z: float) -> None:
        """Keep the prior of a tick with a sample, to go back to if its sample is a kiss's."""
        self._recent.append((x.copy(), P.copy(), held, dt, z))

    def sample(self, z: float | None, refused: bool) -> bool:
        """Feed the detector the tick's sample; whether it shows a step.

        A sample the filter refused or doubted (``refused``), or none, is no evidence of a
        kiss, and the window would hold a step that is the sensor's: it starts afresh.
        """
        if z is None or refused:
            self.detector.clear()
            self._recent.clear()
            return False
        return self.detector.add(z)

    def onset(self, eye: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], list[Tick]]:
        """The kiss taken in at the step's onset, and the ticks to run again from there.

        The state is that before the detector's first step sample, updated with the
        linear measurement xi - x_c / stroke = 0 of std ``detection_std`` (a Kalman
        update, Joseph form). xi's variance is first set back to its prior, its
        correlations to 0: each fill's kiss is measured afresh. Otherwise a false kiss (an
        offset that steps in a fill) would leave xi sure of a wrong value, and the next
        fill's true kiss would move the piston instead. The hold ends here: the ticks
        are run again without it.
        """
        ticks = list(self._recent)
        self.hold = 0.0
        k = self._kiss
        x, P = ticks[0][0].copy(), ticks[0][1].copy()
        P[k, :] = P[:, k] = 0.0
        P[k, k] = self._prior_variance
        h = np.zeros(x.shape[0])
        h[k], h[self._piston] = 1.0, -1.0 / self._stroke
        ph = P @ h
        gain = ph / (float(h @ ph) + self._variance)
        keep = eye - np.outer(gain, h)
        x_kiss: NDArray[np.float64] = x - gain * float(h @ x)
        P_kiss: NDArray[np.float64] = keep @ P @ keep.T + self._variance * np.outer(gain, gain)
        return x_kiss, P_kiss, ticks

    def taken(self) -> None:
        """The kiss of :meth:`onset` is in the filter: this fill is done with."""
        self._recent.clear()
        self.seen = True

    def settle(self, x: NDArray[np.float64]) -> None:
        """End the tick at posterior ``x``: a model that has kissed on its own (a wide-open
        fill, or a hold at its limit) has seen this fill's kiss."""
        if not self.seen and x[self._piston] >= max(x[self._kiss], self.hold) * self._stroke:
            self.seen = True

    def reset(self) -> None:
        """The filter restarts: forget the samples and the kiss; the hold stays (the state the
        filter restarts from was propagated with it)."""
        self.detector.clear()
        self._recent.clear()
        self.seen = False
