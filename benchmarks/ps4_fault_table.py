"""What the UKF's innovation monitor makes of each injected PS4 fault: the tables of docs/faults.md.

Each fault is recorded into the ``step`` scenario (mismatch 0.05, seed 0, as
``clutch-plant record --fault`` would) and the log replayed through the gateway
(``clutch-gateway replay``, clutch A on ``ukf``). Printed per fault: the alarms and gated
samples, when the fallback starts, the largest error |estimate - PS3| of the estimates
that went out ``ok`` from the fault's start to the detection, the largest error during the
fallback, and when the estimate is ``ok`` again. ``tests/gateway/test_sensor_faults.py``
asserts the same quantities for the first rows.

A second table puts faults into the ``sine``'s first fill (0.72 s, 30 ms before its kiss),
where the valve regulates and the UKF watches PS4 for the kiss: the kisses it saw in the
first two fills and the largest error in each of them.

Run::

    .venv/bin/python benchmarks/ps4_fault_table.py
"""

from __future__ import annotations

import argparse
import math
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from clutch_gateway.dbc import load_database
from clutch_gateway.gateway.config import load_config
from clutch_gateway.gateway.estimators.base import Source, Status
from clutch_gateway.gateway.replay import ReplayResult, replay
from clutch_gateway.plant.recorder import record_scenario

_MPA = 1.0e6
_SPIKES = tuple(f"spike:ps4_a=0.3MPa@{1.5 + 0.004 * k:.3f}" for k in range(15))
#: (label, fault specs, start of the fault in s, gateway options, log duration in s).
CASES: tuple[tuple[str, tuple[str, ...], float, str, float], ...] = (
    ("stuck:ps4_a@1.9+0.3", ("stuck:ps4_a@1.9+0.3",), 1.9, "", 2.6),
    ("the same, frozen_samples = 0", ("stuck:ps4_a@1.9+0.3",), 1.9,
     "[options.ukf]\nfrozen_samples = 0\n", 2.6),
    ("stuck:ps4_a@0.9+0.4", ("stuck:ps4_a@0.9+0.4",), 0.9, "", 2.6),
    ("drift:ps4_a=1MPa/s@1.3+0.5", ("drift:ps4_a=1MPa/s@1.3+0.5",), 1.3, "", 2.6),
    ("spike:ps4_a=0.3MPa@1.5", ("spike:ps4_a=0.3MPa@1.5",), 1.5, "", 1.8),
    ("15 spikes 4 ms apart from 1.5 s", _SPIKES, 1.5, "", 1.9),
    ("stuck:ps4_a=0.6MPa@1.5+0.3", ("stuck:ps4_a=0.6MPa@1.5+0.3",), 1.5, "", 2.6),
    ("offset:ps4_a=0.3MPa@1.3+0.5", ("offset:ps4_a=0.3MPa@1.3+0.5",), 1.3, "", 2.6),
    ("offset:ps4_a=0.1MPa@1.3+0.5", ("offset:ps4_a=0.1MPa@1.3+0.5",), 1.3, "", 2.6),
    ("drift:ps4_a=-1MPa/s@1.3+0.5", ("drift:ps4_a=-1MPa/s@1.3+0.5",), 1.3, "", 2.6),
    ("drift:ps4_a=1MPa/s@0.3+0.5", ("drift:ps4_a=1MPa/s@0.3+0.5",), 0.3, "", 2.6),
)


def _max(values: np.ndarray) -> float:
    return float(np.nanmax(values)) if values.size and np.isfinite(values).any() else math.nan


#: Faults in the sine's first fill: (label, fault specs); the logs run 2 s, two fills.
FILL_CASES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("no fault", ()),
    ("spike:ps4_a=0.06MPa@0.72", ("spike:ps4_a=0.06MPa@0.72",)),
    ("offset:ps4_a=0.03MPa@0.72+0.5", ("offset:ps4_a=0.03MPa@0.72+0.5",)),
)
#: The sine's first two fills and their kisses (at 0.75 and 1.75 s), s of scenario time.
FILLS = ((0.7, 0.8), (1.6, 1.9))


def _replayed(specs: Sequence[str], scenario: str, options: str, duration: float, work: Path,
              mismatch: float, seed: int) -> ReplayResult:
    """Record ``specs`` into ``scenario`` and replay the log, clutch A on ``ukf``."""
    db = load_database()
    log, out = work / "rig.log", work / "out.log"
    record_scenario(scenario, log, duration=duration, seed=seed, mismatch=mismatch, faults=specs)
    config_file = work / "gateway.toml"
    config_file.write_text(f'estimator = "A=ukf,B=model"\n{options}', encoding="utf-8")
    return replay(log, out, load_config({}, {}, config_file), db=db)


def measure(specs: Sequence[str], start: float, options: str, duration: float, work: Path,
            *, mismatch: float = 0.05, seed: int = 0) -> dict[str, float]:
    """Record ``specs`` into the step scenario, replay it and measure clutch A's response."""
    result = _replayed(specs, "step", options, duration, work, mismatch, seed)
    series = result.series["A"]
    time = series.time - result.start
    error = np.abs(series.pressure - series.ps3) / _MPA
    ok = series.status == Status.OK
    fallback = series.source == Source.MODEL
    stats = result.counts.clutches["A"]
    row = {"alarms": float(stats.nis_alarms), "gated": float(stats.nis_rejections), "detected": math.nan,
           "during": math.nan, "ok_again": math.nan}
    # Without a fallback, "before detection" runs to the end of the log.
    before = ok & (time >= start)
    if fallback.any():
        first = int(np.argmax(fallback))
        last = len(fallback) - 1 - int(np.argmax(fallback[::-1]))
        row["detected"] = float(time[first])
        before &= time < time[first]
        row["during"] = _max(error[first:last + 1])
        after = np.nonzero(ok[last + 1:])[0]
        if after.size:
            row["ok_again"] = float(time[last + 1 + after[0]])
    row["before"] = _max(error[before])
    return row


def measure_fill(specs: Sequence[str], work: Path, *, mismatch: float = 0.05,
                 seed: int = 0) -> tuple[int, list[float]]:
    """Record ``specs`` into the sine; the kisses seen and the largest error in each of :data:`FILLS`."""
    result = _replayed(specs, "sine", "", 2.0, work, mismatch, seed)
    series = result.series["A"]
    time = series.time - result.start
    error = np.abs(series.pressure - series.ps3) / _MPA
    return result.counts.clutches["A"].kiss_points, [_max(error[(time >= a) & (time < b)]) for a, b in FILLS]


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.parse_args(argv)
    print("step, mismatch 0.05, seed 0; errors |estimate - PS3| in MPa, times in s of scenario time")
    print(f"{'fault':34s} {'alarms':>6s} {'gated':>5s} {'detected':>8s} {'latency':>7s} "
          f"{'ok max before':>13s} {'fallback max':>12s} {'ok again':>8s}")
    for label, specs, start, options, duration in CASES:
        with tempfile.TemporaryDirectory() as tmp:
            r = measure(specs, start, options, duration, Path(tmp))
        latency = (r["detected"] - start) * 1e3
        print(f"{label:34s} {r['alarms']:6.0f} {r['gated']:5.0f} {r['detected']:8.3f} {latency:5.0f}ms "
              f"{r['before']:13.3f} {r['during']:12.3f} {r['ok_again']:8.3f}", flush=True)
    print("\nsine, mismatch 0.05, seed 0, 2 s: faults in the first fill, where the UKF watches for the kiss")
    print(f"{'fault':34s} {'kisses':>6s} {'max fill 1':>10s} {'max fill 2':>10s}")
    for label, specs in FILL_CASES:
        with tempfile.TemporaryDirectory() as tmp:
            kisses, fills = measure_fill(specs, Path(tmp))
        print(f"{label:34s} {kisses:6d} {fills[0]:10.3f} {fills[1]:10.3f}", flush=True)


if __name__ == "__main__":
    main()
