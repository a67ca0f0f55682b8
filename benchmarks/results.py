"""Regenerate the papers' figures and the accuracy and performance tables in one command.

``make results`` runs this from a checkout (it composes the plant, the gateway and the
benchmarks beside it): every product below is made from the rig and the gateway,
deterministic by seed, into ``results/`` as PNG figures and one Markdown page,
``results/README.md``. Each product's section and measured values are kept in
``results/sections/<product>.md`` and ``.json`` with the command, machine, date, wall and
CPU time of the run that made it, and the page is put together from all of them, so that
``--only`` remakes some products and keeps the others. The page's table of the papers'
numbers beside ours is computed from the kept values; ``--readme FILE`` also writes the key
figures and tables into FILE's generated block (``make results`` passes the repository's
README.md). The figures run in parallel over ``--jobs`` processes (default: the CPU count),
the accuracy table and the closed-loop tracking after them over the same, the performance
tables last and alone, so that nothing else of this command runs while they time.

Usage::

    .venv/bin/python benchmarks/results.py                     # everything, seeds 0-9
    .venv/bin/python benchmarks/results.py --quick --out /tmp/r # a tiny setting (the test suite's)
    .venv/bin/python benchmarks/results.py --only fig11 activity

Products (``--only`` takes these names):

- ``fig2``: the static map: steady PS4 and PS3 against the solenoid current, swept up and
  down on the rig, with the TCU's nominal map (UKF paper, Fig. 2).
- ``fig3``: the pilot pressure PS1 in the 0.3 A step (UKF paper, Fig. 3).
- ``activity``: the activity index of every element of the full model on ``step`` and
  ``sine`` (UKF paper, Fig. 5; ``clutch-plant activity``).
- ``fig6``: the reduced model (the open-loop ``model`` estimator) against the full model's
  PS3 on ``step`` and ``sine``, with the lag in the rise (UKF paper, Fig. 6).
- ``fig11``: PS1-PS4 in the step (UKF paper, Fig. 11; ``clutch-plant plot-step``).
- ``fig8``: the UKF on ``step`` and ``sine`` from its unknown initial state, with its
  2-sigma band (UKF paper, Fig. 8).
- ``iss``: the 1-2 upshift, speeds and clutch-B pressure, and the error of ``iss``,
  ``valve`` (L = 0) and ``smo`` with both gain sets, at the nominal and at the paper's
  off-nominal condition, one figure each (ISS paper, Figs. 3 and 4).
- ``fig12``: the closed loop tracking ``engage-disengage`` on the estimate, target, PS3 and
  the estimate with its 2-std band, engaging and disengaging (UKF paper, Fig. 12).
- ``accuracy``: :mod:`accuracy_table` over every scenario, both conditions, mismatch 0,
  0.05, 0.10 and seeds 0-9, its summary on the page and in full in ``accuracy.md``
  (``--quick``: ``step`` and ``shift-1-2``, one mismatch, one seed).
- ``tracking``: the closed loop of Fig. 12 (``engage-disengage``, both clutches ``ukf``) over
  seeds 0-9: the estimate's error against PS3 and the overshoot at the end of the fill.
- ``performance``: the benchmarks' own figures as a table of ratios, each against its
  baseline from the same run (``bench_ukf.py --backends-only``, ``bench_replay.py``,
  ``bench_plant.py``, ``bench_demo.py``, ``bench_memory.py``), and what each printed.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import re
import resource
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import IO, Any

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

MPA = 1e6


@dataclass(frozen=True)
class Settings:
    """What every product is made with."""

    out: Path
    quick: bool
    seed: int = 0


@dataclass(frozen=True)
class Product:
    """One made product: its Markdown section (figures linked by relative path)."""

    name: str
    markdown: str
    seconds: float = 0.0
    #: Measured numbers other parts of the page use (the papers' table, the README), JSON-able.
    values: dict[str, Any] = field(default_factory=dict)
    #: CPU seconds it took, its own and its finished child processes' (a machine others load
    #: stretches ``seconds``, hardly this).
    cpu_seconds: float = 0.0


def _pyplot():  # type: ignore[no-untyped-def]
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    return plt


def _save(fig: object, path: Path) -> str:
    plt = _pyplot()
    fig.savefig(path, dpi=110)  # type: ignore[attr-defined]
    plt.close(fig)
    return path.name


# --- plant figures ----------------------------------------------------------------------------


def fig2(s: Settings) -> Product:
    """Static map: the rig's settled PS4/PS3 on a current staircase up and down, and the TCU's map."""
    from clutch_gateway.plant import hydraulics
    from clutch_gateway.plant.parameters import default_parameters

    step_current = 0.02 if s.quick else 0.01
    hold = 0.3
    currents = np.round(np.arange(0.0, 0.30 + 1e-9, step_current), 6)
    sweep = np.concatenate((currents, currents[::-1]))
    p = hydraulics.pack(default_parameters("hydraulics"))
    x = hydraulics.initial_state(p)
    n = round(hold / hydraulics.DEFAULT_STEP)
    ps4, ps3 = [], []
    for i in sweep:
        x = hydraulics.advance(x, float(i), p, hydraulics.DEFAULT_STEP, n)
        pressures = hydraulics.sensor_pressures(x)
        ps4.append(pressures[3])
        ps3.append(pressures[2])
    half = len(currents)
    nominal = _tcu_static_map(currents)
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 5), constrained_layout=True)
    ax.plot(sweep[:half], np.array(ps4[:half]) / MPA, "o-", ms=3, label="rig PS4, current rising")
    ax.plot(sweep[half:], np.array(ps4[half:]) / MPA, "s--", ms=3, label="rig PS4, current falling")
    ax.plot(sweep[:half], np.array(ps3[:half]) / MPA, "-", lw=0.8, label="rig PS3, current rising")
    ax.plot(currents, nominal / MPA, "k:", lw=1.5, label="TCU valve map K_v f(i) (observers.toml)")
    ax.set_xlabel("solenoid current [A]")
    ax.set_ylabel("settled pressure [MPa]")
    ax.set_title(f"Fig. 2 static map: each current held {hold:g} s, swept up then down\n"
                 "(default actuator, constant supply)")
    ax.grid(True, alpha=0.3)
    ax.legend()
    name = _save(fig, s.out / "fig2_static_map.png")
    return Product("fig2", f"### Static map (UKF paper, Fig. 2)\n\n![static map]({name})\n")


def _tcu_static_map(currents: np.ndarray) -> np.ndarray:
    """The TCU's valve map K_v f(i) at each current, Pa (the ISS paper's (1c), identified on the rig)."""
    from clutch_gateway.gateway.estimators.driveline_model import DrivelineModel

    model = DrivelineModel.from_parameters()
    return np.array([model.valve_target(float(i)) for i in currents])


def fig3(s: Settings) -> Product:
    """PS1 in the 0.3 A step, zoomed on the rise and the fall."""
    from clutch_gateway.plant.step_response import simulate_step

    res = simulate_step()
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True, sharey=True)
    for ax, (t0, t1, what) in zip(axes, ((0.98, 1.10, "rise"), (1.98, 2.10, "fall")), strict=True):
        sel = (res.time >= t0) & (res.time <= t1)
        ax.plot(res.time[sel], res.pressures[sel, 0] / MPA, label="PS1 pilot (rig)")
        ax.step(res.time[sel], res.current[sel] * 0.8 / 0.3, where="post", color="0.5", lw=0.8,
                label="current, scaled: 0.3 A = 0.8 MPa")
        ax.set_xlabel("time [s]")
        ax.set_title(f"{what}")
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel("pressure [MPa]")
    axes[0].legend(loc="lower right")
    fig.suptitle("Fig. 3 solenoid-valve step: 0 -> 0.3 A at 1.00 s, 0 A at 2.00 s (nominal rig, noise-free)")
    name = _save(fig, s.out / "fig3_solenoid_step.png")
    return Product("fig3", f"### Solenoid-valve step (UKF paper, Fig. 3)\n\n![solenoid step]({name})\n")


def activity(s: Settings) -> Product:
    """Activity index bars on step and sine."""
    from clutch_gateway.plant.activity import CONSTRAINT, KEPT, activity_report, simulate
    from clutch_gateway.plant.parameters import default_parameters
    from clutch_gateway.plant.scenario import load_scenario

    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 6), constrained_layout=True)
    lines = ["### Activity index (UKF paper, Fig. 5)", ""]
    for ax, scenario in zip(axes, ("step", "sine"), strict=True):
        sc = load_scenario(scenario)
        trajectory = simulate(sc, default_parameters("hydraulics"), "A", sc.duration)
        report = activity_report(trajectory, scenario=scenario, clutch="A")
        rows = sorted(report.elements, key=lambda r: r.index)
        colors = {KEPT: "tab:blue", CONSTRAINT: "0.6"}
        ax.barh([r.element.name for r in rows], [max(100 * r.index, 1e-6) for r in rows],
                color=[colors.get(r.element.reduction, "tab:orange") for r in rows])
        ax.axvline(100 * report.threshold, color="k", ls=":", lw=1)
        ax.set_xscale("log")
        ax.set_xlabel("activity index [%] (log scale); dotted: threshold")
        ax.set_title(f"{scenario}, clutch A")
        ax.grid(True, axis="x", alpha=0.3)
    fig.suptitle("Fig. 5 activity index of the default actuator: blue kept by the UKF's reduced model, "
                 "orange dropped, grey replaced by a constraint")
    name = _save(fig, s.out / "fig5_activity.png")
    lines += [f"![activity index]({name})", ""]
    return Product("activity", "\n".join(lines))


def fig11(s: Settings) -> Product:
    """PS1-PS4 in the step (the plant's own plot-step)."""
    from clutch_gateway.plant.step_response import plot_step

    path = s.out / "fig11_step.png"
    plot_step(path)
    return Product("fig11", f"### Step response PS1-PS4 (UKF paper, Fig. 11)\n\n![step]({path.name})\n")


# --- gateway figures on recorded logs ------------------------------------------------------------


def _replay(s: Settings, scenario: str, estimators: str, work: Path, options: str = "",
            mismatch: float = 0.05, condition: str = "nominal") -> object:
    from clutch_gateway.gateway.config import load_config
    from clutch_gateway.gateway.replay import replay
    from clutch_gateway.plant.recorder import record_scenario

    log = _log_path(s, scenario, work, mismatch, condition)
    if not log.exists():
        record_scenario(scenario, log, seed=s.seed, mismatch=mismatch, condition=condition)
    cfg = work / f"{scenario}_{abs(hash((estimators, options)))}.toml"
    cfg.write_text(f'estimator = "{estimators}"\n{options}')
    return replay(log, config=load_config({}, {}, cfg))


def _log_path(s: Settings, scenario: str, work: Path, mismatch: float, condition: str) -> Path:
    return work / f"{scenario}_{condition}_s{s.seed}_m{mismatch:g}.log"


def fig6(s: Settings) -> Product:
    """The reduced model open loop against the rig's PS3 on step and sine, with the lag in the rise."""
    from clutch_gateway.plant.scenario import load_scenario

    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), constrained_layout=True)
    lags = []
    with tempfile.TemporaryDirectory() as tmp:
        for ax, scenario in zip(axes, ("step", "sine"), strict=True):
            result = _replay(s, scenario, "model", Path(tmp), mismatch=0.0)
            a = result.series["A"]  # type: ignore[attr-defined]
            ax.plot(a.time, a.ps3 / MPA, "k", lw=1.4, label="PS3, full model (rig)")
            ax.plot(a.time, a.pressure / MPA, "tab:blue", lw=1.0, label="reduced model (open loop)")
            rise = load_scenario(scenario).phases.get("fill_a")
            if rise is not None:
                lag = _lag_at_half(a.time, a.ps3, a.pressure, rise[0])
                lags.append((scenario, lag))
                ax.set_xlim(rise[0] - 0.05, rise[0] + 0.5)
            ax.set_xlabel("time [s]")
            ax.set_ylabel("clutch pressure [MPa]")
            ax.set_title(f"{scenario}, clutch A, mismatch 0, seed {s.seed}")
            ax.grid(True, alpha=0.3)
            ax.legend()
    name = _save(fig, s.out / "fig6_reduced_vs_full.png")
    text = "; ".join(f"{sc}: the reduced model reaches half the settled PS3 {1e3 * abs(lag):.1f} ms "
                     f"{'after' if lag > 0 else 'before'} the rig" for sc, lag in lags)
    title = "### Reduced against full model (UKF paper, Fig. 6)"
    return Product("fig6", f"{title}\n\n![reduced vs full]({name})\n\n"
                           f"{text} (the paper's full model lags its reduced one by about 7 ms).\n",
                   values={"lead_ms": {sc: -1e3 * lag for sc, lag in lags}, "seed": s.seed})


def _lag_at_half(t: np.ndarray, truth: np.ndarray, model: np.ndarray, start: float) -> float:
    """Time by which ``model`` crosses half the settled ``truth`` after ``start`` later than ``truth``, s."""
    sel = (t >= start) & (t <= start + 0.5) & np.isfinite(truth) & np.isfinite(model)
    tt, yt, ym = t[sel], truth[sel], model[sel]
    half = 0.5 * float(np.max(yt))
    return float(tt[np.argmax(ym >= half)] - tt[np.argmax(yt >= half)])


def fig8(s: Settings) -> Product:
    """The UKF from its unknown initial state on step and sine, with the 2-sigma band."""
    from clutch_gateway.gateway.report import replay_figure
    from clutch_gateway.plant.scenario import load_scenario

    names = []
    with tempfile.TemporaryDirectory() as tmp:
        for scenario in ("step", "sine"):
            result = _replay(s, scenario, "ukf", Path(tmp))
            fig = replay_figure(result, title=f"Fig. 8: UKF on {scenario}, mismatch 0.05, seed {s.seed}, "  # type: ignore[arg-type]
                                f"from its unknown initial state", phases=load_scenario(scenario).phases)
            names.append(_save(fig, s.out / f"fig8_ukf_{scenario}.png"))
    body = "\n\n".join(f"![UKF {n}]({n})" for n in names)
    return Product("fig8", f"### UKF with its 2-sigma band (UKF paper, Fig. 8)\n\n{body}\n")


def iss(s: Settings) -> Product:
    """The 1-2 upshift at the nominal and at the paper's off-nominal condition (one figure each)."""
    title = "### 1-2 upshift and the speed-based observers (ISS paper, Figs. 3 and 4)"
    parts = [title, ""]
    for condition in ("nominal", "off-nominal"):
        name = _iss_figure(s, condition)
        parts += [f"{condition.capitalize()} condition"
                  + (" (1725 kg, 5° grade, engine torque and converter capacity +15 %)"
                     if condition == "off-nominal" else " (1500 kg, level road)") + ":", "",
                  f"![shift, {condition}]({name})", ""]
    return Product("iss", "\n".join(parts))


def _iss_figure(s: Settings, condition: str) -> str:
    """The upshift's speeds, clutch-B pressure and the observers' errors at ``condition``; the PNG's name."""
    import accuracy_table

    from clutch_gateway.plant.scenario import load_scenario

    runs = {
        "iss": ("A=valve,B=iss", ""),
        "valve (L = 0)": ("A=valve,B=valve", ""),
        "smo, large gains": ("A=valve,B=smo", ""),
        "smo, small gains": ("A=valve,B=smo", '[options.smo]\ngains = "small"\n'),
    }
    phases = load_scenario("shift-1-2").phases
    plt = _pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(10, 10), constrained_layout=True, sharex=True)
    with tempfile.TemporaryDirectory() as tmp:
        results = {label: _replay(s, "shift-1-2", est, Path(tmp), opts, condition=condition)
                   for label, (est, opts) in runs.items()}
        from clutch_gateway.gateway.replay import ClutchSeries

        first = next(iter(results.values()))
        b: ClutchSeries = first.series["B"]  # type: ignore[attr-defined]
        axes[1].plot(b.time, b.ps3 / MPA, "k", lw=1.5, label="PS3 clutch B (rig truth)")
        for label, result in results.items():
            sb = result.series["B"]  # type: ignore[attr-defined]
            axes[1].plot(sb.time, sb.pressure / MPA, lw=0.9, label=label)
            axes[2].plot(sb.time, (sb.pressure - sb.ps3) / MPA, lw=0.9, label=label)
        log = _log_path(s, "shift-1-2", Path(tmp), 0.05, condition)
        speeds = _speeds(log)
        measured = accuracy_table.measured_shift(phases, accuracy_table.log_speeds(log))
    shown = (7.3, 8.8)
    for name, (t, w) in speeds.items():
        inside = (t >= shown[0]) & (t <= shown[1])
        axes[0].plot(t[inside], w[inside], label=name)
    for ax in axes:
        for i, (t0, t1) in enumerate(phases.values()):
            color = ("tab:green", "tab:blue", "tab:purple", "tab:cyan")[i % 4]
            ax.axvspan(t0, t1, color=color, alpha=0.1, lw=0,
                       label=f"scenario phase {list(phases)[i]}" if ax is axes[0] else None)
        if "inertia (speeds)" in measured:
            for k, t_edge in enumerate(measured["inertia (speeds)"]):
                ax.axvline(t_edge, color="k", ls="--", lw=0.8,
                           label="inertia phase from the rig's speeds" if ax is axes[0] and k == 0 else None)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper left", fontsize=8)
    axes[0].set_ylabel("speed [rpm]")
    axes[1].set_ylabel("pressure [MPa]")
    axes[2].set_ylabel("estimate - PS3 [MPa]")
    axes[2].set_ylim(-0.2, 0.2)
    axes[2].set_xlabel("time [s]")
    axes[2].set_xlim(*shown)
    what = ("nominal condition (1500 kg, level road)" if condition == "nominal" else
            "off-nominal condition (1725 kg, 5° grade, engine torque +15 %)")
    fig.suptitle(f"ISS paper Figs. 3-4: 1-2 upshift, {what},\nmismatch 0.05, seed {s.seed}, default rig; "
                 f"shaded: the scenario's phases {', '.join(phases)}")
    return _save(fig, s.out / f"iss_shift_{condition.replace('-', '_')}.png")


def fig12(s: Settings) -> Product:
    """The closed loop tracking engage-disengage on the default rig: target, PS3, estimate, 2-std band."""
    from closed_loop_table import Clock

    from clutch_gateway.hil.demo import DemoSettings, run_demo

    # The whole trajectory also at the quick setting: a shorter run would cut clutch B's phases.
    duration = 3.2
    path = s.out / "fig12_tracking.png"
    clock = Clock()
    with tempfile.TemporaryDirectory() as tmp:
        result = run_demo(DemoSettings(duration=duration, out_dir=Path(tmp), scenario="step", seed=s.seed,
                                       mismatch=0.05, control="engage-disengage", tracking_plot=path),
                          clock=clock.clock, sleep=clock.sleep)
    assert result.control is not None
    caption = "; ".join(
        f"clutch {c}: fill overshoot {m['fill_overshoot']:.3f} MPa (paper 0.125), estimate - PS3 max "
        f"{m['estimate']['max']:.3f} MPa (paper < 0.1), PS3 - target RMS {m['tracking']['rms']:.3f} MPa"
        for c, m in result.control.items() if m["fill_overshoot"] is not None)
    title = "### Closed-loop pressure tracking on the estimate (UKF paper, Fig. 12)"
    return Product("fig12", f"{title}\n\n![tracking]({path.name})\n\n{caption} (default rig, mismatch 0.05, "
                   f"seed {s.seed}; `clutch-gateway demo --control engage-disengage --plot FILE`).\n")


def _speeds(log: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    import can

    from clutch_gateway.dbc import load_database

    db = load_database()
    msg = db.get_message_by_name("RIG_Speeds")
    t, rows = [], []
    with can.LogReader(str(log)) as reader:
        for frame in reader:
            if frame.arbitration_id == msg.frame_id:
                t.append(frame.timestamp)
                rows.append(msg.decode(frame.data))
    return {name: (np.array(t), np.array([r[name] for r in rows], dtype=float))
            for name in ("EngineSpeed", "TurbineSpeed", "OutputSpeed")}


FIGURES: dict[str, Callable[[Settings], Product]] = {
    "fig2": fig2, "fig3": fig3, "activity": activity, "fig6": fig6, "fig11": fig11, "fig8": fig8, "iss": iss,
    "fig12": fig12,
}


# --- tables ---------------------------------------------------------------------------------------


def accuracy(s: Settings, jobs: int) -> Product:
    """The accuracy table (:mod:`accuracy_table`), full or quick: its summary here, in full beside."""
    import accuracy_table

    quick = ["--scenarios", "step", "shift-1-2", "--mismatch", "0.05", "--seeds", str(s.seed)]
    argv = quick if s.quick else []
    argv += ["--jobs", str(jobs), "--out", str(s.out / "accuracy.md"), "--json", str(s.out / "accuracy.json")]
    with open(os.devnull, "w") as quiet:
        stdout, sys.stdout = sys.stdout, quiet
        try:
            accuracy_table.main(argv)
        finally:
            sys.stdout = stdout
    everything = json.loads((s.out / "accuracy.json").read_text())
    rows = accuracy_table.judged(everything)
    summary = accuracy_table.summary_markdown(rows) + accuracy_table.diverged_markdown(everything)
    coverage = accuracy_table.coverage_markdown(rows)
    made = (s.out / "accuracy.md").read_text().splitlines()[0]
    text = (f"### Accuracy of every estimator\n\n{summary}\n#### Is the std calibrated?\n\n{coverage}\n"
            f"The full table, [accuracy.md](accuracy.md) ({len(rows)} rows of seeds; "
            f"{made[0].lower()}{made[1:]})\n")
    return Product("accuracy", text,
                   values={"summary": summary, "coverage": coverage, **paper_measures(rows)})


def _stats(values: Sequence[float]) -> dict[str, float]:
    """Mean, smallest and largest of the finite ``values`` and how many they are."""
    v = [float(x) for x in values if math.isfinite(x)]
    if not v:
        return {"n": 0}
    return {"mean": sum(v) / len(v), "min": min(v), "max": max(v), "n": len(v)}


def paper_measures(rows: Sequence[Mapping[str, Any]], mismatch: float = 0.05) -> dict[str, Any]:
    """What the papers' comparison needs of the accuracy rows, at ``mismatch`` on the default rig.

    ``ukf_max/<scenario>/<condition>``: per seed the UKF's largest error over the
    scenario's phases and active clutches, then :func:`_stats` over the seeds;
    ``ukf_max/warm-up bands/<condition>``: the same over the warm-up's oil bands;
    ``inertia/<estimator>/<condition>``: clutch B in the upshift's inertia phase as the
    rig's speeds show it (``inertia (speeds)``), the seeds' peak and mean absolute error.
    """
    chosen = [r for r in rows if r["mismatch"] == mismatch and r["rig"] == "default" and r["ticks"]]
    out: dict[str, Any] = {}
    for condition in sorted({str(r["condition"]) for r in chosen}):
        here = [r for r in chosen if r["condition"] == condition]
        for scenario, kind in (("step", "phase"), ("sine", "phase"), ("warm-up", "oil band")):
            worst: dict[int, float] = {}
            for r in here:
                if r["estimator"] == "ukf" and r["scenario"] == scenario and r["window"] == kind:
                    worst[r["seed"]] = max(worst.get(r["seed"], 0.0), float(r["peak"]))
            key = scenario if kind == "phase" else f"{scenario} bands"
            if worst:
                out[f"ukf_max/{key}/{condition}"] = _stats(list(worst.values()))
        for estimator in ("iss", "valve", "smo", "smo_small"):
            seeds = {int(r["seed"]): (float(r["peak"]), float(r["mean_abs"])) for r in here
                     if r["estimator"] == estimator and r["scenario"] == "shift-1-2" and r["clutch"] == "B"
                     and r["phase"] == "inertia (speeds)"}
            if seeds:
                out[f"inertia/{estimator}/{condition}"] = {
                    "peak": _stats([p for p, _ in seeds.values()]),
                    "mean_abs": _stats([m for _, m in seeds.values()]),
                }
    return out


def _closed_loop(seed: int) -> dict[str, Any]:
    """The closed loop of Fig. 12 (engage-disengage on both clutches, ``ukf``) for ``seed``: its metrics."""
    from closed_loop_table import Clock

    from clutch_gateway.hil.demo import DemoSettings, run_demo

    clock = Clock()
    with tempfile.TemporaryDirectory() as tmp:
        result = run_demo(DemoSettings(duration=3.2, out_dir=Path(tmp), scenario="step", seed=seed,
                                       estimator="ukf", control="engage-disengage"),
                          clock=clock.clock, sleep=clock.sleep)
    if result.control is None:
        raise RuntimeError("the closed-loop demo reported no tracking figures")
    return dict(result.control)


def tracking(s: Settings, jobs: int) -> Product:
    """Closed-loop tracking of Fig. 12 over the seeds: the estimate's error and the fill overshoot."""
    seeds = [s.seed] if s.quick else list(range(10))
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        runs = dict(zip(seeds, pool.map(_closed_loop, seeds), strict=True))
    cells: dict[str, Callable[[Mapping[str, Any]], object]] = {
        "estimate vs PS3 RMS": lambda c: c["estimate"]["rms"],
        "estimate vs PS3 max": lambda c: c["estimate"]["max"],
        "PS3 vs target RMS": lambda c: c["tracking"]["rms"],
        "PS3 vs target max": lambda c: c["tracking"]["max"],
        "fill overshoot": lambda c: c["fill_overshoot"],
    }
    lines = [
        "### Closed-loop tracking (UKF paper, Fig. 12): the numbers",
        "",
        f"`engage-disengage` on both clutches, the step scenario's rig (default effects), mismatch 0.05, "
        f"both clutches `ukf`, PI on the estimate; seeds {seeds[0]}-{seeds[-1]}; the demo's loop on an "
        "injected clock, so that no tick is late (`docs/control.md`). MPa, mean over the seeds "
        "(smallest-largest); the estimate judged while the controller is on, the tracking without the "
        "fast fill, the overshoot as max PS3 - target over the fill hold.",
        "",
        "| clutch | " + " | ".join(cells) + " |",
        "|---|" + "---|" * len(cells),
    ]
    for clutch in ("A", "B"):
        row = []
        for get in cells.values():
            st = _stats([_num(get(run[clutch])) for run in runs.values()])
            row.append(_fmt_stats(st, "{:.3f}"))
        lines.append(f"| {clutch} | " + " | ".join(row) + " |")

    def worst(get: Callable[[Mapping[str, Any]], object]) -> dict[str, float]:
        return _stats([max(_num(get(run[c])) for c in ("A", "B")) for run in runs.values()])

    values = {"estimate_max": worst(cells["estimate vs PS3 max"]),
              "fill_overshoot": worst(cells["fill overshoot"])}
    return Product("tracking", "\n".join(lines) + "\n", values=values)


def _num(x: object) -> float:
    return float(x) if isinstance(x, int | float) else math.nan


def _fmt_stats(st: Mapping[str, float], fmt: str) -> str:
    if not st.get("n"):
        return "n/a"
    if st["n"] == 1:
        return fmt.format(st["mean"])
    return f"{fmt.format(st['mean'])} ({fmt.format(st['min'])}-{fmt.format(st['max'])})"


#: Benchmarks of the performance table: key -> script and arguments (full, quick).
PERFORMANCE: dict[str, tuple[list[str], list[str]]] = {
    "ukf": (["bench_ukf.py", "--backends-only"], ["bench_ukf.py", "--backends-only"]),
    "replay": (["bench_replay.py", "--seconds", "60"], ["bench_replay.py", "--seconds", "1"]),
    "plant": (["bench_plant.py", "--seconds", "20", "--live-seconds", "10"],
              ["bench_plant.py", "--seconds", "1", "--live-seconds", "1", "--scenarios", "step"]),
    "demo": (["bench_demo.py", "--seconds", "20"], ["bench_demo.py", "--seconds", "1"]),
    "memory": (["bench_memory.py", "--minutes", "1,10,60", "--modes", "replay", "--tracemalloc-minutes", "1"],
               ["bench_memory.py", "--minutes", "1", "--modes", "replay", "--tracemalloc-minutes", "0"]),
    "memory-io": (["bench_memory.py", "--minutes", "1", "--modes", "io", "--tracemalloc-minutes", "0"],
                  ["bench_memory.py", "--minutes", "1", "--modes", "io", "--tracemalloc-minutes", "0"]),
}

#: A row of the performance table: what, ours, the same run's baseline, the ratio.
PerfRow = tuple[str, str, str, str]


def _floats(pattern: str, text: str) -> list[tuple[float, ...]]:
    return [tuple(float(g) for g in m.groups()) for m in re.finditer(pattern, text, re.MULTILINE)]


def _span(values: Sequence[float], fmt: str) -> str:
    lo, hi = min(values), max(values)
    return fmt.format(lo) if fmt.format(lo) == fmt.format(hi) else f"{fmt.format(lo)}-{fmt.format(hi)}"


def performance_rows(out: Mapping[str, str]) -> list[PerfRow]:
    """The performance table from what the benchmarks printed (``out``: :data:`PERFORMANCE` key -> stdout).

    A figure a benchmark did not print gives a row saying so, so that a change of its
    output shows in the table (and fails the test) rather than vanishing.
    """
    rows: list[PerfRow] = []

    def missing(what: str, key: str) -> None:
        rows.append((what, f"not found in the output of {PERFORMANCE[key][0][0]}", "", ""))

    ukf = out.get("ukf", "")
    compiled = _floats(r"^\s+\S+\s+compiled\s+([\d.]+)", ukf)
    filterpy = _floats(r"^\s+\S+\s+filterpy\s+([\d.]+)", ukf)
    ratio = _floats(r"^\s+\S+\s+ratio\s+([\d.]+)", ukf)
    if compiled and filterpy and ratio:
        rows.append(("UKF `Estimator.step`, one clutch, mean per shipped scenario",
                     f"compiled {_span([c[0] for c in compiled], '{:.1f}')} µs",
                     f"filterpy backend {_span([f[0] for f in filterpy], '{:.0f}')} µs",
                     f"{_span([r[0] for r in ratio], '{:.1f}')}x faster"))
    else:
        missing("UKF step against filterpy", "ukf")

    rep = out.get("replay", "")
    seconds = _floats(r"^log: \S+, ([\d.]+) s", rep)
    read = _floats(r"^\[\.log\]\s+python-can read alone:\s+([\d.]+) s", rep)
    floor = _floats(r"^\[\.log\] floor, python-can read \+ cantools decode:\s+([\d.]+) s", rep)
    ukf_replay = _floats(r"^\[\.log\] replay, both clutches ukf, --out \.log:\s+([\d.]+) s, "
                         r"([\d.]+)x real time", rep)
    if seconds and read and floor and ukf_replay:
        t, factor = ukf_replay[0]
        rows.append((f"replay of {seconds[0][0]:g} s of `shift-1-2`, both clutches `ukf`, `--out` candump",
                     f"{t:.2f} s ({factor:.1f}x real time)", f"python-can's bare read {read[0][0]:.2f} s",
                     f"{t / read[0][0]:.1f}x the bare read ({t / floor[0][0]:.1f}x read + cantools decode)"))
    else:
        missing("replay against python-can's bare read", "replay")

    plant = out.get("plant", "")
    record = _floats(r"^\S+\s+\d+\s+([\d.]+)\s+([\d.]+)x\s+[\d.]+x\s+[\d.]+\s+[\d.]+x", plant)
    record_s = _floats(r"^record, ([\d.]+) s of each scenario", plant)
    if record and record_s:
        rows.append((f"`clutch-plant record`, {record_s[0][0]:g} s of each shipped scenario, candump",
                     f"{_span([w for w, _ in record], '{:.2f}')} s wall", f"{record_s[0][0]:g} s real time",
                     f"{_span([f for _, f in record], '{:.1f}')}x real time"))
    else:
        missing("record against real time", "plant")
    tick = {name: mean for name, mean in
            ((m.group(1), float(m.group(2))) for m in
             re.finditer(r"^(\S+(?: \(ideal\))?)\s+([\d.]+)\s+[\d.]+\s+[\d.]+\s+\d+\s+[\d.]+\s+[\d.]+x",
                         plant, re.M))}
    pairs = [(tick[n], tick[f"{n} (ideal)"]) for n in tick
             if not n.endswith("(ideal)") and f"{n} (ideal)" in tick]
    if pairs:
        rows.append(("plant tick, live path (both actuators, powertrain, sensors, framing), default rig",
                     f"mean {_span([d for d, _ in pairs], '{:.1f}')} µs",
                     f"ideal rig {_span([i for _, i in pairs], '{:.1f}')} µs",
                     f"{_span([d / i for d, i in pairs], '{:.2f}')}x the ideal rig"))
    else:
        missing("plant tick, default against ideal rig", "plant")
    live = _floats(r"^live ([\d.]+) s on virtual bus: p50\s+(\d+) us\s+p99\s+(\d+) us\s+max\s+(\d+) us\s+"
                   r"skipped ticks (\d+)", plant)
    idle = _floats(r"^baseline idle deadline loop [\d.]+ s:\s+p50\s+(\d+) us\s+p99\s+(\d+) us"
                   r"\s+max\s+(\d+) us", plant)
    if live and idle:
        secs, p50, p99, mx, skipped = live[0]
        rows.append((f"`clutch-plant run`, {secs:g} s live on the virtual bus: lateness p50 / p99 / max",
                     f"{p50:.0f} / {p99:.0f} / {mx:.0f} µs, {skipped:.0f} ticks skipped",
                     f"idle deadline loop {idle[0][0]:.0f} / {idle[0][1]:.0f} / {idle[0][2]:.0f} µs",
                     f"max {_ratio(mx, idle[0][2])}"))
    else:
        missing("plant live broadcast against the idle loop", "plant")

    demo = out.get("demo", "")
    d = _floats(r"^demo ([\d.]+) s", demo)
    loop = _floats(r"skipped (\d+) of (\d+) ticks \(([\d.]+) %.*lateness p50\s+(\d+) us\s+p99\s+(\d+) us"
                   r"\s+max\s+(\d+) us", demo)
    base = _floats(r"^baseline idle loop [\d.]+ s: p50\s+(\d+) us\s+p99\s+(\d+) us\s+max\s+(\d+) us", demo)
    if d and loop and base:
        skipped, ticks, pct, p50, p99, mx = loop[0]
        rows.append((f"demo, rig + gateway (both `ukf`) in one 1 kHz loop, {d[0][0]:g} s: lateness "
                     "p50 / p99 / max",
                     f"{p50:.0f} / {p99:.0f} / {mx:.0f} µs",
                     f"idle deadline loop {base[0][0]:.0f} / {base[0][1]:.0f} / {base[0][2]:.0f} µs",
                     f"p99 {_ratio(p99, base[0][1])}, max {_ratio(mx, base[0][2])}"))
        rows.append(("the same: ticks skipped (run late, unsent)", f"{skipped:.0f}",
                     f"{ticks:.0f} ticks scheduled", f"{pct:.2f} % of the ticks"))
    else:
        missing("live loop lateness and skipped ticks", "demo")

    mem = out.get("memory", "")
    # minutes, frames, ticks, wall s, CPU s, VmHWM MB
    row = r"^\s+([\d.]+)\s+\d+\s+\d+\s+[\d.]+\s+([\d.]+)\s+([\d.]+)\s+"
    table = _floats(row, mem.split("mode replay", 1)[-1])
    io = _floats(row, out.get("memory-io", ""))
    if table and io:
        m0, c0, h0 = table[0]
        rows.append((f"peak memory (VmHWM) of a replay, {m0:g} min log, both `model`, no series",
                     f"{h0:.1f} MB",
                     f"its input and output alone (python-can read, candump write) {io[0][2]:.1f} MB",
                     f"{h0 / io[0][2]:.2f}x"))
        for m, c, h in table[1:]:
            rows.append((f"replay of a {m:g} min log: CPU time and peak memory", f"{c:.1f} s, {h:.1f} MB",
                         f"{m0:g} min log {c0:.1f} s, {h0:.1f} MB",
                         f"time {c / c0:.2f}x for {m / m0:g}x the log "
                         f"({(c / m) / (c0 / m0):.2f}x per minute), "
                         f"memory {h / h0:.3f}x"))
    else:
        missing("replay time and memory against log length", "memory")
    return rows


def _ratio(a: float, b: float) -> str:
    return f"{a / b:.1f}x" if b > 0 else ("equal (both 0)" if a == 0 else "n/a (baseline 0)")


#: Benchmarks of :data:`PERFORMANCE` whose figures do not depend on what else runs: peak
#: memory, and time as the replay's own CPU seconds. They start with the figures and run
#: beside them and the accuracy table (the 60 min replay alone takes a third of the run
#: on this 2-core machine); the others wait for them and run alone.
BESIDE = ("memory",)


def _argv(s: Settings, key: str) -> list[str]:
    full, quick = PERFORMANCE[key]
    return quick if s.quick else full


def _bench(argv: Sequence[str]) -> tuple[float, subprocess.CompletedProcess[str]]:
    """Run ``benchmarks/argv[0]`` with the rest of ``argv``: its wall time, s, and what it did."""
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, str(HERE / argv[0]), *argv[1:]],
                          capture_output=True, text=True, check=False)
    return time.perf_counter() - t0, done


@dataclass
class _Background:
    """One benchmark running in the background: its process, output files, start and end, s."""

    proc: subprocess.Popen[str]
    out: IO[str]
    err: IO[str]
    started: float
    ended: float = math.nan

    def wait(self) -> None:
        self.proc.wait()
        self.ended = time.perf_counter()


class Beside:
    """The benchmarks of :data:`BESIDE`, each started at once, in the background.

    Each is started from the calling thread, its output going to a temporary file; a
    thread per benchmark only waits for its exit, to time it, and holds nothing that the
    process pools forked meanwhile could need. :meth:`results` waits for them all.
    """

    def __init__(self, s: Settings) -> None:
        self._runs: dict[str, tuple[_Background, threading.Thread]] = {}
        for key in BESIDE:
            argv = _argv(s, key)
            out, err = tempfile.TemporaryFile("w+"), tempfile.TemporaryFile("w+")  # noqa: SIM115 (closed in results)
            proc = subprocess.Popen([sys.executable, str(HERE / argv[0]), *argv[1:]], stdout=out, stderr=err,
                                    text=True)
            run = _Background(proc, out, err, time.perf_counter())
            waiter = threading.Thread(target=run.wait, daemon=True)
            waiter.start()
            self._runs[key] = (run, waiter)

    def results(self) -> dict[str, tuple[float, subprocess.CompletedProcess[str]]]:
        """Each benchmark's wall time, s, and what it did, once all have ended."""
        done = {}
        for key, (run, waiter) in self._runs.items():
            waiter.join()
            texts = []
            for f in (run.out, run.err):
                f.seek(0)
                texts.append(f.read())
                f.close()
            done[key] = (run.ended - run.started,
                         subprocess.CompletedProcess(run.proc.args, run.proc.returncode, *texts))
        return done


def performance(s: Settings, jobs: int, beside: Beside | None = None) -> Product:
    """Each benchmark of :data:`PERFORMANCE` run alone, but those ``beside`` ran (:data:`BESIDE`);
    the table of ratios, and what each printed."""
    runs = beside.results() if beside is not None else {}
    outputs: dict[str, str] = {}
    raw = []
    for key in PERFORMANCE:
        argv = _argv(s, key)
        took, done = runs[key] if key in runs else _bench(argv)
        last = done.stderr.strip().splitlines()[-1:]
        status = "" if done.returncode == 0 else f" (exit {done.returncode}: {last})"
        where = ", beside the figures and the accuracy table" if key in runs else ""
        outputs[key] = done.stdout if done.returncode == 0 else ""
        raw += [f"#### {key}", "", f"`python benchmarks/{' '.join(argv)}`, {took:.0f} s{where}{status}", "",
                "```", done.stdout.rstrip(), "```", ""]
    table = performance_table(performance_rows(outputs))
    alone = ("Each benchmark ran alone, after every other product, but "
             + ", ".join(f"`{k}`" for k in runs)
             + ", which started with the figures and ran beside them and the accuracy table: its peak "
             "memory does not depend on what else runs, and its times are the replay's CPU seconds."
             if runs else "Each benchmark ran alone, after every other product.")
    text = "\n".join(["### Performance (each against its baseline from the same run)", "",
                      f"{alone} Each one's output is below the table.",
                      "",
                      table, "", *raw])
    return Product("performance", text, values={"table": table})


def performance_table(rows: Sequence[PerfRow]) -> str:
    """The rows as a Markdown table."""
    out = ["| what | ours | baseline (same run) | ratio |", "|---|---|---|---|"]
    out += [f"| {' | '.join(r)} |" for r in rows]
    return "\n".join(out) + "\n"


#: The tables, made after the figures, each over ``--jobs`` processes (the performance alone).
TABLES: dict[str, Callable[[Settings, int], Product]] = {
    "accuracy": accuracy, "tracking": tracking, "performance": performance,
}


# --- the papers' numbers ---------------------------------------------------------------------------


#: How a row measures ours: every product's values -> (our figure, falls short), None if not measured.
Measure = Callable[[Mapping[str, Mapping[str, Any]]], tuple[str, bool] | None]


@dataclass(frozen=True)
class PaperRow:
    """One number of a paper and how ours is measured against it.

    ``measure`` takes every product's values and returns our figure's text and whether
    it falls short of the paper's, or None when the product that measures it was not made.
    """

    paper: str
    claim: str
    theirs: str
    product: str
    measure: Measure
    why: str


def _bound(product: str, key: str, limit: float, part: str | None = None) -> Measure:
    """Ours: the worst seed's error (``values[product][key][part]``) against the bound ``limit``, MPa."""

    def measure(values: Mapping[str, Mapping[str, Any]]) -> tuple[str, bool] | None:
        st = values.get(product, {}).get(key)
        if st and part is not None:
            st = st.get(part)
        if not st or not st.get("n"):
            return None
        return (f"{_fmt_stats(st, '{:.3f}')} MPa over {st['n']} seed(s); worst {st['max']:.3f}",
                st["max"] > limit)

    return measure


def _lead(values: Mapping[str, Mapping[str, Any]]) -> tuple[str, bool] | None:
    lead = values.get("fig6", {}).get("lead_ms", {})
    if "step" not in lead:
        return None
    return (f"the reduced model leads the rig by {lead['step']:.1f} ms in the step's rise (mismatch 0, "
            f"seed {values['fig6'].get('seed', 0)})", abs(lead["step"]) > 7.0)


def _reduction(kind: str, condition: str, paper: float) -> Measure:
    """Ours: 1 - (ISS's error / the L = 0 valve model's), means over the seeds, inertia phase."""

    def measure(values: Mapping[str, Mapping[str, Any]]) -> tuple[str, bool] | None:
        acc = values.get("accuracy", {})
        iss_, valve = acc.get(f"inertia/iss/{condition}"), acc.get(f"inertia/valve/{condition}")
        if not iss_ or not valve or not iss_[kind].get("n"):
            return None
        a, b = iss_[kind]["mean"], valve[kind]["mean"]
        red = 1.0 - a / b
        change = f"{100 * red:.0f} % lower" if red >= 0 else f"{-100 * red:.0f} % higher"
        return (f"{change} ({a:.4f} against {b:.4f} MPa, mean over {iss_[kind]['n']} seed(s))", red < paper)

    return measure


def _smo(condition: str) -> Measure:
    def measure(values: Mapping[str, Mapping[str, Any]]) -> tuple[str, bool] | None:
        acc = values.get("accuracy", {})
        got = [acc.get(f"inertia/{e}/{condition}") for e in ("iss", "smo", "smo_small")]
        if not all(got):
            return None
        a, b, c = (g["mean_abs"]["mean"] for g in got if g)
        return (f"mean abs error: iss {a:.4f}, smo large gains {b:.4f}, small gains {c:.4f} MPa",
                a >= min(b, c))

    return measure


#: The papers' numbers as docs/models.md, docs/estimators.md and docs/control.md cite them.
PAPER_ROWS: tuple[PaperRow, ...] = (
    PaperRow("UKF [A]", "estimation error in the step test, nominal condition", "below 0.1 MPa", "accuracy",
             _bound("accuracy", "ukf_max/step/nominal", 0.1),
             "the default rig's valve (driver dead time, hysteresis, friction, leakage, rippling line) "
             "is not in the TCU's reduced model; the excess is a few ticks at the kiss; on the ideal rig "
             "the same seeds stay under 0.1 MPa (docs/rig-realism.md, benchmarks/ukf_excess.py)"),
    PaperRow("UKF [A]", "estimation error in the sine test, nominal condition", "below 0.1 MPa", "accuracy",
             _bound("accuracy", "ukf_max/sine/nominal", 0.1),
             "the sine's slow fills are regulated, and their kiss must be seen as a step in PS4 under the "
             "default rig's 5-9 kPa of pump and driver ripple; a kiss seen some ms off puts the estimate "
             "off while the pressure rises (docs/estimators.md, kiss-point detection, tuned on seeds 0-4)"),
    PaperRow("UKF [A]", "estimation error at 30-90 °C oil (the warm-up's bands; [A] tested at 40 °C)",
             "below 0.1 MPa", "accuracy", _bound("accuracy", "ukf_max/warm-up bands/nominal", 0.1),
             "the TCU's calibration is identified at 40 °C; viscosity, leakage, coil resistance and "
             "clutch friction move with the oil (docs/rig-realism.md); the excess is a few ticks at "
             "kisses, which PS4 shows only some ms after they happen (benchmarks/ukf_excess.py, "
             "docs/estimators.md)"),
    PaperRow("UKF [A]", "estimation error while tracking the engage-disengage trajectory (Fig. 12)",
             "below 0.1 MPa", "tracking", _bound("tracking", "estimate_max", 0.1),
             "the fill and the release on the default rig, whose dead time and hysteresis the TCU's "
             "model lacks (docs/control.md)"),
    PaperRow("UKF [A]", "overshoot at the end of the fill in tracking (Fig. 12)", "0.125 MPa", "tracking",
             _bound("tracking", "fill_overshoot", 0.125),
             "the PI gains are designed on the nominal first-order valve and leave the default rig's "
             "dead time and hysteresis to the integral (docs/control.md)"),
    PaperRow("UKF [A]", "reduced against full model: lag of the full model in the rise (Fig. 6)",
             "about 7 ms", "fig6", _lead,
             "the reduction drops orifice 1, which damps the spool's stroke for 10-20 ms "
             "(docs/estimators.md), and the default rig adds the driver's 1.5 ms dead time and the "
             "coil's lag (docs/rig-realism.md)"),
    *(PaperRow("ISS [B]", f"ISS against L = 0: {what} error in the inertia phase, {cond} condition",
               f"{100 * paper:.0f} % lower", "accuracy", _reduction(kind, cond, paper),
               "the peaks sit at the phase's edges: its first samples, before the ratio has fallen the 1 % "
               "by which the observer knows the phase (there the estimate is the valve model's), and "
               "lock-up; in between the speed model's own error, about 10 kPa, is the valve map's size "
               "(docs/estimators.md)" if cond == "nominal" else
               "the observer's speed model is the nominal car (1500 kg, level road, nominal engine map); "
               "off-nominal its model error grows, and [B] also finds its hard case degrades the estimate "
               "(docs/rig-realism.md)")
      for cond in ("nominal", "off-nominal") for kind, what, paper in (("peak", "peak", 0.35),
                                                                      ("mean_abs", "mean", 0.31))),
    *(PaperRow("ISS [B]", f"ISS error in the inertia phase, {cond} condition", "within 0.05 MPa", "accuracy",
               _bound("accuracy", f"inertia/iss/{cond}", 0.05, "peak"),
               "the design's offset bound from the suprema of the model errors, as [B]'s, is 0.044 MPa "
               "once the initial error has decayed; the peaks are the phase's first samples, and "
               "off-nominal the speed model's own error grows (docs/estimators.md)")
      for cond in ("nominal", "off-nominal")),
    *(PaperRow("ISS [B]", f"ISS against the sliding-mode observer, both gain sets, inertia phase, "
               f"{cond} condition", "ISS lower than both", "accuracy", _smo(cond),
               "the SMO's gain sets are this project's engineering choices, [B]'s Table III was not "
               "available (docs/estimators.md)")
      for cond in ("nominal", "off-nominal")),
)


def papers_table(values: Mapping[str, Mapping[str, Any]]) -> str:
    """The papers' numbers beside ours, with where ours falls short and why (computed from ``values``)."""
    out = [
        "Ours at mismatch 0.05 on the default rig; a bound is judged on the worst seed, a reduction on the "
        "means over the seeds; the inertia phase is the one the rig's speeds show (`inertia (speeds)`). "
        "[A] the UKF paper, [B] the ISS paper (`docs/models.md` §1.1).",
        "",
        "| paper | what | theirs | ours | verdict, and why ours fails where it does |",
        "|---|---|---|---|---|",
    ]
    for row in PAPER_ROWS:
        got = row.measure(values)
        if got is None:
            ours = (f"not measured: the run that made `{row.product}` had no such case"
                    if row.product in values else f"not measured: product `{row.product}` not made")
            verdict = "not measured"
        else:
            ours, short = got
            verdict = f"**fails**: {row.why}" if short else "meets it"
        out.append(f"| {row.paper} | {row.claim} | {row.theirs} | {ours} | {verdict} |")
    return "\n".join(out) + "\n"


# --- the page ----------------------------------------------------------------------------------------


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    system = f"{platform.system()} {platform.release()}"
    return f"{cpu}, {os.cpu_count()} CPUs, {system}, Python {platform.python_version()}"


def _sections(out: Path) -> Path:
    return out / "sections"


def store(out: Path, product: Product, run: Mapping[str, str]) -> None:
    """Keep ``product``'s section and values in ``out/sections/`` with the run that made it."""
    where = _sections(out)
    where.mkdir(parents=True, exist_ok=True)
    (where / f"{product.name}.md").write_text(product.markdown)
    meta = {"name": product.name, "seconds": round(product.seconds, 1), "run": dict(run),
            "cpu_seconds": round(product.cpu_seconds, 1), "values": product.values}
    (where / f"{product.name}.json").write_text(json.dumps(meta, indent=1, sort_keys=True) + "\n")


def stored(out: Path) -> dict[str, tuple[str, dict[str, Any]]]:
    """Name -> (section, meta) of every product kept in ``out/sections/``, in the registry's order."""
    found = {}
    for name in [*FIGURES, *TABLES]:
        md, meta = _sections(out) / f"{name}.md", _sections(out) / f"{name}.json"
        if md.exists() and meta.exists():
            found[name] = (md.read_text(), json.loads(meta.read_text()))
    return found


def page(out: Path) -> str:
    """``out/README.md``: every stored section, the runs that made them, and the papers' table."""
    sections = stored(out)
    runs: list[dict[str, str]] = []
    for _, meta in sections.values():
        if meta["run"] not in runs:
            runs.append(meta["run"])
    values = {name: meta["values"] for name, (_, meta) in sections.items()}
    lines = [
        "# Results",
        "",
        "Every figure and table below is regenerated from the plant and the gateway by `make results`",
        "(`python benchmarks/results.py`); each product names the run that last made it.",
        "",
        "| product | seconds | CPU seconds | run |",
        "|---|---|---|---|",
        *(f"| {name} | {meta['seconds']:.0f} | {meta.get('cpu_seconds', 0):.0f}"
          f" | {runs.index(meta['run']) + 1} |" for name, (_, meta) in sections.items()),
        "",
        *(f"{i}. `{r['command']}`, {r['when']}, on {r['machine']}" for i, r in enumerate(runs, 1)),
        "",
        "### The papers' numbers beside ours",
        "",
        papers_table(values),
        *(md for md, _ in sections.values()),
    ]
    return "\n".join(lines) + "\n"


README_BEGIN = "<!-- results.py: begin (generated by `make results`; edits here are overwritten) -->"
README_END = "<!-- results.py: end -->"


#: Every figure, in the order the README shows them, with its alternative text.
README_FIGURES: tuple[tuple[str, str], ...] = (
    ("iss_shift_nominal.png", "ISS paper, Figs. 3-4: the 1-2 upshift and the speed-based observers, nominal"),
    ("iss_shift_off_nominal.png", "the same at the ISS paper's off-nominal condition"),
    ("fig8_ukf_step.png", "UKF paper, Fig. 8: the UKF on the step from a wrong initial state, 2-sigma band"),
    ("fig8_ukf_sine.png", "the same on the sine"),
    ("fig12_tracking.png", "UKF paper, Fig. 12: closed-loop tracking, engaging and disengaging"),
    ("fig6_reduced_vs_full.png", "UKF paper, Fig. 6: the reduced against the full model, step and sine"),
    ("fig11_step.png", "UKF paper, Fig. 11: the step response of PS1-PS4"),
    ("fig3_solenoid_step.png", "UKF paper, Fig. 3: the solenoid step"),
    ("fig2_static_map.png", "UKF paper, Fig. 2: the static map"),
    ("fig5_activity.png", "UKF paper, Fig. 5: the activity index of every element"),
)


def readme_block(out: Path, readme: Path) -> str:
    """What the README shows of ``out``: key figures, the summary, the papers' and the performance tables."""
    sections = stored(out)
    rel = os.path.relpath(out.resolve(), readme.resolve().parent)
    values = {name: meta["values"] for name, (_, meta) in sections.items()}

    def made(name: str) -> str:
        if name not in sections:
            return f"*(not made yet: `python benchmarks/results.py --only {name}`)*"
        run = sections[name][1]["run"]
        return f"*Made by `{run['command']}`, {run['when']}, on {run['machine']}.*"

    parts = [README_BEGIN, ""]
    for png, alt in README_FIGURES:
        if (out / png).exists():
            parts += [f"![{alt}]({rel}/{png})", ""]
    parts += ["**The papers' numbers beside ours** " + made("accuracy"), "", papers_table(values)]
    if "accuracy" in values and "summary" in values["accuracy"]:
        parts += ["**Accuracy, summary at 5 % mismatch** " + made("accuracy"), "",
                  values["accuracy"]["summary"].replace("`accuracy.md`",
                                                        f"[`{rel}/accuracy.md`]({rel}/accuracy.md)")]
    if "accuracy" in values and "coverage" in values["accuracy"]:
        parts += ["**Is the std a TCU receives calibrated?** " + made("accuracy"), "",
                  values["accuracy"]["coverage"]]
    if "performance" in values:
        parts += ["**Performance** " + made("performance"), "", values["performance"]["table"]]
    parts += [f"Every other figure and table: [`{rel}/README.md`]({rel}/README.md).", "", README_END]
    return "\n".join(parts)


def readme_problem(readme: Path) -> str | None:
    """Why ``readme`` cannot take the generated block, or None."""
    try:
        text = readme.read_text()
    except OSError as err:
        return f"--readme {readme}: {err.strerror or err}"
    if text.count(README_BEGIN) != 1 or text.count(README_END) != 1 or \
            text.index(README_BEGIN) > text.index(README_END):
        return f"--readme {readme}: no generated block (one {README_BEGIN!r}, then one {README_END!r})"
    return None


def update_readme(readme: Path, block: str) -> None:
    """Replace the generated block of ``readme`` (between the markers) with ``block``."""
    head, rest = readme.read_text().split(README_BEGIN, 1)
    tail = rest.split(README_END, 1)[1]
    readme.write_text(head + block + tail)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("results"))
    parser.add_argument("--quick", action="store_true", help="a tiny setting: one seed, short runs")
    parser.add_argument("--only", nargs="+", choices=[*FIGURES, *TABLES],
                        help="make only these; the page keeps the other products' sections from earlier runs")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--seed", type=int, default=0, help="seed of the figures' logs")
    parser.add_argument("--readme", type=Path,
                        help="also write the key figures and tables into this README's generated block")
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.error("--jobs must be at least 1")
    # Refused before the work: a run of 20 minutes must not end on a README it cannot write.
    if args.readme is not None and (problem := readme_problem(args.readme)) is not None:
        print(f"error: {problem}", file=sys.stderr)
        return 1
    wanted = set(args.only or [*FIGURES, *TABLES])
    args.out.mkdir(parents=True, exist_ok=True)
    s = Settings(args.out, args.quick, args.seed)
    command = "python benchmarks/results.py " + " ".join(sys.argv[1:] if argv is None else argv)
    run = {"command": command.strip(), "machine": _machine(),
           "when": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")}
    t_start = time.perf_counter()
    beside = Beside(s) if "performance" in wanted else None
    figures = [name for name in FIGURES if name in wanted]
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        started = {pool.submit(_timed, FIGURES[name], s): name for name in figures}
        for done, future in enumerate(as_completed(started), 1):
            store(args.out, future.result(), run)
            print(f"figures {done}/{len(figures)}: {started[future]}", file=sys.stderr, flush=True)
    for name, make in TABLES.items():
        if name in wanted:
            print(f"{name} ...", file=sys.stderr, flush=True)
            product = _timed(partial(performance, beside=beside) if name == "performance" else make, s,
                             args.jobs)
            store(args.out, product, run)
            print(f"{name}: {product.seconds:.0f} s", file=sys.stderr, flush=True)
    (args.out / "README.md").write_text(page(args.out))
    if args.readme is not None:
        update_readme(args.readme, readme_block(args.out, args.readme))
    print(f"wrote {args.out / 'README.md'} ({time.perf_counter() - t_start:.0f} s)", file=sys.stderr)
    return 0


def _cpu() -> float:
    """CPU seconds of this process and of its children that have ended."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def _timed(fn: Callable[..., Product], *a: object) -> Product:
    t0, c0 = time.perf_counter(), _cpu()
    p = fn(*a)
    return Product(p.name, p.markdown, time.perf_counter() - t0, p.values, _cpu() - c0)


if __name__ == "__main__":
    raise SystemExit(main())
