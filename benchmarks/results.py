"""Regenerate the papers' figures and the accuracy and performance tables in one command.

``make results`` runs this from a checkout (it composes the plant, the gateway and the
benchmarks beside it): every product below is made from the rig and the gateway,
deterministic by seed, into ``results/`` as PNG figures and one Markdown page,
``results/README.md``, which names the command, the machine and the time each product
took. The figures run in parallel over ``--jobs`` processes (default: the CPU count), the
accuracy table after them over the same, the performance tables last and alone, so that
nothing else runs while they time.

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
  ``valve`` (L = 0) and ``smo`` with both gain sets (ISS paper, Figs. 3 and 4).
- ``fig12``: the closed loop tracking ``engage-disengage`` on the estimate, target, PS3 and
  the estimate with its 2-std band, engaging and disengaging (UKF paper, Fig. 12).
- ``accuracy``: :mod:`accuracy_table` over every scenario, mismatch 0, 0.05, 0.10 and
  seeds 0-9 (``--quick``: one scenario, one mismatch, one seed).
- ``performance``: the benchmarks' own figures, each against its baseline from the same
  run (``bench_ukf.py --backends-only``, ``bench_replay.py``, ``bench_plant.py``,
  ``bench_memory.py``), printed as they print them.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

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
            mismatch: float = 0.05) -> object:
    from clutch_gateway.gateway.config import load_config
    from clutch_gateway.gateway.replay import replay
    from clutch_gateway.plant.recorder import record_scenario

    log = work / f"{scenario}_s{s.seed}_m{mismatch:g}.log"
    if not log.exists():
        record_scenario(scenario, log, seed=s.seed, mismatch=mismatch)
    cfg = work / f"{scenario}_{abs(hash((estimators, options)))}.toml"
    cfg.write_text(f'estimator = "{estimators}"\n{options}')
    return replay(log, config=load_config({}, {}, cfg))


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
                           f"{text} (the paper's reduced model lags its rig by about 7 ms).\n")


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
    """The 1-2 upshift: speeds, clutch-B pressure and the observers' errors."""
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
        results = {label: _replay(s, "shift-1-2", est, Path(tmp), opts)
                   for label, (est, opts) in runs.items()}
        from clutch_gateway.gateway.replay import ClutchSeries

        first = next(iter(results.values()))
        b: ClutchSeries = first.series["B"]  # type: ignore[attr-defined]
        axes[1].plot(b.time, b.ps3 / MPA, "k", lw=1.5, label="PS3 clutch B (rig truth)")
        for label, result in results.items():
            sb = result.series["B"]  # type: ignore[attr-defined]
            axes[1].plot(sb.time, sb.pressure / MPA, lw=0.9, label=label)
            axes[2].plot(sb.time, (sb.pressure - sb.ps3) / MPA, lw=0.9, label=label)
        speeds = _speeds(Path(tmp) / f"shift-1-2_s{s.seed}_m0.05.log")
    shown = (7.3, 8.8)
    for name, (t, w) in speeds.items():
        inside = (t >= shown[0]) & (t <= shown[1])
        axes[0].plot(t[inside], w[inside], label=name)
    for ax in axes:
        for i, (t0, t1) in enumerate(phases.values()):
            color = ("tab:green", "tab:blue", "tab:purple", "tab:cyan")[i % 4]
            ax.axvspan(t0, t1, color=color, alpha=0.1, lw=0)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper left", fontsize=8)
    axes[0].set_ylabel("speed [rpm]")
    axes[1].set_ylabel("pressure [MPa]")
    axes[2].set_ylabel("estimate - PS3 [MPa]")
    axes[2].set_ylim(-0.2, 0.2)
    axes[2].set_xlabel("time [s]")
    axes[2].set_xlim(*shown)
    fig.suptitle(f"ISS paper Figs. 3-4: 1-2 upshift, nominal condition, mismatch 0.05, seed {s.seed}; "
                 f"shaded: {', '.join(phases)}")
    name = _save(fig, s.out / "iss_shift_nominal.png")
    title = "### 1-2 upshift and the speed-based observers (ISS paper, Figs. 3 and 4)"
    return Product("iss", f"{title}\n\n![shift]({name})\n")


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
    """The accuracy table (:mod:`accuracy_table`) at the full or the quick setting."""
    import accuracy_table

    argv = (["--scenarios", "step", "--mismatch", "0.05", "--seeds", str(s.seed)] if s.quick else [])
    argv += ["--jobs", str(jobs), "--out", str(s.out / "accuracy.md"), "--json", str(s.out / "accuracy.json")]
    with open(os.devnull, "w") as quiet:
        stdout, sys.stdout = sys.stdout, quiet
        try:
            accuracy_table.main(argv)
        finally:
            sys.stdout = stdout
    table = (s.out / "accuracy.md").read_text()
    return Product("accuracy", f"### Accuracy of every estimator\n\n{table}")


#: Benchmarks of the performance table: script and arguments (full, quick).
PERFORMANCE: dict[str, tuple[list[str], list[str]]] = {
    "UKF step, compiled against filterpy": (["bench_ukf.py", "--backends-only"],
                                            ["bench_ukf.py", "--backends-only"]),
    "replay against python-can's read + cantools' decode": (["bench_replay.py", "--seconds", "60"],
                                                            ["bench_replay.py", "--seconds", "1"]),
    "record against real time, plant tick, live broadcast": (
        ["bench_plant.py", "--seconds", "20", "--live-seconds", "10"],
        ["bench_plant.py", "--seconds", "1", "--live-seconds", "1", "--scenarios", "step"]),
    "live loop: lateness and skipped ticks at 1 kHz": (["bench_demo.py", "--seconds", "20"],
                                                       ["bench_demo.py", "--seconds", "1"]),
    "replay time and memory against log length": (
        ["bench_memory.py", "--minutes", "1,10,60", "--modes", "replay", "--tracemalloc-minutes", "1"],
        ["bench_memory.py", "--minutes", "1", "--modes", "io", "--tracemalloc-minutes", "0"]),
}


def performance(s: Settings) -> Product:
    """Each benchmark of :data:`PERFORMANCE` run alone, its output kept as it prints it."""
    parts = ["### Performance (each against its baseline from the same run)", ""]
    for title, (full, quick) in PERFORMANCE.items():
        argv = quick if s.quick else full
        t0 = time.perf_counter()
        done = subprocess.run([sys.executable, str(HERE / argv[0]), *argv[1:]],
                              capture_output=True, text=True, check=False)
        took = time.perf_counter() - t0
        last = done.stderr.strip().splitlines()[-1:]
        status = "" if done.returncode == 0 else f" (exit {done.returncode}: {last})"
        parts += [f"#### {title}", "", f"`python benchmarks/{' '.join(argv)}`, {took:.0f} s{status}", "",
                  "```", done.stdout.rstrip(), "```", ""]
    return Product("performance", "\n".join(parts))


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


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("results"))
    parser.add_argument("--quick", action="store_true", help="a tiny setting: one seed, short runs")
    parser.add_argument("--only", nargs="+", choices=[*FIGURES, "accuracy", "performance"])
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--seed", type=int, default=0, help="seed of the figures' logs")
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.error("--jobs must be at least 1")
    wanted = set(args.only or [*FIGURES, "accuracy", "performance"])
    args.out.mkdir(parents=True, exist_ok=True)
    s = Settings(args.out, args.quick, args.seed)
    t_start = time.perf_counter()
    made: dict[str, Product] = {}
    figures = [name for name in FIGURES if name in wanted]
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        started = {pool.submit(_timed, FIGURES[name], s): name for name in figures}
        for done, future in enumerate(as_completed(started), 1):
            made[started[future]] = future.result()
            print(f"figures {done}/{len(figures)}: {started[future]}", file=sys.stderr, flush=True)
    if "accuracy" in wanted:
        print("accuracy table ...", file=sys.stderr, flush=True)
        made["accuracy"] = _timed(accuracy, s, args.jobs)
    if "performance" in wanted:
        print("performance tables (alone) ...", file=sys.stderr, flush=True)
        made["performance"] = _timed(performance, s)
    elapsed = time.perf_counter() - t_start
    command = "python benchmarks/results.py " + " ".join(sys.argv[1:] if argv is None else argv)
    order = [*FIGURES, "accuracy", "performance"]
    page = [
        "# Results",
        "",
        f"Made by `{command.strip()}` in {elapsed / 60:.1f} min on {_machine()}.",
        "Every figure and table below is regenerated by that command from the plant and the gateway.",
        "",
        "| product | seconds |",
        "|---|---|",
        *(f"| {name} | {made[name].seconds:.0f} |" for name in order if name in made),
        "",
        *(made[name].markdown for name in order if name in made),
    ]
    (args.out / "README.md").write_text("\n".join(page) + "\n")
    print(f"wrote {args.out / 'README.md'} ({elapsed:.0f} s)", file=sys.stderr)
    return 0


def _timed(fn: Callable[..., Product], *a: object) -> Product:
    t0 = time.perf_counter()
    p = fn(*a)
    return Product(p.name, p.markdown, time.perf_counter() - t0)


if __name__ == "__main__":
    raise SystemExit(main())
