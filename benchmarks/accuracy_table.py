"""Accuracy of every estimator on the rig: scenario x condition x mismatch x seed, per phase.

For each scenario, rig (every effect, or ``--ideal``), driving condition, mismatch and seed
the rig records a candump log as ``clutch-plant record --scenario S --seed N --mismatch M``
writes it (default sensor noise), and ``clutch-gateway replay`` runs it once per estimator
configuration below: the gateway's own replay, on the decoded frames only, never PS3.
Each estimate is compared with the PS3 its clutch's pressure frame carries (the rig's
measured truth) inside each of the scenario's ``[phases]`` windows, on every tick where
both are known:

- RMS, peak and mean absolute error, MPa;
- the share of ticks whose error lies within 2 ``ClutchPressureStd`` (what a TCU that
  trusts the std receives: about 95 % for a calibrated Gaussian std; the issue asks >= 90 %).

Per row the figures are the mean over the seeds of a group and, in brackets, the smallest
and largest seed. Seeds 0-4 are the ones any tuning may look at; seeds 5-9 are reported
apart, so that a figure tuned on the first group is judged on the second.

Usage::

    .venv/bin/python benchmarks/accuracy_table.py                       # all, seeds 0-9, 2 jobs
    .venv/bin/python benchmarks/accuracy_table.py --scenarios shift-1-2 --mismatch 0.05 --seeds 0 1
    .venv/bin/python benchmarks/accuracy_table.py --out results/accuracy.md --json results/accuracy.json

Runs in parallel over ``--jobs`` processes (default: the CPU count). Asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

SCENARIOS = ("step", "step-b", "sine", "shift-1-2", "warm-up")
MISMATCHES = (0.0, 0.05, 0.10)
SEEDS = tuple(range(10))
#: Seeds any tuning may look at; the others are reported apart.
TUNING_SEEDS = frozenset(range(5))
#: A clutch is reported on a scenario whose current for it exceeds this at some tick, A.
ACTIVE_CURRENT = 0.05
#: Estimator configurations: label -> (estimators per clutch, ``[options]`` tables, clutches reported).
RUNS: Mapping[str, tuple[str, Mapping[str, Mapping[str, object]], tuple[str, ...]]] = {
    "ukf": ("ukf", {}, ("A", "B")),
    "model": ("model", {}, ("A", "B")),
    "valve": ("valve", {}, ("A", "B")),
    "iss": ("A=valve,B=iss", {}, ("B",)),
    "iss_paper": ("A=valve,B=iss", {"iss": {"carry_offset": False}}, ("B",)),
    "smo": ("A=valve,B=smo", {}, ("B",)),
    "smo_small": ("A=valve,B=smo", {"smo": {"gains": "small"}}, ("B",)),
}
#: How many standard deviations the coverage counts.
COVERAGE_STDS = 2.0


@dataclass(frozen=True)
class PhaseErrors:
    """Errors of one estimate in one phase window of one log (MPa; coverage a fraction)."""

    rms: float
    peak: float
    mean_abs: float
    within_2std: float
    ticks: int


@dataclass(frozen=True)
class Job:
    """One recorded log: scenario, rig (``default``: all effects; ``ideal``), condition, mismatch, seed."""

    scenario: str
    rig: str
    condition: str
    mismatch: float
    seed: int


def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    return repr(v)


def _config_file(path: Path, estimators: str, options: Mapping[str, Mapping[str, object]]) -> Path:
    lines = [f"estimator = {json.dumps(estimators)}"]
    for name, table in options.items():
        lines.append(f"[options.{name}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in table.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


def phase_errors(time_s: np.ndarray, truth: np.ndarray, estimate: np.ndarray, std: np.ndarray,
                 window: tuple[float, float]) -> PhaseErrors:
    """:class:`PhaseErrors` of ``estimate`` against ``truth`` (Pa) on the ticks inside ``window`` (s)."""
    inside = (time_s >= window[0]) & (time_s < window[1])
    known = inside & np.isfinite(truth) & np.isfinite(estimate)
    n = int(np.count_nonzero(known))
    if n == 0:
        return PhaseErrors(math.nan, math.nan, math.nan, math.nan, 0)
    err = (estimate[known] - truth[known]) / 1e6
    sd = std[known] / 1e6
    return PhaseErrors(
        float(np.sqrt(np.mean(err**2))),
        float(np.max(np.abs(err))),
        float(np.mean(np.abs(err))),
        float(np.mean(np.abs(err) <= COVERAGE_STDS * sd)),
        n,
    )


def active_clutches(scenario: str) -> set[str]:
    """Clutches whose current the scenario raises above :data:`ACTIVE_CURRENT`."""
    from clutch_gateway.plant.scenario import load_scenario

    sc = load_scenario(scenario)
    commands = sc.commands(round(sc.duration * 1000))
    return {c for c, col in (("A", 0), ("B", 1)) if float(np.max(commands[:, col])) > ACTIVE_CURRENT}


def run_job(job: Job, work: str) -> list[dict[str, Any]]:
    """Record the log of ``job`` and replay it with every configuration of :data:`RUNS`."""
    from clutch_gateway.dbc import load_database
    from clutch_gateway.gateway.config import load_config
    from clutch_gateway.gateway.replay import replay
    from clutch_gateway.plant.recorder import record_scenario
    from clutch_gateway.plant.scenario import load_scenario

    tmp = Path(work)
    from clutch_gateway.plant.effects import ALL_EFFECTS, IDEAL

    stem = f"{job.scenario}_{job.rig}_{job.condition}_m{job.mismatch:g}_s{job.seed}"
    log = tmp / f"{stem}.log"
    record_scenario(job.scenario, log, seed=job.seed, mismatch=job.mismatch,
                    effects=IDEAL if job.rig == "ideal" else ALL_EFFECTS, condition=job.condition)
    windows = dict(load_scenario(job.scenario).phases)
    active = active_clutches(job.scenario)
    db = load_database()
    rows: list[dict[str, Any]] = []
    for label, (estimators, options, clutches) in RUNS.items():
        config = load_config({}, {}, _config_file(tmp / f"{stem}_{label}.toml", estimators, options))
        result = replay(log, config=config, db=db)
        for clutch in clutches:
            if clutch not in active:
                continue
            s = result.series[clutch]
            for order, (phase, window) in enumerate(windows.items()):
                e = phase_errors(s.time, s.ps3, s.pressure, s.std, window)
                rows.append({**asdict(job), "estimator": label, "clutch": clutch, "phase": phase,
                             "phase_order": order, **asdict(e)})
    log.unlink()
    return rows


def _summary(values: Sequence[float], digits: int) -> str:
    v = [x for x in values if math.isfinite(x)]
    if not v:
        return "n/a"
    fmt = f"{{:.{digits}f}}"
    mean = fmt.format(sum(v) / len(v))
    return mean if len(v) == 1 else f"{mean} ({fmt.format(min(v))}-{fmt.format(max(v))})"


def markdown(rows: Sequence[Mapping[str, Any]], command: str, elapsed: float) -> str:
    """The table: one line per scenario, condition, mismatch, estimator, clutch, phase and seed group."""
    groups: dict[tuple[Any, ...], list[Mapping[str, Any]]] = defaultdict(list)
    order: dict[tuple[Any, ...], tuple[Any, ...]] = {}
    labels = list(RUNS)
    for r in rows:
        seeds = "0-4" if r["seed"] in TUNING_SEEDS else "5-9"
        key = (r["scenario"], r["rig"], r["condition"], r["mismatch"], r["estimator"], r["clutch"],
               r["phase"], seeds)
        groups[key].append(r)
        scenario = str(r["scenario"])
        order[key] = (SCENARIOS.index(scenario) if scenario in SCENARIOS else len(SCENARIOS), scenario,
                      r["rig"], r["condition"], r["mismatch"], labels.index(str(r["estimator"])), r["clutch"],
                      r["phase_order"], seeds)
    out = [
        f"Made by `{command}` in {elapsed:.0f} s on {os.cpu_count()} CPUs.",
        "Error of each estimate against PS3, MPa: mean over the seeds (smallest-largest seed);",
        f"'within {COVERAGE_STDS:g} std': share of the ticks whose error lies within {COVERAGE_STDS:g}"
        " ClutchPressureStd.",
        "",
        "| scenario | rig | condition | mismatch | estimator | clutch | phase | seeds | RMS | peak | mean abs"
        f" | within {COVERAGE_STDS:g} std |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for key in sorted(groups, key=order.__getitem__):
        g = groups[key]
        scenario, rig, condition, mismatch, estimator, clutch, phase, seeds = key
        out.append(
            f"| {scenario} | {rig} | {condition} | {mismatch:g} | {estimator} | {clutch} | {phase} | {seeds}"
            f" ({len(g)}) | {_summary([float(r['rms']) for r in g], 4)}"
            f" | {_summary([float(r['peak']) for r in g], 3)}"
            f" | {_summary([float(r['mean_abs']) for r in g], 4)}"
            f" | {_summary([100 * float(r['within_2std']) for r in g], 0)} % |"
        )
    return "\n".join(out) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenarios", nargs="+", default=list(SCENARIOS))
    parser.add_argument("--rigs", nargs="+", choices=["default", "ideal"], default=["default"],
                        help="default: every effect on (docs/rig-realism.md); ideal: none (--ideal)")
    parser.add_argument("--conditions", nargs="+", choices=["nominal", "off-nominal"], default=["nominal"],
                        help="the driving condition (clutch-plant record --condition)")
    parser.add_argument("--mismatch", nargs="+", type=float, default=list(MISMATCHES))
    parser.add_argument("--seeds", nargs="+", type=int, default=list(SEEDS))
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--out", type=Path, help="write the Markdown table here too")
    parser.add_argument("--json", type=Path, help="write every row (per seed) as JSON")
    args = parser.parse_args(argv)
    jobs = [Job(s, r, c, m, seed) for s in args.scenarios for r in args.rigs for c in args.conditions
            for m in args.mismatch for seed in args.seeds]
    rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as work, ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        futures = [pool.submit(run_job, job, work) for job in jobs]
        for done, future in enumerate(as_completed(futures), 1):
            rows.extend(future.result())
            print(f"\r{done}/{len(jobs)} logs", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    elapsed = time.perf_counter() - t0
    command = "python benchmarks/accuracy_table.py " + " ".join(argv if argv is not None else sys.argv[1:])
    table = markdown(rows, command.strip(), elapsed)
    print(table, end="")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(table)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
