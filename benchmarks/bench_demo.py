"""Live timing of the embedded default: rig and gateway in one process, 1 kHz, on the virtual bus.

Usage::

    python benchmarks/bench_demo.py [--seconds 60] [--estimator ukf] [--scenario shift-1-2]

Runs ``clutch_gateway.hil.demo.run_demo`` (the rig's frames out, the gateway's estimates back, every
tick on an absolute deadline) and prints the lateness of the gateway's ticks against
their deadlines (p50/p99/max) and the overruns (ticks skipped because the loop was
late). As a baseline in the same process, the same deadline loop with nothing to do.
Asserts nothing.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from deadline_baseline import describe, idle_lateness

from clutch_gateway.hil.demo import SPIN, DemoSettings, run_demo
from clutch_gateway.plant.rig import TICK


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
        f"demo {args.seconds:g} s ({args.scenario}): {describe(result.lateness)}  overruns {result.overruns} "
        f"of {result.ticks} ticks ({100 * result.overrun_fraction:.1f} %)"
    )
    base = idle_lateness(args.seconds / 10, TICK, SPIN)
    print(f"baseline idle loop {args.seconds / 10:g} s:   {describe(base)}")


if __name__ == "__main__":
    main()
