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
(:meth:`FilterpyBackend._hold_kiss_factor
<clutch_gateway.gateway.estimators.ukf_filterpy.FilterpyBackend._hold_kiss_factor>`;
docs/estimators.md, "Fill adaptation"). There PS4 cannot tell the kiss before it comes, so
the filter holds it open until :mod:`~clutch_gateway.gateway.estimators.kiss_detector` sees
PS4 step, and takes it in where it began
(:class:`~clutch_gateway.gateway.estimators.kiss_detector.KissWatch`,
:meth:`FilterpyBackend._place_kiss
<clutch_gateway.gateway.estimators.ukf_filterpy.FilterpyBackend._place_kiss>`;
docs/estimators.md, "Kiss-point detection"). Whether PS4 can be trusted at all is the
:class:`~clutch_gateway.gateway.estimators.supervisor.ConsistencySupervisor`'s to say.

Filter state, in filter units (MPa, mm: docs/models.md §9.4, so that P is well conditioned)::

    z = [p_p, p_o, x_c, p_c, theta, p_s, xi],    y = p_o + v,   v ~ N(0, R)

Two backends do the same tick (``backend`` in ``[options.ukf]``; docs/estimators.md,
"Backends"): ``compiled`` (the default), the whole tick as one numba call of
:func:`~clutch_gateway.gateway.estimators.ukf_kernel.ukf_step` on buffers this estimator
holds, and ``filterpy``, filterpy's :class:`~filterpy.kalman.UnscentedKalmanFilter` with
the state machines in Python (:mod:`~clutch_gateway.gateway.estimators.ukf_filterpy`), the
reference the compiled one is tested against tick by tick. Only the latter imports filterpy.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar, Protocol

import numpy as np
from numpy.typing import NDArray

from clutch_gateway.calib.parameters import ParameterSet
from clutch_gateway.dbc.kernels import compiled
from clutch_gateway.dbc.units import PA_PER_MPA
from clutch_gateway.gateway.errors import ConfigError
from clutch_gateway.gateway.estimators import ukf_kernel as k
from clutch_gateway.gateway.estimators.actuator_model import (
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
from clutch_gateway.gateway.estimators.kiss_detector import REARM_FRACTION, step_test_matrices
from clutch_gateway.gateway.estimators.model import ModelEstimator
from clutch_gateway.gateway.estimators.monitor import chi2_quantile
from clutch_gateway.gateway.estimators.options import UKF_OPTIONS, OptionsSchema
from clutch_gateway.gateway.estimators.supervisor import Mode

if TYPE_CHECKING:
    from clutch_gateway.gateway.estimators.ukf_filterpy import FilterpyBackend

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
_NOISES = ("pilot", "output", "piston", "clutch", "fill", "line", "kiss")
_PISTON, _KISS = (FILTER_STATE_NAMES.index(n) for n in ("piston_position", "kiss_gain"))
#: The kernel's mode codes, as the supervisor's modes.
_MODES: tuple[Mode, ...] = (Mode.STARTING, Mode.FILTER, Mode.FALLBACK, Mode.RECOVERING, Mode.SETTLING)
_STATUSES: tuple[Status, ...] = tuple(Status(code) for code in range(len(Status)))
# Enum members named once for the per-tick wrapper (a member lookup costs some 0.2 µs).
_INPUT_OK, _SOURCE_MODEL = InputState.OK, Source.MODEL
#: Builds a named tuple from a tuple of all its fields: what its constructor does, without the call.
_new = tuple.__new__


def measure(z: NDArray[np.float64]) -> NDArray[np.float64]:
    """Measurement function h: the output pressure p_o (MPa) of one filter state."""
    return z[OUTPUT : OUTPUT + 1]


def load_tuning(options: Mapping[str, object]) -> ParameterSet:
    """The shipped ``ukf`` tuning with the scalar values of ``options`` replacing its own.

    Parameters
    ----------
    options : mapping
        The gateway's ``[options.ukf]`` table: parameter name -> number (and ``backend``,
        which is not a parameter).

    Raises
    ------
    ConfigError
        If an option is not a parameter of ``gateway/params/ukf.toml`` nor ``backend``,
        not a number, or outside the parameter's range.
    """
    return UKF_OPTIONS.parameters("ukf", options)


@dataclass(frozen=True)
class UkfSetup:
    """What both backends start from: the tuning read into filter units, bounds and windows.

    Attributes
    ----------
    model : ActuatorModel
        The reduced actuator model with ``max_sub_step`` of the tuning.
    alpha, beta, kappa : float
        Van der Merwe's sigma-point parameters.
    x0, P0 : ndarray
        Initial state (7,) and covariance (7, 7), filter units.
    measurement_variance : float
        R, MPa^2.
    q_density : ndarray
        Spectral density of the process noise of each state (Q = diag(q dt)).
    lower, upper : ndarray
        Bounds every posterior state is clipped to.
    fill_bounds, kiss_bounds : (float, float)
        Bounds of theta and xi.
    covariance_floor, gate, converged_std, max_trace : float
        ``covariance_floor``, ``gate_nis``, ``converged_std``, ``divergence_trace``.
    max_skips, frozen_samples : int
        ``gate_max_skips`` and ``frozen_samples``.
    nis_window : int
        Samples in the NIS window.
    nis_confidence, model_variance : float
        The window's confidence and the model's own PS4 error squared (MPa^2).
    reported_model_variance : float
        ``reported_model_std`` squared (MPa^2): added to P's p_c entry in the std sent.
    fit_samples, step_samples : int
        The kiss detector's samples before and from the step.
    kiss_threshold, kiss_stroke, kiss_watch_from, kiss_lead, kiss_detection_std : float
        The step threshold (MPa), the nominal stroke to the kiss (mm), the fraction of it
        past which a fill is watched, the hold's lead (mm), the kiss's std as a measurement.
    release_current_off, release_current_on, release_flow_threshold, release_hold_max, spring_pressure : float
        The release watch's current below which the valve vents and at which it feeds
        again (A), the PS4 at which the retraction has ended (MPa), the longest it holds its
        floor (s), and the nominal return spring's preload over the piston area (MPa)
        (:mod:`~clutch_gateway.gateway.estimators.release_watch`).
    """

    model: ActuatorModel
    alpha: float
    beta: float
    kappa: float
    x0: NDArray[np.float64]
    P0: NDArray[np.float64]
    measurement_variance: float
    q_density: NDArray[np.float64]
    lower: NDArray[np.float64]
    upper: NDArray[np.float64]
    fill_bounds: tuple[float, float]
    kiss_bounds: tuple[float, float]
    covariance_floor: float
    gate: float
    max_skips: int
    converged_std: float
    max_trace: float
    frozen_samples: int
    nis_window: int
    nis_confidence: float
    model_variance: float
    reported_model_variance: float
    fit_samples: int
    step_samples: int
    kiss_threshold: float
    kiss_stroke: float
    kiss_watch_from: float
    kiss_lead: float
    kiss_detection_std: float
    release_current_off: float
    release_current_on: float
    release_flow_threshold: float
    release_hold_max: float
    spring_pressure: float

    @property
    def rearm_below(self) -> float:
        """Piston position (mm) below which a piston is back from its fill.

        The kiss watch re-arms there, and the release watch watches only a release from
        beyond it: ``REARM_FRACTION`` of the stroke from which a fill is watched.
        """
        return REARM_FRACTION * (self.kiss_watch_from * self.kiss_stroke)

    @classmethod
    def from_tuning(cls, t: ParameterSet, actuator: ParameterSet, rate_hz: float,
                    context: EstimatorContext) -> UkfSetup:
        """Read the tuning ``t`` and the ``actuator`` calibration for a filter at ``rate_hz``.

        Raises
        ------
        ConfigError
            If an initial gain lies outside its bounds.
        """
        for gain in ("fill_gain", "kiss_gain"):
            if not t.scalar(f"{gain}_min") <= t.scalar(f"initial_{gain}") <= t.scalar(f"{gain}_max"):
                raise ConfigError(f"options.ukf: initial_{gain} must lie in [{gain}_min, {gain}_max]")
        params = actuator.with_values(max_sub_step=t.scalar("max_sub_step"))
        model = ActuatorModel(params, context.pressure_max)
        fill = (t.scalar("fill_gain_min"), t.scalar("fill_gain_max"))
        kiss = (t.scalar("kiss_gain_min"), t.scalar("kiss_gain_max"))
        limit = context.pressure_max / PA_PER_MPA
        return cls(
            model=model, alpha=t.scalar("alpha"), beta=t.scalar("beta"), kappa=t.scalar("kappa"),
            x0=np.array([t.scalar(f"initial_{n}") for n in FILTER_STATE_NAMES]),
            P0=np.diag(np.array([t.scalar(f"initial_std_{n}") for n in _NOISES]) ** 2),
            measurement_variance=float(np.array([[t.scalar("measurement_noise") ** 2]])[0, 0]),
            q_density=np.array([t.scalar(f"process_noise_{n}") for n in _NOISES]) ** 2,
            lower=np.array([0.0, 0.0, 0.0, 0.0, fill[0],
                            max(2.0 * params.scalar("line_pressure") / PA_PER_MPA - limit, 0.0), kiss[0]]),
            upper=np.array([limit, limit, params.scalar("piston_stroke") * 1.0e3, limit, fill[1], limit,
                            kiss[1]]),
            fill_bounds=fill, kiss_bounds=kiss, covariance_floor=t.scalar("covariance_floor"),
            gate=t.scalar("gate_nis"), max_skips=int(t.scalar("gate_max_skips")),
            converged_std=t.scalar("converged_std"), max_trace=t.scalar("divergence_trace"),
            frozen_samples=int(t.scalar("frozen_samples")),
            nis_window=max(1, round(context.nis_window * rate_hz)), nis_confidence=context.nis_confidence,
            model_variance=t.scalar("monitor_model_error") ** 2,
            reported_model_variance=t.scalar("reported_model_std") ** 2,
            fit_samples=max(3, round(t.scalar("kiss_fit_window") * rate_hz)),
            step_samples=max(1, round(t.scalar("kiss_step_window") * rate_hz)),
            kiss_threshold=t.scalar("kiss_step_threshold"),
            kiss_stroke=params.scalar("kiss_stroke") / FILTER_SCALE[_PISTON],
            kiss_watch_from=t.scalar("kiss_watch_from"), kiss_lead=t.scalar("kiss_hold_lead"),
            kiss_detection_std=t.scalar("kiss_detection_std"),
            release_current_off=t.scalar("release_current_off"),
            release_current_on=t.scalar("release_current_on"),
            release_flow_threshold=t.scalar("release_flow_threshold"),
            release_hold_max=t.scalar("release_hold_max"),
            spring_pressure=(params.scalar("return_spring_preload") / params.scalar("piston_area")
                             / PA_PER_MPA),
        )


class FilterState(Protocol):
    """What both backends' ``filter`` show: state, covariance and measurement noise (filter units)."""

    x: NDArray[np.float64]
    P: NDArray[np.float64]
    R: NDArray[np.float64]


class WindowState(Protocol):
    """What both backends' NIS window shows."""

    @property
    def window(self) -> int:
        """Samples in the window."""

    @property
    def bound(self) -> float:
        """Alarm threshold of the window's sum."""

    @property
    def clip(self) -> float:
        """One-sample bound."""

    @property
    def samples(self) -> int:
        """Samples taken since the last reset."""

    @property
    def full(self) -> bool:
        """Whether the window holds only samples since the last reset."""


class WatchState(Protocol):
    """What both backends' kiss watch shows."""

    @property
    def hold(self) -> float:
        """The factor on the kiss stroke below which no sigma point kisses."""

    @property
    def seen(self) -> bool:
        """Whether this fill's kiss has been seen."""


class _FilterView:
    """The compiled filter's state as filterpy's filter shows it: ``x``, ``P``, ``R`` (filter units).

    ``x`` and ``P`` are views of the kernel's buffer; assigning one copies into it.
    """

    def __init__(self, state: k.KernelState) -> None:
        self._state = state
        self.R = np.array([[state.fb[k.F_R]]])

    @property
    def x(self) -> NDArray[np.float64]:
        """The state (7,), a view of the buffer."""
        return self._state.x

    @x.setter
    def x(self, value: NDArray[np.float64]) -> None:
        self._state.x[:] = value

    @property
    def P(self) -> NDArray[np.float64]:  # noqa: N802  (filterpy's name)
        """The covariance (7, 7), a view of the buffer."""
        return self._state.P

    @P.setter
    def P(self, value: NDArray[np.float64]) -> None:  # noqa: N802
        self._state.P[:, :] = value


class _MonitorView:
    """The compiled NIS window as :class:`~clutch_gateway.gateway.estimators.monitor.NisMonitor` shows it."""

    def __init__(self, state: k.KernelState) -> None:
        self._state = state
        self.window = int(state.ib[k.INT_FIELDS["NIS_WINDOW"]])
        self.bound = float(state.fb[k.F_NIS_BOUND])
        self.clip = float(state.fb[k.F_NIS_CLIP])

    @property
    def samples(self) -> int:
        """Samples taken since the window was last reset."""
        return int(self._state.ib[k.INT_FIELDS["NIS_SAMPLES"]])

    @property
    def total(self) -> float:
        """Sum of the clipped NIS in the window."""
        return float(self._state.fb[k.F_NIS_TOTAL])

    @property
    def outliers(self) -> int:
        """Samples in the window that were inconsistent on their own."""
        return int(self._state.ib[k.INT_FIELDS["NIS_OUTLIERS"]])

    @property
    def full(self) -> bool:
        """Whether the window holds only samples taken since its last reset."""
        return self.samples >= self.window


class _KissWatchView:
    """The compiled kiss watch as :class:`~clutch_gateway.gateway.estimators.kiss_detector.KissWatch`
    shows it."""

    def __init__(self, state: k.KernelState) -> None:
        self._state = state

    @property
    def hold(self) -> float:
        """The factor on the kiss stroke below which no sigma point kisses."""
        return float(self._state.fb[k.F_HOLD])

    @property
    def seen(self) -> bool:
        """Whether this fill's kiss has been seen (or the model kissed on its own)."""
        return bool(self._state.ib[k.INT_FIELDS["SEEN"]])


class CompiledBackend:
    """One clutch's UKF tick as one call of :func:`~clutch_gateway.gateway.estimators.ukf_kernel.ukf_step`.

    Parameters
    ----------
    owner : UkfEstimator
        The estimator, whose ``stats`` the kernel's counters are copied into.
    setup : UkfSetup
        The tuning, bounds and initial state.

    Attributes
    ----------
    state : KernelState
        The buffers the kernel works on.
    filter, monitor, kiss_watch
        Views of them with the attributes of filterpy's filter, the NIS monitor and the
        kiss watch that callers read.
    """

    def __init__(self, owner: UkfEstimator, setup: UkfSetup) -> None:
        s = setup
        packed = s.model.packed
        self._stats = owner.stats
        self.state = st = k.KernelState(packed.size, s.nis_window, s.fit_samples, s.step_samples)
        fb, ib = st.fb, st.ib
        n = _DIM_X
        lambda_ = s.alpha**2 * (n + s.kappa) - n
        # Van der Merwe's weights exactly as filterpy's MerweScaledSigmaPoints computes them.
        c = 0.5 / (n + lambda_)
        wm, wc = np.full(2 * n + 1, c), np.full(2 * n + 1, c)
        wc[0] = lambda_ / (n + lambda_) + (1 - s.alpha**2 + s.beta)
        wm[0] = lambda_ / (n + lambda_)
        scalars = {
            "C_SIGMA": lambda_ + n, "R": s.measurement_variance, "GATE": s.gate, "FLOOR": s.covariance_floor,
            "CONVERGED": s.converged_std, "MAX_TRACE": s.max_trace, "MODEL_VAR": s.model_variance,
            "FILL_MIN": s.fill_bounds[0], "FILL_MAX": s.fill_bounds[1], "KISS_MIN": s.kiss_bounds[0],
            "KISS_MAX": s.kiss_bounds[1], "STROKE": s.kiss_stroke,
            "WATCH_FROM": s.kiss_watch_from * s.kiss_stroke,
            "REARM_BELOW": s.rearm_below, "LEAD": s.kiss_lead,
            "GAIN_MAX": s.kiss_bounds[1], "DETECTION_VAR": s.kiss_detection_std**2,
            "PRIOR_VAR": float(s.P0[_KISS, _KISS]), "THRESHOLD": s.kiss_threshold,
            "NIS_BOUND": chi2_quantile(s.nis_confidence, s.nis_window),
            "NIS_CLIP": chi2_quantile(s.nis_confidence, 1), "MODEL_STD": ModelEstimator.model_std,
            "REPORT_VAR": s.reported_model_variance, "RELEASE_OFF": s.release_current_off,
            "RELEASE_ON": s.release_current_on, "RELEASE_FLOW": s.release_flow_threshold,
            "RELEASE_MAX": s.release_hold_max, "SPRING": s.spring_pressure,
            "RELEASE_LEVEL": s.spring_pressure,
        }
        for name, value in scalars.items():
            fb[k.FLOAT_FIELDS[name]] = value
        for name, values in (("WM", wm), ("WC", wc), ("QD", s.q_density), ("X0", s.x0), ("P0", s.P0.ravel()),
                             ("LOWER", s.lower), ("UPPER", s.upper), ("SCALE", FILTER_SCALE)):
            st.vector(name, values.size)[:] = values
        height_row, residual, extrapolate = step_test_matrices(s.fit_samples, s.step_samples)
        for name, values in (("O_PARAMS", packed), ("O_HROW", height_row), ("O_RESIDUAL", residual.ravel()),
                             ("O_EXTRAP", extrapolate.ravel())):
            st.region(name, values.size)[:] = values
        ib[k.I_MAX_SKIPS] = s.max_skips
        ib[k.I_FROZEN_LIMIT] = s.frozen_samples
        for name in ("INNOVATION", "INNOVATION_VAR", "TRUSTED_VAR", "FALLBACK_VAR", "REPEAT_LAST", "HEIGHT",
                     "RISE", "MISFIT"):
            fb[k.FLOAT_FIELDS[name]] = np.nan
        st.x[:] = s.x0
        st.P[:, :] = s.P0
        st.vector("TRUSTED", n)[:] = s.x0
        st.vector("MODEL", n)[:] = s.x0
        self.filter = _FilterView(st)
        self.monitor = _MonitorView(st)
        self.kiss_watch = _KissWatchView(st)
        # Held here as well as in the state: two attribute lookups less per tick.
        self._fb, self._ib = fb, ib
        # The ahead-of-time build when the command loaded one (clutch_gateway.dbc.kernels).
        self._ukf_step = compiled(k.ukf_step)
        self._counters = ib[k.I_REPAIRS:k.I_KISSES + 1]
        self._counted = self._counters.copy()

    @property
    def mode(self) -> Mode:
        """What the estimator is doing."""
        return _MODES[int(self.state.ib[k.I_MODE])]

    @property
    def innovation(self) -> float:
        """Last innovation, MPa."""
        return float(self.state.fb[k.F_INNOVATION])

    @property
    def innovation_variance(self) -> float:
        """Its predicted variance S, MPa^2."""
        return float(self.state.fb[k.F_INNOVATION_VAR])

    @property
    def gated(self) -> bool:
        """Whether the last update was skipped by the gate."""
        return bool(self.state.ib[k.I_GATED])

    @property
    def forced(self) -> bool:
        """Whether the last sample failed the gate and was taken in nevertheless."""
        return bool(self.state.ib[k.I_FORCED])

    @property
    def release_held(self) -> bool:
        """Whether the release watch raised the last estimate to its floor."""
        return bool(self.state.ib[k.I_RELEASE_HELD])

    def step(self, inputs: ClutchInputs, dt: float) -> StepOutput:
        """``UkfEstimator._step`` on this backend: one kernel call."""
        ps4 = inputs.ps4
        pressure, std, status, model, counted = self._ukf_step(
            self._fb, self._ib, inputs.current.value, ps4.value / PA_PER_MPA, ps4.state is _INPUT_OK, dt)
        if counted:
            self._count()
        # tuple.__new__: the named tuple's constructor without its Python frame (every tick).
        return _new(StepOutput, (pressure, std, _STATUSES[status], _SOURCE_MODEL if model else None))

    def _count(self) -> None:
        """Add what the kernel counted since the last call to the estimator's stats."""
        stats = self._stats
        counters = zip(k.COUNTERS, self._counters.tolist(), self._counted.tolist(), strict=True)
        for name, now, before in counters:
            setattr(stats, name, getattr(stats, name) + now - before)
        self._counted[:] = self._counters



class UkfEstimator(Estimator):
    """UKF clutch-pressure estimator of one clutch (seed paper's observer, augmented with theta, p_s, xi).

    Each tick predicts over ``dt`` with the previous tick's current (the rig applies a
    command over the millisecond after it reports it) and updates with this tick's PS4.
    The estimate is p_c (at the retracted piston stop at most p_o:
    :func:`~clutch_gateway.gateway.estimators.ukf_filterpy.clutch_pressure`; after a
    release, while PS4 shows the piston still retracting, at least the release watch's
    floor: :mod:`~clutch_gateway.gateway.estimators.release_watch`) with std sqrt(P_cc),
    both in Pa.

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
        ``[options.ukf]`` table) overrides values of ``gateway/params/ukf.toml`` and
        selects the ``backend`` (``compiled``, the default, or ``filterpy``).
    actuator : ParameterSet, optional
        The actuator calibration; ``gateway/params/actuator.toml`` when omitted.

    Attributes
    ----------
    backend : str
        ``"compiled"`` or ``"filterpy"``.
    filter
        The filter: state ``x``, covariance ``P``, measurement noise ``R`` in filter units
        (filterpy's ``VectorisedUKF``, or a view of the compiled backend's buffers of which
        ``x`` and ``P`` may be assigned).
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
    kiss_watch
        The watch of regulated fills (``hold``, ``seen``); each kiss taken in counts in
        ``stats.kiss_points``.
    release_held : bool
        Whether the last estimate was raised to the release watch's floor: after a
        release, while PS4 shows the piston still retracting but the filter's piston is on
        its stop (:mod:`~clutch_gateway.gateway.estimators.release_watch`).
    monitor
        The NIS window (``window``, ``bound``, ``clip``, ``samples``, ``total``, ``outliers``).
    mode : Mode
        What the estimator is doing.
    """

    source: ClassVar[Source] = Source.UKF
    requires: ClassVar[frozenset[str]] = frozenset({"current", "ps4"})
    #: Rate the gateway steps this estimator at, Hz, or at the loop rate if that is lower.
    default_rate_hz: ClassVar[float] = 1000.0
    option_schema: ClassVar[OptionsSchema | None] = UKF_OPTIONS

    def __init__(self, clutch: str, rate_hz: float, context: EstimatorContext, *,
                 actuator: ParameterSet | None = None) -> None:
        super().__init__(clutch, rate_hz, context)
        self.tuning = load_tuning(context.options)
        self.backend = UKF_OPTIONS.choice("ukf", context.options, "backend", "compiled")
        self.setup = UkfSetup.from_tuning(self.tuning, actuator or default_parameters("actuator"), rate_hz,
                                          context)
        self.model = self.setup.model
        self._q_density = self.setup.q_density
        self._impl: CompiledBackend | FilterpyBackend
        if self.backend == "filterpy":
            from clutch_gateway.gateway.estimators.ukf_filterpy import FilterpyBackend

            self._impl = FilterpyBackend(self, self.setup)
        else:
            self._impl = CompiledBackend(self, self.setup)
        if type(self)._step is UkfEstimator._step:
            # The tick goes straight to the backend: one Python call less per tick.
            self._hook = self._impl.step

    @property
    def kernel_state(self) -> k.KernelState | None:
        """The compiled backend's buffers (None on the filterpy backend)."""
        return self._impl.state if isinstance(self._impl, CompiledBackend) else None

    @property
    def filter(self) -> FilterState:
        """The filter's ``x``, ``P`` and ``R`` (filter units)."""
        return self._impl.filter

    @property
    def mode(self) -> Mode:
        """What the estimator is doing (the supervisor's mode)."""
        return self._impl.mode

    @property
    def monitor(self) -> WindowState:
        """The windowed chi-square test of the innovations."""
        impl = self._impl
        return impl.monitor if isinstance(impl, CompiledBackend) else impl.supervisor.monitor

    @property
    def kiss_watch(self) -> WatchState:
        """The watch of regulated fills."""
        return self._impl.kiss_watch

    @property
    def innovation(self) -> float:
        """Last innovation, MPa (see the class's attributes)."""
        return self._impl.innovation

    @property
    def innovation_variance(self) -> float:
        """Its predicted variance S, MPa^2."""
        return self._impl.innovation_variance

    @property
    def gated(self) -> bool:
        """Whether the last update was skipped by the innovation gate."""
        return self._impl.gated

    @property
    def forced(self) -> bool:
        """Whether the last sample failed the gate but was taken in."""
        return self._impl.forced

    @property
    def release_held(self) -> bool:
        """Whether the release watch raised the last estimate to its floor (docs/estimators.md)."""
        return self._impl.release_held

    def propagate_sigmas(self, sigmas: NDArray[np.float64], dt: float, current: float) -> NDArray[np.float64]:
        """Process model fx on all sigma points at once (shape (2n + 1, n), filter units)."""
        return propagate(sigmas, current, dt, self.model.packed, scale=FILTER_SCALE,
                         fill_bounds=self.setup.fill_bounds, kiss_bounds=self.setup.kiss_bounds,
                         kiss_hold=self._impl.kiss_watch.hold)

    def propagate_point(self, sigma: NDArray[np.float64], dt: float, current: float) -> NDArray[np.float64]:
        """Process model fx on one sigma point (shape (n,)): filterpy's per-point interface."""
        point: NDArray[np.float64] = self.propagate_sigmas(sigma[np.newaxis, :], dt, current)[0]
        return point

    def _step(self, inputs: ClutchInputs, dt: float) -> StepOutput:
        return self._impl.step(inputs, dt)
