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
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from numpy.typing import NDArray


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
        n = fit_samples + step_samples
        k = np.arange(n, dtype=np.float64)
        design = np.column_stack([np.ones(n), k, (k >= fit_samples).astype(np.float64)])
        # Fixed matrices, so that each sample costs three small products: the step's row
        # of the pseudo-inverse gives the height, I - A pinv(A) the residuals.
        fitted = np.linalg.pinv(design)
        self._height_row: NDArray[np.float64] = fitted[2]
        self._residual: NDArray[np.float64] = np.eye(n) - design @ fitted
        # The ramp of the fit samples alone, extrapolated over the step samples.
        ramp = design[:fit_samples, :2]
        self._extrapolate: NDArray[np.float64] = design[fit_samples:, :2] @ np.linalg.pinv(ramp)
        self._fit_samples = fit_samples
        self._samples: deque[float] = deque(maxlen=n)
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
