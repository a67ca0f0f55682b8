"""The closed-loop tables of docs/control.md: tracking and observer figures, and the 1-2 shift.

Rig and gateway in one process (:mod:`clutch_gateway.hil.demo`) on an injected clock, so
that no tick is skipped whatever the machine does; the default (realistic) rig, both
clutches ``ukf``. Prints Markdown; asserts nothing.

* **engage-disengage** (the UKF paper's Fig. 12) on the ``step`` scenario, per clutch and
  mismatch over the seeds: the estimator's error against PS3 while the controller is on,
  PS3 against the target (fast fill not judged), the overshoot at the end of the fill
  (:mod:`clutch_gateway.gateway.control.metrics`).
* **the 1-2 upshift** on the ``shift-1-2`` scenario, the controller tracking the
  ``shift-1-2`` trajectory (closed) against the scenario's own current profile (open), at
  the nominal and the ISS paper's off-nominal condition: shift duration, output-torque
  dip, output-torque rate, flare (:mod:`clutch_gateway.hil.shift_quality`), read from the
  rig's truth per tick (output torque and the true speeds are not on the bus).

Usage::

    .venv/bin/python benchmarks/closed_loop_table.py --jobs 2
    .venv/bin/python benchmarks/closed_loop_table.py --seeds 0-2 --mismatches 0.05 --shift-seeds 0
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

#: The shift's command (the trajectory's fill of B, the scenario's ``fill_b``), s.
SHIFT_COMMAND = 7.5
#: Demo time the shift runs: past the lock-up of B (8.34 s nominal) with margin, s.
SHIFT_DURATION = 9.0
#: engage-disengage's length, s.
TRACKING_DURATION = 3.2
CONDITIONS = ("nominal", "off-nominal")


class Clock:
    """Monotonic time that passes only when read (1 us) or slept: the loop never falls behind."""

    def __init__(self) -> None:
        self.t = 0.0

    def clock(self) -> float:
        self.t += 1e-6
        return self.t

    def sleep(self, seconds: float) -> None:
        self.t += seconds


def _range(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out.extend(range(int(lo), int(hi or lo) + 1))
    return out


def tracking_run(seed: int, mismatch: float) -> dict[str, Any]:
    """engage-disengage closed loop: clutch -> tracking figures (MPa)."""
    from clutch_gateway.hil.demo import DemoSettings, run_demo

    clock = Clock()
    with tempfile.TemporaryDirectory() as tmp:
        settings = DemoSettings(duration=TRACKING_DURATION, out_dir=Path(tmp), scenario="step",
                                control="engage-disengage", seed=seed, mismatch=mismatch)
        result = run_demo(settings, clock=clock.clock, sleep=clock.sleep)
    assert result.control is not None
    return {c: {"estimate": m["estimate"], "tracking": m["tracking"], "overshoot": m["fill_overshoot"],
                "held": m["ticks_hold"], "skipped": result.overruns}
            for c, m in result.control.items()}


def shift_run(seed: int, mismatch: float, condition: str, closed: bool) -> dict[str, Any]:
    """The 1-2 upshift, closed or open loop: its :class:`ShiftQuality` as a dict, and the rig's counts."""
    from clutch_gateway.hil.demo import DemoSettings, prepare
    from clutch_gateway.hil.shift_quality import shift_quality
    from clutch_gateway.plant.effects import resolve_condition
    from clutch_gateway.plant.rig import TICK, RigBlock
    from clutch_gateway.plant.scenario import load_scenario
    from clutch_gateway.plant.sensors import CHANNEL_INDEX

    chosen = resolve_condition(load_scenario("shift-1-2").condition, {}, name=condition)
    rows: list[tuple[float, float, float, float]] = []
    with tempfile.TemporaryDirectory() as tmp:
        settings = DemoSettings(duration=SHIFT_DURATION, out_dir=Path(tmp), scenario="shift-1-2", seed=seed,
                                mismatch=mismatch, condition=chosen,
                                control="shift-1-2" if closed else None)
        demo = prepare(settings)
        turbine, output = CHANNEL_INDEX["turbine_speed"], CHANNEL_INDEX["output_speed"]

        def record(block: RigBlock) -> None:
            # One tick a block on the injected clock: its truth, and the shaft torque after it.
            last = block.truth[-1]
            rows.append((float(block.times[-1]), float(last[turbine]), float(last[output]),
                         demo.rig.shaft_torque()))

        clock = Clock()
        live = demo.run_live(None, clock.clock, clock.sleep, on_block=record)
    t, w_t, w_o, torque = (np.array(c) for c in zip(*rows, strict=True))
    # The torque after tick k is the state at tick k + 1, whose speeds the next row has.
    q = shift_quality(t[1:], w_t[1:], w_o[1:], torque[:-1], SHIFT_COMMAND)
    return {**asdict(q), "skipped": live.overruns, "tick": TICK,
            "safe_ticks": live.commands.safe_ticks if live.commands is not None else 0}


def _stats(values: Sequence[float | None]) -> tuple[float, float, float] | None:
    v = [x for x in values if x is not None and math.isfinite(x)]
    if not v:
        return None
    return float(np.mean(v)), float(np.min(v)), float(np.max(v))


def _fmt(stats: tuple[float, float, float] | None, scale: float = 1.0, digits: int = 3) -> str:
    if stats is None:
        return "-"
    mean, lo, hi = (x * scale for x in stats)
    return f"{mean:.{digits}f} ({lo:.{digits}f}-{hi:.{digits}f})"


def tracking_table(results: dict[tuple[int, float], dict[str, Any]], seeds: list[int],
                   mismatches: list[float]) -> str:
    head = ("| mismatch | clutch | estimate - PS3 RMS | estimate - PS3 max | PS3 - target RMS | "
            "PS3 - target max | fill overshoot | ticks held |\n|---|---|---|---|---|---|---|---|")
    lines = [head]
    for mm in mismatches:
        for clutch in ("A", "B"):
            runs = [results[(s, mm)][clutch] for s in seeds]
            lines.append(
                f"| {mm:g} | {clutch} | {_fmt(_stats([r['estimate']['rms'] for r in runs]))} | "
                f"{_fmt(_stats([r['estimate']['max'] for r in runs]))} | "
                f"{_fmt(_stats([r['tracking']['rms'] for r in runs]))} | "
                f"{_fmt(_stats([r['tracking']['max'] for r in runs]))} | "
                f"{_fmt(_stats([r['overshoot'] for r in runs]))} | "
                f"{_fmt(_stats([r['held'] for r in runs]), digits=0)} |"
            )
    return "\n".join(lines)


def shift_table(results: dict[tuple[int, float, str, bool], dict[str, Any]], seeds: list[int],
                mismatches: list[float]) -> str:
    head = ("| condition | mismatch | loop | shifts completed | inertia phase (shift duration) s | "
            "torque dip % | peak dT/dt kN m/s | flare rad/s |\n|---|---|---|---|---|---|---|---|")
    lines = [head]
    for cond in CONDITIONS:
        for mm in mismatches:
            for closed in (False, True):
                runs = [results[(s, mm, cond, closed)] for s in seeds]
                done = sum(r["duration"] is not None for r in runs)
                lines.append(
                    f"| {cond} | {mm:g} | {'closed' if closed else 'open'} | {done}/{len(runs)} | "
                    f"{_fmt(_stats([r['duration'] for r in runs]))} | "
                    f"{_fmt(_stats([r['torque_dip'] for r in runs]), 100.0, 1)} | "
                    f"{_fmt(_stats([r['torque_rate'] for r in runs]), 1e-3, 1)} | "
                    f"{_fmt(_stats([r['flare'] for r in runs]), digits=1)} |"
                )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--jobs", type=int, default=2, help="processes (default 2)")
    p.add_argument("--seeds", type=_range, default=_range("0-9"), help="engage-disengage seeds (default 0-9)")
    p.add_argument("--shift-seeds", type=_range, default=None, help="shift seeds (default: --seeds)")
    p.add_argument("--mismatches", type=lambda s: [float(x) for x in s.split(",")], default=[0.0, 0.05, 0.10],
                   help="rig model errors (default 0,0.05,0.1)")
    p.add_argument("--no-shift", action="store_true", help="the tracking table only")
    args = p.parse_args(argv)
    shift_seeds = args.shift_seeds if args.shift_seeds is not None else args.seeds
    started = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        tracking = {(s, m): pool.submit(tracking_run, s, m) for m in args.mismatches for s in args.seeds}
        shift = {} if args.no_shift else {
            (s, m, c, closed): pool.submit(shift_run, s, m, c, closed)
            for c in CONDITIONS for m in args.mismatches for s in shift_seeds for closed in (False, True)}
        tracking_results = {k: f.result() for k, f in tracking.items()}
        shift_results = {k: f.result() for k, f in shift.items()}
    skipped = sum(r[c]["skipped"] for r in tracking_results.values() for c in r) + sum(
        r["skipped"] for r in shift_results.values())
    print(f"## Closed loop: engage-disengage (step scenario, default rig, both clutches ukf), seeds "
          f"{args.seeds[0]}-{args.seeds[-1]}\n")
    print("Each cell: mean over the seeds (smallest-largest), MPa; ticks held: estimate not ok.\n")
    print(tracking_table(tracking_results, args.seeds, args.mismatches))
    if shift_results:
        print(f"\n## 1-2 upshift, closed loop (trajectory shift-1-2) against open loop (the scenario's "
              f"currents), seeds {shift_seeds[0]}-{shift_seeds[-1]}\n")
        print("Each cell: mean over the seeds (smallest-largest); from the rig's truth per tick.\n")
        print(shift_table(shift_results, shift_seeds, args.mismatches))
    print(f"\n{len(tracking_results) + len(shift_results)} runs in {time.perf_counter() - started:.0f} s "
          f"over {args.jobs} processes; ticks skipped in all: {skipped}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
