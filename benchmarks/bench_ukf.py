"""Cost and accuracy of the UKF clutch-pressure estimator (gateway/estimators/ukf.py).

Prints:

0. the cost of one ``Estimator.step`` of one clutch on a recorded log, with the compiled
   backend and with the filterpy one (same process, same inputs, one after the other): mean,
   p50 and p99 in us and their ratio;
1. the cost of one UKF step (predict + update) of one clutch with the vectorised sigma-point
   propagation, next to filterpy's plain per-sigma-point loop on the same model and filter
   (same process, same inputs), their ratio, and the cost of a whole ``Estimator.step``;
2. the accuracy table of the issue: on logs from the rig (``clutch_gateway.plant.recorder.record``, as
   ``clutch-plant record`` writes them, default sensor noise) of the scenarios ``step`` and
   ``sine`` for clutch A at ``--mismatch`` 0, 0.05 and 0.10 and several seeds, the RMS and
   maximum error against PS3 after 0.2 s of the UKF, of the open-loop ``model`` and of the
   naive guess "clutch pressure = PS4".

Run::

    .venv/bin/python benchmarks/bench_ukf.py [--seeds 3] [--out DIR] [--backends-only] [--ideal]

The logs are read back with python-can's ``LogReader`` and decoded with cantools, one
estimator step per 1 ms tick, as the gateway's replay would.
"""

from __future__ import annotations

import argparse
import itertools
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import can
import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from clutch_gateway.dbc import load_database
from clutch_gateway.dbc.units import PA_PER_MPA
from clutch_gateway.gateway.estimators.base import (
    ClutchInputs,
    Estimator,
    EstimatorContext,
    InputState,
    Measurement,
)
from clutch_gateway.gateway.estimators.model import ModelEstimator
from clutch_gateway.gateway.estimators.ukf import Mode, UkfEstimator, measure
from clutch_gateway.plant.effects import ALL_EFFECTS, IDEAL
from clutch_gateway.plant.recorder import record_scenario

#: Settling window left out of the metrics, s (the issue's "after 0.2 s").
SETTLE = 0.2
_INVALID = Measurement(float("nan"), InputState.INVALID, float("inf"))


@dataclass(frozen=True)
class ClutchLog:
    """One clutch's signals of a rig log, one row per 1 ms tick (SI units)."""

    time: np.ndarray
    current: np.ndarray
    ps4: np.ndarray
    ps3: np.ndarray


def record_log(scenario: str, path: Path, *, mismatch: float, seed: int, ideal: bool = False) -> Path:
    """Record ``scenario`` to ``path`` as ``clutch-plant record --mismatch M --seed S [--ideal]`` does."""
    record_scenario(scenario, path, seed=seed, mismatch=mismatch, effects=IDEAL if ideal else ALL_EFFECTS)
    return path


def read_log(path: Path, clutch: str = "A") -> ClutchLog:
    """Decode ``RIG_Solenoid`` and ``RIG_Pressures<clutch>`` of a log into per-tick arrays.

    Each tick's pressure frame follows its solenoid frame, so the k-th frames of the two
    messages belong to tick k; the tick time is that of the solenoid frame.
    """
    db = load_database()
    sol = db.get_message_by_name("RIG_Solenoid")
    prs = db.get_message_by_name(f"RIG_Pressures{clutch}")
    t: list[float] = []
    cur: list[float] = []
    ps4: list[float] = []
    ps3: list[float] = []
    for msg in can.LogReader(str(path)):
        if msg.arbitration_id == sol.frame_id:
            t.append(msg.timestamp)
            cur.append(float(sol.decode(msg.data)[f"Current{clutch}"]))
        elif msg.arbitration_id == prs.frame_id:
            values = prs.decode(msg.data)
            ps4.append(float(values["PS4"]) * PA_PER_MPA)
            ps3.append(float(values["PS3"]) * PA_PER_MPA)
    n = min(len(t), len(ps4))
    return ClutchLog(np.asarray(t[:n]) - t[0], np.asarray(cur[:n]), np.asarray(ps4[:n]), np.asarray(ps3[:n]))


def inputs_at(log: ClutchLog, k: int, clutch: str = "A") -> ClutchInputs:
    """The gateway's view of tick ``k``: fresh current and PS4, no speeds."""
    return ClutchInputs(
        clutch,
        Measurement(float(log.current[k]), InputState.OK, 0.0),
        Measurement(float(log.ps4[k]), InputState.OK, 0.0),
        _INVALID,
        _INVALID,
        _INVALID,
    )


def run_estimator(estimator: Estimator, log: ClutchLog, clutch: str = "A") -> np.ndarray:
    """Step ``estimator`` on every tick of ``log``; return its pressure estimates in Pa."""
    out = np.empty(log.time.size)
    for k in range(log.time.size):
        out[k] = estimator.step(inputs_at(log, k, clutch), float(log.time[k]) + 1.0).pressure
    return out


def errors(estimate: np.ndarray, log: ClutchLog, settle: float = SETTLE) -> tuple[float, float]:
    """RMS and maximum absolute error against PS3 after ``settle`` s, in MPa."""
    sel = log.time >= settle - 1e-9
    err = (estimate[sel] - log.ps3[sel]) / PA_PER_MPA
    return float(np.sqrt(np.mean(err**2))), float(np.max(np.abs(err)))


def plain_filter(ukf: UkfEstimator) -> UnscentedKalmanFilter:
    """filterpy's own UKF and sigma points (per-point loops) on the same model and noises as ``ukf``."""
    f = ukf.filter
    points = MerweScaledSigmaPoints(
        f._dim_x, alpha=f.points_fn.alpha, beta=f.points_fn.beta, kappa=f.points_fn.kappa
    )
    plain = UnscentedKalmanFilter(
        dim_x=f._dim_x, dim_z=1, dt=f._dt, hx=measure, fx=ukf.propagate_point, points=points
    )
    plain.x, plain.P, plain.Q, plain.R = f.x.copy(), f.P.copy(), f.Q.copy(), f.R.copy()
    return plain


def _time_per_call(fn: Callable[[], object], repeat: int) -> float:
    fn()
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(repeat):
            fn()
        best = min(best, (time.perf_counter() - t0) / repeat)
    return best


def _step_times(est: Estimator, log: ClutchLog, clutch: str) -> np.ndarray:
    """Wall time of each ``est.step`` over ``log``, ns (inputs built before the clock starts)."""
    ticks = [inputs_at(log, k, clutch) for k in range(log.time.size)]
    now = (log.time + 1.0).tolist()
    out = np.empty(len(ticks), dtype=np.int64)
    clock = time.perf_counter_ns
    for k, tick in enumerate(ticks):
        t0 = clock()
        est.step(tick, now[k])
        out[k] = clock() - t0
    return out


def bench_backends(outdir: Path, scenarios: Sequence[str] = ("step", "sine", "shift-1-2")) -> None:
    """Print the distribution of one ``Estimator.step`` per backend on recorded logs, and the ratio.

    The backends alternate log by log in one process, so that a load on the machine falls on
    both alike; the first 50 ticks (a filter that starts) are included.
    """
    print("UKF Estimator.step, one clutch, per backend (us; same process, same inputs):")
    print(f"  {'scenario':10s} {'backend':9s} {'mean':>7s} {'p50':>7s} {'p99':>7s} {'max':>8s}")
    for scenario in scenarios:
        log = read_log(record_log(scenario, outdir / f"{scenario}-cost.log", mismatch=0.05, seed=0), "A")
        stats = {}
        for backend in ("compiled", "filterpy"):
            ctx = EstimatorContext(options=MappingProxyType({"backend": backend}))
            # A first, untimed pass: numba's cache load and filterpy's first calls.
            run_estimator(UkfEstimator("A", 1000.0, ctx), ClutchLog(log.time[:50], log.current[:50],
                                                                     log.ps4[:50], log.ps3[:50]))
            us = _step_times(UkfEstimator("A", 1000.0, ctx), log, "A") / 1e3
            stats[backend] = (float(np.mean(us)), float(np.percentile(us, 50)), float(np.percentile(us, 99)),
                              float(np.max(us)))
            mean, p50, p99, top = stats[backend]
            print(f"  {scenario:10s} {backend:9s} {mean:7.1f} {p50:7.1f} {p99:7.1f} {top:8.1f}")
        c, f = stats["compiled"], stats["filterpy"]
        print(f"  {scenario:10s} ratio     {f[0] / c[0]:7.1f} {f[1] / c[1]:7.1f} {f[2] / c[2]:7.1f}"
              "  (filterpy / compiled)")


def bench_cost(repeat: int = 2000) -> None:
    """Print the cost of one predict + update, vectorised and plain, and of a gateway step."""
    config = EstimatorContext(options=MappingProxyType({"backend": "filterpy"}))
    ukf = UkfEstimator("A", 1000.0, config)
    ukf.filter.Q = np.diag(ukf._q_density * 1e-3)
    plain = plain_filter(ukf)
    x0, p0 = ukf.filter.x.copy(), ukf.filter.P.copy()
    z = np.array([0.6])

    def step(f: UnscentedKalmanFilter) -> Callable[[], None]:
        def run() -> None:
            f.x, f.P = x0.copy(), p0.copy()
            f.predict(dt=1e-3, current=0.2)
            f.update(z)

        return run

    t_vec = _time_per_call(step(ukf.filter), repeat)
    t_plain = _time_per_call(step(plain), repeat)
    # PS4 with the transducer's noise: an exactly constant one is a frozen sensor, and the
    # estimator would time its open-loop fallback instead of the filter.
    noisy = 0.6e6 + np.random.default_rng(0).normal(0.0, 3e3, repeat)
    log = ClutchLog(np.arange(repeat) * 1e-3, np.full(repeat, 0.2), noisy, np.zeros(repeat))

    def gateway_step(est: UkfEstimator, log: ClutchLog) -> Callable[[], None]:
        ticks = itertools.count()

        def run() -> None:
            k = next(ticks)
            est.step(inputs_at(log, k % repeat), 1.0 + k * 1e-3)

        return run

    est = UkfEstimator("A", 1000.0, config)
    t_gw = _time_per_call(gateway_step(est, log), repeat)
    assert est.mode is Mode.FILTER, est.mode
    frozen = ClutchLog(log.time, log.current, np.full(repeat, 0.6e6), log.ps3)
    fallback = UkfEstimator("A", 1000.0, config)
    t_fallback = _time_per_call(gateway_step(fallback, frozen), repeat)
    assert fallback.mode is Mode.FALLBACK, fallback.mode
    print("UKF step cost, one clutch (predict + update, best of 5):")
    print(f"  vectorised compute_process_sigmas: {t_vec * 1e6:7.1f} us")
    print(f"  filterpy per-sigma-point loop:     {t_plain * 1e6:7.1f} us")
    print(f"  ratio vectorised / plain:          {t_vec / t_plain:7.2f}")
    print(
        f"  whole UkfEstimator.step, filterpy: {t_gw * 1e6:7.1f} us"
        f"  -> 2 clutches at 1 kHz: {1e-3 / (2 * t_gw):.1f}x real time"
    )
    print(f"  the same in its open-loop fallback: {t_fallback * 1e6:6.1f} us  (frozen PS4)")


def bench_accuracy(seeds: Sequence[int], mismatches: Sequence[float], outdir: Path, *,
                   ideal: bool = False) -> None:
    """Print the accuracy table (MPa, after SETTLE) over scenarios, mismatches and seeds."""
    config = EstimatorContext()
    rig = "ideal" if ideal else "default"
    print(f"\nAccuracy against PS3, clutch A, after {SETTLE} s (MPa), {rig} rig; RMS / max; "
          "ratio = RMS ukf / RMS model")
    print(
        f"{'scenario':8s} {'mism':>5s} {'seed':>4s} | {'ukf rms':>8s} {'ukf max':>8s} | "
        f"{'model rms':>9s} {'model max':>9s} | {'PS4 rms':>8s} {'PS4 max':>8s} | {'ratio':>5s}"
    )
    for scenario in ("step", "sine"):
        for mismatch in mismatches:
            for seed in seeds:
                path = record_log(scenario, outdir / f"{scenario}_{mismatch:g}_{seed}.log", mismatch=mismatch,
                                  seed=seed, ideal=ideal)
                log = read_log(path, "A")
                u_rms, u_max = errors(run_estimator(UkfEstimator("A", 1000.0, config), log), log)
                m_rms, m_max = errors(run_estimator(ModelEstimator("A", 1000.0, config), log), log)
                n_rms, n_max = errors(log.ps4, log)
                print(
                    f"{scenario:8s} {mismatch:5.2f} {seed:4d} | {u_rms:8.4f} {u_max:8.4f} | "
                    f"{m_rms:9.4f} {m_max:9.4f} | {n_rms:8.4f} {n_max:8.4f} | {u_rms / m_rms:5.2f}"
                )


def main(argv: Sequence[str] | None = None) -> None:
    """Command line: ``--seeds N``, ``--mismatch M ...``, ``--out DIR``, ``--no-cost``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3, help="seeds per scenario and mismatch (default 3)")
    parser.add_argument("--mismatch", type=float, nargs="+", default=[0.0, 0.05, 0.10])
    parser.add_argument("--out", type=Path, default=None, help="directory for the logs (default: temporary)")
    parser.add_argument("--no-cost", action="store_true", help="skip the timing")
    parser.add_argument("--backends-only", action="store_true",
                        help="only the per-backend cost of Estimator.step")
    parser.add_argument("--ideal", action="store_true",
                        help="the accuracy on the ideal rig (clutch-plant record --ideal), not the default")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        outdir = args.out or Path(tmp)
        outdir.mkdir(parents=True, exist_ok=True)
        if not args.no_cost:
            bench_backends(outdir)
            if args.backends_only:
                return
            bench_cost()
        bench_accuracy(range(args.seeds), args.mismatch, outdir, ideal=args.ideal)


if __name__ == "__main__":
    main()
