"""Live timing of the embedded default: rig and gateway in one process, 1 kHz, frames handed over in memory.

Usage::

    python benchmarks/bench_demo.py [--seconds 60] [--estimator ukf] [--scenario shift-1-2] [--load]

Runs the demo (``clutch_gateway.hil.demo``: the rig's frames out, the gateway's estimates
back, every tick on an absolute deadline, its compiled code loaded before the first) and
prints the ticks skipped because the loop was late, the lateness of the ticks against
their deadlines (p50/p99/max), the work of each tick (its wall time from its start to
the next wait: the loop's CPU per tick when nothing preempts it), the garbage
collections during the live loop and their longest pause, and the largest difference
between the estimates sent live and those of the replayed capture (the skipped ticks the
gateway ran late, unsent, step its estimators as the replay does). ``--load`` runs a
CPU-bound process (``python -c 'while True: pass'``) for the whole run, as a busy
machine would, and stops it at the end. As a baseline in the same process, the same
deadline loop with nothing to do. Asserts nothing.
"""

from __future__ import annotations

import argparse
import gc
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from deadline_baseline import describe, idle_lateness

from clutch_gateway.dbc.ticker import LatenessRecord
from clutch_gateway.hil.demo import SPIN, DemoSettings, prepare
from clutch_gateway.plant.rig import TICK


@contextmanager
def cpu_load(on: bool) -> Iterator[None]:
    """A CPU-bound process for the duration of the block, when ``on``."""
    if not on:
        yield
        return
    proc = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        yield
    finally:
        proc.kill()
        proc.wait()


class GcPauses:
    """Collections per generation and the longest pause during the live loop, from :data:`gc.callbacks`.

    The loop runs with start-up frozen out of the collector: collections while nothing is
    frozen (the one the demo makes before its first deadline) are not the loop's.
    """

    def __init__(self) -> None:
        self.count = [0, 0, 0]
        self.longest = 0.0
        self._started = 0.0

    def __call__(self, phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            self._started = time.perf_counter()
            return
        took = time.perf_counter() - self._started
        if gc.get_freeze_count():
            self.count[info["generation"]] += 1
            self.longest = max(self.longest, took)


def work(busy: LatenessRecord) -> str:
    """``mean … us  p50 … us  p99 … us  max … us`` of the per-tick work."""
    p50, p99, worst = busy.percentiles()
    mean = float(busy.samples().mean()) if busy.count else 0.0
    return (
        f"mean {mean * 1e6:5.0f} us  p50 {p50 * 1e6:5.0f} us  p99 {p99 * 1e6:5.0f} us  "
        f"max {worst * 1e6:7.0f} us"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--estimator", default=None)
    parser.add_argument("--scenario", default="shift-1-2")
    parser.add_argument("--load", action="store_true", help="run a CPU-bound process alongside")
    args = parser.parse_args()
    pauses = GcPauses()
    with cpu_load(args.load), tempfile.TemporaryDirectory() as tmp:
        settings = DemoSettings(
            duration=args.seconds, out_dir=Path(tmp), scenario=args.scenario, estimator=args.estimator
        )
        demo = prepare(settings)
        gc.callbacks.append(pauses)
        try:
            live = demo.run_live()
        finally:
            gc.callbacks.remove(pauses)
        result = demo.finish(live)
        base = idle_lateness(args.seconds / 10, TICK, SPIN)
    load = ", a CPU-bound process alongside" if args.load else ""
    print(f"demo {args.seconds:g} s ({args.scenario}{load}):")
    print(
        f"  skipped {result.overruns} of {result.ticks} ticks ({100 * result.overrun_fraction:.2f} %; "
        f"{result.ran_late} of them run late, unsent); "
        f"lateness {describe(result.lateness)}"
    )
    print(f"  work per tick: {work(result.busy)}")
    print(
        f"  garbage collections in the loop gen0/1/2 {'/'.join(map(str, pauses.count))}, "
        f"longest pause {pauses.longest * 1e3:.1f} ms"
    )
    agree = ", ".join(f"{c} {d:.4f}" for c, d in result.live_vs_replay.items())
    print(f"  live vs replayed estimates, largest difference (MPa): {agree}")
    print(f"baseline idle loop {args.seconds / 10:g} s{load}: {describe(base)}")


if __name__ == "__main__":
    main()
