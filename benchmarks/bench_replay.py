"""Replay throughput: the gateway over a recorded log, against merely reading and decoding it.

Usage::

    python benchmarks/bench_replay.py [--seconds 60] [--estimator ukf] [--scenario sine]

Records ``--seconds`` of a scenario (looping its inputs' last values beyond its end) to a
candump log, then in the same process times (1) python-can reading the log and cantools
decoding every frame, the floor any replay stands on, and (2) ``clutch-gateway replay``
of the same log with both clutches on the estimator given, at 1 kHz. Prints both as
real-time factors and their ratio. Asserts nothing.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import can

from clutch_gateway.dbc import load_database
from clutch_gateway.gateway.config import load_config
from clutch_gateway.gateway.replay import replay
from clutch_gateway.plant.frames import RigFramer
from clutch_gateway.plant.parameters import load_parameter_sets
from clutch_gateway.plant.recorder import record
from clutch_gateway.plant.rig import Rig
from clutch_gateway.plant.scenario import load_scenario


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--estimator", default="ukf")
    parser.add_argument("--scenario", default="sine")
    args = parser.parse_args()
    db = load_database()
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "bench.log"
        rig = Rig(load_scenario(args.scenario), load_parameter_sets(), seed=1, mismatch=0.05)
        rec = record(rig, RigFramer(db), log, args.seconds)
        started = time.perf_counter()
        n = 0
        with can.LogReader(str(log)) as reader:
            for msg in reader:
                db.decode_message(msg.arbitration_id, msg.data, decode_choices=False)
                n += 1
        floor = time.perf_counter() - started
        config = load_config({"estimator": args.estimator, "rate_hz": 1000.0}, {}, None)
        result = replay(log, None, config)
    print(f"log: {args.scenario}, {rec.duration:g} s, {n} frames")
    print(f"read + decode (python-can + cantools): {floor:7.2f} s  {rec.duration / floor:7.1f}x real time")
    print(
        f"replay, both clutches {args.estimator} at 1 kHz: {result.wall_time:7.2f} s  "
        f"{result.speed_factor:7.1f}x real time  ({result.wall_time / floor:.1f}x the read + decode time)"
    )


if __name__ == "__main__":
    main()
