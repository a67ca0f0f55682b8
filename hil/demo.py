"""The embedded default: rig emulator and gateway in one process, frames handed over in memory.

``clutch-gateway demo`` runs this (through the ``clutch_gateway.demo`` entry point, so the
gateway package itself never imports the plant). One loop on absolute deadlines drives
both at the rig's 1 kHz tick: at each deadline the gateway takes what the rig sent before
it, steps its estimators and answers, then the rig's frames of that tick go out; the loop
writes every frame it sends into a candump log, in time order. One loop rather than two
threads: two spinning 1 kHz threads would hand the GIL to each other only every switch
interval (5 ms), which is the lateness this demo is meant to show the gateway does not
have.

The frames are the ones a bus would carry (encoded, E2E sealed, stamped), handed from
sender to receiver as they are sent, in send order, with no bus object between them. A
python-can ``virtual`` bus did that here before, at a cost the 1 kHz tick could not carry:
it deep-copies every frame for each receiver and passes it through a locked queue, about
30 us a frame, 150 us of each tick for the rig's and the gateway's frames (measured with
``benchmarks/bench_demo.py``, docs/performance.md). Its channel was private to this process,
so no tool could listen to it anyway; the capture is what to inspect, and SocketCAN
(``clutch-plant run`` and ``clutch-gateway run`` on vcan0) is where the two meet on a bus.

All frames carry demo time (0 at the first tick), so the capture replays exactly: at the
end the capture is replayed through the same gateway configuration to write the report
and the plot, and the live estimates are compared with the replayed ones.

Faults (``--fault``, the grammar of docs/faults.md, and the scenario's own) disturb the
rig as in ``clutch-plant run``: a tick the loop skips is simulated but neither framed
nor faulted, so the counts the rig reports are the faults the gateway was sent.

Closed loop (``--control TRAJECTORY``): the gateway's controller tracks the trajectory on
its estimates and sends ``TCU_SolenoidCommand`` each tick; the rig applies the commanded
currents (:class:`~clutch_gateway.plant.command_input.CommandInput`: E2E, staleness, safe
state), draining its bus before each tick it simulates, the scenario giving the other
inputs (default scenario ``step``: gear 0, output held by the brake). The replay of the
capture runs the same controller on the same estimates, so it gives the live commands
again; the report's ``control`` section has the tracking figures
(:mod:`clutch_gateway.gateway.control.metrics`).

The live table keeps its schedule whatever the loop does: one row per print period of
demo time, for the first tick that ran in it, with the status and source that tick's
``TCU_EstimateA/B`` carried; a row whose whole period was skipped says so.

A tick whose deadline the loop missed is skipped as the plant skips its own: the rig
simulates it without sending its frames, and the gateway runs it late, at its own time
on the frames sent before its deadline, without sending its frames either
(:class:`~clutch_gateway.dbc.ticker.LateTicks`; a stall longer than
:data:`~clutch_gateway.dbc.ticker.MAX_LATE_TICKS` ticks, or the one after a stall whose
late ticks cost over half a period each, is passed over without running). The replay of the capture,
which ticks every period, then runs the same core on the same inputs and gives the live
estimates again. ``report.json`` gives both, the replay's counts per status (``runs``)
and the estimates the live gateway sent (``live``).
"""

from __future__ import annotations

import dataclasses
import gc
import logging
import math
import os
import signal
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any, TextIO

import can
import numpy as np
from cantools.database.can import Database

from clutch_gateway.calib.parameters import ParameterError, check_mismatch
from clutch_gateway.dbc import load_database
from clutch_gateway.dbc.candump import CandumpWriter
from clutch_gateway.dbc.codec import MessageCodec
from clutch_gateway.dbc.ticker import DEFAULT_SPIN, LatenessRecord, LateTicks, Ticker
from clutch_gateway.dbc.units import PA_PER_MPA
from clutch_gateway.gateway.config import GatewayConfig, load_config
from clutch_gateway.gateway.control.controller import COMMAND_MESSAGE, ControlHistory, build_controller
from clutch_gateway.gateway.control.figure import plot_tracking
from clutch_gateway.gateway.control.metrics import summary_lines, tracking_metrics
from clutch_gateway.gateway.control.trajectory import load_trajectory
from clutch_gateway.gateway.core import GatewayCore, GatewayCounts
from clutch_gateway.gateway.errors import ConfigError
from clutch_gateway.gateway.estimators.base import Estimate, Status
from clutch_gateway.gateway.replay import ReplayResult, replay
from clutch_gateway.gateway.report import plot_replay, report_document, write_report
from clutch_gateway.plant.command_input import CommandCounts, CommandInput
from clutch_gateway.plant.effects import (
    ALL_EFFECTS,
    NOMINAL,
    DrivingCondition,
    describe_effects,
    resolve_condition,
    resolve_effects,
)
from clutch_gateway.plant.errors import PlantError, SimulationError
from clutch_gateway.plant.fault_grammar import check_within, parse_faults
from clutch_gateway.plant.fault_injector import FaultCount, FaultInjector
from clutch_gateway.plant.frames import RigFramer
from clutch_gateway.plant.parameters import load_parameter_sets
from clutch_gateway.plant.realtime import frames_to_send
from clutch_gateway.plant.rig import TICK, Rig, RigBlock
from clutch_gateway.plant.scenario import Scenario, load_scenario
from clutch_gateway.plant.sensors import CHANNEL_INDEX

#: Margin before a deadline below which the loop spins instead of sleeping, s.
SPIN = DEFAULT_SPIN
#: Longest run accepted, s: the lateness record is preallocated, 8 bytes a tick.
MAX_DURATION = 86400.0
#: Fraction of skipped ticks above which the summary warns.
OVERRUN_WARNING = 0.01
CAPTURE, REPORT, PLOT = "demo.log", "report.json", "plot.png"
#: Ticks of the throwaway rig and gateway of :meth:`Demo.warm_up`.
WARM_UP_TICKS = 60

log = logging.getLogger(__name__)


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
    #: The rig's effects (docs/rig-realism.md): all by default, ``IDEAL`` none.
    effects: frozenset[str] = ALL_EFFECTS
    #: The driving condition; None: the scenario's.
    condition: DrivingCondition | None = None
    #: Trajectory of the closed loop (``--control``); None: open loop, the scenario's currents.
    control: str | None = None
    #: Closed loop: where the tracking figure goes (``--plot``, Fig. 12); None: not drawn.
    tracking_plot: Path | None = None


class DemoInterrupted(Exception):  # noqa: N818 (an interruption, not an error)
    """The demo was stopped before its end; the outputs written so far are kept, closed.

    Attributes
    ----------
    at : float
        Demo time of the last tick that ran, s.
    duration : float
        Demo time the run was to last, s.
    stage : str
        ``"live"`` (during the loop) or ``"report"`` (writing the report and the plot).
    kept : tuple of Path
        The outputs that were written completely and kept.
    """

    def __init__(self, at: float, duration: float, stage: str, kept: tuple[Path, ...]) -> None:
        self.at = at
        self.duration = duration
        self.stage = stage
        self.kept = kept
        super().__init__(self.line())

    def line(self) -> str:
        """The one line a user sees, naming where it stopped and what was kept."""
        kept = ", ".join(str(p) for p in self.kept)
        if self.stage == "live":
            return (
                f"interrupted at demo time {self.at:.3f} s of {self.duration:g} s; kept (closed, readable): "
                f"{kept}; {REPORT} and {PLOT} not written"
            )
        return (
            f"interrupted while writing the report and plot, after the whole live run ({self.duration:g} s); "
            f"kept: {kept}"
        )


@dataclass(frozen=True)
class LiveRun:
    """What the live loop did: its ticks, its lateness, what it sent and counted."""

    ticks: int
    overruns: int
    lateness: LatenessRecord
    capture: Path
    counts: GatewayCounts
    faults: tuple[FaultCount, ...]
    #: How long each tick that ran took, from its start to the next wait, s.
    busy: LatenessRecord
    #: Skipped ticks the gateway still ran late, sending nothing (:class:`LateTicks`).
    ran_late: int = 0
    #: The rig's command receiver's counts (closed loop only).
    commands: CommandCounts | None = None


@dataclass(frozen=True)
class DemoResult:
    """Timing of the gateway's ticks, what was injected and counted, where the outputs went."""

    ticks: int
    overruns: int
    lateness: LatenessRecord
    capture: Path
    report: Path
    plot: Path
    live_vs_replay: Mapping[str, float]
    faults: tuple[FaultCount, ...]
    counts: GatewayCounts
    replayed: ReplayResult
    #: Clutch -> status name -> estimates the live gateway sent with it.
    live_statuses: Mapping[str, Mapping[str, int]]
    #: How long each tick that ran took, from its start to the next wait, s.
    busy: LatenessRecord
    #: Skipped ticks the gateway still ran late, sending nothing (:class:`LateTicks`).
    ran_late: int = 0
    #: Closed loop: clutch -> tracking figures (:func:`tracking_metrics`); None in open loop.
    control: Mapping[str, Any] | None = None
    #: Closed loop: the rig's command receiver's counts.
    commands: CommandCounts | None = None
    #: Closed loop: largest |live - replayed| commanded current per clutch, A.
    live_vs_replay_commands: Mapping[str, float] | None = None
    #: Closed loop: the tracking figure, if one was asked for (``--plot``).
    tracking_plot: Path | None = None

    def percentiles(self) -> tuple[float, float, float]:
        """(p50, p99, max) lateness of the gateway's ticks, s."""
        return self.lateness.percentiles()

    @property
    def overrun_fraction(self) -> float:
        """Skipped ticks as a fraction of the ticks of the run."""
        return self.overruns / self.ticks


class RowSchedule:
    """Which rows of the live table are due when a tick runs: one per ``every`` ticks.

    Row ``r`` stands for the ticks ``[r * every, (r + 1) * every)``. When tick ``k`` runs,
    every row whose period started at or before ``k`` is due: the one whose period holds
    ``k`` shows tick ``k`` (the first tick that ran in it), the earlier ones were skipped
    entirely and say so. Rows thus come at their schedule, however many ticks were late.
    """

    def __init__(self, every: int) -> None:
        self.every = every
        self._next = 0

    def due(self, k: int) -> Iterator[tuple[int, bool]]:
        """(first tick of the row, whether tick ``k`` is shown in it) for each row due at ``k``."""
        while self._next <= k:
            start = self._next
            self._next += self.every
            yield start, k < self._next

    def remaining(self, n_ticks: int) -> Iterator[int]:
        """First tick of each row of a run of ``n_ticks`` not yet due: none of its ticks ran."""
        while self._next < n_ticks:
            yield self._next
            self._next += self.every


def table_header(clutches: Sequence[str], estimators: Mapping[str, str]) -> str:
    """Header of the live table (pressures in MPa)."""
    cols = " | ".join(f"{'PS3 ' + c:>6s} {'est ' + c:>6s} {'status':8s} {'source':6s}" for c in clutches)
    chosen = ", ".join(f"{c}={estimators[c]}" for c in clutches)
    return f"{'t s':>7s} | {cols} | skipped   (MPa; estimators {chosen})"


def format_row(
    now: float, truth: Mapping[str, float], estimates: Mapping[str, Estimate], skipped: int
) -> str:
    """One row of the live table: a tick that ran.

    Parameters
    ----------
    now : float
        Demo time of the tick, s.
    truth : mapping
        Clutch -> PS3 (the rig's clutch pressure), Pa.
    estimates : mapping
        Clutch -> the estimate the gateway sent for it at this tick (its latest, for an
        estimator slower than the loop): the status and source of ``TCU_EstimateA/B``.
    skipped : int
        Ticks skipped since the previous row.
    """
    cols = []
    for c, est in estimates.items():
        value = f"{est.pressure / PA_PER_MPA:6.3f}" if math.isfinite(est.pressure) else f"{'-':>6s}"
        cols.append(
            f"{truth[c] / PA_PER_MPA:6.3f} {value} {est.status.name.lower():8s} {est.source.name.lower():6s}"
        )
    return f"{now:7.3f} | {' | '.join(cols)} | {skipped:7d}"


def format_skipped_row(start: float) -> str:
    """The row of a print period none of whose ticks ran (demo time ``start``, s)."""
    return f"{start:7.3f} | no tick ran in this row's period: the loop was late, nothing was sent"


def _check_out_dir(out_dir: Path) -> None:
    """Raise :class:`ConfigError` unless ``out_dir`` is a writable directory or can be made one."""
    if out_dir.exists():
        if not out_dir.is_dir():
            raise ConfigError(f"--out {out_dir}: exists and is not a directory")
        if not os.access(out_dir, os.W_OK | os.X_OK):
            raise ConfigError(f"--out {out_dir}: directory is not writable")
        for name in (CAPTURE, REPORT, PLOT):
            if (out_dir / name).is_dir():
                raise ConfigError(f"--out {out_dir}: {name} there is a directory")
        return
    parent = out_dir.absolute().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigError(f"--out {out_dir}: cannot be created ({parent} is not a writable directory)")


def _check_settings(s: DemoSettings) -> None:
    if not (math.isfinite(s.duration) and TICK <= s.duration <= MAX_DURATION):
        raise ConfigError(
            f"--duration must be a number of seconds from {TICK:g} (one tick) to {MAX_DURATION:g}, "
            f"got {s.duration!r}"
        )
    if not (math.isfinite(s.print_period) and s.print_period > 0):
        raise ConfigError(f"print period must be a number of seconds > 0, got {s.print_period!r}")
    if s.seed < 0:
        raise ConfigError(f"--seed must be >= 0, got {s.seed}")
    try:
        check_mismatch(s.mismatch)
    except ParameterError as err:
        raise ConfigError(f"--mismatch: {err}") from err
    _check_out_dir(s.out_dir)
    if s.tracking_plot is not None and s.control is None:
        raise ConfigError(f"--plot {s.tracking_plot}: the tracking figure needs --control TRAJECTORY")


class Demo:
    """One demo run, validated and set up on construction; nothing is written until :meth:`run_live`.

    Raises
    ------
    ConfigError
        On construction, for a duration, seed, mismatch, scenario, estimator, fault or
        output directory that cannot be used, naming it.
    """

    def __init__(self, settings: DemoSettings) -> None:
        _check_settings(settings)
        self.settings = settings
        self.db = load_database()
        self.config: GatewayConfig = load_config(
            {"estimator": settings.estimator, "rate_hz": 1.0 / TICK, "control": settings.control}, {}, None
        )
        try:
            self.scenario: Scenario = load_scenario(settings.scenario)
            specs = self.scenario.faults + parse_faults(settings.faults)
            check_within(specs, settings.duration)
            self.faults = FaultInjector(specs, self.db, seed=settings.seed)
            self.rig = Rig(
                self.scenario,
                load_parameter_sets(),
                seed=settings.seed,
                mismatch=settings.mismatch,
                faults=self.faults,
                effects=settings.effects,
                condition=settings.condition,
            )
        except (ParameterError, PlantError) as err:
            raise ConfigError(str(err)) from err
        self.capture = settings.out_dir / CAPTURE
        self.report = settings.out_dir / REPORT
        self.plot = settings.out_dir / PLOT

    def warm_up(self, ticks: int = WARM_UP_TICKS) -> None:
        """Run a throwaway rig and gateway of these settings for ``ticks`` ticks, off the clock.

        Every compiled function the loop calls is then loaded from numba's cache (or
        compiled, on a first run), which would otherwise happen at the loop's first
        deadlines and skip a second or more of them. The run's own rig and faults are
        left untouched.
        """
        s = self.settings
        rig = Rig(
            self.scenario,
            load_parameter_sets(),
            seed=s.seed,
            mismatch=s.mismatch,
            effects=s.effects,
            condition=s.condition,
        )
        framer = RigFramer(self.db, channel="vcan0")
        core = GatewayCore(self.db, self.config, channel="vcan0")
        pending: list[can.Message] = []
        for k in range(ticks):
            # In the loop's order: the frames the rig sent before this tick, then the tick.
            for msg in pending:
                core.on_frame(msg, msg.timestamp)
            core.tick(k * TICK)
            pending = frames_to_send(framer, None, rig.run(1))

    def title(self, skipped: float) -> str:
        """The plot's title: what ran, and how much of it the loop skipped (fraction)."""
        s = self.settings
        chosen = ", ".join(f"{c}={e}" for c, e in self.config.estimators.items())
        faults = f"; faults {', '.join(s.faults)}" if s.faults else ""
        rig = "" if self.rig.effects == ALL_EFFECTS else f"; {describe_effects(self.rig.effects)}"
        if self.rig.condition != NOMINAL:
            rig += f"; {self.rig.condition.describe()}"
        if s.control is not None:
            rig += f"; closed loop on {s.control}"
        return (
            f"demo: scenario {self.scenario.name}, seed {s.seed}, mismatch {s.mismatch:g}, "
            f"estimators {chosen}{faults}{rig}\nlive loop skipped {100 * skipped:.1f} % of its ticks "
            "(no frames sent then, by the rig or the gateway)"
        )

    def tracking_title(self, skipped: float) -> str:
        """The tracking figure's title: trajectory, rig and estimators."""
        s = self.settings
        chosen = ", ".join(f"{c}={e}" for c, e in self.config.estimators.items())
        rig = "default rig" if self.rig.effects == ALL_EFFECTS else describe_effects(self.rig.effects)
        return (
            f"closed loop (UKF paper, Fig. 12): {s.control} on scenario {self.scenario.name}, {rig}, seed "
            f"{s.seed}, mismatch {s.mismatch:g}, estimators {chosen}; live loop skipped "
            f"{100 * skipped:.1f} % of its ticks"
        )

    def run_live(
        self,
        out: TextIO | None = None,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        stop: threading.Event | None = None,
        on_block: Callable[[RigBlock], object] | None = None,
    ) -> LiveRun:
        """Run the rig and the gateway together for ``settings.duration`` s on ``clock``.

        Prints the live table to ``out`` (nothing when None) and writes the capture. When
        ``stop`` is set the loop ends after the tick it is in, closes the capture and raises
        :class:`DemoInterrupted`. Outputs of an earlier run in the same directory are
        removed first, so that a capture never sits next to another run's report.
        ``on_block`` is called with every block of ticks the rig simulates, in order, right
        after it (one tick, or the ticks of a stall): what the benchmarks read of the rig's
        truth (``self.rig``) that is not on the bus.
        """
        settings, rig, faults = self.settings, self.rig, self.faults
        framer = RigFramer(self.db, channel="vcan0")
        core = GatewayCore(self.db, self.config, channel="vcan0")
        # Closed loop: the rig applies the gateway's commands (HIL), otherwise its scenario's.
        command = CommandInput(self.db) if self.config.control is not None else None
        clutches = list(core.estimators)
        ps3 = {c: CHANNEL_INDEX[f"ps3_{c.lower()}"] for c in clutches}
        try:
            settings.out_dir.mkdir(parents=True, exist_ok=True)
            for stale in (self.report, self.plot):
                stale.unlink(missing_ok=True)
        except OSError as err:
            raise ConfigError(f"--out {settings.out_dir}: {err}") from err
        # The rig's frames sent and not yet taken by the gateway (module docstring).
        to_gateway: list[can.Message] = []
        # python-can's candump writer, byte for byte, formatting into blocks written together.
        writer = CandumpWriter(self.capture)
        record = writer.on_message_received

        n_total = round(settings.duration / TICK)
        ticker = Ticker(TICK, clock, sleep, spin=SPIN, start_delay=10 * TICK, ticks=n_total, stop=stop)
        skipped_since_row = 0
        rows = RowSchedule(max(1, round(settings.print_period / TICK)))
        if out is not None:
            print(table_header(clutches, self.config.estimators), file=out, flush=True)
        last_now = 0.0
        late_ticks = LateTicks(TICK, clock)

        def run_late(j: int) -> None:
            # A tick whose deadline the loop missed, at its own time, its frames unsent. It
            # sees what was sent before its deadline, as it would have on time: the rig
            # sends nothing in a stall, the first of them gets the rig's frames of the tick
            # before. The estimators thus step once a tick, as the replay of the capture does.
            _hand_over(to_gateway, core.on_frame)
            core.tick(j * TICK, send=False)

        # Everything built so far lives to the end of the run: collected once and frozen
        # out of the collector's view, a full collection during the loop (tens of ms with
        # the model and the estimators loaded) scans only what the ticks made.
        gc.collect()
        gc.freeze()

        def rig_run(first: int, n: int) -> RigBlock:
            # The rig's ticks first .. first + n - 1; in closed loop, the commands it holds then.
            if command is None:
                block = rig.run(n)
            else:
                block = rig.run(n, command.currents_at(np.arange(first, first + n) * TICK))
            if on_block is not None:
                on_block(block)
            return block


        try:
            block = rig_run(0, 1)
            pending = frames_to_send(framer, faults, block)
            for k, _ in ticker:
                now = last_now = k * TICK
                # Causal, as on a real bus: the gateway's tick sees what the rig sent before
                # its deadline (the rig's earlier ticks), each frame at the time it went out,
                # and the rig's frames of this tick go out after it, stamped within the tick.
                # A replay of the capture then gives every tick the same inputs.
                _hand_over(to_gateway, core.on_frame)
                sent = core.tick(now)
                for msg in sent:
                    record(msg)
                for msg in pending:
                    record(msg)
                to_gateway.extend(pending)
                if command is not None:
                    # The rig reads the gateway's frames before simulating tick k + 1: they
                    # arrived in that tick's time.
                    for msg in sent:
                        command.on_frame(msg, rig.time)
                for start, shown in rows.due(k):
                    if out is None:
                        continue
                    if shown:
                        truth = {c: float(block.measured[0][ps3[c]]) for c in clutches}
                        line = format_row(now, truth, core.last_estimates, skipped_since_row)
                        skipped_since_row = 0
                    else:
                        line = format_skipped_row(start * TICK)
                    print(line, file=out, flush=True)
                # Ticks whose deadline has passed are simulated by the rig but not sent,
                # and run late by the gateway, its frames not sent either (overruns).
                skipped_before = ticker.skipped
                next_k = ticker.plan_next()
                late = ticker.skipped - skipped_before
                if late:
                    rig_run(k + 1, late)
                    core.count_overruns(late)
                    skipped_since_row += late
                    if next_k < n_total:
                        late_ticks.run(range(k + 1, next_k), run_late)
                if next_k < n_total:
                    block = rig_run(next_k, 1)
                    pending = frames_to_send(framer, faults, block)
            interrupted = ticker.stopped
            if not interrupted and out is not None:
                for start in rows.remaining(n_total):
                    print(format_skipped_row(start * TICK), file=out, flush=True)
            # The last status frame says the gateway stopped cleanly (state stopping), and
            # where: at the deadline after the last tick that ran (after the rig's frames
            # of that tick), at the end or before an interruption.
            record(core.stop(last_now + TICK))
        finally:
            gc.unfreeze()
            writer.stop()
        if interrupted:
            raise DemoInterrupted(last_now, settings.duration, "live", (self.capture,))
        lateness, busy, counts = ticker.lateness, ticker.busy, core.counts()
        return LiveRun(
            n_total,
            ticker.skipped,
            lateness,
            self.capture,
            counts,
            faults.counts(),
            busy,
            late_ticks.ran,
            command.counts() if command is not None else None,
        )

    def finish(self, live: LiveRun) -> DemoResult:
        """Replay the capture, write the report and the plot, compare live with replayed.

        An interruption (KeyboardInterrupt) while they are written leaves the complete
        outputs and removes a half-written one, then raises :class:`DemoInterrupted`.
        """
        done: list[Path] = [live.capture]
        control: dict[str, Any] | None = None
        commands: dict[str, float] | None = None
        try:
            controller = None
            if self.config.control is not None:
                # The replay's controller keeps its steps: the tracking figures and the commands.
                controller = build_controller(
                    load_trajectory(self.config.control), self.config.rate_hz, keep_history=True
                )
            core = GatewayCore(self.db, self.config, controller=controller)
            result = replay(live.capture, None, self.config, db=self.db, core=core)
            if controller is not None and (history := controller.history) is not None:
                control = tracking_metrics(
                    controller.trajectory,
                    history,
                    {c: s.ps3 for c, s in result.series.items()},
                    {c: s.pressure for c, s in result.series.items()},
                )
                commands = _live_vs_replay_commands(self.db, live.capture, history)
            estimates = _live_estimates(self.db, live.capture, list(result.series))
            statuses = {
                c: {s.name.lower(): n for s, n in sorted(Counter(st for st, _ in e.values()).items())}
                for c, e in estimates.items()
            }
            doc = report_document({"demo": result}, self.scenario.phases)
            doc["live"] = self._live_section(live, statuses)
            if control is not None:
                doc["control"] = {
                    "trajectory": self.config.control,
                    "clutches": control,
                    "live_vs_replay_commands_A": commands,
                    "rig_commands": dataclasses.asdict(live.commands) if live.commands is not None else None,
                    "note": (
                        "estimate: estimator vs PS3 while the controller is on; tracking: PS3 vs target, "
                        "the fast fill not judged; fill_overshoot: max PS3 - target over fill_hold (MPa)"
                    ),
                }
            write_report(self.report, doc)
            done.append(self.report)
            title = self.title(live.overruns / live.ticks)
            plot_replay(self.plot, result, title=title, phases=self.scenario.phases)
            done.append(self.plot)
            tracking = self.settings.tracking_plot
            if tracking is not None and controller is not None and controller.history is not None and control:
                plot_tracking(
                    tracking,
                    controller.trajectory,
                    controller.history,
                    result.series,
                    control,
                    title=self.tracking_title(live.overruns / live.ticks),
                )
                done.append(tracking)
        except KeyboardInterrupt as err:
            for path in (self.report, self.plot, self.settings.tracking_plot):
                if path is None:
                    continue
                if path not in done:
                    path.unlink(missing_ok=True)
            at = (live.ticks - 1) * TICK
            raise DemoInterrupted(at, self.settings.duration, "report", tuple(done)) from err
        return DemoResult(
            live.ticks,
            live.overruns,
            live.lateness,
            live.capture,
            self.report,
            self.plot,
            _live_vs_replay(estimates, result),
            live.faults,
            live.counts,
            result,
            statuses,
            live.busy,
            live.ran_late,
            control,
            live.commands,
            commands,
            self.settings.tracking_plot if control is not None else None,
        )

    def _live_section(self, live: LiveRun, statuses: Mapping[str, Mapping[str, int]]) -> dict[str, Any]:
        s = self.settings
        p50, p99, worst = live.lateness.percentiles()
        return {
            "scenario": self.scenario.name,
            "seed": s.seed,
            "mismatch": s.mismatch,
            "faults": list(s.faults),
            "rig": {
                "effects": sorted(self.rig.effects),
                "condition": dataclasses.asdict(self.rig.condition),
            },
            "ticks": live.ticks,
            "ticks_run": live.ticks - live.overruns,
            "ticks_skipped": live.overruns,
            "ticks_skipped_run_late": live.ran_late,
            "skipped_percent": 100.0 * live.overruns / live.ticks,
            "lateness_us": {"p50": p50 * 1e6, "p99": p99 * 1e6, "max": worst * 1e6},
            "estimates_sent_by_status": statuses,
            "note": (
                "the live gateway sends nothing on a tick it skipped; it runs it late unless the "
                "stall was too long (ticks_skipped_run_late), as the replay of the capture (runs) does"
            ),
        }


def _live_vs_replay_commands(db: Database, capture: Path, history: ControlHistory) -> dict[str, float]:
    """Largest |live - replayed| commanded current per clutch, A, over the ticks both have.

    The live commands are decoded from the capture (``TCU_SolenoidCommand``, stamped at
    their tick), the replayed ones are the replay's controller history; the same code on
    the same estimates, they differ by at most the frame's 0.05 mA rounding.
    """
    codec = MessageCodec(db.get_message_by_name(COMMAND_MESSAGE))
    names = codec.signal_names
    live: dict[str, dict[int, float]] = {"A": {}, "B": {}}
    with can.LogReader(str(capture)) as reader:
        for msg in reader:
            if msg.arbitration_id != codec.frame_id:
                continue
            values = dict(zip(names, codec.decode_one(msg.data), strict=True))
            k = round(msg.timestamp / TICK)
            for c in live:
                live[c][k] = values[f"CurrentCmd{c}"]
    ticks = np.round(np.frombuffer(history.time, dtype=np.float64) / TICK).astype(int)
    out = {}
    for c, sent in live.items():
        replayed = np.frombuffer(history.current[c], dtype=np.float64)
        diffs = [abs(sent[int(k)] - i) for k, i in zip(ticks, replayed, strict=True) if int(k) in sent]
        out[c] = max(diffs) if diffs else float("nan")
    return out


def _hand_over(sent: list[can.Message], receive: Callable[[can.Message, float], object]) -> None:
    """Give ``receive`` the frames ``sent``, in order, each at the time it went out, and empty it."""
    for msg in sent:
        receive(msg, msg.timestamp)
    sent.clear()


def run_demo(
    settings: DemoSettings,
    out: TextIO | None = None,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
    stop: threading.Event | None = None,
) -> DemoResult:
    """Run the rig and the gateway together for ``settings.duration`` s of ``clock`` time.

    Prints the live table every ``settings.print_period`` s of demo time to ``out``
    (nothing when None), then writes ``demo.log`` (candump), ``report.json`` and
    ``plot.png`` into ``settings.out_dir``. ``clock`` and ``sleep`` are the loop's time
    (monotonic s); ``stop``, when set, ends it early (:class:`DemoInterrupted`).

    Raises
    ------
    ConfigError
        Before anything is written, for settings that cannot be used.
    DemoInterrupted
        When ``stop`` was set, or the report was interrupted; the capture is kept, closed.
    """
    demo = prepare(settings)
    return demo.finish(demo.run_live(out, clock, sleep, stop))


def prepare(settings: DemoSettings) -> Demo:
    """The demo of ``settings``, warmed up: its compiled code is loaded, or compiled with a note.

    Raises
    ------
    ConfigError
        For settings that cannot be used (:class:`Demo`).
    """
    from clutch_gateway.dbc.compiled import warm_up
    from clutch_gateway.dbc.kernels import load_ahead_of_time

    # Before the gateway is built, which takes its kernels then; its replay of the capture too.
    load_ahead_of_time(log)
    with warm_up(("plant", "gateway"), "the rig's model and the estimators", log):
        demo = Demo(settings)
        demo.warm_up()
    return demo


def _live_estimates(
    db: Database, capture: Path, clutches: Sequence[str]
) -> dict[str, dict[int, tuple[Status, float]]]:
    """Clutch -> tick index -> (status, pressure in MPa) of each estimate in the capture."""
    live: dict[str, dict[int, tuple[Status, float]]] = {c: {} for c in clutches}
    codecs = {c: MessageCodec(db.get_message_by_name(f"TCU_Estimate{c}")) for c in live}
    ids = {codec.frame_id: (c, codec) for c, codec in codecs.items()}
    with can.LogReader(str(capture)) as reader:
        for msg in reader:
            if msg.arbitration_id not in ids:
                continue
            clutch, codec = ids[msg.arbitration_id]
            values = dict(zip(codec.signal_names, codec.decode_one(msg.data), strict=True))
            status = Status(int(values["Status"]))
            live[clutch][round(msg.timestamp / TICK)] = (status, values["ClutchPressure"])
    return live


def _live_vs_replay(
    live: Mapping[str, Mapping[int, tuple[Status, float]]], result: ReplayResult
) -> dict[str, float]:
    """Largest |live - replayed| estimate per clutch, MPa, over the ticks both have a value.

    Live and replayed ticks are paired by tick index. The replay's ticks run from the
    capture's first frame, the gateway's answer at the first deadline, so both grids are
    the same and each tick sees the same frames: where no tick was skipped the two are the
    same code on the same inputs, and differ by at most half the frame's resolution of
    0.1 kPa (the live value is decoded from the capture, the replayed one is not). The
    gateway runs the ticks it skipped late, so this holds across them; only after a
    stall it passed over without running do they part for a while, as the replay steps
    through the gap tick by tick and the live gateway took it as one step.
    """
    out = {}
    valued = (Status.OK, Status.DEGRADED)
    for clutch, series in result.series.items():
        sent = {k: p for k, (s, p) in live[clutch].items() if s in valued}
        diffs = [
            abs(sent[int(k)] - p / PA_PER_MPA)
            for k, p in zip(np.round(series.time / TICK).astype(int), series.pressure, strict=True)
            if np.isfinite(p) and int(k) in sent
        ]
        out[clutch] = max(diffs) if diffs else float("nan")
    return out


def _summary(result: DemoResult) -> list[str]:
    p50, p99, worst = result.percentiles()
    lines = [
        f"gateway loop: {result.ticks} ticks, ran {result.ticks - result.overruns}, skipped "
        f"{result.overruns} ({100 * result.overrun_fraction:.1f} %, overruns; {result.ran_late} of them "
        f"run late, unsent); lateness p50 "
        f"{p50 * 1e6:.0f} us, p99 {p99 * 1e6:.0f} us, max {worst * 1e6:.0f} us"
    ]
    sent = "; ".join(
        f"{c} " + ", ".join(f"{s} {n}" for s, n in by_status.items())
        for c, by_status in result.live_statuses.items()
    )
    lines.append(f"estimates sent live, by status: {sent}")
    agree = ", ".join(f"{c} {d:.4f}" for c, d in result.live_vs_replay.items())
    lines.append(f"live vs replayed estimates, largest difference (MPa): {agree}")
    lines.extend(f"fault {count}" for count in result.faults)
    if result.control is not None:
        lines.extend(summary_lines(result.control))
    if result.commands is not None:
        lines.append(f"rig: {result.commands.line()}")
    if result.live_vs_replay_commands is not None:
        agree = ", ".join(f"{c} {d:.5f}" for c, d in result.live_vs_replay_commands.items())
        lines.append(f"live vs replayed commands, largest difference (A): {agree}")
    if result.tracking_plot is not None:
        lines.append(f"tracking figure (Fig. 12) -> {result.tracking_plot}")
    lines.append(f"capture -> {result.capture}; report -> {result.report}; plot -> {result.plot}")
    return lines


def overrun_warning(result: DemoResult) -> str | None:
    """The warning line when the loop skipped more than :data:`OVERRUN_WARNING` of its ticks."""
    if result.overrun_fraction <= OVERRUN_WARNING:
        return None
    return (
        f"warning: the loop skipped {100 * result.overrun_fraction:.1f} % of its {TICK * 1e3:g} ms ticks "
        f"(above {100 * OVERRUN_WARNING:g} %): this machine did not keep the schedule; nothing was sent "
        "on those ticks"
    )


def demo_command(
    *,
    duration: float,
    out_dir: Path,
    scenario: str | None,
    estimator: str | None,
    seed: int,
    mismatch: float,
    faults: Sequence[str] = (),
    ideal: bool = False,
    without: str | None = None,
    condition: str | None = None,
    vehicle_mass: float | None = None,
    grade: float | None = None,
    engine_torque_scale: float | None = None,
    control: str | None = None,
    plot: Path | None = None,
) -> int:
    """``clutch-gateway demo``: run, print the table and a summary; return the exit status.

    The rig's effects and driving condition are ``clutch-plant record``'s: ``ideal``,
    ``without`` and the condition's options (``grade`` in degrees) over the
    ``CLUTCH_PLANT_*`` environment over the scenario's ``[condition]``.

    SIGINT or SIGTERM ends the live run after the current tick: the capture is closed and
    kept, one line on stderr says where it stopped, and the status is 128 + the signal
    (130 for Ctrl-C). Settings that cannot be used raise :class:`ConfigError` before
    anything is written.
    """
    stop = threading.Event()
    signals: list[int] = []

    def _stop(signum: int, _frame: FrameType | None) -> None:
        signals.append(signum)
        stop.set()

    # Handled from the start: building the rig loads compiled code for seconds, and a
    # KeyboardInterrupt inside numba surfaces as a chained SystemError.
    previous = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    # A closed loop drives the rig from rest: its default scenario is the step's driving
    # inputs, not the open-loop shift's currents.
    if scenario is None:
        scenario = "step" if control is not None else "shift-1-2"
    try:
        try:
            try:
                base = load_scenario(scenario).condition
                chosen = resolve_condition(
                    base,
                    os.environ,
                    name=condition,
                    vehicle_mass=vehicle_mass,
                    grade_deg=grade,
                    engine_torque_scale=engine_torque_scale,
                )
                effects = resolve_effects(os.environ, ideal=ideal, without=without)
            except PlantError as err:
                raise ConfigError(str(err)) from err
            settings = DemoSettings(
                duration=duration,
                out_dir=out_dir,
                scenario=scenario,
                seed=seed,
                mismatch=mismatch,
                estimator=estimator,
                faults=tuple(faults),
                effects=effects,
                condition=chosen,
                control=control,
                tracking_plot=plot,
            )
            demo = prepare(settings)
            if stop.is_set():
                print("interrupted before the live run started; nothing written", file=sys.stderr)
                return 128 + signals[0]
            try:
                live = demo.run_live(out=sys.stdout, stop=stop)
            except SimulationError as err:
                print(f"error: {err}; the capture up to it is {demo.capture}", file=sys.stderr)
                return 1
        finally:
            for signum, handler in previous.items():
                signal.signal(signum, handler)
        # The replay and the report run with the default handlers: Ctrl-C interrupts them
        # at once instead of after the replay.
        result = demo.finish(live)
    except DemoInterrupted as err:
        print(err.line(), file=sys.stderr)
        return 128 + (signals[0] if signals else signal.SIGINT)
    for line in _summary(result):
        print(line)
    warning = overrun_warning(result)
    if warning is not None:
        print(warning, file=sys.stderr)
    return 0
