"""Gateway CPU per 1 kHz tick: the distribution, against issue 13's targets.

Usage::

    python benchmarks/bench_tick.py [--seconds 60] [--log LOG] [--backend filterpy]
                                    [--gc {on,freeze,off}] [--only {ukf,model}]

Records ``--seconds`` of ``shift-1-2`` (seed 5, as ``clutch-plant record --scenario
shift-1-2 --seed 5`` writes it) to a candump log, or takes ``--log``, reads every frame
into memory, and feeds the frames to a :class:`~clutch_gateway.gateway.core.GatewayCore`
exactly as ``clutch-gateway replay`` does: tick k at ``k`` ms after the first frame
sees the frames stamped at or before it (``on_frame`` for each, then ``tick``). Each
tick's time is those ``on_frame`` calls plus the ``tick``, measured with
``time.perf_counter_ns``; what replay does beside the core (reading the log, writing
one, its time series) is left out.

Configurations, in one process: both clutches ``ukf`` as configured by default, on the
kernels numba compiles at run time (what a library user gets), both ``ukf`` with
``[options.ukf] backend = "<--backend>"`` (the reference; a line says so when this
tree's UKF has no such option), and both clutches ``model`` (the cheap open-loop
estimator: what the tick costs beside the UKF). Each runs once over the first second of
the log on a throw-away core first, so that first calls (numba's cache load, imports)
are not in the figures. Last, both ``ukf`` again on the kernels compiled ahead of time,
as ``clutch-gateway run`` and ``replay`` load them (:mod:`clutch_gateway.dbc.kernels`;
its first run builds them).

Prints mean, p50, p90, p99, p99.9 and max in µs, of the wall time and of the thread CPU
time of each tick (a wall time well above the CPU time means the machine was busy with
other processes), the share of the wall time spent in ``on_frame``, the ticks that send
``TCU_GatewayStatus`` and the health frames (one in a hundred, so they sit at the 99th
percentile) against the others, and what the garbage collector did during the run: how
many collections of each generation, how long they took and how many of the slowest
1 % of the ticks held one.
The UKF rows show the issue's targets beside them (mean <= 60 µs, p99 <= 150 µs).
Asserts nothing. Timings are noisy on a shared machine; compare rows of one run.
"""

from __future__ import annotations

import argparse
import gc
import logging
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import can
import numpy as np

from clutch_gateway.dbc import load_database
from clutch_gateway.dbc.kernels import load_ahead_of_time
from clutch_gateway.gateway.config import GatewayConfig, load_config
from clutch_gateway.gateway.core import GatewayCore
from clutch_gateway.gateway.errors import ConfigError
from clutch_gateway.gateway.logs import MAX_GAP, LogFrames
from clutch_gateway.plant.recorder import record_scenario

TARGET_MEAN_US = 60.0
#: The run on the kernels compiled ahead of time.
AHEAD_LABEL = "both ukf (kernels ahead of time)"
TARGET_P99_US = 150.0
RATE_HZ = 1000.0
#: Log time replayed on a throw-away core before each timed run, s.
WARMUP = 1.0

#: One tick of the schedule: its time, s, and the frames it sees, each with its time, s.
Tick = tuple[float, list[tuple[float, can.Message]]]


@dataclass(frozen=True)
class Run:
    """Per-tick times of one configuration, ns, and what the collector did meanwhile.

    ``ticks`` is each tick's wall time, ``cpu`` its thread CPU time (the time the machine
    gave to other processes left out), ``frames`` the wall time of its ``on_frame``
    calls, ``status`` whether it sent the status frames.
    """

    label: str
    ticks: np.ndarray
    cpu: np.ndarray
    frames: np.ndarray
    status: np.ndarray
    gc_ticks: np.ndarray
    gc_pauses: dict[int, list[int]]


def read_frames(path: Path) -> list[tuple[int, can.Message]]:
    """Every frame of ``path`` with its time in ns since the first frame, as replay reads them."""
    return list(LogFrames(path, False, MAX_GAP).timed())


def schedule(frames: Sequence[tuple[int, can.Message]]) -> list[Tick]:
    """Replay's schedule: per tick, its time (s) and the frames it sees (time s, frame).

    Tick k is at ``k / rate`` s after the first frame, to the ns below; a frame stamped
    at or before a tick is seen by that tick (replay runs the ticks before a frame's time,
    then the frame, and finally the ticks up to the last frame's time).
    """
    num, den = (Fraction(10**9) / Fraction(RATE_HZ)).as_integer_ratio()
    out: list[Tick] = []
    pending: list[tuple[float, can.Message]] = []
    k = 0
    tick_ns = 0
    for t_ns, msg in frames:
        while tick_ns < t_ns:
            out.append((tick_ns * 1e-9, pending))
            pending = []
            k += 1
            tick_ns = k * num // den
        pending.append((t_ns * 1e-9, msg))
    last = frames[-1][0] if frames else -1
    while tick_ns <= last:
        out.append((tick_ns * 1e-9, pending))
        pending = []
        k += 1
        tick_ns = k * num // den
    return out


def run_core(
    label: str,
    config: GatewayConfig,
    ticks: Sequence[Tick],
    gc_mode: str,
) -> Run:
    """Time every tick of ``ticks`` on a new core of ``config`` (after a warm-up on another).

    ``gc_mode``: ``on`` leaves the collector as it is, ``freeze`` collects and freezes
    what start-up made (the core included) before the first tick, ``off`` disables it.
    """
    db = load_database()
    warm = GatewayCore(db, config)
    for now, frames in ticks[: int(WARMUP * RATE_HZ)]:
        for t, msg in frames:
            warm.on_frame(msg, t)
        warm.tick(now)
    core = GatewayCore(db, config)
    n = len(ticks)
    tick_ns = np.zeros(n, dtype=np.int64)
    frame_ns = np.zeros(n, dtype=np.int64)
    cpu_ns = np.zeros(n, dtype=np.int64)
    status = np.zeros(n, dtype=bool)
    # The frames of a tick without the status: the estimates, and the command with a controller.
    estimates = len(core.estimators) + (core.controller is not None)
    collections: list[int] = []
    pauses: dict[int, list[int]] = {0: [], 1: [], 2: []}
    started = [0]
    index = [0]

    def on_gc(phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            started[0] = time.perf_counter_ns()
        else:
            pauses[info["generation"]].append(time.perf_counter_ns() - started[0])
            collections.append(index[0])

    clock, cpu_clock = time.perf_counter_ns, time.thread_time_ns
    on_frame, tick = core.on_frame, core.tick
    if gc_mode == "freeze":
        gc.collect()
        gc.freeze()
    elif gc_mode == "off":
        gc.disable()
    gc.callbacks.append(on_gc)
    try:
        for i, (now, frames) in enumerate(ticks):
            index[0] = i
            c0 = cpu_clock()
            t0 = clock()
            for t, msg in frames:
                on_frame(msg, t)
            t1 = clock()
            sent = tick(now)
            t2 = clock()
            cpu_ns[i] = cpu_clock() - c0
            tick_ns[i] = t2 - t0
            frame_ns[i] = t1 - t0
            status[i] = len(sent) > estimates
    finally:
        gc.callbacks.remove(on_gc)
        gc.enable()
        gc.unfreeze()
    return Run(label, tick_ns, cpu_ns, frame_ns, status, np.asarray(collections, dtype=np.int64), pauses)


def distribution(us: np.ndarray) -> str:
    """Mean, p50, p90, p99, p99.9 and max of ``us``, µs."""
    q = np.percentile(us, [50, 90, 99, 99.9])
    return (
        f"mean {us.mean():6.1f}  p50 {q[0]:6.1f}  p90 {q[1]:6.1f}  p99 {q[2]:6.1f}  "
        f"p99.9 {q[3]:7.1f}  max {us.max():8.1f} µs"
    )


def report(run: Run, *, targets: bool) -> None:
    """One block of figures for ``run``."""
    us = run.ticks / 1e3
    cpu = run.cpu / 1e3
    print(f"{run.label:<34} wall {distribution(us)}")
    print(f"{'':<34} CPU  {distribution(cpu)}")
    share = float(run.frames.sum()) / max(float(run.ticks.sum()), 1.0)
    print(
        f"{'':<34} on_frame {100 * share:4.1f} % of the wall time (which includes any time the "
        f"machine gave to other processes; the thread CPU time does not)"
    )
    print(
        f"{'':<34} the {int(run.status.sum())} ticks that send the status frames: median "
        f"{np.median(us[run.status]):.1f} µs; the others: median {np.median(us[~run.status]):.1f}, "
        f"p99 {np.percentile(us[~run.status], 99):.1f} µs"
    )
    if targets:
        verdicts = []
        for what, t in (("wall", us), ("CPU", cpu)):
            met = t.mean() <= TARGET_MEAN_US and np.percentile(t, 99) <= TARGET_P99_US
            verdicts.append(f"{what} {'meets' if met else 'misses'} it")
        target = f"target mean <= {TARGET_MEAN_US:g} µs, p99 <= {TARGET_P99_US:g} µs"
        print(f"{'':<34} {target}: {', '.join(verdicts)}")
    slow = us >= np.percentile(us, 99)
    with_gc = np.zeros(len(us), dtype=bool)
    with_gc[run.gc_ticks] = True
    counts = ", ".join(
        f"gen{g} {len(p)} ({np.mean(p) / 1e3:.0f} µs mean, {max(p) / 1e3:.0f} max)" if p else f"gen{g} 0"
        for g, p in run.gc_pauses.items()
    )
    rest = us[~with_gc]
    p99_rest = float(np.percentile(rest, 99)) if rest.size else float("nan")
    print(
        f"{'':<34} gc: {counts}; {int((slow & with_gc).sum())} of the {int(slow.sum())} ticks >= p99 "
        f"held a collection; p99 without the ticks that did {p99_rest:.1f} µs"
    )


def ukf_config(path: Path | None) -> GatewayConfig:
    """Both clutches ``ukf`` at 1 kHz, with ``path``'s TOML if given."""
    return load_config({"estimator": "ukf", "rate_hz": RATE_HZ}, {}, path)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="log length to record, s (default 60)")
    parser.add_argument("--log", type=Path, help="replay this log instead of recording shift-1-2")
    parser.add_argument(
        "--backend", default="filterpy", help='reference [options.ukf] backend (default "filterpy")'
    )
    parser.add_argument(
        "--gc",
        choices=("on", "freeze", "off"),
        default="on",
        help="collector during the timed runs: as the daemon runs it (on), gc.freeze() after "
        "start-up, or disabled (off)",
    )
    parser.add_argument(
        "--only", choices=("ukf", "model"), help="run only the configurations of this estimator"
    )
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        log = args.log
        if log is None:
            log = Path(tmp) / "shift-1-2.log"
            summary = record_scenario("shift-1-2", log, duration=args.seconds, seed=5)
            what = f"shift-1-2, seed 5, {summary.duration:g} s"
        else:
            what = str(log)
        frames = read_frames(log)
        ticks = schedule(frames)
        runs: list[tuple[str, GatewayConfig | str, bool]] = [
            ("both ukf (kernels by numba at run time)", ukf_config(None), True)
        ]
        toml = Path(tmp) / "reference.toml"
        toml.write_text(f'[options.ukf]\nbackend = "{args.backend}"\n')
        try:
            runs.append((f"both ukf (backend {args.backend})", ukf_config(toml), True))
        except ConfigError as err:
            # The option comes with the compiled UKF backend; without it there is no reference run.
            runs.append((f"both ukf (backend {args.backend})", str(err).split(" (known:")[0], True))
        runs.append(("both model", load_config({"estimator": "model", "rate_hz": RATE_HZ}, {}, None), False))
        # The same ukf ticks with the pressure controller on the shift's trajectory: its added cost.
        control = {"estimator": "ukf", "rate_hz": RATE_HZ, "control": "shift-1-2"}
        runs.append(("both ukf, control shift-1-2", load_config(control, {}, None), False))
        print(f"log: {what}; {len(frames)} frames, {len(ticks)} ticks at {RATE_HZ:g} Hz; gc {args.gc}")
        print(f"python {sys.version.split()[0]}; times per tick (on_frame of its frames + tick), µs")
        # Last, as the commands run them: a core takes its kernels when it is built.
        runs.append((AHEAD_LABEL, ukf_config(None), True))
        for label, config, targets in runs:
            if args.only is not None and not label.startswith(f"both {args.only}"):
                continue
            if isinstance(config, str):
                print(f"{label:<34} not measured: this tree does not know that option ({config})")
                continue
            if label == AHEAD_LABEL and not load_ahead_of_time(logging.getLogger("bench_tick")):
                print(f"{label:<34} not measured: the kernels could not be compiled ahead of time")
                continue
            report(run_core(label, config, ticks, args.gc), targets=targets)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
