"""The seam between the gateway and its clutch-pressure estimators.

The gateway hands an estimator one :class:`ClutchInputs` per tick and sends the
:class:`Estimate` it gets back. The checks every estimator needs are done once, here,
in :meth:`Estimator.step` around the subclass hook :meth:`Estimator._step` (the way
python-can's ``BusABC.recv`` wraps ``_recv_internal``):

* inputs the gateway cannot vouch for never reach the hook: a required input that is
  invalid, or any usable input that is not finite, gives an estimate with status
  ``init`` (never seen yet) or ``invalid``;
* an estimate built on stale inputs goes out ``degraded``, never ``ok``;
* the hook's output must be finite with a non-negative standard deviation; the pressure
  is clamped to the physical range ``[0, line pressure + margin]`` and the clamps counted;
  an output the hook itself calls ``invalid`` goes out without a value;
* :meth:`Estimator._repair_covariance` keeps a filter's covariance symmetric positive
  semi-definite, counting repairs (filterpy's issue #62 advice, ``P = (P + P') / 2``,
  plus an eigenvalue floor).

Units are SI throughout: Pa, A, rad/s, s.
"""

from __future__ import annotations

import enum
import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING, ClassVar, NamedTuple

import numpy as np
from numpy.typing import NDArray

from clutch_gateway.gateway.errors import EstimatorError

if TYPE_CHECKING:
    from clutch_gateway.gateway.estimators.options import OptionsSchema

#: The clutches of the rig: A (off-going in a 1-2 upshift) and B (on-coming).
CLUTCHES: tuple[str, ...] = ("A", "B")

#: Names of the fields of :class:`ClutchInputs` an estimator may declare it requires.
INPUT_NAMES: tuple[str, ...] = ("current", "ps4", "engine_speed", "turbine_speed", "output_speed")

#: Longest interval one step integrates, s. After an outage of its inputs an estimator
#: would otherwise integrate the whole outage at its own rate on the tick they return
#: (the UKF needs about 3 ms per second of it: an hour-long outage, a 12 s tick). With
#: its inputs held, the actuator settles within a fraction of this (its slowest time
#: constant is about 0.1 s), so integrating longer tells it nothing more.
MAX_STEP_INTERVAL = 1.0
#: Relative asymmetry of a covariance above which it counts as repaired, not just rounded.
_ASYMMETRY_TOLERANCE = 1e-9

#: Line pressure at the pressure control valve inlet, Pa (the rig's 1.2 MPa).
DEFAULT_LINE_PRESSURE = 1.2e6
#: Margin above line pressure still physical for a clutch pressure, Pa: pressure
#: ripple and transducer error, not a valve output beyond its supply.
DEFAULT_PRESSURE_MARGIN = 0.2e6
#: Sliding window of the innovation monitor (clutch_gateway.gateway.estimators.monitor), s: 100 PS4
#: samples at 1 kHz. The reduced actuator model's error at a fill keeps the UKF's
#: innovations inconsistent for 10-40 ms (docs/estimators.md); the window must be long
#: enough that such a transient cannot fill it, and a faulty sensor then needs about
#: 10-30 ms more to raise the alarm.
DEFAULT_NIS_WINDOW = 0.1
#: Confidence of the monitor's chi-square bound, chi2.ppf(confidence, N): a consistent
#: filter raises a false alarm in at most one window in 10 000.
DEFAULT_NIS_CONFIDENCE = 0.9999

#: A value of an estimator's option table (TOML ``[options.<name>]``).
Scalar = str | int | float | bool


class Source(enum.IntEnum):
    """Estimator that produced an estimate: the DBC's ``Source`` value table."""

    NONE = 0
    MODEL = 1
    VALVE = 2
    UKF = 3
    ISS = 4
    SMO = 5


class Status(enum.IntEnum):
    """Validity of an estimate: the DBC's ``Status`` value table."""

    INIT = 0
    OK = 1
    DEGRADED = 2
    INVALID = 3


#: How bad each status is, for combining them: ``init`` (no estimate yet) is worse than
#: ``degraded`` (an estimate, flagged), better than ``invalid``.
_SEVERITY = {Status.OK: 0, Status.DEGRADED: 1, Status.INIT: 2, Status.INVALID: 3}


def worst(a: Status, b: Status) -> Status:
    """The more severe of two statuses."""
    return a if _SEVERITY[a] >= _SEVERITY[b] else b


class InputState(enum.IntEnum):
    """How far the gateway vouches for an input value.

    ``OK``: its last frame passed the E2E checks and is younger than the timeout, and
    its counter-fault score is below the limit. ``STALE``: it failed one of those, but
    its value was accepted less than two timeouts ago; an estimator may coast on it and
    the estimate goes out ``degraded``. ``INVALID``: never seen or older than that; its
    value is NaN.
    """

    OK = 0
    STALE = 1
    INVALID = 2


# Looking up an enum member goes through the enum metaclass's attribute hook, some
# 0.2 µs each: the per-tick checks name the members they test once, here.
_OK = InputState.OK
_STATUS_OK, _STATUS_INVALID = Status.OK, Status.INVALID
#: Builds a named tuple from a tuple of all its fields: what its constructor does, without the call.
_new = tuple.__new__


# Measurement, ClutchInputs and Estimate are named tuples, immutable and built in a
# fraction of a frozen dataclass's time: the gateway makes seven, two and two per tick.
class Measurement(NamedTuple):
    """The latest accepted value of one input (SI), how old it is (s), and its state.

    ``age`` is infinite and ``value`` NaN until the first frame is accepted.
    """

    value: float
    state: InputState
    age: float


class ClutchInputs(NamedTuple):
    """What an estimator of one clutch may see.

    PS1-PS3 are not here: they are rig instrumentation, and a production TCU has no
    clutch-pressure sensor. PS4 (the pressure control valve's output) is.

    Attributes
    ----------
    clutch : str
        ``"A"`` or ``"B"``.
    current : Measurement
        Solenoid current of this clutch's valve, A.
    ps4 : Measurement
        Output pressure of this clutch's pressure control valve, Pa.
    engine_speed, turbine_speed, output_speed : Measurement
        Powertrain speeds, rad/s.
    """

    clutch: str
    current: Measurement
    ps4: Measurement
    engine_speed: Measurement
    turbine_speed: Measurement
    output_speed: Measurement

    def measurements(self) -> tuple[Measurement, ...]:
        """The inputs in the order of :data:`INPUT_NAMES`."""
        return (self.current, self.ps4, self.engine_speed, self.turbine_speed, self.output_speed)


class Estimate(NamedTuple):
    """One clutch-pressure estimate, as ``TCU_EstimateA/B`` carries it (SI units).

    ``pressure`` and ``std`` are NaN when ``status`` is ``invalid``, and when it is
    ``init`` before the estimator has any value: there is no estimate, and nothing
    downstream should mistake a placeholder for one. A filter still converging sends
    ``init`` with its value and std (the UKF does): flagged, never ``ok``.
    """

    pressure: float
    std: float
    source: Source
    status: Status

    @classmethod
    def empty(cls, source: Source, status: Status) -> Estimate:
        """An estimate without a value (status ``init`` or ``invalid``)."""
        return cls(math.nan, math.nan, source, status)


class StepOutput(NamedTuple):
    """What :meth:`Estimator._step` returns: pressure (Pa), its std (Pa), a status, a source.

    The status is the estimator's own view (``init`` while converging, ``degraded``
    after a repair it does not trust or while it runs on a fallback, ``invalid`` while
    it has no estimate, e.g. after a re-initialisation); the base makes it worse when
    the inputs were. An ``invalid`` output carries no value: the base sends it as
    :meth:`Estimate.empty`. ``source`` names the model that produced the value when it
    is not the estimator's own (a UKF falling back to its open-loop model says
    ``MODEL``); None means :attr:`Estimator.source`.
    """

    pressure: float
    std: float
    status: Status = Status.OK
    source: Source | None = None


@dataclass
class EstimatorStats:
    """Counts kept by :class:`Estimator` itself."""

    steps: int = 0
    nonfinite_inputs: int = 0
    rejected_outputs: int = 0
    clamps: int = 0
    covariance_repairs: int = 0
    #: Measurements an innovation gate refused, one sample each (a spike).
    nis_rejections: int = 0
    #: Times an innovation monitor found the measurement inconsistent and the
    #: estimator fell back to its open-loop model.
    nis_alarms: int = 0
    #: Times the estimator diverged and re-initialised itself.
    reinits: int = 0
    #: Kiss points the estimator saw in its measurement and took in (the UKF's regulated fills).
    kiss_points: int = 0


@dataclass(frozen=True)
class EstimatorContext:
    """What the gateway tells an estimator beyond its clutch and rate (built by the core).

    Attributes
    ----------
    pressure_max : float
        Upper end of the physical pressure range ``[0, pressure_max]``, Pa: the
        configuration's line pressure plus its margin.
    nis_window : float
        Sliding window of an innovation monitor, s (estimators that have one).
    nis_confidence : float
        Confidence of that monitor's chi-square bound, in (0, 1).
    options : mapping
        The estimator's own ``[options.<name>]`` table; the configuration has checked
        it against the schema the estimator registered at start-up.
    """

    pressure_max: float = DEFAULT_LINE_PRESSURE + DEFAULT_PRESSURE_MARGIN
    nis_window: float = DEFAULT_NIS_WINDOW
    nis_confidence: float = DEFAULT_NIS_CONFIDENCE
    options: Mapping[str, Scalar] = field(default_factory=lambda: MappingProxyType({}))


class Estimator(ABC):
    """Base class of the clutch-pressure estimators.

    Subclasses set :attr:`source`, optionally narrow :attr:`requires`, and implement
    :meth:`_step`. The gateway calls :meth:`step` once per tick.

    Parameters
    ----------
    clutch : str
        The clutch this instance estimates.
    rate_hz : float
        Nominal tick rate; ``dt`` of the first :meth:`_step` call is ``1 / rate_hz``.
    context : EstimatorContext
        The physical pressure range for the clamp, the innovation monitor's settings,
        and the estimator's own options.

    An estimator of another package registers through the entry-point group
    ``clutch_gateway.estimators`` (:mod:`clutch_gateway.gateway.estimators.registry`); the class
    attributes :attr:`clutches`, :attr:`default_rate_hz`, :attr:`option_schema` and the
    first line of its docstring then describe it to the registry.
    """

    #: The DBC ``Source`` value this estimator's frames carry.
    source: ClassVar[Source]
    #: Rate the estimator is designed for, Hz; the gateway steps it at this rate, or at
    #: its loop rate if that is lower (read for an estimator registered by entry point;
    #: the built-in table states the built-ins' own).
    default_rate_hz: ClassVar[float] = 1000.0
    #: Clutches it can serve (read for an estimator registered by entry point).
    clutches: ClassVar[tuple[str, ...]] = CLUTCHES
    #: The keys its ``[options.<name>]`` table may have (read for an estimator registered
    #: by entry point); None means no keys.
    option_schema: ClassVar[OptionsSchema | None] = None
    #: Inputs without which the estimator cannot coast: if one of them is INVALID the
    #: hook is not called. Inputs left out may be INVALID (NaN) when the hook runs.
    requires: ClassVar[frozenset[str]] = frozenset(INPUT_NAMES)

    def __init__(self, clutch: str, rate_hz: float, context: EstimatorContext) -> None:
        self.clutch = clutch
        self.rate_hz = rate_hz
        self.pressure_max = context.pressure_max
        self.stats = EstimatorStats()
        self._last_step: float | None = None
        self._required = tuple(name in self.requires for name in INPUT_NAMES)
        #: What the checked step calls: :meth:`_step`, or a callable that does exactly what
        #: it does, set by a subclass to save a Python call per tick (the UKF its backend's).
        self._hook: Callable[[ClutchInputs, float], StepOutput] = self._step

    def step(self, inputs: ClutchInputs, now: float) -> Estimate:
        """Check ``inputs``, run :meth:`_step` on them, check and clamp its output.

        Parameters
        ----------
        inputs : ClutchInputs
            This tick's zero-order hold of the inputs.
        now : float
            Time of the tick, s; strictly increasing from call to call.
        """
        c, p, e, t, o = (
            inputs.current,
            inputs.ps4,
            inputs.engine_speed,
            inputs.turbine_speed,
            inputs.output_speed,
        )
        # The common case in one test: every input OK, and their sum finite, which it is
        # only when each one is (a NaN or an infinity stays in a sum; an overflow of finite
        # values takes the checks below, which find nothing).
        if (
            c.state is _OK
            and p.state is _OK
            and e.state is _OK
            and t.state is _OK
            and o.state is _OK
            and math.isfinite(c.value + p.value + e.value + t.value + o.value)
        ):
            return self._checked_step(inputs, now, _STATUS_OK)
        degraded = False
        blocked: Status | None = None
        for needed, m in zip(self._required, inputs.measurements(), strict=True):
            if m.state is InputState.INVALID:
                if needed:
                    why = Status.INIT if math.isinf(m.age) else Status.INVALID
                    blocked = why if blocked is None else worst(blocked, why)
                degraded = True
            elif not math.isfinite(m.value):
                self.stats.nonfinite_inputs += 1
                return Estimate.empty(self.source, Status.INVALID)
            elif m.state is InputState.STALE:
                degraded = True
        if blocked is not None:
            return Estimate.empty(self.source, blocked)
        return self._checked_step(inputs, now, Status.DEGRADED if degraded else Status.OK)

    def _checked_step(self, inputs: ClutchInputs, now: float, floor: Status) -> Estimate:
        last = self._last_step
        dt = 1.0 / self.rate_hz if last is None else now - last
        if not dt > 0:
            raise ValueError(f"clutch {self.clutch}: tick at {now!r} s is not after the previous one")
        self._last_step = now
        self.stats.steps += 1
        # min(dt, MAX_STEP_INTERVAL) without the call: dt > 0, so not NaN.
        out = self._hook(inputs, dt if dt < MAX_STEP_INTERVAL else MAX_STEP_INTERVAL)
        source = out.source
        if source is None:
            source = self.source
        status = out.status
        if type(status) is not Status:
            # A hook may give the plain number of the DBC's value table.
            status = Status(status)
        if status is _STATUS_INVALID:
            return Estimate.empty(source, _STATUS_INVALID)
        pressure, std = out.pressure, out.std
        # float() of a float is itself: called only for another type (numpy's float64).
        if type(pressure) is not float:
            pressure = float(pressure)
        if type(std) is not float:
            std = float(std)
        if not (math.isfinite(pressure) and math.isfinite(std) and std >= 0.0):
            self.stats.rejected_outputs += 1
            return Estimate.empty(source, _STATUS_INVALID)
        if not 0.0 <= pressure <= self.pressure_max:
            self.stats.clamps += 1
            pressure = min(max(pressure, 0.0), self.pressure_max)
        if floor is not _STATUS_OK:
            status = worst(status, floor)
        # tuple.__new__: the named tuple's constructor without its Python frame (every tick).
        return _new(Estimate, (pressure, std, source, status))

    @abstractmethod
    def _step(self, inputs: ClutchInputs, dt: float) -> StepOutput:
        """Advance the estimate by ``dt`` s and take in ``inputs``.

        Called only with finite values for every input that is not INVALID, and with
        every input of :attr:`requires` usable (OK or STALE). ``dt`` is the time since
        the previous call: longer than ``1 / rate_hz`` after ticks on which the inputs
        were unusable, but never longer than :data:`MAX_STEP_INTERVAL`.
        """

    def _repair_covariance(self, P: NDArray[np.float64], *, floor: float) -> NDArray[np.float64]:
        """Return ``P`` symmetrised, with eigenvalues below ``floor`` raised to it.

        A repair (asymmetry beyond rounding, or an eigenvalue below ``floor``) is counted
        in ``stats.covariance_repairs``; a healthy ``P`` comes back unchanged.

        Parameters
        ----------
        P : ndarray, shape (n, n)
            Covariance in the estimator's units.
        floor : float
            Smallest variance allowed along any direction, in those units squared.

        Raises
        ------
        clutch_gateway.gateway.errors.EstimatorError
            If ``P`` is not finite: no repair recovers it.
        """
        if not np.all(np.isfinite(P)):
            raise EstimatorError(f"clutch {self.clutch}: covariance is not finite")
        sym = 0.5 * (P + P.T)
        scale = float(np.max(np.abs(sym))) or 1.0
        asymmetric = float(np.max(np.abs(P - P.T))) > _ASYMMETRY_TOLERANCE * scale
        eigval, eigvec = np.linalg.eigh(sym)
        if eigval[0] >= floor:
            if asymmetric:
                self.stats.covariance_repairs += 1
                return sym
            return P
        self.stats.covariance_repairs += 1
        clipped = np.maximum(eigval, floor)
        repaired: NDArray[np.float64] = (eigvec * clipped) @ eigvec.T
        return 0.5 * (repaired + repaired.T)
