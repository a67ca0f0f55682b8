"""Benchmarks of the rig emulator: tick cost, recording speed, live timing. Prints figures, asserts nothing.

Usage::

    python benchmarks/bench_plant.py [--seconds 20] [--scenarios step step-b sine shift-1-2 warm-up]
                                     [--fault SPEC ...] [--live-seconds 60] [--cli] [--ideal]

Tick: per shipped scenario, the cost of the plant's 1 ms tick as the live loop runs it
(``Rig.run(1)`` and ``frames_to_send``: both actuators, powertrain, sensors, faults,
framing; no bus, no writing), timed tick by tick with ``perf_counter_ns`` (mean, p50,
p99, max) and as CPU time per tick (what a loaded machine's preemption does not inflate),
against the target mean <= 50 us. Then the same ticks as ``record`` runs them, in blocks
of 1000, without writing (wall and CPU time per tick). Every rig runs with its default
effects (``docs/rig-realism.md``); each scenario's row ``(ideal)`` below it, from the
same process, is the ideal rig's, the cost of the effects; ``--ideal`` times only it.

Recording: ``record`` to a candump log (block ticks + writing), the real-time factor
against the target >= 20x (also in CPU time), and as a baseline in the same process the time python-can
alone needs to write the same frames to the same format. ``--cli`` also times the
command line itself (``clutch-plant -q record``, start-up included) in a subprocess.

Live: ``broadcast`` on python-can's virtual bus for ``--live-seconds`` (60 s by default,
the acceptance window), lateness of each tick's send against its absolute deadline
(p50/p99/max), skipped ticks and drift; as a baseline, the same deadline loop with
nothing to do for a tenth of the time.

The machine may be shared: compare the ratios printed (tick against target, record
against python-can's writing), which come from one process.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import can
import numpy as np
from deadline_baseline import describe, idle_lateness

from clutch_gateway.dbc import load_database
from clutch_gateway.dbc.ticker import DEFAULT_SPIN
from clutch_gateway.plant.effects import ALL_EFFECTS, IDEAL
from clutch_gateway.plant.fault_grammar import parse_faults
from clutch_gateway.plant.fault_injector import FaultInjector
from clutch_gateway.plant.frames import RigFramer
from clutch_gateway.plant.parameters import load_parameter_sets
from clutch_gateway.plant.realtime import broadcast, frames_to_send
from clutch_gateway.plant.recorder import BLOCK_TICKS, record
from clutch_gateway.plant.rig import TICK, Rig
from clutch_gateway.plant.scenario import load_scenario

#: The issue's targets.
TICK_TARGET_US = 50.0
RECORD_TARGET = 20.0

SEED = 5


def _rig(
    name: str, faults: Sequence[str], effects: frozenset[str] = ALL_EFFECTS
) -> tuple[Rig, FaultInjector]:
    db = load_database()
    injector = FaultInjector(load_scenario(name).faults + parse_faults(faults), db, seed=SEED)
    rig = Rig(load_scenario(name), load_parameter_sets(), seed=SEED, faults=injector, effects=effects)
    return rig, injector


def bench_ticks(
    names: list[str], seconds: float, faults: Sequence[str], selections: Sequence[frozenset[str]]
) -> None:
    db = load_database()
    n = round(seconds / TICK)
    print(f"plant tick, {seconds:g} s of each scenario (seed {SEED}), live path: Rig.run(1) + frames_to_send")
    print(
        f"{'scenario':18s} {'mean us':>8s} {'p50 us':>7s} {'p99 us':>7s} {'max us':>8s} {'cpu us':>7s} "
        f"{'/target':>8s} {'block us':>9s} {'cpu us':>7s}"
    )
    for name, effects in ((n, e) for n in names for e in selections):
        rig, injector = _rig(name, faults, effects)
        framer = RigFramer(db)
        # Compiled code and the first block of commands and noise before timing.
        frames_to_send(framer, injector, rig.run(1))
        cost = np.empty(n)
        cpu = time.process_time()
        for k in range(n):
            t0 = time.perf_counter_ns()
            frames_to_send(framer, injector, rig.run(1))
            cost[k] = time.perf_counter_ns() - t0
        cpu_us = (time.process_time() - cpu) / n * 1e6
        cost /= 1e3
        rig, injector = _rig(name, faults, effects)
        framer = RigFramer(db)
        started = time.perf_counter()
        cpu = time.process_time()
        for done in range(0, n, BLOCK_TICKS):
            block = rig.run(min(BLOCK_TICKS, n - done))
            msgs = framer.frames(block.ticks, block.measured, block.times)
            injector.on_frames(msgs, origin=0.0, horizon=float(block.times[-1]) + TICK)
        block_us = (time.perf_counter() - started) / n * 1e6
        block_cpu_us = (time.process_time() - cpu) / n * 1e6
        mean = float(cost.mean())
        print(
            f"{name if effects else name + ' (ideal)':18s} {mean:8.1f} {np.median(cost):7.1f} "
            f"{np.percentile(cost, 99):7.1f} {cost.max():8.0f} "
            f"{cpu_us:7.1f} {mean / TICK_TARGET_US:7.2f}x {block_us:9.1f} {block_cpu_us:7.1f}"
        )
    print(f"(target: mean <= {TICK_TARGET_US:g} us; /target = mean / target, <= 1 meets it)")


def bench_record(names: list[str], seconds: float, faults: Sequence[str], out_dir: Path) -> None:
    db = load_database()
    print(f"\nrecord, {seconds:g} s of each scenario to a candump log (start-up excluded)")
    print(
        f"{'scenario':10s} {'frames':>7s} {'wall s':>7s} {'factor':>7s} {'/target':>8s} {'cpu s':>6s} "
        f"{'cpu factor':>10s} {'write-only s':>12s} {'share':>6s}"
    )
    for name in names:
        path = out_dir / f"{name}.log"
        rig, injector = _rig(name, faults)
        cpu = time.process_time()
        summary = record(rig, RigFramer(db), path, seconds, faults=injector)
        cpu = time.process_time() - cpu
        with can.LogReader(str(path)) as reader:
            frames = list(reader)
        started = time.perf_counter()
        with can.Logger(str(out_dir / f"{name}-baseline.log")) as writer:
            for msg in frames:
                writer.on_message_received(msg)
        baseline = time.perf_counter() - started
        print(
            f"{name:10s} {summary.frames:7d} {summary.wall_time:7.3f} {summary.speed_factor:6.1f}x "
            f"{summary.speed_factor / RECORD_TARGET:7.2f}x {cpu:6.3f} {seconds / cpu:9.1f}x {baseline:12.3f} "
            f"{baseline / summary.wall_time:6.1%}"
        )
    print(f"(target: >= {RECORD_TARGET:g}x real time; /target = factor / target, >= 1 meets it)")


def bench_cli(names: list[str], seconds: float, faults: Sequence[str], out_dir: Path) -> None:
    tool = shutil.which("clutch-plant", path=str(Path(sys.executable).parent))
    if tool is None:
        print("\nclutch-plant not found next to this Python: --cli skipped")
        return
    print(f"\nclutch-plant -q record, {seconds:g} s of each scenario (start-up included)")
    for name in names:
        cmd = [tool, "-q", "record", "--scenario", name, "--duration", str(seconds), "--seed", str(SEED)]
        cmd += [a for f in faults for a in ("--fault", f)] + ["--out", str(out_dir / f"{name}-cli.log")]
        started = time.perf_counter()
        run = subprocess.run(cmd, capture_output=True, text=True, check=False)
        wall = time.perf_counter() - started
        status = "" if run.returncode == 0 else f"  exit {run.returncode}: {run.stderr.strip()}"
        print(f"{name:10s} {wall:7.2f} s  {seconds / wall:5.1f}x real time{status}")


def bench_live(seconds: float) -> None:
    db = load_database()
    tx = can.Bus(interface="virtual", channel="bench-live")
    rx = can.Bus(interface="virtual", channel="bench-live")
    received = 0
    done = threading.Event()

    def drain() -> None:
        nonlocal received
        while not done.is_set():
            if rx.recv(timeout=0.05) is not None:
                received += 1

    reader = threading.Thread(target=drain)
    reader.start()
    try:
        rig = Rig(load_scenario("sine"), load_parameter_sets(), seed=1)
        s = broadcast(rig, RigFramer(db), tx, seconds)
    finally:
        time.sleep(0.2)
        done.set()
        reader.join()
        tx.shutdown()
        rx.shutdown()
    print(
        f"\nlive {seconds:g} s on virtual bus: {describe(s.lateness)}  skipped ticks {s.skipped_ticks}  "
        f"drift {s.drift * 1e6:+.0f} us  frames sent {s.frames_sent} received {received}"
    )
    base = idle_lateness(seconds / 10, TICK, DEFAULT_SPIN)
    print(f"baseline idle deadline loop {seconds / 10:g} s:   {describe(base)}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--seconds", type=float, default=20.0, help="simulated seconds per scenario (default 20)"
    )
    parser.add_argument("--scenarios", nargs="+", default=["step", "step-b", "sine", "shift-1-2", "warm-up"])
    parser.add_argument(
        "--fault", action="append", default=[], metavar="SPEC", help="inject a fault (repeatable)"
    )
    parser.add_argument("--live-seconds", type=float, default=60.0)
    parser.add_argument("--cli", action="store_true", help="also time the clutch-plant command line")
    parser.add_argument("--ideal", action="store_true", help="time the ideal rig only (no effects)")
    args = parser.parse_args()
    bench_ticks(args.scenarios, args.seconds, args.fault, (IDEAL,) if args.ideal else (ALL_EFFECTS, IDEAL))
    with tempfile.TemporaryDirectory() as tmp:
        bench_record(args.scenarios, args.seconds, args.fault, Path(tmp))
        if args.cli:
            bench_cli(args.scenarios, args.seconds, args.fault, Path(tmp))
    if args.live_seconds > 0:
        bench_live(args.live_seconds)


if __name__ == "__main__":
    main()
