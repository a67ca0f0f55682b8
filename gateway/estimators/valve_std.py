"""The std the valve model (1c) reports, from the one input it has: the valve's current.

The first-order valve model of Gao, Chen, Zhao and Sanada (IEEE TCST 18(2) 2010)

    dP/dt = (-P + K_v f(u)) / tau_v

has no clutch piston. While the piston strokes to the kiss point the clutch pressure stays
at its return-spring level (about 0.1 MPa on the rig) where the model already shows the
valve's output, up to 1.1 MPa above it; after the current falls back the model drops to
zero within tau_v while the piston retracts at that spring level for a few hundred
milliseconds. Away from those two transients its error is the static map's, and a lag:
the rig's current driver, coil and spool take some 10-25 ms that (1c) does not have, so
while the model's pressure moves at dP/dt its error is about that lag times dP/dt.
So the base std is ``std_transient`` for ``transient_rise_window`` after the current
rises through ``phase_current_on`` (the solenoid's dead band, where the fill starts) and
for ``transient_fall_window`` after it falls back through it, and ``std_valve_model``
otherwise; the std reported is sqrt(base^2 + (``lag_std`` dP/dt)^2). The values were
calibrated on the default rig (``gateway/params/observers.toml``): what a TCU knows of its
model's error, so that a pressure it reports with a std can be trusted to about 2 std.
"""

from __future__ import annotations

import math

from clutch_gateway.calib.parameters import ParameterSet


class ValveModelStd:
    """The valve model's std from the time since its current last crossed the dead band (module docstring).

    Parameters
    ----------
    settings : ParameterSet
        The ``observers`` set: ``phase_current_on`` (A), ``std_valve_model`` and
        ``std_transient`` (Pa), ``transient_rise_window``, ``transient_fall_window`` and
        ``lag_std`` (s).
    """

    def __init__(self, settings: ParameterSet) -> None:
        self.current_on = settings.scalar("phase_current_on")
        self.steady = settings.scalar("std_valve_model")
        self.transient = settings.scalar("std_transient")
        self.rise_window = settings.scalar("transient_rise_window")
        self.fall_window = settings.scalar("transient_fall_window")
        self.lag = settings.scalar("lag_std")
        self._on: bool | None = None
        #: Time left of the transient window, s (0 outside one).
        self.transient_left = 0.0

    def update(self, current: float, dt: float) -> float:
        """Advance by ``dt`` s with the current ``current`` (A); the base std now, Pa.

        A non-finite current counts as off, as the shift-phase detector takes it. The
        first current seen starts no transient: the model starts at its static value.
        """
        on = math.isfinite(current) and current >= self.current_on
        self.transient_left = max(self.transient_left - dt, 0.0)
        if self._on is not None and on != self._on:
            self.transient_left = self.rise_window if on else self.fall_window
        self._on = on
        return self.transient if self.transient_left > 0.0 else self.steady

    def with_lag(self, base: float, rate: float) -> float:
        """The std to report: ``base`` (Pa) with the lag's share at ``rate``, Pa/s.

        ``rate`` is how fast the model's pressure moved over the tick just made.
        """
        return math.hypot(base, self.lag * rate)
