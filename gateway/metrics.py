"""Prometheus metrics of the live gateway: every count of its health frames, and its timing.

Optional: ``pip install 'clutch-gateway[metrics]'`` brings prometheus-client, and
``clutch-gateway run --metrics 127.0.0.1:9108`` serves ``/metrics`` there. Each count that
``TCU_GatewayStatus``, ``TCU_GatewayHealth`` and ``TCU_EstimatorHealth`` carry (saturating
at 4095 on the bus) is exported unsaturated, the input checks' per message
(``message="RIG_PressuresA"``), the estimators' per clutch (``clutch="A"``), with the
loop's ticks, overruns and lateness, frames in and out, send and receive failures,
kernel drops and the bus's error frames by class.

The loop publishes a snapshot every :data:`PUBLISH_INTERVAL` on its own thread
(:meth:`MetricsExporter.on_tick`); the HTTP server's thread only reads the latest
snapshot, so a scrape never touches the loop's state while it changes.
"""

from __future__ import annotations

import bisect
import logging
import threading
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from wsgiref.simple_server import WSGIServer

from prometheus_client import start_http_server
from prometheus_client.core import (
    CollectorRegistry,
    CounterMetricFamily,
    GaugeMetricFamily,
    HistogramMetricFamily,
    InfoMetricFamily,
    Metric,
)

from clutch_gateway.gateway.bus_errors import ERROR_CLASSES, BusErrorCounts, ControllerState
from clutch_gateway.gateway.core import GatewayCounts, GatewayState
from clutch_gateway.gateway.errors import GatewayError
from clutch_gateway.gateway.estimators.base import InputState, Status
from clutch_gateway.gateway.live import LoopProgress

_log = logging.getLogger(__name__)

#: Prefix of every metric name.
PREFIX = "clutch_gateway"
#: The loop refreshes the exported snapshot this often, s (the status frames' period).
PUBLISH_INTERVAL = 0.1
#: Upper bounds of the tick-lateness histogram's buckets, s: from the spin margin to the
#: stalls of a loaded virtual machine (README, "Timing").
LATENESS_BUCKETS: tuple[float, ...] = (
    1e-5, 5e-5, 1e-4, 2.5e-4, 5e-4, 1e-3, 2.5e-3, 5e-3, 1e-2, 2.5e-2, 5e-2, 0.1, 0.25, 1.0,
)


class MetricsError(GatewayError, OSError):
    """The metrics server cannot be started.

    Example scenarios: the port is taken; the address is not one of this host's.
    """


@dataclass(frozen=True)
class MessageCounts:
    """Counts of one rig message's input checks."""

    frames: int
    accepted: int
    crc_errors: int
    counter_errors: int
    timeouts: int
    malformed: int
    valid: bool


@dataclass(frozen=True)
class Snapshot:
    """What one scrape exports: the loop's progress at one instant, copied."""

    state: GatewayState
    scheduled: int
    ticks: int
    overruns: int
    frames_received: int
    frames_sent: int
    send_errors: int
    receive_errors: int
    kernel_drops: int | None
    lateness: float
    max_lateness: float
    lateness_buckets: tuple[int, ...]
    lateness_sum: float
    messages: Mapping[str, MessageCounts]
    counts: GatewayCounts
    bus_errors: BusErrorCounts
    estimates: Mapping[str, tuple[Status, float, float]]
    out_of_service: frozenset[str]


class MetricsExporter:
    """Loop observer and Prometheus collector of the gateway's counts.

    Parameters
    ----------
    info : mapping
        Constant labels of ``clutch_gateway_info`` (interface, channel, estimators).
    """

    def __init__(self, info: Mapping[str, str]) -> None:
        self.info = dict(info)
        self._buckets = [0] * (len(LATENESS_BUCKETS) + 1)
        self._lateness_sum = 0.0
        self._last_publish: float | None = None
        self._snapshot: Snapshot | None = None
        self._server: WSGIServer | None = None
        self._thread: threading.Thread | None = None

    def on_tick(self, progress: LoopProgress, now: float) -> None:
        """Count the tick's lateness; publish a snapshot every :data:`PUBLISH_INTERVAL`."""
        self._buckets[bisect.bisect_left(LATENESS_BUCKETS, progress.lateness)] += 1
        self._lateness_sum += progress.lateness
        if self._last_publish is None or now - self._last_publish >= PUBLISH_INTERVAL:
            self.publish(progress, now)

    def on_stop(self, progress: LoopProgress, now: float) -> None:
        """The last counts, with the state ``stopping``."""
        self.publish(progress, now)

    def publish(self, progress: LoopProgress, now: float) -> None:
        """Copy ``progress`` into the snapshot the scrapes read."""
        core = progress.core
        messages = {
            m.name: MessageCounts(
                m.frames, m.accepted, m.crc_errors, m.counter_errors, m.timeouts, m.malformed,
                # On the core's time: the inputs were stamped on it, not on the wall's.
                core.inputs.state(m, progress.now)[0] is InputState.OK,
            )
            for m in core.inputs.messages.values()
        }
        cumulative, total = [], 0
        for n in self._buckets:
            total += n
            cumulative.append(total)
        self._snapshot = Snapshot(
            core.state,
            progress.scheduled,
            progress.ticks,
            core.overruns,
            progress.frames_received,
            progress.frames_sent,
            progress.send_errors,
            progress.receive_errors,
            progress.kernel_drops,
            progress.lateness,
            progress.max_lateness,
            tuple(cumulative),
            self._lateness_sum,
            messages,
            core.counts(),
            progress.bus_errors.counts(),
            {c: (e.status, e.pressure, e.std) for c, e in core.last_estimates.items()},
            frozenset(core.faults),
        )
        self._last_publish = now

    def describe(self) -> list[Metric]:
        """Nothing to check at registration (the names are fixed and unique)."""
        return []

    def collect(self) -> Iterator[Metric]:
        """The metrics of the latest snapshot (none before the first tick)."""
        s = self._snapshot
        if s is None:
            return
        yield InfoMetricFamily(f"{PREFIX}", "The gateway's bus and estimators.", value=self.info)
        yield from _loop_metrics(s)
        yield from _input_metrics(s)
        yield from _estimator_metrics(s)
        yield from _bus_error_metrics(s.bus_errors)

    def serve(self, host: str, port: int) -> int:
        """Serve ``/metrics`` on ``host:port`` (0: any free port) in a thread; the port bound.

        Raises
        ------
        MetricsError
            If the address cannot be bound.
        """
        registry = CollectorRegistry(auto_describe=True)
        registry.register(self)
        try:
            self._server, self._thread = start_http_server(port, host, registry)
        except OSError as err:
            raise MetricsError(f"--metrics {host}:{port}: cannot serve metrics there: {err}") from err
        bound = int(self._server.server_port)
        _log.info("Prometheus metrics on http://%s:%d/metrics", host, bound)
        return bound

    def close(self) -> None:
        """Stop the server and its thread."""
        if self._server is not None and self._thread is not None:
            self._server.shutdown()
            self._server.server_close()
            self._thread.join()
            self._server = self._thread = None


def _counter(name: str, doc: str, value: float) -> CounterMetricFamily:
    return CounterMetricFamily(f"{PREFIX}_{name}", doc, value=value)


def _gauge(name: str, doc: str, value: float) -> GaugeMetricFamily:
    return GaugeMetricFamily(f"{PREFIX}_{name}", doc, value=value)


def _loop_metrics(s: Snapshot) -> Iterator[Metric]:
    yield _gauge("state", "TCU_GatewayStatus.State: 0 starting, 1 running, 2 degraded, 3 stopping, 4 fault.",
                 int(s.state))
    yield _counter("ticks", "Loop ticks run.", s.ticks)
    yield _counter("scheduled_ticks", "Loop deadlines reached, run or skipped.", s.scheduled)
    yield _counter("overruns", "Loop ticks skipped because the loop was late (TCU_GatewayStatus.Overruns).",
                   s.overruns)
    yield _counter("frames_received", "Frames read from the bus.", s.frames_received)
    yield _counter("frames_sent", "Frames sent on the bus.", s.frames_sent)
    yield _counter("send_errors", "Sends that failed (interface down, transmit buffer full).", s.send_errors)
    yield _counter("receive_errors", "Reads from the bus that failed.", s.receive_errors)
    if s.kernel_drops is not None:
        yield _counter("kernel_drops", "Frames the kernel dropped from the full receive queue (SO_RXQ_OVFL).",
                       s.kernel_drops)
    yield _gauge("lateness_seconds", "Start of the last tick minus its deadline.", s.lateness)
    yield _gauge("max_lateness_seconds", "Largest tick lateness since the start.", s.max_lateness)
    bounds = [f"{b:g}" for b in LATENESS_BUCKETS] + ["+Inf"]
    yield HistogramMetricFamily(
        f"{PREFIX}_tick_lateness_seconds",
        "Start of each tick run minus its deadline.",
        buckets=list(zip(bounds, s.lateness_buckets, strict=True)),
        sum_value=s.lateness_sum,
    )


def _input_metrics(s: Snapshot) -> Iterator[Metric]:
    per_message = {
        "input_frames": ("Rig frames received.", "frames"),
        "input_accepted": ("Rig frames that passed every check.", "accepted"),
        "crc_errors": ("Frames whose E2E CRC failed (TCU_GatewayStatus.CrcErrors).", "crc_errors"),
        "counter_errors": ("Frames whose E2E counter was wrong (TCU_GatewayStatus.CounterErrors).",
                           "counter_errors"),
        "timeouts": ("Inputs that timed out (TCU_GatewayStatus.Timeouts).", "timeouts"),
        "malformed": ("Frames of a wrong length (TCU_GatewayHealth.Malformed).", "malformed"),
    }
    for name, (doc, attr) in per_message.items():
        family = CounterMetricFamily(f"{PREFIX}_{name}", doc, labels=["message"])
        for message, counts in s.messages.items():
            family.add_metric([message], getattr(counts, attr))
        yield family
    valid = GaugeMetricFamily(f"{PREFIX}_input_valid", "1 while the message's input is valid.",
                              labels=["message"])
    for message, counts in s.messages.items():
        valid.add_metric([message], int(counts.valid))
    yield valid
    i = s.counts.inputs
    others = {
        "unknown": i.unknown, "not_input": i.ignored, "error": i.error_frames,
        "remote": i.remote_frames, "fd": i.fd_frames,
    }
    family = CounterMetricFamily(f"{PREFIX}_other_frames", "Frames that are not rig inputs, by kind.",
                                 labels=["kind"])
    for kind, n in others.items():
        family.add_metric([kind], n)
    yield family


def _estimator_metrics(s: Snapshot) -> Iterator[Metric]:
    c = s.counts
    yield _counter("range_clamps", "Values clamped to their DBC range (TCU_GatewayHealth.RangeClamps).",
                   c.range_clamps)
    yield _counter("estimator_errors",
                   "Estimators that raised (with rejected_outputs: TCU_GatewayHealth.EstimatorErrors).",
                   c.estimator_errors)
    per_clutch = {
        "physical_clamps": ("Estimates clamped to the physical range (TCU_GatewayHealth.PhysicalClamps).",
                            "clamps"),
        "rejected_outputs": ("Non-finite estimates refused (in TCU_GatewayHealth.EstimatorErrors).",
                             "rejected_outputs"),
        "covariance_repairs": ("Covariances repaired (TCU_EstimatorHealth.CovarianceRepairs).",
                               "covariance_repairs"),
        "nis_rejections": ("PS4 samples gated out (TCU_EstimatorHealth.NisRejections).", "nis_rejections"),
        "nis_alarms": ("Model fallbacks on inconsistent PS4 (TCU_EstimatorHealth.NisAlarms).", "nis_alarms"),
        "reinits": ("Estimator re-initialisations (TCU_EstimatorHealth.Reinits).", "reinits"),
        "nonfinite_inputs": ("Steps with a non-finite input.", "nonfinite_inputs"),
        "kiss_points": ("Kiss points seen and taken in.", "kiss_points"),
        "estimator_steps": ("Estimator steps.", "steps"),
    }
    for name, (doc, attr) in per_clutch.items():
        family = CounterMetricFamily(f"{PREFIX}_{name}", doc, labels=["clutch"])
        for clutch, stats in c.clutches.items():
            family.add_metric([clutch], getattr(stats, attr))
        yield family
    status = GaugeMetricFamily(f"{PREFIX}_estimate_status",
                               "Status of the last estimate: 0 init, 1 ok, 2 degraded, 3 invalid.",
                               labels=["clutch"])
    pressure = GaugeMetricFamily(f"{PREFIX}_estimate_pascals", "The last clutch-pressure estimate.",
                                 labels=["clutch"])
    std = GaugeMetricFamily(f"{PREFIX}_estimate_std_pascals", "Standard deviation of the last estimate.",
                            labels=["clutch"])
    out = GaugeMetricFamily(f"{PREFIX}_estimator_out_of_service", "1 once the clutch's estimator has raised.",
                            labels=["clutch"])
    for clutch, (st, p, sd) in s.estimates.items():
        status.add_metric([clutch], int(st))
        pressure.add_metric([clutch], p)
        std.add_metric([clutch], sd)
        out.add_metric([clutch], int(clutch in s.out_of_service))
    yield from (status, pressure, std, out)


def _bus_error_metrics(b: BusErrorCounts) -> Iterator[Metric]:
    family = CounterMetricFamily(f"{PREFIX}_bus_error_frames", "Error frames received, by error class.",
                                 labels=["class"])
    for name in ERROR_CLASSES.values():
        family.add_metric([name], b.classes[name])
    yield family
    yield _counter("bus_off", "Times the CAN controller went bus-off.", b.bus_off)
    yield _counter("error_passive", "Times the CAN controller went error-passive.", b.error_passive)
    yield _counter("error_warning", "Times the CAN controller reached the error-warning limit.",
                   b.error_warning)
    state = GaugeMetricFamily(f"{PREFIX}_controller_state", "1 for the CAN controller's current state.",
                              labels=["state"])
    for st in ControllerState:
        state.add_metric([st.value], int(st is b.state))
    yield state
