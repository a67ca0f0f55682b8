"""Shift-phase detection for the speed-based observers, from measured signals only.

Gao, Chen, Zhao and Sanada (IEEE TCST 18(2) 2010) run their clutch-B pressure observer
with one gain in the torque phase and another in the inertia phase, and compute the
pressure from the valve model (1c) before the shift and after clutch B has locked up.
The TCU knows the phase from what it measures: the current of B's valve and the speeds.
The thresholds are in ``gateway/params/observers.toml`` (:class:`PhaseThresholds`):

``BEFORE`` -> ``FILL``
    B's current rises above ``current_on`` (the solenoid's dead band, 0.05 A): the
    fill has been commanded.
``FILL`` -> ``TORQUE``
    ``fill_time`` after that (the TCU's fill calibration: the nominal piston reaches the
    kiss point 0.1 s after the prefill pulse starts), with the turbine/output ratio still
    within ``ratio_tolerance`` of the 1st-gear ratio i_1 = 1 + rho (A holds).
``TORQUE`` (or ``FILL``) -> ``INERTIA``
    the ratio leaves i_1 by more than ``ratio_tolerance`` (1 %). Below: A has let go
    and B pulls the turbine down, the relative measure the plant's calibration uses for
    the phase windows. Above: the turbine flares, A having let go before B carries the
    turbine's torque (a strong engine, a late fill). Either way A no longer holds, which
    is the inertia phase's model (A open, B slipping), so the speeds correct the
    pressure from then on rather than after the flare. The speed noise moves the ratio
    by 0.05 % only.
``INERTIA`` -> ``LOCKED``
    the slip of B, w_t - w_c, falls below ``lock_slip`` (4 rad/s, 57 times the slip
    noise of 0.07 rad/s, so no debounce is needed). The threshold is set well above zero
    on purpose: the slip closes at 100-200 rad/s^2, and the speed sample in which the
    plates stick carries a torque that is no longer the slipping capacity the model
    assumes; one such sample, amplified by the gain, put a 0.1 MPa spike on the estimate.
    Leaving the speed model 20-40 ms before the stick loses nothing the observer needs.
any -> ``BEFORE``
    the current of B falls back below ``current_on`` (the shift is over or aborted), or
    the output speed is below ``min_output_speed`` (the ratio means nothing near
    standstill).

Phases only advance within a shift (a torque phase after the inertia phase would mean
A re-engaged, which a 1-2 upshift does not do), so a noisy ratio near a threshold cannot
make the gain chatter between phases.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from clutch_gateway.calib.parameters import ParameterSet
from clutch_gateway.gateway.estimators.driveline_model import Phase


@dataclass(frozen=True)
class PhaseThresholds:
    """Thresholds of :class:`ShiftPhaseDetector` (SI: A, s, 1, rad/s)."""

    current_on: float
    fill_time: float
    ratio_tolerance: float
    lock_slip: float
    min_output_speed: float

    @classmethod
    def from_parameters(cls, params: ParameterSet) -> PhaseThresholds:
        """Read the ``phase_*`` parameters of the ``observers`` set."""
        return cls(
            current_on=params.scalar("phase_current_on"),
            fill_time=params.scalar("phase_fill_time"),
            ratio_tolerance=params.scalar("phase_ratio_tolerance"),
            lock_slip=params.scalar("phase_lock_slip"),
            min_output_speed=params.scalar("phase_min_output_speed"),
        )


class ShiftPhaseDetector:
    """State machine of the 1-2 upshift phases (module docstring).

    Parameters
    ----------
    thresholds : PhaseThresholds
        The detection thresholds.
    first_gear_ratio : float
        i_1 = 1 + rho, turbine over output speed in 1st gear.
    """

    def __init__(self, thresholds: PhaseThresholds, first_gear_ratio: float) -> None:
        self.thresholds = thresholds
        self.first_gear_ratio = first_gear_ratio
        self.phase = Phase.BEFORE
        self._since_on = 0.0

    def update(self, current: float, w_t: float, w_c: float, dt: float) -> Phase:
        """Advance by ``dt`` s with B's current (A) and the turbine and output speeds (rad/s).

        Non-finite values count as "no shift": the detector falls back to ``BEFORE``,
        where the observers use the valve model only.
        """
        th = self.thresholds
        if not (math.isfinite(current) and math.isfinite(w_t) and math.isfinite(w_c)) \
                or current < th.current_on or w_c < th.min_output_speed:
            self._reset()
            return self.phase
        self._since_on += dt
        ratio = w_t / w_c
        off_first = abs(ratio - self.first_gear_ratio) > self.first_gear_ratio * th.ratio_tolerance
        if self.phase is Phase.BEFORE:
            self.phase = Phase.FILL
        if self.phase is Phase.FILL and self._since_on >= th.fill_time and not off_first:
            self.phase = Phase.TORQUE
        if self.phase in (Phase.FILL, Phase.TORQUE) and off_first:
            self.phase = Phase.INERTIA
        if self.phase is Phase.INERTIA and abs(w_t - w_c) < th.lock_slip:
            self.phase = Phase.LOCKED
        return self.phase

    def _reset(self) -> None:
        self.phase = Phase.BEFORE
        self._since_on = 0.0
