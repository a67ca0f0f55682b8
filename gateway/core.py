"""One tick of the gateway, shared by the live daemon and the log replay.

:class:`GatewayCore` is pure logic on a time it is given: :meth:`GatewayCore.on_frame`
feeds a received frame to the input checks, :meth:`GatewayCore.tick` steps each
clutch's estimator on the zero-order hold of the inputs and returns the frames to send:
``TCU_EstimateA``, ``TCU_EstimateB`` and, once per status period, ``TCU_GatewayStatus``,
``TCU_GatewayHealth`` and ``TCU_EstimatorHealth``, which between them carry every count
of :class:`GatewayCounts` (saturating at the signals' 4095). With a controller configured
(``control``, :mod:`clutch_gateway.gateway.control`) each tick also sends
``TCU_SolenoidCommand``, computed on that tick's estimates; without one nothing of it runs.

What goes out is never better than what came in: an estimator returns ``ok`` only on
inputs that passed every check (the base class in :mod:`clutch_gateway.gateway.estimators.base`
enforces it), a clutch whose estimator raised is ``invalid`` from then on while the
other clutch keeps running, and a value outside its DBC range is clamped and counted
before the strict encoder sees it (a transmitter reports its full scale; it does not
wrap or refuse to send): each message's :class:`clutch_gateway.dbc.transmitter.Transmitter` does that,
runs its E2E counter and seals it.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from types import MappingProxyType

import can
from cantools.database.can import Database

from clutch_gateway.dbc.transmitter import Transmitter
from clutch_gateway.dbc.units import PA_PER_MPA
from clutch_gateway.gateway.config import GatewayConfig
from clutch_gateway.gateway.control.controller import (
    COMMAND_MESSAGE,
    COMMAND_SIGNALS,
    PressureController,
    build_controller,
)
from clutch_gateway.gateway.control.trajectory import load_trajectory
from clutch_gateway.gateway.errors import ConfigError
from clutch_gateway.gateway.estimators.base import (
    CLUTCHES,
    Estimate,
    Estimator,
    EstimatorContext,
    EstimatorStats,
    Status,
)
from clutch_gateway.gateway.estimators.registry import Registry, default_registry
from clutch_gateway.gateway.inputs import TIME_TOLERANCE, FrameKind, InputCounts, InputMonitor, Prechecked

#: Name of the estimate message of each clutch.
ESTIMATE_MESSAGES: Mapping[str, str] = {c: f"TCU_Estimate{c}" for c in CLUTCHES}
STATUS_MESSAGE = "TCU_GatewayStatus"
#: The messages sent with the status, in ID order, each in the status's slot.
HEALTH_MESSAGES: tuple[str, ...] = ("TCU_GatewayHealth", "TCU_EstimatorHealth")
#: The data signals of each health message (any order; the DBC's is the packing order).
HEALTH_SIGNALS: Mapping[str, frozenset[str]] = MappingProxyType(
    {
        "TCU_GatewayHealth": frozenset({"Malformed", "RangeClamps", "PhysicalClamps", "EstimatorErrors"}),
        "TCU_EstimatorHealth": frozenset({"CovarianceRepairs", "NisRejections", "NisAlarms", "Reinits"}),
    }
)
#: The data signals of an estimate message, in the DBC's order (the order its values are packed in).
ESTIMATE_SIGNALS: tuple[str, ...] = ("ClutchPressure", "ClutchPressureStd", "Source", "Status")


class GatewayState(enum.IntEnum):
    """State of the gateway: the DBC's ``TCU_GatewayStatus.State`` value table."""

    STARTING = 0
    RUNNING = 1
    DEGRADED = 2
    STOPPING = 3
    FAULT = 4


_STATS_FIELDS = tuple(f.name for f in fields(EstimatorStats))

# Enum members named once for the per-tick judgement (a member lookup costs some 0.2 µs).
_RUNNING, _STARTING, _DEGRADED = GatewayState.RUNNING, GatewayState.STARTING, GatewayState.DEGRADED
_STATUS_INIT, _STATUS_DEGRADED, _STATUS_INVALID = Status.INIT, Status.DEGRADED, Status.INVALID


@dataclass(frozen=True)
class GatewayCounts:
    """Everything the gateway has counted, for the status frames and the summaries.

    The estimator counts are totals over both clutches; ``clutches`` has each one's.

    Attributes
    ----------
    inputs : InputCounts
        The input checks' counts (CRC, counter, timeouts, malformed, frames not inputs).
    overruns : int
        Loop ticks skipped because the loop was late.
    range_clamps : int
        Values clamped to their DBC range before encoding.
    estimator_errors : int
        Exceptions raised by an estimator (its clutch is out of service from then on).
    physical_clamps, rejected_outputs, covariance_repairs, nis_rejections, nis_alarms, reinits : int
        Totals of :class:`~clutch_gateway.gateway.estimators.base.EstimatorStats`.
    clutches : mapping
        Clutch -> a copy of its estimator's :class:`~clutch_gateway.gateway.estimators.base.EstimatorStats`.
    """

    inputs: InputCounts
    overruns: int
    range_clamps: int
    estimator_errors: int
    physical_clamps: int
    rejected_outputs: int
    covariance_repairs: int
    nis_rejections: int = 0
    nis_alarms: int = 0
    reinits: int = 0
    clutches: Mapping[str, EstimatorStats] = field(default_factory=dict)


class GatewayCore:
    """The gateway's logic for one tick, on a clock it is given.

    Parameters
    ----------
    db : cantools Database
        The contract.
    config : GatewayConfig
        Validated configuration; its estimators are built from the registry unless
        ``estimator_instances`` is given.
    estimator_instances : mapping, optional
        Clutch -> ready estimator, replacing the registry (tests, tools).
    registry : Registry, optional
        Where the configured estimators are found; :func:`default_registry` by default.
    channel : str, optional
        Channel written into the frames it returns (what a log of them shows).
    """

    def __init__(
        self,
        db: Database,
        config: GatewayConfig,
        *,
        estimator_instances: Mapping[str, Estimator] | None = None,
        channel: str | None = None,
        registry: Registry | None = None,
        controller: PressureController | None = None,
    ) -> None:
        self.config = config
        self.channel = channel
        self.inputs = InputMonitor(
            db, timeout_periods=config.timeout_periods, max_bad_counters=config.max_bad_counters
        )
        if estimator_instances is None:
            found = default_registry() if registry is None else registry
            estimator_instances = {c: _build(c, name, config, found) for c, name in config.estimators.items()}
        self.estimators: Mapping[str, Estimator] = dict(estimator_instances)
        self._transmitters = {
            c: Transmitter(db.get_message_by_name(ESTIMATE_MESSAGES[c])) for c in self.estimators
        }
        for tx in self._transmitters.values():
            if tx.signal_names != ESTIMATE_SIGNALS:
                raise ValueError(
                    f"{tx.name}: DBC signals {list(tx.signal_names)} differ from {list(ESTIMATE_SIGNALS)}"
                )
        self._every = {c: max(1, round(config.rate_hz / e.rate_hz)) for c, e in self.estimators.items()}
        # Per tick, for each clutch: its estimator, every how many ticks it runs, its transmitter.
        self._schedule = tuple(
            (c, e, self._every[c], self._transmitters[c]) for c, e in self.estimators.items()
        )
        self._ticks = 0
        self._status = Transmitter(db.get_message_by_name(STATUS_MESSAGE))
        self._health = {name: Transmitter(db.get_message_by_name(name)) for name in HEALTH_MESSAGES}
        for name, tx in self._health.items():
            expected = HEALTH_SIGNALS[name]
            if set(tx.signal_names) != expected:
                raise ValueError(
                    f"{name}: DBC signals {sorted(tx.signal_names)} differ from {sorted(expected)}"
                )
        # Per health message, its transmitter, its signals in the DBC's order and the
        # maximum of each: the status tick is the slowest, and so the one that sets the p99.
        self._health_plan = tuple(
            (tx, tx.signal_names, tuple(int(tx.ranges[n][1]) for n in tx.signal_names))
            for tx in self._health.values()
        )
        status_msg = db.get_message_by_name(STATUS_MESSAGE)
        if config.status_period is not None:
            self.status_period = config.status_period
        elif status_msg.cycle_time:
            self.status_period = status_msg.cycle_time * 1e-3
        else:
            raise ValueError(f"{STATUS_MESSAGE}: the DBC gives no cycle time and none is configured")
        self.count_max = int(self._status.ranges["CrcErrors"][1])
        self.last_estimates: dict[str, Estimate] = {
            c: Estimate.empty(e.source, Status.INIT) for c, e in self.estimators.items()
        }
        #: Clutch -> the exception that put its estimator out of service.
        self.faults: dict[str, str] = {}
        self.state = GatewayState.STARTING
        self.overruns = 0
        self.estimator_errors = 0
        self._first_status: float | None = None
        self._status_slot = 0
        if controller is None and config.control is not None:
            controller = build_controller(load_trajectory(config.control), config.rate_hz)
        #: The clutch-pressure controller, None when none is configured.
        self.controller = controller
        self._command: Transmitter | None = None
        if controller is not None:
            self._command = Transmitter(db.get_message_by_name(COMMAND_MESSAGE))
            if self._command.signal_names != COMMAND_SIGNALS:
                raise ValueError(
                    f"{COMMAND_MESSAGE}: DBC signals {list(self._command.signal_names)} differ from "
                    f"{list(COMMAND_SIGNALS)}"
                )

    def on_frame(self, msg: can.Message, now: float, checked: Prechecked | None = None) -> FrameKind:
        """Feed one received frame, received at ``now`` (s), to the input checks
        (``checked``: :meth:`InputMonitor.precheck`'s of it, if computed)."""
        return self.inputs.on_frame(msg, now, checked)

    @property
    def range_clamps(self) -> int:
        """Values clamped to their DBC range so far (the estimates': counts saturate instead)."""
        return sum(t.clamped for t in self._transmitters.values())

    def count_overruns(self, n: int) -> None:
        """Record ``n`` ticks the loop skipped because it was late."""
        self.overruns += n

    def tick(self, now: float, *, send: bool = True) -> list[can.Message]:
        """Step the estimators due at ``now`` and return the frames to send, in ID order.

        An estimator slower than the loop is stepped, and its frame sent, on every n-th
        tick (n = loop rate / estimator rate); :attr:`last_estimates` holds its latest.

        With ``send`` False (a tick a loop runs late, its deadline missed, so that the
        estimators step once a period as in a replay) the estimators step but nothing is
        sealed: no frame, no E2E counter advanced (a receiver would count the gap as
        lost frames), and the status slot left to the next tick sent, which sends one
        status frame for the slots missed.
        """
        message = self._message
        out = []
        # A loop, not a list comprehension: Python 3.11 runs a comprehension as a call of its
        # own (0.4 µs), and the live loop ticks a thousand times a second.
        for frame_id, payload in self.tick_frames(now, send=send):
            out.append(message(frame_id, payload, now))
        return out

    def tick_frames(self, now: float, *, send: bool = True) -> list[tuple[int, bytes]]:
        """:meth:`tick`, its frames as ``(arbitration ID, payload)``: standard-ID data frames, sent.

        What a replay writes to its log without a ``can.Message`` for each (two to five
        a tick); :meth:`tick` is this, each frame made a message stamped ``now`` on
        :attr:`channel`.
        """
        self.inputs.poll(now)
        out: list[tuple[int, bytes]] = []
        ticks = self._ticks
        for clutch, est, every, tx in self._schedule:
            if ticks % every:
                continue
            estimate = self._estimate(clutch, est, now)
            self.last_estimates[clutch] = estimate
            if send:
                out.append(self._estimate_frame(tx, estimate))
        self._ticks = ticks + 1
        controller = self.controller
        if controller is not None:
            # On this tick's estimates; first in ID order. A late tick steps it unsent.
            values = controller.step(now, self.last_estimates)
            if send and (command := self._command) is not None:
                out.insert(0, (command.frame_id, command.pack_values(values)))
        self.state = self._judge()
        if send and self._status_due(now):
            # One reading of the counts for the three frames: the status tick is one in a
            # hundred, the slowest, and so the one that sets the 99th percentile.
            inputs = self.inputs.counts()
            out.append(self._status_frame(self.state, inputs))
            out.extend(self._health_frames(inputs))
        return out

    def stop(self, now: float) -> can.Message:
        """The last status frame, state ``stopping``, for a clean shutdown at ``now``."""
        self.state = GatewayState.STOPPING
        return self._message(*self._status_frame(GatewayState.STOPPING, self.inputs.counts()), now)

    def counts(self) -> GatewayCounts:
        """Every count so far."""
        total = self._stats_total()
        return GatewayCounts(
            self.inputs.counts(),
            self.overruns,
            self.range_clamps,
            self.estimator_errors,
            total.clamps,
            total.rejected_outputs,
            total.covariance_repairs,
            total.nis_rejections,
            total.nis_alarms,
            total.reinits,
            {c: replace(e.stats) for c, e in self.estimators.items()},
        )

    def _stats_total(self) -> EstimatorStats:
        """The estimators' stats summed over the clutches."""
        rows = [[getattr(e.stats, name) for name in _STATS_FIELDS] for e in self.estimators.values()]
        return EstimatorStats(*map(sum, zip(*rows, strict=True))) if rows else EstimatorStats()

    def _estimate(self, clutch: str, est: Estimator, now: float) -> Estimate:
        if clutch in self.faults:
            return Estimate.empty(est.source, Status.INVALID)
        try:
            return est.step(self.inputs.clutch_inputs(clutch, now), now)
        except Exception as err:
            # Whatever one estimator raises must not stop the other clutch. Its state can no
            # longer be trusted, so it stays out of service for the rest of the run, as a
            # TCU disables a failed function.
            self.estimator_errors += 1
            self.faults[clutch] = f"{type(err).__name__}: {err}"
            return Estimate.empty(est.source, Status.INVALID)

    def _judge(self) -> GatewayState:
        if self.faults:
            return GatewayState.FAULT if len(self.faults) == len(self.estimators) else _DEGRADED
        starting = False
        for e in self.last_estimates.values():
            status = e.status
            if status is _STATUS_DEGRADED or status is _STATUS_INVALID:
                return _DEGRADED
            if status is _STATUS_INIT:
                starting = True
        return _STARTING if starting else _RUNNING

    def _estimate_frame(self, tx: Transmitter, e: Estimate) -> tuple[int, bytes]:
        if math.isnan(e.pressure):
            # No estimate: zero pressure with the largest std the frame can carry, so a
            # receiver that ignores Status still sees that the value is worthless.
            pressure, std = 0.0, tx.ranges["ClutchPressureStd"][1]
        else:
            pressure, std = e.pressure / PA_PER_MPA, e.std / PA_PER_MPA
        # In the order of ESTIMATE_SIGNALS, which __init__ checked against the DBC.
        # Source and Status are IntEnums: their members encode as the numbers they are.
        return tx.frame_id, tx.pack_values((pressure, std, e.source, e.status))

    def _status_due(self, now: float) -> bool:
        # Slots on an absolute schedule from the first tick; after skipped ticks one frame
        # goes out for the slots missed, not a burst.
        if self._first_status is None:
            self._first_status = now
        due = self._first_status + self._status_slot * self.status_period
        if now < due - TIME_TOLERANCE:
            return False
        self._status_slot = math.floor((now - self._first_status) / self.status_period + TIME_TOLERANCE) + 1
        return True

    def _status_frame(self, state: GatewayState, c: InputCounts) -> tuple[int, bytes]:
        cap = self.count_max
        payload = self._status.pack(
            {
                "State": int(state),
                "CrcErrors": min(c.crc_errors, cap),
                "CounterErrors": min(c.counter_errors, cap),
                "Timeouts": min(c.timeouts, cap),
                "Overruns": min(self.overruns, cap),
            }
        )
        return self._status.frame_id, payload

    def _health_frames(self, inputs: InputCounts) -> list[tuple[int, bytes]]:
        total = self._stats_total()
        values = {
            "TCU_GatewayHealth": {
                "Malformed": inputs.malformed,
                "RangeClamps": self.range_clamps,
                "PhysicalClamps": total.clamps,
                # An estimator that returned garbage failed as surely as one that raised.
                "EstimatorErrors": self.estimator_errors + total.rejected_outputs,
            },
            "TCU_EstimatorHealth": {
                "CovarianceRepairs": total.covariance_repairs,
                "NisRejections": total.nis_rejections,
                "NisAlarms": total.nis_alarms,
                "Reinits": total.reinits,
            },
        }
        out = []
        for tx, names, caps in self._health_plan:
            # Counts saturate at the signal's maximum (a saturation, not a clamp to count).
            counts = values[tx.name]
            capped = [min(counts[n], cap) for n, cap in zip(names, caps, strict=True)]
            out.append((tx.frame_id, tx.pack_values(capped)))
        return out

    def _message(self, frame_id: int, payload: bytes, now: float) -> can.Message:
        # Positional, as python-can 4 orders them (timestamp, arbitration_id,
        # is_extended_id, is_remote_frame, is_error_frame, channel, dlc, data, is_fd,
        # is_rx): half the cost of the keywords, twice per tick.
        return can.Message(
            now, frame_id, False, False, False, self.channel, len(payload), payload, False, False
        )


def estimator_context(config: GatewayConfig, name: str) -> EstimatorContext:
    """What estimator ``name`` is told of ``config``: pressure range, NIS settings, its options."""
    return EstimatorContext(
        pressure_max=config.line_pressure + config.pressure_margin,
        nis_window=config.nis_window,
        nis_confidence=config.nis_confidence,
        options=config.options.get(name, MappingProxyType({})),
    )


def _build(clutch: str, name: str, config: GatewayConfig, registry: Registry) -> Estimator:
    spec = registry.lookup(name)
    if spec is None or clutch not in spec.clutches:
        # load_config has checked this; a config built by hand may not have been.
        raise ConfigError(f"estimator.{clutch}: {name!r} is not a registered estimator for clutch {clutch}")
    # Each estimator runs at its own rate (the ISS observer at the paper's 100 Hz), on
    # every n-th tick of the loop, never faster than the loop.
    every = max(1, round(config.rate_hz / min(spec.rate_hz, config.rate_hz)))
    return spec.load()(clutch, config.rate_hz / every, estimator_context(config, name))
