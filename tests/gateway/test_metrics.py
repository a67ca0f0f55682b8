"""Prometheus metrics: every count of the health frames, scraped over loopback HTTP."""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
import urllib.request
import uuid
from typing import cast

import can
import cantools
import pytest
from prometheus_client.parser import text_string_to_metric_families

from clutch_gateway.gateway.cli import main
from clutch_gateway.gateway.config import GatewayConfig
from clutch_gateway.gateway.core import GatewayCore
from clutch_gateway.gateway.live import run_gateway
from clutch_gateway.gateway.metrics import MetricsError, MetricsExporter

from ..fake_clock import FakeClock
from .conftest import EchoPS4, RigFrames, corrupted

RATE = 1000.0
PERIOD = 1.0 / RATE


def scrape(port: int) -> dict[tuple[str, tuple[tuple[str, str], ...]], float]:
    """Every sample of ``/metrics``: (name, sorted labels) -> value."""
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=30) as reply:
        text = reply.read().decode()
    return {
        (s.name, tuple(sorted(s.labels.items()))): s.value
        for family in text_string_to_metric_families(text)
        for s in family.samples
    }


class RigBus:
    """A rig tick's frames on every drain, a bad CRC on tick 100, a short frame on tick 200,
    a bus-off error frame on tick 300; tick 400 takes 3.5 periods; stops at ``ticks``."""

    def __init__(self, clock: FakeClock, stop: threading.Event, rig: RigFrames, ticks: int) -> None:
        self.clock, self.stop, self.rig, self.ticks = clock, stop, rig, ticks
        self.n = 0
        self.queue: list[can.Message] = []
        self._drained = False

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if not self.queue:
            if self._drained:
                self._drained = False
                return None
            self.n += 1
            frames = self.rig.tick(self.n, self.clock.t)
            if self.n == 100:
                frames[0] = corrupted(frames[0])
            if self.n == 200:
                frames[1] = can.Message(arbitration_id=frames[1].arbitration_id, is_extended_id=False,
                                        data=bytes(frames[1].data[:6]))
            if self.n == 300:
                frames.append(can.Message(arbitration_id=0x040, is_error_frame=True, data=bytes(8)))
            if self.n == 400:
                self.clock.t += 3.5 * PERIOD
            if self.n == self.ticks:
                self.stop.set()
            self.queue = frames
        msg = self.queue.pop(0)
        self._drained = not self.queue
        return msg

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        pass


def test_every_count_is_exported_and_matches_the_summary(
    db: cantools.database.can.Database, rig: RigFrames
) -> None:
    cfg = GatewayConfig(rate_hz=RATE)
    core = GatewayCore(db, cfg, estimator_instances={c: EchoPS4(c, RATE, cfg) for c in "AB"}, channel="vcan0")
    exporter = MetricsExporter({"interface": "virtual", "channel": "vcan0", "estimators": "A=echo,B=echo"})
    port = exporter.serve("127.0.0.1", 0)
    try:
        clock, stop = FakeClock(), threading.Event()
        summary = run_gateway(core, cast(can.BusABC, RigBus(clock, stop, rig, 1000)), stop=stop, clock=clock,
                           sleep=clock.sleep, spin=0.0, observers=[exporter])
        m = scrape(port)
    finally:
        exporter.close()
    c = summary.counts

    def total(name: str) -> float:
        return sum(v for (n, _), v in m.items() if n == name)

    assert m[("clutch_gateway_info", (("channel", "vcan0"), ("estimators", "A=echo,B=echo"),
                                      ("interface", "virtual")))] == 1
    assert m[("clutch_gateway_ticks_total", ())] == summary.ticks
    assert m[("clutch_gateway_overruns_total", ())] == summary.overruns == 2
    assert m[("clutch_gateway_scheduled_ticks_total", ())] == summary.ticks + summary.overruns
    assert m[("clutch_gateway_frames_received_total", ())] == summary.frames_received
    assert m[("clutch_gateway_frames_sent_total", ())] == summary.frames_sent
    assert m[("clutch_gateway_state", ())] == 3  # stopping: the last snapshot is the stop's
    # TCU_GatewayStatus and TCU_GatewayHealth, per message and in total.
    assert m[("clutch_gateway_crc_errors_total", (("message", "RIG_Solenoid"),))] == 1
    assert total("clutch_gateway_crc_errors_total") == c.inputs.crc_errors == 1
    assert m[("clutch_gateway_malformed_total", (("message", "RIG_PressuresA"),))] == 1
    assert total("clutch_gateway_malformed_total") == c.inputs.malformed == 1
    assert total("clutch_gateway_counter_errors_total") == c.inputs.counter_errors == 2
    assert total("clutch_gateway_timeouts_total") == c.inputs.timeouts
    for name, value in {
        "range_clamps": c.range_clamps, "estimator_errors": c.estimator_errors,
        "physical_clamps": c.physical_clamps, "rejected_outputs": c.rejected_outputs,
        "covariance_repairs": c.covariance_repairs, "nis_rejections": c.nis_rejections,
        "nis_alarms": c.nis_alarms, "reinits": c.reinits,
    }.items():
        assert total(f"clutch_gateway_{name}_total") == value, name
    steps = {k[1]: v for k, v in m.items() if k[0] == "clutch_gateway_estimator_steps_total"}
    # The two overruns are run late (their frames unsent): the estimators step on them too.
    stepped = summary.ticks + summary.ran_late
    assert summary.ran_late == 2
    assert steps == {(("clutch", "A"),): stepped, (("clutch", "B"),): stepped}
    assert m[("clutch_gateway_other_frames_total", (("kind", "error"),))] == c.inputs.error_frames == 1
    assert m[("clutch_gateway_bus_error_frames_total", (("class", "bus-off"),))] == 1
    assert m[("clutch_gateway_bus_off_total", ())] == 1
    assert m[("clutch_gateway_controller_state", (("state", "bus-off"),))] == 1
    # The lateness histogram counts every tick run; the one after the stall is half a period late.
    assert m[("clutch_gateway_tick_lateness_seconds_count", ())] == summary.ticks
    assert m[("clutch_gateway_tick_lateness_seconds_bucket", (("le", "0.0025"),))] == summary.ticks
    assert m[("clutch_gateway_tick_lateness_seconds_bucket", (("le", "0.00025"),))] == summary.ticks - 1
    assert m[("clutch_gateway_max_lateness_seconds", ())] == pytest.approx(summary.max_lateness)
    assert m[("clutch_gateway_estimate_pascals", (("clutch", "A"),))] == pytest.approx(0.8e6)
    assert m[("clutch_gateway_estimate_status", (("clutch", "A"),))] == 1
    # The rig's frames came every tick to the end: every input valid at the last tick,
    # though the fake clock's wall time (from 50 s) is far from the loop's.
    for message in ("RIG_Solenoid", "RIG_PressuresA", "RIG_PressuresB", "RIG_Speeds"):
        assert m[("clutch_gateway_input_valid", (("message", message),))] == 1, message


def test_nothing_is_exported_before_the_first_tick_and_a_taken_port_is_an_error() -> None:
    exporter = MetricsExporter({"interface": "virtual", "channel": "x", "estimators": "ukf"})
    port = exporter.serve("127.0.0.1", 0)
    try:
        assert scrape(port) == {}
        other = MetricsExporter({})
        with pytest.raises(MetricsError, match=rf"--metrics 127.0.0.1:{port}: cannot serve metrics there"):
            other.serve("127.0.0.1", port)
    finally:
        exporter.close()


def test_cli_run_serves_metrics_while_it_runs(
    echo: str, caplog: pytest.LogCaptureFixture, capsys: pytest.CaptureFixture[str]
) -> None:
    caplog.set_level("INFO", logger="clutch_gateway.gateway.metrics")
    channel = f"gw-metrics-{uuid.uuid4().hex}"
    scraped: dict[tuple[str, tuple[tuple[str, str], ...]], float] = {}

    def watch() -> None:
        for _ in range(3000):
            lines = [r.getMessage() for r in caplog.records if r.name == "clutch_gateway.gateway.metrics"]
            if lines:
                port = int(lines[0].rsplit(":", 1)[1].split("/")[0])
                for _ in range(3000):
                    scraped.update(scrape(port))
                    if scraped.get(("clutch_gateway_ticks_total", ()), 0) > 0:
                        break
                    time.sleep(0.01)
                break
            time.sleep(0.01)
        os.kill(os.getpid(), signal.SIGTERM)

    watcher = threading.Thread(target=watch)
    watcher.start()
    try:
        code = main(["run", "--interface", "virtual", "--channel", channel, "--estimator", "echo",
                     "--metrics", "127.0.0.1:0"])
    finally:
        watcher.join(timeout=60)
    assert code == 0 and not watcher.is_alive()
    assert scraped[("clutch_gateway_ticks_total", ())] > 0
    assert scraped[("clutch_gateway_info", (("channel", channel), ("estimators", "A=echo,B=echo"),
                                            ("interface", "virtual")))] == 1


@pytest.mark.parametrize("address", ["9108", "127.0.0.1", "127.0.0.1:port", ":9108", "host:70000"])
def test_a_malformed_metrics_address_is_a_usage_error(
    address: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["run", "--interface", "virtual", "--channel", "x", "--metrics", address])
    assert exit_info.value.code == 2
    assert "expected HOST:PORT" in capsys.readouterr().err


def test_metrics_without_the_client_is_one_error_line_naming_the_extra(
    echo: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(sys.modules, "prometheus_client", None)
    monkeypatch.delitem(sys.modules, "clutch_gateway.gateway.metrics", raising=False)
    channel = f"gw-{uuid.uuid4().hex}"
    code = main(["run", "--interface", "virtual", "--channel", channel, "--estimator", "echo",
                 "--metrics", "127.0.0.1:0"])
    assert code == 1
    err = capsys.readouterr().err
    assert err == "error: --metrics needs prometheus-client: pip install 'clutch-gateway[metrics]'\n"
