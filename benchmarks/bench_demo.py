"""Live timing of the embedded default: rig and gateway in one process, 1 kHz, on the virtual bus.

Usage::

    python benchmarks/bench_demo.py [--seconds 60] [--estimator ukf] [--scenario shift-1-2]

Runs ``hil.demo.run_demo`` (the rig's frames out, the gateway's estimates back, every
tick on an absolute deadline) and prints the lateness of the gateway's ticks against
their deadlines (p50/p99/max) and the overruns (ticks skipped because the loop was
late). As a baseline in the same process, the same deadline loop with nothing to do.
Asserts nothing.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from hil.demo import SPIN, DemoSettings, run_demo
from plant.rig import TICK


def _idle(seconds: float) -> np.ndarray:
    n = round(seconds / TICK)
    late = np.empty(n)
    t0 = time.monotonic() + 10 * TICK
    for k in range(n):
        deadline = t0 + k * TICK
        remaining = deadline - time.monotonic()
        if remaining > SPIN:
            time.sleep(remaining - SPIN)
        while time.monotonic() < deadline:
            pass
        late[k] = time.monotonic() - deadline
    return late


def _fmt(late: np.ndarray) -> str:
    p50, p99 = np.percentile(late, [50, 99]) * 1e6
    return f"p50 {p50:6.0f} us  p99 {p99:6.0f} us  max {late.max() * 1e6:8.0f} us"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--estimator", default=None)
    parser.add_argument("--scenario", default="shift-1-2")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        result = run_demo(
            DemoSettings(
                duration=args.seconds, out_dir=Path(tmp), scenario=args.scenario, estimator=args.estimator
            )
        )
    print(
        f"demo {args.seconds:g} s ({args.scenario}): {_fmt(result.lateness)}  overruns {result.overruns} "
        f"of {result.ticks} ticks"
    )
    print(f"baseline idle loop {args.seconds / 10:g} s:   {_fmt(_idle(args.seconds / 10))}")


if __name__ == "__main__":
    main()
