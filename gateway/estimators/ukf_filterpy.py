"""The ``filterpy`` backend of the UKF clutch-pressure estimator: the reference.

The estimator of :mod:`clutch_gateway.gateway.estimators.ukf` as the project first wrote
it: filterpy's :class:`~filterpy.kalman.UnscentedKalmanFilter` with
:class:`~filterpy.kalman.MerweScaledSigmaPoints` (alpha = 1, beta = 2, kappa = 0:
docs/models.md §4.1, §9.3), with the kiss watch
(:class:`~clutch_gateway.gateway.estimators.kiss_detector.KissWatch`) and the consistency
supervisor (:class:`~clutch_gateway.gateway.estimators.supervisor.ConsistencySupervisor`)
in Python. :class:`VectorisedUKF` replaces filterpy's per-point loops
(``compute_process_sigmas``, so that all 2n + 1 sigma points go through the compiled model
in one call instead of one Python call each, and ``cross_variance``) with array versions,
and :class:`CholeskySigmaPoints` builds the points in one compiled call; the numbers are
those of filterpy's own loops.

It is selected by ``backend = "filterpy"`` in ``[options.ukf]``; the compiled backend
(:mod:`~clutch_gateway.gateway.estimators.ukf_kernel`) is held to it tick by tick in
``tests/gateway/test_ukf_backends.py`` (docs/estimators.md, "Backends"). This module
imports filterpy, and with it scipy.stats (about a second); the compiled backend does not.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
from filterpy.kalman import (  # type: ignore[import-untyped, unused-ignore]
    MerweScaledSigmaPoints,
    UnscentedKalmanFilter,
)
from numpy.typing import NDArray

from clutch_gateway.dbc.units import PA_PER_MPA
from clutch_gateway.gateway.errors import EstimatorError
from clutch_gateway.gateway.estimators.actuator_model import CLUTCH, OUTPUT
from clutch_gateway.gateway.estimators.base import (
    ClutchInputs,
    InputState,
    Source,
    Status,
    StepOutput,
)
from clutch_gateway.gateway.estimators.kiss_detector import KissStepDetector, KissWatch
from clutch_gateway.gateway.estimators.model import ModelEstimator
from clutch_gateway.gateway.estimators.monitor import NisMonitor, RepeatCounter
from clutch_gateway.gateway.estimators.release_watch import ReleaseWatch
from clutch_gateway.gateway.estimators.supervisor import ConsistencySupervisor, Mode
from clutch_gateway.gateway.estimators.ukf_kernel import ASYMMETRY_TOLERANCE, AT_STOP, merwe_sigmas

if TYPE_CHECKING:
    from clutch_gateway.gateway.estimators.ukf import UkfEstimator, UkfSetup

FxBatch = Callable[..., NDArray[np.float64]]
_PISTON, _LINE, _KISS = 2, 5, 6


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
        if not merwe_sigmas(np.ascontiguousarray(x, dtype=np.float64),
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


class FilterpyBackend:
    """One clutch's UKF tick on filterpy, the kiss watch and the supervisor in Python.

    Parameters
    ----------
    owner : UkfEstimator
        The estimator: its ``stats`` are counted into, its ``_repair_covariance`` repairs,
        its ``propagate_sigmas`` is the process model.
    setup : UkfSetup
        The tuning, bounds and initial state.

    Attributes
    ----------
    filter : VectorisedUKF
        The filterpy filter (state ``x``, covariance ``P`` in filter units).
    innovation, innovation_variance, gated, forced
        As :class:`~clutch_gateway.gateway.estimators.ukf.UkfEstimator` describes them.
    kiss_watch : KissWatch
        The watch of regulated fills.
    release_watch : ReleaseWatch
        The floor under the estimate while PS4 shows the piston retracting.
    supervisor : ConsistencySupervisor
        The NIS window, the frozen-PS4 check, the rollback point and the fallback.
    """

    def __init__(self, owner: UkfEstimator, setup: UkfSetup) -> None:
        from clutch_gateway.gateway.estimators.ukf import FILTER_STATE_NAMES, measure

        self._owner = owner
        self._setup = s = setup
        self.model = s.model
        points = CholeskySigmaPoints(len(FILTER_STATE_NAMES), alpha=s.alpha, beta=s.beta, kappa=s.kappa)
        self.filter = VectorisedUKF(len(FILTER_STATE_NAMES), 1, 1.0 / owner.rate_hz, measure,
                                    owner.propagate_point, points, owner.propagate_sigmas)
        self.filter.x = s.x0.copy()
        self.filter.P = s.P0.copy()
        self.filter.R = np.array([[s.measurement_variance]])
        self._eye = np.eye(len(FILTER_STATE_NAMES))
        # The monitor allows the reduced model's own PS4 error on top of the filter's S,
        # which ignores it: without it every fill of a clean log would be an alarm.
        self.supervisor = ConsistencySupervisor(NisMonitor(s.nis_window, s.nis_confidence),
                                                RepeatCounter(s.frozen_samples), s.model_variance, OUTPUT,
                                                self.filter.x)
        detector = KissStepDetector(s.fit_samples, s.step_samples, s.kiss_threshold)
        self.kiss_watch = KissWatch(
            detector, stroke=s.kiss_stroke, watch_from=s.kiss_watch_from, lead=s.kiss_lead,
            gain_max=s.kiss_bounds[1], detection_std=s.kiss_detection_std,
            prior_variance=float(s.P0[_KISS, _KISS]), piston=_PISTON, kiss=_KISS)
        self.release_watch = ReleaseWatch(
            s.release_current_off, s.release_current_on, s.release_flow_threshold, s.spring_pressure,
            s.rearm_below, s.release_hold_max)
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
    def release_held(self) -> bool:
        """Whether the release watch raised the last estimate to its floor."""
        return self.release_watch.held

    def step(self, inputs: ClutchInputs, dt: float) -> StepOutput:
        """``UkfEstimator._step`` on this backend."""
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
        if not (math.isfinite(math.fsum(f.x.tolist())) and float(f.P.trace()) <= self._setup.max_trace):
            return self._reinitialise()
        std = math.sqrt(f.P[CLUTCH, CLUTCH])
        if std < self._setup.converged_std:
            self.supervisor.converged()
        sampled = z is not None
        if self.supervisor.watch(self.innovation, self.innovation_variance, f.x, held, dt, sampled, frozen):
            return self._enter_fallback()
        status = self.supervisor.status(flagged)
        reported = math.sqrt(std * std + self._setup.reported_model_variance)
        pressure = self.release_watch.update(current, z, float(f.x[_PISTON]), clutch_pressure(f.x), dt)
        return StepOutput(pressure * PA_PER_MPA, reported * PA_PER_MPA, status)

    def _filter_step(self, held: float, dt: float, z: float | None) -> bool:
        """Predict with ``held`` over ``dt``, update with ``z`` (MPa) unless None or gated.

        Returns whether the tick is to be flagged: the sample failed the gate (skipped or
        forced in) or P was repaired.
        """
        f = self.filter
        stats = self._owner.stats
        watching = self.kiss_watch.arm(f.x, f.P, self._wide_open)
        if z is not None:
            self.kiss_watch.remember(f.x, f.P, held, dt, z)
        repairs = stats.covariance_repairs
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
        return self.gated or self.forced or stats.covariance_repairs > repairs

    def _predict(self, held: float, dt: float) -> None:
        f = self.filter
        f.Q = np.diag(self._setup.q_density * dt)
        f.predict(dt=dt, current=held)

    def _constrain(self) -> None:
        f = self.filter
        f.x = np.clip(f.x, self._setup.lower, self._setup.upper)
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
        self._owner.stats.kiss_points += 1

    def _enter_fallback(self) -> StepOutput:
        """Start the open-loop model at the rollback point, run it up to now, return its estimate."""
        self._owner.stats.nis_alarms += 1
        # Before the filter's first update there is no S yet: PS4's own noise is all it has.
        self.supervisor.enter_fallback(self._owner.propagate_sigmas, float(self.filter.R[0, 0]))
        return self._model_output()

    def _fallback_step(self, held: float, dt: float, z: float | None, frozen: bool) -> StepOutput:
        """One tick of the open-loop model; restart the filter once PS4 agrees with it for a window."""
        innovation, agrees = self.supervisor.fallback_step(self._owner.propagate_sigmas, held, dt, z, frozen)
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
        self.filter.P = self._setup.P0.copy()
        self._reset_watch(Mode.RECOVERING)

    def _reinitialise(self) -> StepOutput:
        """Restart the diverged filter from its initial state and covariance (mode SETTLING)."""
        self._owner.stats.reinits += 1
        self.filter.x = self._setup.x0.copy()
        self.filter.P = self._setup.P0.copy()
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
        floor = self._setup.covariance_floor
        scale = float(np.max(np.abs(P))) or 1.0
        if float(np.max(np.abs(P - P.T))) <= ASYMMETRY_TOLERANCE * scale:
            try:
                np.linalg.cholesky(P - floor * self._eye)
            except np.linalg.LinAlgError:
                pass
            else:
                return P
        return self._owner._repair_covariance(P, floor=floor)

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
        over = self._innovate(z) > self._setup.gate
        self.gated = over and self._skips < self._setup.max_skips
        # Taken in only because the gate may not skip more in a row (a real transient is
        # not a spike): the estimate it makes is not one to send as ok. A PS4 stuck at
        # 0.6 MPa with the valve open sent such ticks ok, 0.12-0.23 MPa wrong.
        self.forced = over and not self.gated
        if self.gated:
            self._skips += 1
            self._owner.stats.nis_rejections += 1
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


def clutch_pressure(x: NDArray[np.float64]) -> float:
    """The estimate of p_c (MPa): the filter's mean, projected onto the physical set.

    On its retracted stop the chamber is its dead volume, whose pressure follows p_o
    through orifice 2 within 10-60 us (V_c0 / (beta dQ_2/dp)): no state there has p_c
    above p_o. The filter's mean can have one, the linear update mixing sigma points
    on and off the stop: at a fill's first ms it put p_c at 0.16 MPa with PS4 at 0.
    The estimate is that mean projected (Simon, IET Control Theory Appl. 4(8), 2010,
    estimate projection); the filter itself goes on from the unprojected mean, so its
    innovations, and the monitor that judges them, are those of the plain UKF.
    """
    if x[_PISTON] <= AT_STOP:
        return float(min(x[CLUTCH], x[OUTPUT]))
    return float(x[CLUTCH])
