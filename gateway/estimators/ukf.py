"""Unscented Kalman Filter clutch-pressure estimator (source ``UKF``).

The observer of the seed's UKF paper (SAGE *Advances in Mechanical Engineering*, 2024,
DOI 10.1177/16878132241278409; ``docs/models.md`` §1.1, §4), section "State observer
design": a UKF on the reduced 4-state actuator model of
:mod:`clutch_gateway.gateway.estimators.actuator_model`, driven by the measured solenoid current i and
corrected by the measured PCV output pressure PS4 = p_o.

Beyond the seed, the state is augmented with theta, a slowly varying factor on the
orifice-2 conductance (the clutch feed). A plant whose feed, valve or piston differ from
the nominal calibration fills faster or slower than the model; the fill is where a
clutch-pressure estimate goes wrong (docs/models.md §4.2), and theta lets the filter learn the
fill rate from PS4 instead of carrying a fixed error into every engagement. The line
pressure p_s is augmented too: at full current the valve output is p_s, and a plant whose
supply sits 5 % above the nominal 1.2 MPa shows PS4 above anything the nominal model can
reach, which the filter would otherwise explain with a wrong clutch pressure. So is xi,
a constant factor on the stroke to the kiss point (the fill volume, the fill adaptation
of a TCU): learnt from fills with the inlet wide open, where PS4 shows the fill flow and
the kiss, and held as a consider parameter while the valve regulates
(:meth:`UkfEstimator._hold_kiss_factor`; docs/estimators.md, "Fill adaptation"). There
PS4 cannot tell the kiss before it comes, so the filter holds it open until
:mod:`~clutch_gateway.gateway.estimators.kiss_detector` sees PS4 step, and takes it in where it began
(:class:`~clutch_gateway.gateway.estimators.kiss_detector.KissWatch`, :meth:`UkfEstimator._place_kiss`;
docs/estimators.md, "Kiss-point detection"). Whether PS4 can be trusted at all is the
:class:`~clutch_gateway.gateway.estimators.supervisor.ConsistencySupervisor`'s to say.

Filter state, in filter units (MPa, mm: docs/models.md §9.4, so that P is well conditioned)::

    z = [p_p, p_o, x_c, p_c, theta, p_s, xi],    y = p_o + v,   v ~ N(0, R)

The filter object is filterpy's :class:`~filterpy.kalman.UnscentedKalmanFilter` with
:class:`~filterpy.kalman.MerweScaledSigmaPoints` (alpha = 1, beta = 2, kappa = 0:
docs/models.md §4.1, §9.3). :class:`VectorisedUKF` replaces filterpy's per-point loops
(``compute_process_sigmas``, so that all 2n + 1 sigma points go through the compiled model
in one call instead of one Python call each, and ``cross_variance``) with array versions,
and :class:`CholeskySigmaPoints` builds the points in one compiled call; the numbers are
those of filterpy's own loops.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any, ClassVar

import numpy as np
from filterpy.kalman import (  # type: ignore[import-untyped, unused-ignore]
    MerweScaledSigmaPoints,
    UnscentedKalmanFilter,
)
from numba import njit
from numpy.typing import NDArray

from clutch_gateway.calib.parameters import ParameterSet
from clutch_gateway.dbc.units import PA_PER_MPA
from clutch_gateway.gateway.errors import ConfigError, EstimatorError
from clutch_gateway.gateway.estimators.actuator_model import (
    CLUTCH,
    OUTPUT,
    STATE_SCALE,
    ActuatorModel,
    default_parameters,
    propagate,
)
from clutch_gateway.gateway.estimators.base import (
    ClutchInputs,
    Estimator,
    EstimatorContext,
    InputState,
    Source,
    Status,
    StepOutput,
)
from clutch_gateway.gateway.estimators.kiss_detector import KissStepDetector, KissWatch
from clutch_gateway.gateway.estimators.model import ModelEstimator
from clutch_gateway.gateway.estimators.monitor import NisMonitor, RepeatCounter
from clutch_gateway.gateway.estimators.options import UKF_OPTIONS, OptionsSchema
from clutch_gateway.gateway.estimators.supervisor import ConsistencySupervisor, Mode

#: Names of the filter states, in order; the first four are the model's.
FILTER_STATE_NAMES: tuple[str, ...] = (
    "pilot_pressure",
    "output_pressure",
    "piston_position",
    "clutch_pressure",
    "fill_gain",
    "line_pressure",
    "kiss_gain",
)
#: SI value of one filter unit of each model state (MPa, MPa, mm, MPa).
FILTER_SCALE: NDArray[np.float64] = STATE_SCALE
_DIM_X = len(FILTER_STATE_NAMES)
#: Relative asymmetry the base's covariance repair lets pass (clutch_gateway.gateway.estimators.base).
_ASYMMETRY_TOLERANCE = 1e-9

_NOISES = ("pilot", "output", "piston", "clutch", "fill", "line", "kiss")
_PISTON, _LINE, _KISS = (FILTER_STATE_NAMES.index(n) for n in ("piston_position", "line_pressure",
                                                                  "kiss_gain"))
#: A posterior piston position (mm) at or below which the piston is on its retracted stop.
#: 1e-4 mm changes the chamber volume by 3e-5 of its dead volume.
_AT_STOP = 1.0e-4

FxBatch = Callable[..., NDArray[np.float64]]


def measure(z: NDArray[np.float64]) -> NDArray[np.float64]:
    """Measurement function h: the output pressure p_o (MPa) of one filter state."""
    return z[OUTPUT : OUTPUT + 1]


@njit(cache=True)
def _merwe_sigmas(x: NDArray[np.float64], P: NDArray[np.float64], c: float,
                  out: NDArray[np.float64]) -> bool:
    """Fill ``out`` with ``x``, ``x + U_k``, ``x - U_k`` for ``U^T U = c P``; False if ``c P`` is not PD.

    The Cholesky factorisation is the textbook row-oriented one (Golub & Van Loan,
    Algorithm 4.2.1), written out because LAPACK's call overhead is most of the cost at n = 7.
    """
    n = x.shape[0]
    U = np.zeros((n, n))
    for j in range(n):
        d = c * P[j, j]
        for k in range(j):
            d -= U[k, j] * U[k, j]
        if not d > 0.0:
            return False
        U[j, j] = math.sqrt(d)
        for i in range(j + 1, n):
            e = c * P[j, i]
            for k in range(j):
                e -= U[k, j] * U[k, i]
            U[j, i] = e / U[j, j]
    for i in range(n):
        out[0, i] = x[i]
    for k in range(n):
        for i in range(n):
            out[k + 1, i] = x[i] + U[k, i]
            out[n + k + 1, i] = x[i] - U[k, i]
    return True


class CholeskySigmaPoints(MerweScaledSigmaPoints):  # type: ignore[misc]
    """Van der Merwe's scaled sigma points, built in one compiled call.

    The points and weights are those of filterpy's
    :class:`~filterpy.kalman.MerweScaledSigmaPoints` with its default upper Cholesky
    square root and ``subtract``: ``x``, ``x + U_k``, ``x - U_k`` for the rows ``U_k``
    of ``U^T U = (n + lambda) P``. filterpy fills them column by column in Python.
    """

    def sigma_points(self, x: NDArray[np.float64], P: NDArray[np.float64]) -> NDArray[np.float64]:
        """The 2n + 1 sigma points of ``(x, P)``, shape (2n + 1, n).

        Raises
        ------
        numpy.linalg.LinAlgError
            If ``P`` is not positive definite, as filterpy's Cholesky would.
        """
        n = self.n
        lambda_ = self.alpha**2 * (n + self.kappa) - n
        sigmas = np.empty((2 * n + 1, n))
        if not _merwe_sigmas(np.ascontiguousarray(x, dtype=np.float64),
                             np.ascontiguousarray(P, dtype=np.float64), lambda_ + n, sigmas):
            raise np.linalg.LinAlgError("sigma points: covariance is not positive definite")
        return sigmas


class VectorisedUKF(UnscentedKalmanFilter):  # type: ignore[misc]
    """filterpy's UKF with every sigma point propagated in one vectorised call.

    ``predict`` and ``update`` are filterpy's; the hooks they call are replaced by array
    versions with the same numbers: ``compute_process_sigmas`` (one call of the
    compiled model for all sigma points instead of one Python call each) and
    ``cross_variance`` (one product instead of a loop over the points). The inverse of
    the 1 x 1 innovation covariance is a division.

    Parameters
    ----------
    dim_x, dim_z, dt, hx, fx, points
        As :class:`filterpy.kalman.UnscentedKalmanFilter`; ``fx`` (one sigma point per
        call) is kept for callers that pass their own.
    fx_batch : callable
        ``fx_batch(sigmas, dt, **fx_args) -> sigmas_f`` on arrays of shape (2n + 1, n).
    """

    def __init__(self, dim_x: int, dim_z: int, dt: float, hx: Callable[..., NDArray[np.float64]],
                 fx: Callable[..., NDArray[np.float64]], points: MerweScaledSigmaPoints,
                 fx_batch: FxBatch) -> None:
        super().__init__(dim_x=dim_x, dim_z=dim_z, dt=dt, hx=hx, fx=fx, points=points)
        self._fx_batch = fx_batch
        if dim_z == 1:
            self.inv = np.reciprocal

    def compute_process_sigmas(self, dt: float, fx: Callable[..., NDArray[np.float64]] | None = None,
                               **fx_args: Any) -> None:
        """Propagate the sigma points of ``(x, P)`` through the model in one call into ``sigmas_f``."""
        if fx is not None:
            super().compute_process_sigmas(dt, fx, **fx_args)
            return
        sigmas = self.points_fn.sigma_points(self.x, self.P)
        self.sigmas_f = self._fx_batch(sigmas, dt, **fx_args)

    def cross_variance(self, x: NDArray[np.float64], z: NDArray[np.float64], sigmas_f: NDArray[np.float64],
                       sigmas_h: NDArray[np.float64]) -> NDArray[np.float64]:
        """Cross covariance of state and measurement, ``sum_i Wc_i (X_i - x)(Z_i - z)^T``."""
        pxz: NDArray[np.float64] = (self.Wc[:, np.newaxis] * (sigmas_f - x)).T @ (sigmas_h - z)
        return pxz


def load_tuning(options: Mapping[str, object]) -> ParameterSet:
    """The shipped ``ukf`` tuning with the scalar values of ``options`` replacing its own.

    Parameters
    ----------
    options : mapping
        The gateway's ``[options.ukf]`` table: parameter name -> number.

    Raises
    ------
    ConfigError
        If an option is not a parameter of ``gateway/params/ukf.toml``, not a number, or
        outside the parameter's range.
    """
    return UKF_OPTIONS.parameters("ukf", options)


class UkfEstimator(Estimator):
    """UKF clutch-pressure estimator of one clutch (seed paper's observer, augmented with theta, p_s, xi).

    Each tick predicts over ``dt`` with the previous tick's current (the rig applies a
    command over the millisecond after it reports it) and updates with this tick's PS4.
    The estimate is p_c (at the retracted piston stop at most p_o: :meth:`_clutch_pressure`)
    with std sqrt(P_cc), both in Pa.

    The filter watches its own innovations (docs/estimators.md, "Faults"): a single
    PS4 sample far outside the prediction is gated (not used, counted in
    ``stats.nis_rejections``, the tick ``degraded``); a window of inconsistent samples
    (:class:`~clutch_gateway.gateway.estimators.monitor.NisMonitor`, ``context.nis_window`` and
    ``context.nis_confidence``) or a frozen PS4 is an alarm (``stats.nis_alarms``): the
    estimate falls back to the open-loop model from the last consistent filter state
    until PS4 agrees with the model for a whole window, and the filter then restarts
    from the model's state. A filter that diverges (non-finite state, a covariance
    that cannot be factorised or whose trace exceeds ``divergence_trace``) is
    re-initialised (``stats.reinits``) and ``invalid`` until it has converged again.

    Parameters
    ----------
    clutch, rate_hz, context
        As :class:`~clutch_gateway.gateway.estimators.base.Estimator`; ``context.options`` (the
        ``[options.ukf]`` table) overrides values of ``gateway/params/ukf.toml``.
    actuator : ParameterSet, optional
        The actuator calibration; ``gateway/params/actuator.toml`` when omitted.

    Attributes
    ----------
    filter : VectorisedUKF
        The filterpy filter (state ``x``, covariance ``P`` in filter units).
    innovation : float
        Last innovation y = PS4 - p_o prior, MPa (NaN before the first update); during
        the fallback, PS4 - p_o of the open-loop model.
    innovation_variance : float
        Its predicted variance S, MPa^2 (during the fallback, that of the last
        consistent state): ``innovation**2 / innovation_variance`` is the normalised
        innovation squared (NIS).
    gated : bool
        True when the last update was skipped by the innovation gate.
    forced : bool
        True when the last sample failed the gate but was taken in, the gate having
        skipped ``gate_max_skips`` in a row; that tick goes out ``degraded``.
    kiss_watch : KissWatch
        The watch of regulated fills, with the step test on PS4 that sees their kiss
        (each kiss taken in counts in ``stats.kiss_points``: :meth:`_place_kiss`).
    supervisor : ConsistencySupervisor
        The NIS window (:attr:`monitor`), the frozen-PS4 check, the rollback point and the
        open-loop fallback; it holds the :attr:`mode`.
    """

    source: ClassVar[Source] = Source.UKF
    requires: ClassVar[frozenset[str]] = frozenset({"current", "ps4"})
    #: Rate the gateway steps this estimator at, Hz, or at the loop rate if that is lower.
    default_rate_hz: ClassVar[float] = 1000.0
    option_schema: ClassVar[OptionsSchema | None] = UKF_OPTIONS

    def __init__(self, clutch: str, rate_hz: float, context: EstimatorContext, *,
                 actuator: ParameterSet | None = None) -> None:
        super().__init__(clutch, rate_hz, context)
        t = load_tuning(context.options)
        self.tuning = t
        for gain in ("fill_gain", "kiss_gain"):
            if not t.scalar(f"{gain}_min") <= t.scalar(f"initial_{gain}") <= t.scalar(f"{gain}_max"):
                raise ConfigError(f"options.ukf: initial_{gain} must lie in [{gain}_min, {gain}_max]")
        nominal = actuator or default_parameters("actuator")
        params = nominal.with_values(max_sub_step=t.scalar("max_sub_step"))
        self.model = ActuatorModel(params, self.pressure_max)
        self._fill_bounds = (t.scalar("fill_gain_min"), t.scalar("fill_gain_max"))
        self._kiss_bounds = (t.scalar("kiss_gain_min"), t.scalar("kiss_gain_max"))
        points = CholeskySigmaPoints(_DIM_X, alpha=t.scalar("alpha"), beta=t.scalar("beta"),
                                     kappa=t.scalar("kappa"))
        self.filter = VectorisedUKF(_DIM_X, 1, 1.0 / rate_hz, measure, self.propagate_point, points,
                                    self.propagate_sigmas)
        self.filter.x = np.array([t.scalar(f"initial_{n}") for n in FILTER_STATE_NAMES])
        self.filter.P = np.diag(np.array([t.scalar(f"initial_std_{n}") for n in _NOISES]) ** 2)
        self._x0, self._P0 = self.filter.x.copy(), self.filter.P.copy()
        self.filter.R = np.array([[t.scalar("measurement_noise") ** 2]])
        self._q_density = np.array([t.scalar(f"process_noise_{n}") for n in _NOISES]) ** 2
        limit = self.pressure_max / PA_PER_MPA
        self._lower = np.array([0.0, 0.0, 0.0, 0.0, self._fill_bounds[0],
                                max(2.0 * params.scalar("line_pressure") / PA_PER_MPA - limit, 0.0),
                                self._kiss_bounds[0]])
        self._upper = np.array([limit, limit, params.scalar("piston_stroke") * 1.0e3, limit,
                                self._fill_bounds[1], limit, self._kiss_bounds[1]])
        self._floor = t.scalar("covariance_floor")
        self._eye = np.eye(_DIM_X)
        self._gate = t.scalar("gate_nis")
        self._max_skips = int(t.scalar("gate_max_skips"))
        self._converged_std = t.scalar("converged_std")
        self._max_trace = t.scalar("divergence_trace")
        # The monitor allows the reduced model's own PS4 error on top of the filter's S,
        # which ignores it: without it every fill of a clean log would be an alarm.
        self.supervisor = ConsistencySupervisor(
            NisMonitor(max(1, round(context.nis_window * rate_hz)), context.nis_confidence),
            RepeatCounter(int(t.scalar("frozen_samples"))), t.scalar("monitor_model_error") ** 2, OUTPUT,
            self.filter.x)
        detector = KissStepDetector(max(3, round(t.scalar("kiss_fit_window") * rate_hz)),
                                    max(1, round(t.scalar("kiss_step_window") * rate_hz)),
                                    t.scalar("kiss_step_threshold"))
        self.kiss_watch = KissWatch(
            detector, stroke=params.scalar("kiss_stroke") / FILTER_SCALE[_PISTON],
            watch_from=t.scalar("kiss_watch_from"), lead=t.scalar("kiss_hold_lead"),
            gain_max=self._kiss_bounds[1], detection_std=t.scalar("kiss_detection_std"),
            prior_variance=float(self._P0[_KISS, _KISS]), piston=_PISTON, kiss=_KISS)
        self._skips = 0
        self._previous_current: float | None = None
        self.innovation = math.nan
        self.innovation_variance = math.nan
        self.gated = self.forced = False

    @property
    def mode(self) -> Mode:
        """What the estimator is doing (the supervisor's mode)."""
        return self.supervisor.mode

    @property
    def monitor(self) -> NisMonitor:
        """The supervisor's windowed chi-square test of the innovations."""
        return self.supervisor.monitor

    def propagate_sigmas(self, sigmas: NDArray[np.float64], dt: float, current: float) -> NDArray[np.float64]:
        """Process model fx on all sigma points at once (shape (2n + 1, n), filter units)."""
        return propagate(sigmas, current, dt, self.model.packed, scale=FILTER_SCALE,
                         fill_bounds=self._fill_bounds, kiss_bounds=self._kiss_bounds,
                         kiss_hold=self.kiss_watch.hold)

    def propagate_point(self, sigma: NDArray[np.float64], dt: float, current: float) -> NDArray[np.float64]:
        """Process model fx on one sigma point (shape (n,)): filterpy's per-point interface."""
        point: NDArray[np.float64] = self.propagate_sigmas(sigma[np.newaxis, :], dt, current)[0]
        return point

    def _step(self, inputs: ClutchInputs, dt: float) -> StepOutput:
        current = inputs.current.value
        held = current if self._previous_current is None else self._previous_current
        self._previous_current = current
        # A stale PS4 is the last accepted value again, not a new measurement: coast.
        z = inputs.ps4.value / PA_PER_MPA if inputs.ps4.state is InputState.OK else None
        frozen = self.supervisor.frozen(z)
        if self.mode is Mode.FALLBACK:
            return self._fallback_step(held, dt, z, frozen)
        try:
            flagged = self._filter_step(held, dt, z)
        except (np.linalg.LinAlgError, EstimatorError):
            # A covariance that has lost positive definiteness beyond repair, or is not
            # finite: the filter's state means nothing any more.
            return self._reinitialise()
        f = self.filter
        # A NaN fails both comparisons; the repair has already refused a non-finite P.
        if not (math.isfinite(math.fsum(f.x.tolist())) and float(f.P.trace()) <= self._max_trace):
            return self._reinitialise()
        std = math.sqrt(f.P[CLUTCH, CLUTCH])
        if std < self._converged_std:
            self.supervisor.converged()
        sampled = z is not None
        if self.supervisor.watch(self.innovation, self.innovation_variance, f.x, held, dt, sampled, frozen):
            return self._enter_fallback()
        status = self.supervisor.status(flagged)
        return StepOutput(self._clutch_pressure(f.x) * PA_PER_MPA, std * PA_PER_MPA, status)

    @staticmethod
    def _clutch_pressure(x: NDArray[np.float64]) -> float:
        """The estimate of p_c (MPa): the filter's mean, projected onto the physical set.

        On its retracted stop the chamber is its dead volume, whose pressure follows p_o
        through orifice 2 within 10-60 us (V_c0 / (beta dQ_2/dp)): no state there has p_c
        above p_o. The filter's mean can have one, the linear update mixing sigma points
        on and off the stop: at a fill's first ms it put p_c at 0.16 MPa with PS4 at 0.
        The estimate is that mean projected (Simon, IET Control Theory Appl. 4(8), 2010,
        estimate projection); the filter itself goes on from the unprojected mean, so its
        innovations, and the monitor that judges them, are those of the plain UKF.
        """
        if x[_PISTON] <= _AT_STOP:
            return float(min(x[CLUTCH], x[OUTPUT]))
        return float(x[CLUTCH])

    def _filter_step(self, held: float, dt: float, z: float | None) -> bool:
        """Predict with ``held`` over ``dt``, update with ``z`` (MPa) unless None or gated.

        Returns whether the tick is to be flagged: the sample failed the gate (skipped or
        forced in) or P was repaired.
        """
        f = self.filter
        watching = self.kiss_watch.arm(f.x, f.P, self._wide_open)
        if z is not None:
            self.kiss_watch.remember(f.x, f.P, held, dt, z)
        repairs = self.stats.covariance_repairs
        self._predict(held, dt)
        if z is None:
            self.gated = self.forced = False
            f.update(None)
        else:
            self._update(z)
        self._constrain()
        if self.kiss_watch.sample(z, self.gated or self.forced) and watching:
            self._place_kiss()
        self.kiss_watch.settle(f.x)
        return self.gated or self.forced or self.stats.covariance_repairs > repairs

    def _predict(self, held: float, dt: float) -> None:
        f = self.filter
        f.Q = np.diag(self._q_density * dt)
        f.predict(dt=dt, current=held)

    def _constrain(self) -> None:
        f = self.filter
        f.x = np.clip(f.x, self._lower, self._upper)
        f.P = self._healthy_or_repaired(f.P)

    def _wide_open(self) -> bool:
        """Whether the valve's inlet is wide open at the filter's state (PS4 shows the fill flow)."""
        x = self.filter.x
        return bool(self.model.inlet_wide_open(x[0] * PA_PER_MPA, x[OUTPUT] * PA_PER_MPA,
                                               x[_LINE] * PA_PER_MPA))

    def _place_kiss(self) -> None:
        """Take in the kiss PS4 has shown: at the step's onset, x_c = xi x_kiss.

        The filter goes back to the tick before the detector's first step sample, takes in
        the kiss there (:meth:`KissWatch.onset
        <clutch_gateway.gateway.estimators.kiss_detector.KissWatch.onset>`)
        and runs the step samples' ticks again from it (docs/estimators.md, "Kiss-point
        detection").
        """
        f = self.filter
        f.x, f.P, ticks = self.kiss_watch.onset(self._eye)
        self._constrain()
        for _, _, held, dt, z in ticks:
            self._predict(held, dt)
            self._innovate(z)
            self._correct(z)
            self._constrain()
        self.kiss_watch.taken()
        self.stats.kiss_points += 1

    def _enter_fallback(self) -> StepOutput:
        """Start the open-loop model at the rollback point, run it up to now, return its estimate."""
        self.stats.nis_alarms += 1
        # Before the filter's first update there is no S yet: PS4's own noise is all it has.
        self.supervisor.enter_fallback(self.propagate_sigmas, float(self.filter.R[0, 0]))
        return self._model_output()

    def _fallback_step(self, held: float, dt: float, z: float | None, frozen: bool) -> StepOutput:
        """One tick of the open-loop model; restart the filter once PS4 agrees with it for a window."""
        innovation, agrees = self.supervisor.fallback_step(self.propagate_sigmas, held, dt, z, frozen)
        if innovation is not None:
            self.innovation = innovation
            self.innovation_variance = self.supervisor.fallback_variance
        if agrees:
            self._restart(self.supervisor.model_state[0].copy())
        return self._model_output()

    def _model_output(self) -> StepOutput:
        m = self.supervisor.model_state[0]
        return StepOutput(m[CLUTCH] * PA_PER_MPA, ModelEstimator.model_std, Status.DEGRADED, Source.MODEL)

    def _restart(self, x: NDArray[np.float64]) -> None:
        """Resume filtering from state ``x`` with the initial covariance (mode RECOVERING)."""
        self.filter.x = x
        self.filter.P = self._P0.copy()
        self._reset_watch(Mode.RECOVERING)

    def _reinitialise(self) -> StepOutput:
        """Restart the diverged filter from its initial state and covariance (mode SETTLING)."""
        self.stats.reinits += 1
        self.filter.x = self._x0.copy()
        self.filter.P = self._P0.copy()
        self._reset_watch(Mode.SETTLING)
        self.innovation = self.innovation_variance = math.nan
        return StepOutput(math.nan, math.nan, Status.INVALID)

    def _reset_watch(self, mode: Mode) -> None:
        self.supervisor.reset(mode, self.filter.x)
        self._skips = 0
        self.gated = self.forced = False
        self.kiss_watch.reset()

    def _healthy_or_repaired(self, P: NDArray[np.float64]) -> NDArray[np.float64]:
        """``P`` itself when the base's repair would leave it unchanged, else the repaired ``P``.

        The base decides by an eigen-decomposition (20 us); a symmetric ``P`` whose
        ``P - floor I`` has a Cholesky factor passes the same test for a fifth of that.
        """
        scale = float(np.max(np.abs(P))) or 1.0
        if float(np.max(np.abs(P - P.T))) <= _ASYMMETRY_TOLERANCE * scale:
            try:
                np.linalg.cholesky(P - self._floor * self._eye)
            except np.linalg.LinAlgError:
                pass
            else:
                return P
        return self._repair_covariance(P, floor=self._floor)

    def _innovate(self, z: float) -> float:
        """Set the innovation of ``z`` and its variance from the prior; return its NIS."""
        f = self.filter
        # h is linear (p_o is a state), so the innovation and its variance are exact
        # before the update: gate on them without running it.
        y = self.innovation = float(z - f.x[OUTPUT])
        self.innovation_variance = float(f.P[OUTPUT, OUTPUT] + f.R[0, 0])
        # y * y, not y**2: a Python float's power raises OverflowError where the product is inf.
        return y * y / self.innovation_variance

    def _update(self, z: float) -> None:
        f = self.filter
        over = self._innovate(z) > self._gate
        self.gated = over and self._skips < self._max_skips
        # Taken in only because the gate may not skip more in a row (a real transient is
        # not a spike): the estimate it makes is not one to send as ok. A PS4 stuck at
        # 0.6 MPa with the valve open sent such ticks ok, 0.12-0.23 MPa wrong.
        self.forced = over and not self.gated
        if self.gated:
            self._skips += 1
            self.stats.nis_rejections += 1
            f.update(None)
            return
        self._skips = 0
        self._correct(z)

    def _correct(self, z: float) -> None:
        """filterpy's update with ``z``, xi held as a consider parameter while the valve regulates."""
        f = self.filter
        f.update(np.array([z]))
        prior = f.x_prior
        if not self.model.inlet_wide_open(prior[0] * PA_PER_MPA, prior[OUTPUT] * PA_PER_MPA,
                                          prior[_LINE] * PA_PER_MPA):
            self._hold_kiss_factor()

    def _hold_kiss_factor(self) -> None:
        """Redo the update with xi as a consider parameter: its mean and variance held.

        While the valve regulates, PS4 is set by the spool's force balance, and the
        pilot map's error moves it as much as the fill does; taken in, it put xi on the
        wrong side on the sine (docs/estimators.md, "Fill adaptation"). The gain's xi
        row is zeroed and the covariance follows from the general update for any gain,
        P = P- - K Pxz' - Pxz K' + K S K', with filterpy's own Pxz = K S, so the other
        states are updated as filterpy does (the Schmidt-Kalman, or consider, filter).
        """
        f = self.filter
        pxz = f.K @ f.S
        gain = f.K.copy()
        gain[_KISS, :] = 0.0
        f.x = f.x_prior + gain @ f.y
        f.P = f.P_prior - gain @ pxz.T - pxz @ gain.T + gain @ f.S @ gain.T

