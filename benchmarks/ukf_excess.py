"""Where the UKF's error exceeds a bound: how many ticks, how long, and how fast PS3 moves there.

Issue 14's goal for the UKF is a maximum error of 0.1 MPa in every phase at 40-90 °C and
5 % mismatch; the accuracy table (``benchmarks/accuracy_table.py``) gives each window's
peak, which says how far above the bound the worst tick is but not how many ticks are
there or why. For each scenario and seed this records the log as ``clutch-plant record
--scenario S --seed N --mismatch M`` does (default rig, nominal condition), replays it
with ``ukf`` on both clutches as ``clutch-gateway replay`` does, and finds the ticks whose
``|estimate - PS3|`` exceeds ``--bound`` while the estimate went out ``ok``. Consecutive
ticks form one excursion; each is printed with its start, length, largest error and the
largest |dPS3/dt| over it and the 5 ms before (MPa/s, from the rig's PS3 samples), and the
summary gives the share of ticks above the bound and of excursions in a fast transient
(|dPS3/dt| above ``--fast``). An estimate that lags a transient by d seconds is off by
about d |dPS3/dt|: at 25 MPa/s, 4 ms of lag is 0.1 MPa.

Run::

    .venv/bin/python benchmarks/ukf_excess.py                         # seeds 5-9, mismatch 0.05
    .venv/bin/python benchmarks/ukf_excess.py --seeds 0 1 --scenarios step sine

Asserts nothing; prints a table.
"""

from __future__ import annotations

import argparse
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from clutch_gateway.gateway.config import load_config
from clutch_gateway.gateway.estimators.base import Status
from clutch_gateway.gateway.replay import replay
from clutch_gateway.plant.recorder import record_scenario

_MPA = 1.0e6
#: Ticks before an excursion over which the PS3 slope is also taken, s.
LOOK_BACK = 0.005


@dataclass(frozen=True)
class Excursion:
    """Consecutive ticks of one clutch whose ``ok`` estimate is off by more than the bound."""

    scenario: str
    seed: int
    clutch: str
    start: float
    ticks: int
    peak: float
    slope: float


def excursions(time: np.ndarray, ps3: np.ndarray, estimate: np.ndarray, ok: np.ndarray,
               bound: float) -> list[tuple[int, int]]:
    """Index ranges [i, j) of consecutive ticks where ``ok`` and ``|estimate - ps3| > bound``."""
    over = ok & np.isfinite(ps3) & np.isfinite(estimate) & (np.abs(estimate - ps3) > bound)
    edges = np.diff(np.r_[0, over.astype(np.int8), 0])
    return list(zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist(), strict=True))


def run(scenarios: Sequence[str], seeds: Sequence[int], mismatch: float,
        bound: float) -> tuple[list[Excursion], int]:
    """Every excursion above ``bound`` (Pa) of ``ukf`` on the logs, and the ``ok`` ticks judged."""
    config = load_config({"estimator": "ukf"}, environ={})
    found: list[Excursion] = []
    judged = 0
    with tempfile.TemporaryDirectory() as tmp:
        for scenario in scenarios:
            for seed in seeds:
                log = Path(tmp) / f"{scenario}-{seed}.log"
                record_scenario(scenario, log, seed=seed, mismatch=mismatch)
                result = replay(log, config=config)
                for clutch, s in result.series.items():
                    ok = s.status == int(Status.OK)
                    judged += int(np.count_nonzero(ok & np.isfinite(s.ps3)))
                    t = s.time - s.time[0]
                    rate = np.abs(np.gradient(s.ps3, t))
                    for i, j in excursions(t, s.ps3, s.pressure, ok, bound):
                        back = int(np.searchsorted(t, t[i] - LOOK_BACK))
                        found.append(Excursion(scenario, seed, clutch, float(t[i]), j - i,
                                               float(np.nanmax(np.abs(s.pressure[i:j] - s.ps3[i:j]))),
                                               float(np.nanmax(rate[back:j]))))
    return found, judged


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=["step", "step-b", "sine", "shift-1-2", "warm-up"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[5, 6, 7, 8, 9])
    parser.add_argument("--mismatch", type=float, default=0.05)
    parser.add_argument("--bound", type=float, default=0.1, help="MPa")
    parser.add_argument("--fast", type=float, default=10.0, help="|dPS3/dt| of a fast transient, MPa/s")
    args = parser.parse_args(argv)
    found, judged = run(args.scenarios, args.seeds, args.mismatch, args.bound * _MPA)
    print(f"ukf, mismatch {args.mismatch:g}, seeds {' '.join(map(str, args.seeds))}: excursions above "
          f"{args.bound:g} MPa (estimate ok)")
    print("| scenario | seed | clutch | start s | ticks | peak MPa | max abs dPS3/dt MPa/s |")
    print("|---|---|---|---|---|---|---|")
    for e in found:
        print(f"| {e.scenario} | {e.seed} | {e.clutch} | {e.start:.3f} | {e.ticks} | {e.peak / _MPA:.3f} "
              f"| {e.slope / _MPA:.1f} |")
    ticks = sum(e.ticks for e in found)
    fast = [e for e in found if e.slope > args.fast * _MPA]
    share = 100 * ticks / max(judged, 1)
    print(f"\n{len(found)} excursion(s), {ticks} tick(s) of {judged} judged ({share:.4f} %); "
          f"longest {max((e.ticks for e in found), default=0)} tick(s); "
          f"{len(fast)} of {len(found)} in a transient faster than {args.fast:g} MPa/s")


if __name__ == "__main__":
    main()
