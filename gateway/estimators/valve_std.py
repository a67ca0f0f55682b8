"""The std an open-loop model reports, from the one input it has: the valve's current.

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

The reduced actuator model of the ``model`` estimator (``model.py``) has the piston the
valve model lacks, but its errors have the same two causes, on a smaller scale: a fill
that kisses some 10-30 ms before or after the rig's (the fill volume and the orifice
differ under mismatch) and the rig's lag behind the model when the pressure moves; and a
static error of its map away from those, largest in the regulated mid-range. It reports
the same structure with its own values (:data:`MODEL_STD_NAMES`, ``gateway/params/actuator.toml``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

from clutch_gateway.calib.parameters import ParameterSet


class StdNames(NamedTuple):
    """The names, in one parameter set, of the values :class:`ValveModelStd` reads."""

    #: End of the solenoid's dead band, A.
    current_on: str
    #: Std away from the transients, Pa.
    steady: str
    #: Std in a transient window, Pa.
    transient: str
    #: Window after the current rises through ``current_on``, s.
    rise_window: str
    #: Window after it falls back through it, s.
    fall_window: str
    #: Lag of the rig behind the model, s.
    lag: str


#: The valve model (1c)'s, in ``gateway/params/observers.toml``.
VALVE_STD_NAMES = StdNames("phase_current_on", "std_valve_model", "std_transient",
                           "transient_rise_window", "transient_fall_window", "lag_std")
#: The reduced actuator model's (the ``model`` estimator), in ``gateway/params/actuator.toml``.
MODEL_STD_NAMES = StdNames("std_current_on", "std_model", "std_model_transient",
                           "std_rise_window", "std_fall_window", "std_lag")


class ValveModelStd:
    """An open-loop model's std from the time since its current last crossed the dead band (module docstring).

    Parameters
    ----------
    settings : ParameterSet
        The set holding the values ``names`` names: by default the ``observers`` set's
        ``phase_current_on`` (A), ``std_valve_model`` and ``std_transient`` (Pa),
        ``transient_rise_window``, ``transient_fall_window`` and ``lag_std`` (s).
    names : StdNames
        Which of the set's parameters to read: :data:`VALVE_STD_NAMES` (the valve model)
        or :data:`MODEL_STD_NAMES` (the reduced actuator model, ``actuator`` set).
    """

    def __init__(self, settings: ParameterSet, names: StdNames = VALVE_STD_NAMES) -> None:
        self.current_on = settings.scalar(names.current_on)
        self.steady = settings.scalar(names.steady)
        self.transient = settings.scalar(names.transient)
        self.rise_window = settings.scalar(names.rise_window)
        self.fall_window = settings.scalar(names.fall_window)
        self.lag = settings.scalar(names.lag)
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
