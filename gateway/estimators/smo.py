"""Sliding-mode clutch-pressure observer of clutch B (source ``SMO``), the paper's baseline.

Gao, Chen, Zhao and Sanada (IEEE TCST 18(2) 2010, (26)-(27)) compare their ISS observer
with a full-order sliding-mode observer after Watechagit and Srinivasan, discretised at
100 Hz with two gain sets (Table III): large gains that track with chatter ("sliding 1")
and small gains with little chatter and large errors ("sliding 2"). The exact equations
were not recovered; this is the standard boundary-layer form (``docs/models.md`` §6.7),
on the same phase models as the ISS observer
(:mod:`clutch_gateway.gateway.estimators.driveline_model`):

    dy_hat/dt = phi(y, w_e) + g(y) P_hat + k_1 sat((y - y_hat) / Phi),
    dP_hat/dt = (-P_hat + K_v f(u)) / tau_v + sgn(g) k_2 sat((y - y_hat) / Phi),

with k_2 = omega_P^2 Phi / |g_nom| (|g_nom| the median of the design polytope's
vertices), so that inside the boundary layer the error loop has the natural frequency
omega_P. The estimate is the observer's own pressure state, P_est = P_hat, as a
full-order observer's is (the paper's). On the sliding surface the injection equals
g (P_B - P_hat) plus the model error, so ``readout = "injection"`` reads the pressure
instead as P_hat + LPF{ k_1 sat((y - y_hat) / Phi) } / g (first-order low-pass, time
constant ``smo_filter_time_constant``): the equivalent-injection read-out, which divides
the speed model's error by g as well, 0.8 MPa in the torque phase where |g| is smallest
(docs/estimators.md, "SMO baseline"). Outside the torque and inertia phases the observer
runs the valve model (1c) alone, as the ISS observer does; on a phase change y_hat is
reset to y and P_hat to the current estimate.

The forward-Euler step is the same as the ISS observer's (sub-steps no longer than
1/rate_hz). With the large set T_s k_1 / Phi = 3 at 100 Hz: inside the layer the
discrete loop overshoots, the injection limit-cycles between the saturation bounds and
the estimate chatters, which is the behaviour the paper reports and the reason it lowered
its discrete gains. The small set has T_s k_1 / Phi = 0.3.

The std sent in the torque and inertia phases is the gain set's calibrated one while the
speed error is inside the boundary layer, and at least the valve model's outside it
(:meth:`SmoEstimator.corrected`).

Options (``[options.smo]``): ``gains = "large"`` (default) or ``"small"``; ``readout =
"state"`` (default) or ``"injection"``; ``carry_offset`` as for the ISS observer.
"""

from __future__ import annotations

import math
import statistics
from typing import ClassVar

from clutch_gateway.calib.parameters import ParameterSet
from clutch_gateway.gateway.estimators.base import EstimatorContext, Source
from clutch_gateway.gateway.estimators.driveline_model import SPEED_PHASES, DrivelineModel, Phase, SpeedModel
from clutch_gateway.gateway.estimators.iss import SpeedObserver
from clutch_gateway.gateway.estimators.options import GAIN_SETS, SMO_OPTIONS, SMO_READOUTS, OptionsSchema


class SmoEstimator(SpeedObserver):
    """Boundary-layer sliding-mode observer of the clutch pressure (module docstring).

    Raises
    ------
    ConfigError
        If ``gains`` is not a known set, or another option is given.
    """

    source = Source.SMO
    option_name = "smo"
    option_schema: ClassVar[OptionsSchema] = SMO_OPTIONS

    def __init__(self, clutch: str, rate_hz: float, context: EstimatorContext, *,
                 model: DrivelineModel | None = None, settings: ParameterSet | None = None) -> None:
        super().__init__(clutch, rate_hz, context, model=model, settings=settings)
        name = str(self.options.get("gains", GAIN_SETS[0]))
        s = self.settings
        self.gain_set = name
        #: ``"state"``: the estimate is P_hat; ``"injection"``: P_hat + LPF{injection} / g.
        self.readout = str(self.options.get("readout", SMO_READOUTS[0]))
        self.layer = s.scalar(f"smo_{name}_boundary_layer")
        self.speed_gain = s.scalar(f"smo_{name}_speed_gain")
        omega = s.scalar(f"smo_{name}_pressure_bandwidth")
        self.pressure_gains = {p: omega**2 * self.layer / statistics.median(abs(g) for g in self.vertices[p])
                               for p in SPEED_PHASES}
        self.filter_time_constant = s.scalar("smo_filter_time_constant")
        self._y: SpeedModel | None = None
        self._y_hat = 0.0
        self._p_hat = math.nan
        self._injection = 0.0
        #: (y - y_hat) / Phi after the last step: inside the boundary layer below 1 in magnitude.
        self._surface = 0.0

    def std_prefix(self) -> str:
        """The gain set's own std of the speed phases: ``smo_large_`` or ``smo_small_``."""
        return f"smo_{self.options.get('gains', GAIN_SETS[0])}_"

    def corrected(self) -> bool:
        """Whether the observer is inside its boundary layer, |y - y_hat| < Phi.

        Outside it (the reaching phase) P_hat is the valve model's estimate plus a
        correction at the bounded rate k_2: its error is still the valve model's, and so
        is the std it reports (at least). On the default rig the speed error leaves the
        layer for most of the inertia phase wherever the speed model or the valve map is
        off by more than k_1 / |g| (docs/estimators.md, "SMO baseline").
        """
        return abs(self._surface) < 1.0

    def _enter(self, phase: Phase | None, w_t: float, w_c: float) -> None:
        self._y = None if phase is None else self.speed_models.get(phase)
        self._p_hat = self.pressure
        self._injection = 0.0
        self._surface = 0.0
        if self._y is not None:
            self._y_hat = self._y.output(w_t, w_c)

    def _advance(self, u: float, w_e: float, w_t: float, w_c: float, h: float) -> float:
        valve = self.valve_rate(self._p_hat, u)
        if self._y is None:
            self._p_hat = self._clip(self._p_hat + h * valve)
            return self._p_hat
        phi, g = self.model.phi_g(self._y, w_e, w_t, w_c)
        self._surface = (self._y.output(w_t, w_c) - self._y_hat) / self.layer
        sat = min(max(self._surface, -1.0), 1.0)
        k2 = self.pressure_gains[self._y.phase]
        self._y_hat += h * (phi + g * self._p_hat + self.speed_gain * sat)
        self._p_hat = self._clip(self._p_hat + h * (valve + math.copysign(k2, g) * sat))
        if self.readout == "state":
            return self._p_hat
        self._injection += h / max(self.filter_time_constant, h) * (self.speed_gain * sat - self._injection)
        return self._clip(self._p_hat + self._injection / g) if g != 0.0 else self._p_hat

