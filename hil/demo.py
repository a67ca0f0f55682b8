"""The embedded default: rig emulator and gateway in one process on python-can's virtual bus.

``clutch-gateway demo`` runs this (through the ``clutch_gateway.demo`` entry point, so the
gateway package itself never imports the plant). One loop on absolute deadlines drives
both at the rig's 1 kHz tick: the rig's frames of tick k go out on one virtual bus, the
gateway drains its own bus, steps its estimators and answers, and a third bus taps
everything into a candump log. One loop rather than two threads: two spinning 1 kHz
threads would hand the GIL to each other only every switch interval (5 ms), which is
the lateness this demo is meant to show the gateway does not have.

All frames carry demo time (0 at the first tick), so the capture replays exactly: at the
end the capture is replayed through the same gateway configuration to write the report
and the plot, and the live estimates are compared with the replayed ones.

Faults (``--fault``, the grammar of docs/faults.md, and the scenario's own) disturb the
rig as in ``clutch-plant run``: a tick the loop skips is simulated but neither framed
nor faulted, so the counts the rig reports are the faults the gateway was sent.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

import can
import numpy as np
from cantools.database.can import Database

from dbc import load_database
from dbc.codec import MessageCodec
from gateway.config import load_config
from gateway.core import GatewayCore, GatewayCounts
from gateway.errors import ConfigError
from gateway.replay import ReplayResult, replay
from gateway.report import plot_replay, report_document, write_report
from plant.faults import FaultCount, FaultError, FaultInjector, check_within, parse_faults
from plant.frames import PA_PER_MPA, RigFramer
from plant.parameters import load_parameters
from plant.rig import TICK, Rig, RigBlock
from plant.scenario import load_scenario
from plant.sensors import CHANNEL_INDEX

#: Margin before a deadline below which the loop spins instead of sleeping, s.
SPIN = 2e-4


@dataclass(frozen=True)
class DemoSettings:
    """What the demo runs: a scenario on the rig, a gateway configuration, where to write."""

    duration: float = 10.0
    out_dir: Path = Path("demo-out")
    scenario: str = "shift-1-2"
    seed: int = 1
    mismatch: float = 0.05
    estimator: str | None = None
    print_period: float = 0.5
    #: Fault specifications (docs/faults.md), after the scenario's own.
    faults: tuple[str, ...] = ()


@dataclass(frozen=True)
class DemoResult:
    """Timing of the gateway's ticks, what was injected and counted, where the outputs went."""

    ticks: int
    overruns: int
    lateness: np.ndarray
    capture: Path
    report: Path
    plot: Path
    live_vs_replay: Mapping[str, float]
    faults: tuple[FaultCount, ...]
    counts: GatewayCounts
    replayed: ReplayResult

    def percentiles(self) -> tuple[float, float, float]:
        """(p50, p99, max) lateness of the gateway's ticks, s."""
        p50, p99 = np.percentile(self.lateness, [50, 99])
        return float(p50), float(p99), float(self.lateness.max())


def _discard(msg: can.Message) -> None:
    """What the rig does with the gateway's frames."""


def _drain(bus: can.BusABC, handle: Callable[[can.Message], object]) -> None:
    while (msg := bus.recv(timeout=0)) is not None:
        handle(msg)


def run_demo(
    settings: DemoSettings, out: TextIO | None = None, clock: Callable[[], float] = time.monotonic
) -> DemoResult:
    """Run the rig and the gateway together for ``settings.duration`` s of real time.

    Prints a table of true (PS3) and estimated clutch pressures every
    ``settings.print_period`` s to ``out`` (nothing when None), then writes
    ``demo.log`` (candump), ``report.json`` and ``plot.png`` into ``settings.out_dir``.
    """
    db = load_database()
    scenario = load_scenario(settings.scenario)
    specs = scenario.faults + parse_faults(settings.faults)
    check_within(specs, settings.duration)
    faults = FaultInjector(specs, db, seed=settings.seed)
    rig = Rig(scenario, load_parameters(), seed=settings.seed, mismatch=settings.mismatch, faults=faults)
    framer = RigFramer(db, channel="vcan0")

    def frames_of(block: RigBlock) -> list[can.Message]:
        msgs = framer.frames(block.ticks, block.measured, block.times)
        return faults.on_frames(msgs, origin=0.0, horizon=float(block.times[-1]) + TICK)

    config = load_config({"estimator": settings.estimator, "rate_hz": 1.0 / TICK}, {}, None)
    core = GatewayCore(db, config, channel="vcan0")
    settings.out_dir.mkdir(parents=True, exist_ok=True)
    capture = settings.out_dir / "demo.log"
    channel = f"clutch-demo-{os.getpid()}"
    # preserve_timestamps: the frames keep demo time instead of the wall clock's.
    rig_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    gw_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    tap = can.Bus(interface="virtual", channel=channel)
    writer = can.Logger(str(capture))
    n_total = round(settings.duration / TICK)
    lateness = np.empty(n_total)
    n_late = overruns = 0
    every_print = max(1, round(settings.print_period / TICK))
    ps3 = (CHANNEL_INDEX["ps3_a"], CHANNEL_INDEX["ps3_b"])
    if out is not None:
        print(
            f"{'t s':>6s} | {'PS3 A':>6s} {'est A':>6s} | {'PS3 B':>6s} {'est B':>6s} | MPa, "
            f"estimators {dict(config.estimators)}",
            file=out,
        )
    try:
        block = rig.run(1)
        pending = frames_of(block)
        t0 = clock() + 10 * TICK
        k = 0
        while k < n_total:
            deadline = t0 + k * TICK
            remaining = deadline - clock()
            if remaining > SPIN:
                time.sleep(remaining - SPIN)
            while clock() < deadline:
                pass
            lateness[n_late] = clock() - deadline
            n_late += 1
            now = k * TICK
            for msg in pending:
                rig_bus.send(msg)
            while (received := gw_bus.recv(timeout=0)) is not None:
                core.on_frame(received, now)
            for msg in core.tick(now):
                gw_bus.send(msg)
            _drain(tap, writer.on_message_received)
            # The rig does not read the gateway's frames, but its bus queues them: left
            # there, they would grow its memory by 30 MB a minute.
            _drain(rig_bus, _discard)
            if out is not None and k % every_print == 0:
                est = core.last_estimates
                truth = block.measured[0]
                print(
                    f"{now:6.2f} | {truth[ps3[0]] / PA_PER_MPA:6.3f} {est['A'].pressure / PA_PER_MPA:6.3f} | "
                    f"{truth[ps3[1]] / PA_PER_MPA:6.3f} {est['B'].pressure / PA_PER_MPA:6.3f} | "
                    f"{est['A'].status.name.lower()}/{est['B'].status.name.lower()}",
                    file=out,
                    flush=True,
                )
            # Ticks whose deadline has passed are simulated but neither sent nor estimated.
            next_k = min(max(k + 1, int((clock() - t0) / TICK) + 1), n_total)
            if next_k > k + 1:
                rig.run(next_k - k - 1)
                core.count_overruns(next_k - k - 1)
                overruns += next_k - k - 1
            k = next_k
            if k < n_total:
                block = rig.run(1)
                pending = frames_of(block)
        _drain(tap, writer.on_message_received)
    finally:
        writer.stop()
        for bus in (rig_bus, gw_bus, tap):
            bus.shutdown()
    result = replay(capture, None, config)
    report = settings.out_dir / "report.json"
    plot = settings.out_dir / "plot.png"
    write_report(report, report_document({"demo": result}, scenario.phases))
    plot_replay(plot, result)
    return DemoResult(
        n_total, overruns, lateness[:n_late], capture, report, plot, _live_vs_replay(db, capture, result),
        faults.counts(), core.counts(), result,
    )


def _live_vs_replay(db: Database, capture: Path, result: ReplayResult) -> dict[str, float]:
    """Largest |live - replayed| estimate per clutch, MPa, over the ticks both have.

    Live and replayed ticks are paired by tick index: the replay's ticks run from the
    first frame of the capture, a fraction of a tick after the live ones, so the two see
    their inputs up to a tick apart and agree only to within what the pressure does in
    a millisecond.
    """
    live: dict[str, dict[int, float]] = {c: {} for c in result.series}
    codecs = {c: MessageCodec(db.get_message_by_name(f"TCU_Estimate{c}")) for c in live}
    ids = {codec.frame_id: (c, codec) for c, codec in codecs.items()}
    with can.LogReader(str(capture)) as reader:
        for msg in reader:
            if msg.arbitration_id not in ids:
                continue
            clutch, codec = ids[msg.arbitration_id]
            values = dict(zip(codec.signal_names, codec.decode_one(msg.data), strict=True))
            if values["Status"] in (1, 2):  # ok or degraded: a value
                live[clutch][round(msg.timestamp / TICK)] = values["ClutchPressure"]
    out = {}
    for clutch, series in result.series.items():
        diffs = [
            abs(live[clutch][k] - p / PA_PER_MPA)
            for k, p in zip(np.round(series.time / TICK).astype(int), series.pressure, strict=True)
            if np.isfinite(p) and int(k) in live[clutch]
        ]
        out[clutch] = max(diffs) if diffs else float("nan")
    return out


def demo_command(
    *,
    duration: float,
    out_dir: Path,
    scenario: str,
    estimator: str | None,
    seed: int,
    mismatch: float,
    faults: Sequence[str] = (),
) -> int:
    """``clutch-gateway demo``: run, print the table and a summary; return the exit status."""
    import sys

    settings = DemoSettings(
        duration=duration,
        out_dir=out_dir,
        scenario=scenario,
        seed=seed,
        mismatch=mismatch,
        estimator=estimator,
        faults=tuple(faults),
    )
    try:
        result = run_demo(settings, out=sys.stdout)
    except FaultError as err:
        raise ConfigError(str(err)) from err
    p50, p99, worst = result.percentiles()
    print(
        f"gateway loop: {result.ticks} ticks, lateness p50 {p50 * 1e6:.0f} us, p99 {p99 * 1e6:.0f} us, "
        f"max {worst * 1e6:.0f} us; overruns {result.overruns}"
    )
    agree = ", ".join(f"{c} {d:.4f}" for c, d in result.live_vs_replay.items())
    print(f"live vs replayed estimates, largest difference (MPa): {agree}")
    for count in result.faults:
        print(f"fault {count}")
    print(f"capture -> {result.capture}; report -> {result.report}; plot -> {result.plot}")
    return 0
