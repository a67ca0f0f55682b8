"""Benchmarks of the rig emulator: recording speed and live timing. Prints figures, asserts nothing.

Usage::

    python benchmarks/bench_plant.py [--live-seconds 60] [--scenarios step sine shift-1-2]

Recording: wall time of ``record`` per scenario (physics + framing + writing a candump
log), the real-time factor, and as a baseline in the same process the time python-can
alone needs to write the same frames to the same format.

Live: ``broadcast`` on python-can's virtual bus for ``--live-seconds`` (60 s by default,
the acceptance window), lateness of each tick's send against its absolute deadline
(p50/p99/max), skipped ticks and drift; as a baseline, the same deadline loop with
nothing to do for a tenth of the time.
"""

from __future__ import annotations

import argparse
import tempfile
import threading
import time
from pathlib import Path

import can
from deadline_baseline import describe, idle_lateness

from clutch_gateway.dbc import load_database
from clutch_gateway.dbc.ticker import DEFAULT_SPIN
from clutch_gateway.plant.frames import RigFramer
from clutch_gateway.plant.parameters import load_parameter_sets
from clutch_gateway.plant.realtime import broadcast
from clutch_gateway.plant.recorder import record
from clutch_gateway.plant.rig import TICK, Rig
from clutch_gateway.plant.scenario import load_scenario


def bench_record(names: list[str], out_dir: Path) -> None:
    params = load_parameter_sets()
    db = load_database()
    # Compile (or load from numba's cache) before timing anything.
    record(Rig(load_scenario("step"), params), RigFramer(db), out_dir / "warm.log", 0.01)
    print(
        f"{'scenario':10s} {'sim s':>6s} {'frames':>7s} {'wall s':>7s} {'factor':>7s} "
        f"{'write-only s':>12s} {'share':>6s}"
    )
    for name in names:
        sc = load_scenario(name)
        path = out_dir / f"{name}.log"
        summary = record(Rig(sc, params, seed=1, mismatch=0.05), RigFramer(db), path, sc.duration)
        with can.LogReader(str(path)) as reader:
            frames = list(reader)
        started = time.perf_counter()
        with can.Logger(str(out_dir / f"{name}-baseline.log")) as writer:
            for msg in frames:
                writer.on_message_received(msg)
        baseline = time.perf_counter() - started
        print(
            f"{name:10s} {summary.duration:6.1f} {summary.frames:7d} {summary.wall_time:7.3f} "
            f"{summary.speed_factor:6.1f}x {baseline:12.3f} {baseline / summary.wall_time:6.1%}"
        )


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
        f"live {seconds:g} s on virtual bus: {describe(s.lateness)}  skipped ticks {s.skipped_ticks}  "
        f"drift {s.drift * 1e6:+.0f} us  frames sent {s.frames_sent} received {received}"
    )
    base = idle_lateness(seconds / 10, TICK, DEFAULT_SPIN)
    print(f"baseline idle deadline loop {seconds / 10:g} s:   {describe(base)}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--live-seconds", type=float, default=60.0)
    parser.add_argument("--scenarios", nargs="+", default=["step", "sine", "shift-1-2"])
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        bench_record(args.scenarios, Path(tmp))
    if args.live_seconds > 0:
        bench_live(args.live_seconds)


if __name__ == "__main__":
    main()
