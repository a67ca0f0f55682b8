"""Accuracy of every estimator on the rig: scenario x condition x mismatch x seed, per phase and oil band.

For each scenario, rig (every effect, or ``--ideal``), driving condition, mismatch and seed
the rig records a candump log as ``clutch-plant record --scenario S --seed N --mismatch M
--condition C`` writes it (default sensor noise), and the gateway's own replay runs every
estimator configuration below over it, on the decoded frames only, never PS3. Each
estimate is compared with the PS3 its clutch's pressure frame carries (the rig's measured
truth) on every tick where both are known and the estimate is not ``init`` (which a TCU
does not use), inside each window:

- each of the scenario's ``[phases]``;
- for a scenario whose oil temperature changes (``warm-up``, 30 -> 90 degC), each band of
  :data:`OIL_BANDS` it passes through: the ticks where the scenario's own
  ``oil_temperature_c`` input, the oil the rig runs on, lies in the band (never an
  estimator's view of it). Every window's row names the scenario's oil over it.

Per window:

- RMS, peak and mean absolute error, MPa;
- the share of ticks whose error lies within 2 ``ClutchPressureStd`` (what a TCU that
  trusts the std receives: about 95 % for a calibrated Gaussian std; the issue asks >= 90 %),
  and the median of that std, MPa (a coverage bought with a uselessly wide std shows there).

Per row the figures are the mean over the seeds of a group and, in brackets, the smallest
and largest seed. Seeds 0-4 are the ones any tuning may look at; seeds 5-9 are reported
apart, so that a figure tuned on the first group is judged on the second.

One replay per log runs every configuration: each clutch's estimators are stepped on the
inputs the gateway's core gives that clutch at each tick, each at its own rate and on
the ticks the core would step it alone (:class:`Bundle`), so the log is read, checked and
decoded once instead of once per configuration; the figures are those of separate
``clutch-gateway replay`` runs, tick for tick (``tests/benchmarks/test_accuracy_table.py``).
The driving condition changes the powertrain only (mass, grade, engine torque, converter
capacity), but through the engine speed it moves the pump's ripple on the line and so the
pressures of every scenario, not only the upshift's: every scenario is run at both.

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
import re
import sys
import tempfile
import time
from array import array
from collections import defaultdict
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from numpy.typing import NDArray

from clutch_gateway.gateway.estimators.base import (
    ClutchInputs,
    Estimate,
    EstimatorContext,
    Source,
    Status,
    StepOutput,
)
from clutch_gateway.gateway.estimators.base import Estimator as _Estimator

if TYPE_CHECKING:
    from clutch_gateway.gateway.config import GatewayConfig

SCENARIOS = ("step", "step-b", "sine", "shift-1-2", "warm-up")
CONDITIONS = ("nominal", "off-nominal")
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
#: Oil-temperature bands a scenario whose oil changes is reported in, degC: [low, high),
#: the last one closed.
OIL_BANDS: tuple[tuple[float, float], ...] = ((30.0, 50.0), (50.0, 70.0), (70.0, 90.0))
#: Share of the ratio change from 1st to 2nd gear (turbine over output speed, as the rig
#: measured them) at which the measured inertia phase begins and ends.
INERTIA_START, INERTIA_END = 0.02, 0.99


@dataclass(frozen=True)
class PhaseErrors:
    """Errors of one estimate in one window of one log (MPa; coverage a fraction)."""

    rms: float
    peak: float
    mean_abs: float
    within_2std: float
    #: Median of the reported std over the window's ticks, MPa.
    median_std: float
    ticks: int


@dataclass(frozen=True)
class Job:
    """One recorded log: scenario, rig (``default``: all effects; ``ideal``), condition, mismatch, seed."""

    scenario: str
    rig: str
    condition: str
    mismatch: float
    seed: int


@dataclass(frozen=True)
class Window:
    """Where a row is judged: a phase of the scenario or an oil band, and the scenario's oil there."""

    name: str
    kind: str  # "phase", "measured phase" or "oil band"
    mask: NDArray[np.bool_]
    oil_c: str
    #: Start and end, s, of a window that is one interval (a phase); None for an oil band.
    span: tuple[float, float] | None = None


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


def run_configs(work: Path) -> dict[str, GatewayConfig]:
    """The gateway configuration of every label of :data:`RUNS`, validated as ``--config FILE`` is."""
    from clutch_gateway.gateway.config import load_config

    return {label: load_config({}, {}, _config_file(work / f"{label}.toml", estimators, options))
            for label, (estimators, options, _) in RUNS.items()}


def errors(truth: np.ndarray, estimate: np.ndarray, std: np.ndarray, mask: np.ndarray) -> PhaseErrors:
    """:class:`PhaseErrors` of ``estimate`` against ``truth`` (Pa) on the ticks of ``mask``, both known."""
    known = mask & np.isfinite(truth) & np.isfinite(estimate)
    n = int(np.count_nonzero(known))
    if n == 0:
        return PhaseErrors(math.nan, math.nan, math.nan, math.nan, math.nan, 0)
    err = (estimate[known] - truth[known]) / 1e6
    sd = std[known] / 1e6
    return PhaseErrors(
        float(np.sqrt(np.mean(err**2))),
        float(np.max(np.abs(err))),
        float(np.mean(np.abs(err))),
        float(np.mean(np.abs(err) <= COVERAGE_STDS * sd)),
        float(np.median(sd)),
        n,
    )


def active_clutches(scenario: str) -> set[str]:
    """Clutches whose current the scenario raises above :data:`ACTIVE_CURRENT`."""
    from clutch_gateway.plant.scenario import load_scenario

    sc = load_scenario(scenario)
    commands = sc.commands(round(sc.duration * 1000))
    return {c for c, col in (("A", 0), ("B", 1)) if float(np.max(commands[:, col])) > ACTIVE_CURRENT}


def oil_temperature_c(scenario: str, time_s: np.ndarray) -> np.ndarray:
    """The oil temperature the scenario gives the rig at ``time_s`` (s since its start), degC.

    From the scenario's own ``oil_temperature_c`` input as the rig holds it over each
    command period (the 40 degC reference where it has none), never from an estimator.
    """
    from clutch_gateway.plant.scenario import COMMAND_PERIOD, INPUT_NAMES, load_scenario

    sc = load_scenario(scenario)
    n = round(sc.duration / COMMAND_PERIOD) + 1
    kelvin = sc.commands(n)[:, INPUT_NAMES.index("oil_temperature")]
    # A tick at k periods sees the command held over [k, k + 1) periods.
    k = np.clip(np.rint(time_s / COMMAND_PERIOD).astype(np.int64), 0, n - 1)
    return np.asarray(kelvin[k] - 273.15)


def _oil_span(oil: np.ndarray) -> str:
    if oil.size == 0:
        return "n/a"
    lo, hi = float(np.min(oil)), float(np.max(oil))
    return f"{lo:.0f}" if round(lo) == round(hi) else f"{lo:.0f}-{hi:.0f}"


def log_speeds(log: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Time (s), turbine and output speed (rpm) of each ``RIG_Speeds`` frame of ``log``: the rig's.

    ``log`` is a candump log ``clutch-plant record`` wrote. Its ``RIG_Speeds`` records, one
    frame in 31, are picked out of the text by their ID and decoded by cantools: reading
    every frame with python-can's reader to keep those took a seventh of a job.
    """
    from clutch_gateway.dbc import load_database

    msg = load_database().get_message_by_name("RIG_Speeds")
    record = re.compile(rf"^\(([0-9.]+)\) \S+ {msg.frame_id:03X}#([0-9A-F]*)(?: [RT])?$", re.MULTILINE)
    t, turbine, output = [], [], []
    for stamp, data in record.findall(log.read_text()):
        values = msg.decode(bytes.fromhex(data), decode_choices=False)
        assert isinstance(values, dict)
        t.append(float(stamp))
        turbine.append(float(cast(float, values["TurbineSpeed"])))
        output.append(float(cast(float, values["OutputSpeed"])))
    return np.array(t), np.array(turbine), np.array(output)


def measured_shift(phases: Mapping[str, tuple[float, float]],
                   speeds: tuple[np.ndarray, np.ndarray, np.ndarray]) -> dict[str, tuple[float, float]]:
    """The torque and inertia phases of an upshift as the rig's speeds show them, s.

    The scenario's windows are those of the nominal car; another condition shifts
    differently (off-nominal, the inertia phase ends about 0.1 s later). Here the inertia
    phase runs from the first speed frame after the scenario's torque phase begins where
    the ratio turbine / output speed has made :data:`INERTIA_START` of its change from
    1st gear (its median over the fill before) to 2nd (its median over the last 0.5 s),
    to the first where it has made :data:`INERTIA_END`; the torque phase from the
    scenario's start of it to there. Empty if the speeds show no such shift.
    """
    t, turbine, output = speeds
    ok = output > 1.0
    t, ratio = t[ok], turbine[ok] / output[ok]
    t0 = phases["torque"][0]
    before = ratio[(t >= phases["fill_b"][0]) & (t < t0)] if "fill_b" in phases else ratio[t < t0][-20:]
    after = ratio[t >= t[-1] - 0.5] if t.size else ratio
    if before.size == 0 or after.size == 0:
        return {}
    r1, r2 = float(np.median(before)), float(np.median(after))
    if not r1 - r2 > 0.05 * r1:
        return {}
    done = (r1 - ratio) / (r1 - r2)
    starts = np.flatnonzero((t >= t0) & (done > INERTIA_START))
    if starts.size == 0:
        return {}
    ends = np.flatnonzero((t > t[starts[0]]) & (done >= INERTIA_END))
    if ends.size == 0:
        return {}
    start, end = float(t[starts[0]]), float(t[ends[0]])
    return {"torque (speeds)": (t0, start), "inertia (speeds)": (start, end)}


def windows(scenario: str, time_s: np.ndarray,
            speeds: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> list[Window]:
    """The scenario's phases, its shift's phases from ``speeds`` (if given), its oil bands (if it has)."""
    from clutch_gateway.plant.scenario import load_scenario

    oil = oil_temperature_c(scenario, time_s)
    out = []
    phases = dict(load_scenario(scenario).phases)
    for name, (t0, t1) in phases.items():
        mask = (time_s >= t0) & (time_s < t1)
        out.append(Window(name, "phase", mask, _oil_span(oil[mask]), (t0, t1)))
    if speeds is not None and {"torque", "inertia"} <= phases.keys():
        for name, (t0, t1) in measured_shift(phases, speeds).items():
            mask = (time_s >= t0) & (time_s < t1)
            out.append(Window(name, "measured phase", mask, _oil_span(oil[mask]), (t0, t1)))
    if float(np.ptp(oil)) > 0.5:
        for i, (lo, hi) in enumerate(OIL_BANDS):
            last = i == len(OIL_BANDS) - 1
            mask = (oil >= lo) & ((oil <= hi) if last else (oil < hi))
            if np.any(mask):
                out.append(Window(f"oil {lo:.0f}-{hi:.0f} °C", "oil band", mask, _oil_span(oil[mask])))
    return out


class Bundle(_Estimator):
    """Several estimators of one clutch, each stepped as the gateway's core would step it alone.

    The core steps the bundle on every tick with the inputs it holds for the clutch; the
    bundle steps each member on the ticks the core's schedule would (every
    ``round(rate / member rate)``-th, from the first), with those same inputs, and takes
    a member that raises out of service for the rest of the run with an ``invalid``
    estimate, as the core does. It keeps each member's latest estimate at every tick:
    the series a replay of that member alone records.

    Parameters
    ----------
    clutch : str
        The clutch.
    rate_hz : float
        The core's tick rate, Hz.
    members : sequence of (label, estimator, every)
        Each estimator with the number of ticks between its steps.
    """

    source = Source.NONE

    def __init__(self, clutch: str, rate_hz: float, members: Sequence[tuple[str, _Estimator, int]]) -> None:
        super().__init__(clutch, rate_hz, EstimatorContext())
        self.members = tuple(members)
        self.faults: dict[str, str] = {}
        self._ticks = 0
        self._latest = {label: Estimate.empty(est.source, Status.INIT) for label, est, _ in self.members}
        self._columns = {label: (array("d"), array("d"), array("b")) for label, _, _ in self.members}

    def step(self, inputs: ClutchInputs, now: float) -> Estimate:
        """Step the members due at this tick on ``inputs``; the first member's latest estimate."""
        ticks = self._ticks
        for label, est, every in self.members:
            if ticks % every == 0 and label not in self.faults:
                try:
                    self._latest[label] = est.step(inputs, now)
                except Exception as err:  # the core's rule: one failing estimator is out, the rest run
                    self.faults[label] = f"{type(err).__name__}: {err}"
                    self._latest[label] = Estimate.empty(est.source, Status.INVALID)
            pressure, std, status = self._columns[label]
            latest = self._latest[label]
            pressure.append(latest.pressure)
            std.append(latest.std)
            status.append(latest.status)
        self._ticks = ticks + 1
        return self._latest[self.members[0][0]]

    def _step(self, inputs: ClutchInputs, dt: float) -> StepOutput:
        raise TypeError("a Bundle is stepped through step(), which steps its members through theirs")

    def series(self) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Label -> (estimate Pa, std Pa, status code) at every tick so far."""
        return {label: (np.frombuffer(p, dtype=np.float64), np.frombuffer(sd, dtype=np.float64),
                        np.frombuffer(st, dtype=np.int8))
                for label, (p, sd, st) in self._columns.items()}


def replay_all(log: Path, configs: Mapping[str, GatewayConfig],
               clutches: Sequence[str] = ("A", "B")) -> dict[str, dict[str, tuple[np.ndarray, ...]]]:
    """Every configuration of ``configs`` over ``log`` in one replay.

    Returns
    -------
    dict
        Label -> clutch -> (tick time s, PS3 Pa, estimate Pa, std Pa, status code), for
        the clutches of ``clutches`` that :data:`RUNS` reports for the label.
    """
    from clutch_gateway.dbc import load_database
    from clutch_gateway.gateway.core import GatewayCore, estimator_context
    from clutch_gateway.gateway.estimators import lookup
    from clutch_gateway.gateway.replay import replay

    base = next(iter(configs.values()))
    bundles: dict[str, Bundle] = {}
    for clutch in clutches:
        members = []
        for label, config in configs.items():
            if clutch not in RUNS[label][2]:
                continue
            name = config.estimators[clutch]
            spec = lookup(name)
            if spec is None:
                raise ValueError(f"{label}: estimator {name!r} is not registered")
            # As the core builds it: its own rate, on every n-th tick of the loop.
            every = max(1, round(config.rate_hz / min(spec.rate_hz, config.rate_hz)))
            est = spec.load()(clutch, config.rate_hz / every, estimator_context(config, name))
            members.append((label, est, every))
        if members:
            bundles[clutch] = Bundle(clutch, base.rate_hz, members)
    core = GatewayCore(load_database(), base, estimator_instances=bundles)
    result = replay(log, config=base, core=core)
    out: dict[str, dict[str, tuple[np.ndarray, ...]]] = defaultdict(dict)
    for clutch, bundle in bundles.items():
        s = result.series[clutch]
        for label, (pressure, std, status) in bundle.series().items():
            out[label][clutch] = (s.time, s.ps3, pressure, std, status)
    return dict(out)


def run_job(job: Job, work: str) -> list[dict[str, Any]]:
    """Record the log of ``job`` and replay it with every configuration of :data:`RUNS`."""
    from clutch_gateway.plant.effects import ALL_EFFECTS, IDEAL
    from clutch_gateway.plant.errors import SimulationError
    from clutch_gateway.plant.recorder import record_scenario

    stem = f"{job.scenario}_{job.rig}_{job.condition}_m{job.mismatch:g}_s{job.seed}"
    tmp = Path(work) / stem
    tmp.mkdir()
    log = tmp / f"{stem}.log"
    try:
        record_scenario(job.scenario, log, seed=job.seed, mismatch=job.mismatch,
                        effects=IDEAL if job.rig == "ideal" else ALL_EFFECTS, condition=job.condition)
    except SimulationError as err:
        # The rig cannot make this log: it is listed, not judged (diverged_markdown).
        log.unlink(missing_ok=True)
        return [{**asdict(job), "diverged": str(err)}]
    series = replay_all(log, run_configs(tmp), sorted(active_clutches(job.scenario)))
    speeds = log_speeds(log)
    log.unlink()
    return job_rows(job, series, speeds)


def job_rows(job: Job, series: Mapping[str, Mapping[str, tuple[np.ndarray, ...]]],
             speeds: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> list[dict[str, Any]]:
    """The rows of one log: per label of ``series``, clutch and window, the errors."""
    rows: list[dict[str, Any]] = []
    for label in RUNS:
        for clutch, (time_s, ps3, pressure, std, status) in series.get(label, {}).items():
            # An estimate its frame marks init is one a TCU does not use (the UKF's first
            # tens of ms, while it converges from an initial state it does not know).
            used = status != int(Status.INIT)
            for order, w in enumerate(windows(job.scenario, time_s, speeds)):
                e = errors(ps3, pressure, std, w.mask & used)
                rows.append({**asdict(job), "estimator": label, "clutch": clutch, "phase": w.name,
                             "window": w.kind, "oil_c": w.oil_c, "span": w.span, "phase_order": order,
                             **asdict(e)})
    return rows


def _summary(values: Sequence[float], digits: int) -> str:
    v = [x for x in values if math.isfinite(x)]
    if not v:
        return "n/a"
    fmt = f"{{:.{digits}f}}"
    mean = fmt.format(sum(v) / len(v))
    return mean if len(v) == 1 else f"{mean} ({fmt.format(min(v))}-{fmt.format(max(v))})"


def _order(r: Mapping[str, Any]) -> tuple[Any, ...]:
    scenario = str(r["scenario"])
    return (SCENARIOS.index(scenario) if scenario in SCENARIOS else len(SCENARIOS), scenario, r["rig"],
            CONDITIONS.index(str(r["condition"])), r["mismatch"], list(RUNS).index(str(r["estimator"])),
            r["clutch"], r["phase_order"])


def judged(rows: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    """The rows of the logs the rig made: without the jobs whose rig diverged (:func:`run_job`)."""
    return [r for r in rows if "diverged" not in r]


def diverged_markdown(rows: Sequence[Mapping[str, Any]]) -> str:
    """The jobs whose log the rig could not make, each with its error; empty when there is none."""
    failed = sorted((r for r in rows if "diverged" in r), key=lambda r: (r["scenario"], r["condition"],
                                                                       r["mismatch"], r["seed"]))
    if not failed:
        return ""
    lines = ["", f"Not judged: {len(failed)} of the logs, which the rig could not make (its model diverged;"
             " docs/rig-realism.md, integration soundness):", ""]
    lines += [f"- {r['scenario']}, {r['rig']} rig, {r['condition']}, mismatch {r['mismatch']:g},"
              f" seed {r['seed']}: {r['diverged']}" for r in failed]
    return "\n".join(lines) + "\n"


def markdown(rows: Sequence[Mapping[str, Any]], command: str, elapsed: float) -> str:
    """The table: a line per scenario, rig, condition, mismatch, estimator, clutch, window and seed group."""
    groups: dict[tuple[Any, ...], list[Mapping[str, Any]]] = defaultdict(list)
    order: dict[tuple[Any, ...], tuple[Any, ...]] = {}
    for r in judged(rows):
        seeds = "0-4" if r["seed"] in TUNING_SEEDS else "5-9"
        key = (r["scenario"], r["rig"], r["condition"], r["mismatch"], r["estimator"], r["clutch"],
               r["phase"], r["oil_c"], seeds)
        groups[key].append(r)
        order[key] = (*_order(r), seeds)
    out = [
        f"Made by `{command}` in {elapsed:.0f} s on {os.cpu_count()} CPUs.",
        "Error of each estimate against PS3, MPa: mean over the seeds (smallest-largest seed);",
        f"'within {COVERAGE_STDS:g} std': share of the ticks whose error lies within {COVERAGE_STDS:g}"
        " ClutchPressureStd; 'median std' that std's median over the window, MPa. A window is a"
        " phase of the scenario or, where the scenario's oil",
        "temperature changes, an oil band; 'oil °C' is the scenario's oil over the window.",
        "",
        "| scenario | rig | condition | mismatch | estimator | clutch | window | oil °C | seeds | RMS | peak"
        f" | mean abs | within {COVERAGE_STDS:g} std | median std |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for key in sorted(groups, key=order.__getitem__):
        g = groups[key]
        scenario, rig, condition, mismatch, estimator, clutch, phase, oil, seeds = key
        out.append(
            f"| {scenario} | {rig} | {condition} | {mismatch:g} | {estimator} | {clutch} | {phase} | {oil}"
            f" | {seeds} ({len(g)}) | {_summary([float(r['rms']) for r in g], 4)}"
            f" | {_summary([float(r['peak']) for r in g], 3)}"
            f" | {_summary([float(r['mean_abs']) for r in g], 4)}"
            f" | {_summary([100 * float(r['within_2std']) for r in g], 0)} %"
            f" | {_summary([float(r['median_std']) for r in g], 3)} |"
        )
    return "\n".join(out) + "\n" + measured_phases_markdown(rows) + diverged_markdown(rows)


def measured_phases_markdown(rows: Sequence[Mapping[str, Any]]) -> str:
    """The windows of the phases measured from the rig's speeds, per scenario, rig and condition, s."""
    spans: dict[tuple[Any, ...], dict[tuple[int, float], tuple[float, float]]] = defaultdict(dict)
    for r in judged(rows):
        if r["window"] == "measured phase" and r.get("span"):
            t0, t1 = r["span"]
            key = (r["scenario"], r["rig"], r["condition"], r["phase"])
            spans[key][(r["seed"], r["mismatch"])] = (t0, t1)
    if not spans:
        return ""
    out = ["", "Phases measured from the rig's speeds (`measured_shift`), s: start and end, mean over"
           " the logs (smallest-largest); the scenario's own windows are the nominal car's.", "",
           "| scenario | rig | condition | phase | logs | start | end |", "|---|---|---|---|---|---|---|"]
    for (scenario, rig, condition, phase), got in sorted(spans.items()):
        out.append(f"| {scenario} | {rig} | {condition} | {phase} | {len(got)}"
                   f" | {_summary([a for a, _ in got.values()], 3)}"
                   f" | {_summary([b for _, b in got.values()], 3)} |")
    return "\n".join(out) + "\n"


def _mean(values: Sequence[float]) -> float:
    v = [x for x in values if math.isfinite(x)]
    return sum(v) / len(v) if v else math.nan


def summary_markdown(rows: Sequence[Mapping[str, Any]], mismatch: float = 0.05, rig: str = "default") -> str:
    """The short table: per scenario, window and clutch, each estimator's peak error at both conditions.

    Mean over every seed of the rows (0-9 in the full run), MPa, ``nominal / off-nominal``;
    the last column the UKF's share of errors within 2 std, at both.
    """
    chosen = [r for r in judged(rows) if r["mismatch"] == mismatch and r["rig"] == rig]
    peaks: dict[tuple[Any, ...], list[float]] = defaultdict(list)
    cover: dict[tuple[Any, ...], list[float]] = defaultdict(list)
    lines: dict[tuple[Any, ...], tuple[Any, ...]] = {}
    seeds = sorted({int(r["seed"]) for r in chosen})
    for r in chosen:
        line = (r["scenario"], r["phase"], r["oil_c"], r["clutch"])
        o = _order(r)
        lines[line] = min(lines.get(line, (*o[:2], o[6], o[7])), (*o[:2], o[6], o[7]))
        peaks[(*line, r["estimator"], r["condition"])].append(float(r["peak"]))
        if r["estimator"] == "ukf":
            cover[(*line, r["condition"])].append(100 * float(r["within_2std"]))

    def pair(table: Mapping[tuple[Any, ...], list[float]], key: tuple[Any, ...], fmt: str) -> str:
        values = [_mean(table.get((*key, c), [])) for c in CONDITIONS]
        return " / ".join("–" if math.isnan(v) else fmt.format(v) for v in values)

    seed_text = f"{seeds[0]}-{seeds[-1]}" if len(seeds) > 1 else ", ".join(map(str, seeds))
    out = [
        f"Peak error against PS3 per window, MPa, mean over seeds {seed_text}, mismatch {mismatch:g},"
        f" {rig} rig:"
        " nominal / off-nominal condition; '–' not run. The full table (RMS, mean error, coverage, spread"
        " over the seeds, every mismatch) is in `accuracy.md`.",
        "",
        "| scenario | window | oil °C | clutch | " + " | ".join(RUNS) + " | ukf within 2 std |",
        "|---|---|---|---|" + "---|" * len(RUNS) + "---|",
    ]
    for line in sorted(lines, key=lines.__getitem__):
        cells = [pair(peaks, (*line, label), "{:.3f}") for label in RUNS]
        if all(c == "– / –" for c in cells):
            continue
        out.append(f"| {' | '.join(map(str, line))} | " + " | ".join(cells)
                   + f" | {pair(cover, line, '{:.0f}')} % |")
    return "\n".join(out) + "\n"


#: The share of errors within 2 std the issue asks of every phase, %.
COVERAGE_GOAL = 90.0


def coverage_markdown(rows: Sequence[Mapping[str, Any]], rig: str = "default") -> str:
    """Per estimator and mismatch, the windows whose share of errors within 2 std is below the goal.

    A window is a scenario's window of one clutch at one condition; its share is the mean
    over the seeds of the rows. Each cell gives how many of the estimator's windows fall
    short of :data:`COVERAGE_GOAL` and the three worst, or that none does.
    """
    chosen = [r for r in judged(rows) if r["rig"] == rig and r["ticks"]]
    shares: dict[tuple[Any, ...], list[float]] = defaultdict(list)
    for r in chosen:
        key = (r["estimator"], float(r["mismatch"]), r["scenario"], r["phase"], r["clutch"], r["condition"])
        shares[key].append(100 * float(r["within_2std"]))
    mismatches = sorted({k[1] for k in shares})
    seeds = sorted({int(r["seed"]) for r in chosen})
    seed_text = f"{seeds[0]}-{seeds[-1]}" if len(seeds) > 1 else ", ".join(map(str, seeds))
    out = [
        f"Share of the errors within {COVERAGE_STDS:g} ClutchPressureStd, per window (scenario, window,"
        f" clutch, condition), mean over seeds {seed_text}, {rig} rig: the windows below"
        f" {COVERAGE_GOAL:.0f} %, the worst three named. The std was calibrated on seeds 0-4 at"
        " mismatch 0.05.",
        "",
        "| estimator | " + " | ".join(f"mismatch {m:g}" for m in mismatches) + " |",
        "|---|" + "---|" * len(mismatches),
    ]
    for label in RUNS:
        cells = []
        for m in mismatches:
            means = {k[2:]: _mean(v) for k, v in shares.items() if k[0] == label and k[1] == m}
            if not means:
                cells.append("–")
                continue
            short = sorted((v, k) for k, v in means.items() if v < COVERAGE_GOAL)
            if not short:
                cells.append(f"all {len(means)} at or above {COVERAGE_GOAL:.0f} %")
                continue
            worst = "; ".join(f"{v:.0f} % {k[0]} {k[1]} {k[2]} {k[3]}" for v, k in short[:3])
            cells.append(f"**{len(short)} of {len(means)} below**: {worst}")
        out.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenarios", nargs="+", default=list(SCENARIOS))
    parser.add_argument("--rigs", nargs="+", choices=["default", "ideal"], default=["default"],
                        help="default: every effect on (docs/rig-realism.md); ideal: none (--ideal)")
    parser.add_argument("--conditions", nargs="+", choices=list(CONDITIONS), default=list(CONDITIONS),
                        help="the driving condition (clutch-plant record --condition)")
    parser.add_argument("--mismatch", nargs="+", type=float, default=list(MISMATCHES))
    parser.add_argument("--seeds", nargs="+", type=int, default=list(SEEDS))
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--out", type=Path, help="write the Markdown table here too")
    parser.add_argument("--json", type=Path, help="write every row (per seed) as JSON")
    args = parser.parse_args(argv)
    jobs = [Job(s, r, c, m, seed) for s in args.scenarios for r in args.rigs for c in args.conditions
            for m in args.mismatch for seed in args.seeds]
    # The longest logs first, so that no worker is left with one at the end.
    jobs.sort(key=lambda j: -_duration(j.scenario))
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


def _duration(scenario: str) -> float:
    from clutch_gateway.plant.scenario import load_scenario

    return load_scenario(scenario).duration


if __name__ == "__main__":
    raise SystemExit(main())
