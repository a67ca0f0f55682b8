"""Accuracy of the speed-based clutch-B observers (ISS, valve, SMO) on recorded shift logs.

For each mismatch and seed, the rig records ``shift-1-2`` to a candump log exactly as
``clutch-plant record --scenario shift-1-2 --mismatch M --seed S`` does (default sensor
noise), the log is read back with python-can, decoded with the DBC, and every estimator is
stepped at its own rate on the zero-order hold of the decoded inputs (the gateway's view:
current, PS4 and speeds, never PS3). The error against the decoded PS3 of RIG_PressuresB
(the rig's truth) is reported per phase window of the scenario's ``[phases]``.

Usage::

    .venv/bin/python benchmarks/bench_observers.py                       # 0, 0.05, 0.10 x seeds 0-4
    .venv/bin/python benchmarks/bench_observers.py --mismatch 0.05 --seeds 0 1 2
    .venv/bin/python benchmarks/bench_observers.py --model-errors        # bounds for observers.toml

``--model-errors`` prints the model-error figures the ISS design uses (``observers.toml``):
the RMS and the supremum of dy/dt - phi - g P_B per phase on the rig's noiseless truth (the
paper's bound "from numerous simulations" is the supremum), and the RMS and peak error of the
valve model in the inertia window.
"""

from __future__ import annotations

import argparse
import importlib
import math
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np

from clutch_gateway.dbc import load_database
from clutch_gateway.gateway import estimators
from clutch_gateway.gateway.estimators.base import (
    ClutchInputs,
    Estimator,
    EstimatorContext,
    InputState,
    Measurement,
)
from clutch_gateway.gateway.estimators.driveline_model import SPEED_PHASES, DrivelineModel, Phase
from clutch_gateway.plant.effects import ALL_EFFECTS, CONDITIONS, IDEAL, DrivingCondition
from clutch_gateway.plant.frames import RigFramer
from clutch_gateway.plant.parameters import load_parameter_sets
from clutch_gateway.plant.recorder import record
from clutch_gateway.plant.rig import Rig
from clutch_gateway.plant.scenario import load_scenario
from clutch_gateway.plant.sensors import CHANNEL_INDEX

SCENARIO = "shift-1-2"
RPM = math.pi / 30.0
#: Estimator runs of the report: label -> (registered name, options of the configuration).
RUNS: dict[str, tuple[str, Mapping[str, Mapping[str, str | float | bool]]]] = {
    "iss": ("iss", {}),
    "iss_paper": ("iss", {"iss": {"carry_offset": False}}),
    "valve": ("valve", {}),
    "smo": ("smo", {}),
    "smo_small": ("smo", {"smo": {"gains": "small"}}),
    "smo_injection": ("smo", {"smo": {"readout": "injection"}}),
    "smo_small_injection": ("smo", {"smo": {"gains": "small", "readout": "injection"}}),
}
#: Estimators of other engineers reported when their modules are importable.
OPTIONAL = {
    "model": "clutch_gateway.gateway.estimators.model",
    "ukf": "clutch_gateway.gateway.estimators.ukf",
}


@dataclass
class Trace:
    """One estimator's estimates on one log (s, Pa), with the truth at the same ticks."""

    time: list[float] = field(default_factory=list)
    estimate: list[float] = field(default_factory=list)
    truth: list[float] = field(default_factory=list)
    phase: list[int] = field(default_factory=list)


def record_log(
    path: Path,
    mismatch: float,
    seed: int,
    duration: float | None = None,
    effects: frozenset[str] = ALL_EFFECTS,
    condition: DrivingCondition | None = None,
) -> Path:
    """Record ``shift-1-2`` to ``path`` as ``clutch-plant record`` does (default noise), with ``effects``."""
    scenario = load_scenario(SCENARIO)
    rig = Rig(
        scenario, load_parameter_sets(), seed=seed, mismatch=mismatch, effects=effects, condition=condition
    )
    record(
        rig,
        RigFramer(load_database(), channel="vcan0"),
        path,
        scenario.duration if duration is None else duration,
    )
    return path


def available_runs() -> dict[str, tuple[str, Mapping[str, Mapping[str, str | float | bool]]]]:
    """:data:`RUNS` plus the other engineers' estimators that are importable and registered."""
    runs = dict(RUNS)
    for name, module in OPTIONAL.items():
        try:
            importlib.import_module(module)
        except ImportError:
            continue
        if estimators.lookup(name) is not None:
            runs[name] = (name, {})
    return runs


def _build(name: str, options: Mapping[str, Mapping[str, str | float | bool]]) -> Estimator:
    spec = estimators.lookup(name)
    if spec is None:
        raise KeyError(name)
    return spec.load()("B", spec.rate_hz, EstimatorContext(options=options.get(name, {})))


def replay_log(
    path: Path, runs: Mapping[str, tuple[str, Mapping[str, Mapping[str, str | float | bool]]]]
) -> dict[str, Trace]:
    """Step each estimator of ``runs`` on the decoded log at its own rate; return its trace."""
    db = load_database()
    by_id = {m.frame_id: m for m in db.messages if m.name.startswith("RIG_")}
    built = {label: _build(name, opts) for label, (name, opts) in runs.items()}
    periods = {label: 1.0 / est.rate_hz for label, est in built.items()}
    next_tick = dict.fromkeys(built, math.nan)
    traces = {label: Trace() for label in built}
    latest: dict[str, tuple[float, float]] = {}
    for msg in can.LogReader(str(path)):
        spec = by_id.get(msg.arbitration_id)
        if spec is None:
            continue
        values = spec.decode(msg.data)
        t = msg.timestamp
        if spec.name == "RIG_Solenoid":
            latest["current"] = (float(values["CurrentB"]), t)
        elif spec.name == "RIG_PressuresB":
            latest["ps4"] = (float(values["PS4"]) * 1e6, t)
            latest["ps3"] = (float(values["PS3"]) * 1e6, t)
        elif spec.name == "RIG_Speeds":
            latest["engine_speed"] = (float(values["EngineSpeed"]) * RPM, t)
            latest["turbine_speed"] = (float(values["TurbineSpeed"]) * RPM, t)
            latest["output_speed"] = (float(values["OutputSpeed"]) * RPM, t)
        if len(latest) < 6:
            continue

        def measure(key: str, now: float) -> Measurement:
            value, seen = latest[key]
            return Measurement(value, InputState.OK, now - seen)

        for label, est in built.items():
            if math.isnan(next_tick[label]):
                next_tick[label] = t
            if t + 1e-9 < next_tick[label]:
                continue
            now = next_tick[label]
            next_tick[label] += periods[label]
            inputs = ClutchInputs(
                "B",
                *(
                    measure(k, now)
                    for k in ("current", "ps4", "engine_speed", "turbine_speed", "output_speed")
                ),
            )
            out = est.step(inputs, now)
            tr = traces[label]
            tr.time.append(now)
            tr.estimate.append(out.pressure)
            tr.truth.append(latest["ps3"][0])
            tr.phase.append(int(getattr(est, "phase", Phase.BEFORE)))
    return traces


@dataclass(frozen=True)
class Errors:
    """Error figures of one estimator in one window, MPa."""

    rms: float
    peak: float
    mean_abs: float


def window_errors(trace: Trace, window: tuple[float, float]) -> Errors:
    """RMS, peak and mean absolute error of ``trace`` inside ``window`` (s), MPa."""
    t = np.asarray(trace.time)
    sel = (t >= window[0]) & (t < window[1])
    err = (np.asarray(trace.estimate)[sel] - np.asarray(trace.truth)[sel]) / 1e6
    if err.size == 0 or not np.all(np.isfinite(err)):
        return Errors(math.nan, math.nan, math.nan)
    return Errors(float(np.sqrt(np.mean(err**2))), float(np.max(np.abs(err))), float(np.mean(np.abs(err))))


def phase_windows() -> dict[str, tuple[float, float]]:
    """The scenario's ``[phases]`` windows, with ``fill_b`` reported as ``fill``."""
    return {("fill" if k == "fill_b" else k): v for k, v in load_scenario(SCENARIO).phases.items()}


def evaluate(
    mismatches: Iterable[float],
    seeds: Sequence[int],
    work: Path,
    effects: frozenset[str] = ALL_EFFECTS,
    condition: DrivingCondition | None = None,
) -> dict[tuple[float, int], dict[str, dict[str, Errors]]]:
    """Errors per (mismatch, seed) -> estimator -> phase window, on a rig of ``effects`` and ``condition``."""
    runs = available_runs()
    windows = phase_windows()
    out: dict[tuple[float, int], dict[str, dict[str, Errors]]] = {}
    for m in mismatches:
        for seed in seeds:
            log = record_log(
                work / f"shift_m{m:g}_s{seed}.log", m, seed, effects=effects, condition=condition
            )
            traces = replay_log(log, runs)
            out[(m, seed)] = {
                label: {w: window_errors(tr, win) for w, win in windows.items()}
                for label, tr in traces.items()
            }
    return out


def print_report(results: dict[tuple[float, int], dict[str, dict[str, Errors]]]) -> None:
    """Per-seed inertia figures with the ISS/valve reductions, then means over seeds per phase."""
    labels = list(next(iter(results.values())))
    phases = list(next(iter(next(iter(results.values())).values())))
    print("inertia phase, clutch B, MPa: RMS / peak / mean|e|  (ISS reduction vs valve: peak, mean)")
    for (m, seed), res in results.items():
        cells = "  ".join(
            f"{lab} {e.rms:.4f}/{e.peak:.4f}/{e.mean_abs:.4f}"
            for lab, e in ((lab, res[lab]["inertia"]) for lab in labels)
        )
        iss_e, val_e = res["iss"]["inertia"], res["valve"]["inertia"]
        print(
            f"  m={m:<5g} seed={seed}: {cells}   reduction {1 - iss_e.peak / val_e.peak:+.0%}, "
            f"{1 - iss_e.mean_abs / val_e.mean_abs:+.0%}"
        )
    print("\nmean over seeds, RMS error in MPa per phase window")
    mismatches = sorted({m for m, _ in results})
    print(f"  {'mismatch':>8} {'estimator':>10} " + " ".join(f"{p:>8}" for p in phases))
    for m in mismatches:
        for lab in labels:
            rows = [res[lab] for (mm, _), res in results.items() if mm == m]
            cells = " ".join(f"{np.mean([r[p].rms for r in rows]):8.4f}" for p in phases)
            print(f"  {m:8g} {lab:>10} {cells}")
    print("\nmean over seeds, inertia phase: ISS vs valve (peak and mean |e| reductions), ISS RMS worst seed")
    for m in mismatches:
        rows = [res for (mm, _), res in results.items() if mm == m]
        peak = np.mean([1 - r["iss"]["inertia"].peak / r["valve"]["inertia"].peak for r in rows])
        mean = np.mean([1 - r["iss"]["inertia"].mean_abs / r["valve"]["inertia"].mean_abs for r in rows])
        worst = max(r["iss"]["inertia"].rms for r in rows)
        print(f"  mismatch {m:g}: peak {peak:+.0%}, mean {mean:+.0%}, worst ISS RMS {worst:.4f} MPa")


def model_errors(mismatch: float, seeds: Sequence[int], work: Path) -> None:
    """Print the design's model-error figures (module docstring)."""
    dm = DrivelineModel.from_parameters()
    sc = load_scenario(SCENARIO)
    ci = CHANNEL_INDEX
    speed_rms: dict[Phase, list[float]] = {p: [] for p in SPEED_PHASES}
    speed_sup: dict[Phase, list[float]] = {p: [] for p in SPEED_PHASES}
    for seed in seeds:
        rig = Rig(sc, load_parameter_sets(), seed=seed, mismatch=mismatch, noiseless=True)
        block = rig.run(round(sc.duration / 1e-3))
        t, tr = block.times, block.truth
        w_e, w_t, w_c, p_b = (
            tr[:, ci[k]] for k in ("engine_speed", "turbine_speed", "output_speed", "ps3_b")
        )
        ratio = w_t / np.maximum(w_c, 1.0)
        slipping = (t >= sc.phases["torque"][0]) & (w_t - w_c > 2.0)
        masks = {
            Phase.TORQUE: slipping & (ratio > dm.i_1 * 0.995) & (t < sc.phases["torque"][1]),
            Phase.INERTIA: slipping & (ratio < dm.i_1 * 0.99) & (t < sc.phases["locked"][1]),
        }
        for phase in SPEED_PHASES:
            m = dm.speed_model(phase)
            # 10 ms moving mean of the 1 ms central difference: the observers' sample time.
            dy = np.convolve(np.gradient(m.output(w_t, w_c), t), np.ones(10) / 10.0, mode="same")
            res = [
                dy[i]
                - sum(x * y for x, y in zip(dm.phi_g(m, w_e[i], w_t[i], w_c[i]), (1.0, p_b[i]), strict=True))
                for i in np.flatnonzero(masks[phase])
            ]
            speed_rms[phase].append(float(np.sqrt(np.mean(np.square(res)))))
            speed_sup[phase].append(float(np.max(np.abs(res))))
    valve_rms, valve_sup = [], []
    for seed in seeds:
        log = record_log(work / f"model_errors_s{seed}.log", mismatch, seed)
        traces = replay_log(log, {"valve": RUNS["valve"]})
        errors = window_errors(traces["valve"], sc.phases["inertia"])
        valve_rms.append(errors.rms * 1e6)
        valve_sup.append(errors.peak * 1e6)
    for phase in SPEED_PHASES:
        print(
            f"{phase.name.lower()}: RMS of dy/dt - phi - g P_B per seed "
            + ", ".join(f"{v:.1f}" for v in speed_rms[phase])
            + f" rad/s^2; over seeds {np.sqrt(np.mean(np.square(speed_rms[phase]))):.1f}"
        )
        print(
            f"{phase.name.lower()}: supremum of |dy/dt - phi - g P_B| per seed "
            + ", ".join(f"{v:.1f}" for v in speed_sup[phase])
            + f" rad/s^2; over seeds {max(speed_sup[phase]):.1f}"
        )
    delta = float(np.sqrt(np.mean(np.square(valve_rms))))
    print(
        "valve model RMS error in the inertia window per seed "
        + ", ".join(f"{v / 1e3:.1f}" for v in valve_rms)
        + f" kPa; over seeds {delta / 1e3:.1f} kPa -> dbar_P = delta/tau_v = "
        f"{delta / dm.valve_time_constant:.4g} Pa/s"
    )
    sup = max(valve_sup)
    print(
        "valve model peak error in the inertia window per seed "
        + ", ".join(f"{v / 1e3:.1f}" for v in valve_sup)
        + f" kPa; supremum over seeds {sup / 1e3:.1f} kPa -> dbar_P = delta/tau_v = "
        f"{sup / dm.valve_time_constant:.4g} Pa/s"
    )


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mismatch", type=float, nargs="+", default=[0.0, 0.05, 0.10])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--model-errors", action="store_true", help="print the design's model-error bounds")
    parser.add_argument("--ideal", action="store_true", help="record on the ideal rig (docs/rig-realism.md)")
    parser.add_argument("--condition", choices=sorted(CONDITIONS), help="driving condition of the recordings")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        if args.model_errors:
            mismatch = 0.05 if args.mismatch == [0.0, 0.05, 0.10] else args.mismatch[0]
            model_errors(mismatch, args.seeds, Path(tmp))
            return
        effects = IDEAL if args.ideal else ALL_EFFECTS
        condition = CONDITIONS[args.condition] if args.condition else None
        print_report(evaluate(args.mismatch, args.seeds, Path(tmp), effects, condition))


if __name__ == "__main__":
    main()
