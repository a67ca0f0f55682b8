"""Replay throughput: the gateway over a recorded log, against merely reading and decoding it.

Usage::

    python benchmarks/bench_replay.py [--seconds 60] [--scenario shift-1-2] [--seed 5]
                                      [--log FILE] [--formats .log,.asc,.blf] [--repeat 1]

Records ``--seconds`` of the scenario as ``clutch-plant record --scenario S --duration D
--seed N --out X.log`` does (or takes ``--log``), then in the same process times:

1. the floor: python-can reading the log and cantools decoding every frame, nothing
   else (issue 13's reference), and python-can's reading alone;
2. :class:`~clutch_gateway.gateway.logs.LogFrames` reading it (the replay's input, in
   blocks for candump logs) with its checks and log time;
3. ``clutch-gateway replay`` of it, both clutches ``ukf`` and ``--out`` a log of the
   same format (the call the command makes: no per-tick series, which it keeps only for
   ``--report``, ``--compare`` and ``--plot``), and the same with both clutches ``model``
   (the share that is not the UKF),
   each after the command's warm-up of its estimators, on the kernels the command
   runs (compiled ahead of time, :mod:`clutch_gateway.dbc.kernels`; ``CLUTCH_KERNELS=jit``
   numba's), which the command does before its clock starts and which is printed apart.

Each replay is printed with its ratio to the floor against the target (at most 2x the
floor, issue 13), timed as the floor is: the whole call, the fastest of ``--repeat``.
``--formats`` repeats the floor, the reading and the ``model`` replay
for the log converted to each format (the ``ukf`` replay runs on the ``.log`` only).
Timings on a shared machine are noisy: compare the ratios of one run; the CPU times
(this process's, of the fastest run) and the load average, printed before and after,
say how busy the machine was. Asserts nothing.
"""

from __future__ import annotations

import argparse
import logging
import tempfile
import threading
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import TypeVar

import can

from clutch_gateway.dbc import load_database
from clutch_gateway.dbc.kernels import load_ahead_of_time
from clutch_gateway.gateway.config import load_config
from clutch_gateway.gateway.live import warm_up_core
from clutch_gateway.gateway.logs import LogFrames
from clutch_gateway.gateway.replay import replay
from clutch_gateway.plant.recorder import record_scenario

T = TypeVar("T")

#: Issue 13's target: the replay in at most this many times the read + decode floor.
TARGET = 2.0


def _best(repeat: int, run: Callable[[], T]) -> tuple[float, float, T]:
    """The fastest of ``repeat`` runs: its wall time, this process's CPU time (s), and what it returned."""
    runs = []
    for _ in range(repeat):
        started, cpu = time.perf_counter(), time.process_time()
        value = run()
        runs.append((time.perf_counter() - started, time.process_time() - cpu, value))
    return min(runs, key=lambda r: r[0])


def _load() -> str:
    """The load average over 1, 5 and 15 min (Linux), or a dash."""
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "-"


def _read(path: Path) -> None:
    with can.LogReader(str(path)) as reader:
        for _ in reader:
            pass


def _read_decode(path: Path) -> None:
    db = load_database()
    decode = db.decode_message
    with can.LogReader(str(path)) as reader:
        for msg in reader:
            decode(msg.arbitration_id, msg.data, decode_choices=False)


def _frames(path: Path) -> None:
    for _ in LogFrames(path, False):
        pass


def _convert(src: Path, dst: Path) -> None:
    with can.LogReader(str(src)) as reader, can.Logger(str(dst)) as writer:
        for msg in reader:
            writer.on_message_received(msg)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--scenario", default="shift-1-2")
    parser.add_argument("--seed", type=int, default=5)
    parser.add_argument("--log", type=Path, help="replay this candump log instead of recording one")
    parser.add_argument("--formats", default=".log", help="comma-separated: .log,.asc,.blf")
    parser.add_argument("--repeat", type=int, default=1, help="best of N of each timing")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        log = args.log
        if log is None:
            log = Path(tmp) / "bench.log"
            record_scenario(args.scenario, log, duration=args.seconds, seed=args.seed)
        n = sum(1 for _ in LogFrames(log, False))
        what = args.log or f"{args.scenario}, {args.seconds:g} s, seed {args.seed}"
        print(f"log: {what}, {n} frames; target: replay <= {TARGET:g}x the read + decode floor")
        db = load_database()
        # As the command does: its kernels compiled ahead of time (CLUTCH_KERNELS=jit: numba's).
        ahead = load_ahead_of_time(logging.getLogger("bench_replay"))
        print(f"kernels: {'compiled ahead of time' if ahead else 'numba at run time'}")
        for suffix in args.formats.split(","):
            path = log if suffix == ".log" else Path(tmp) / f"bench{suffix}"
            if suffix != ".log":
                _convert(log, path)
            print(f"load average {_load()}")
            floor, floor_cpu, _ = _best(args.repeat, partial(_read_decode, path))
            read, _, _ = _best(args.repeat, partial(_read, path))
            frames, _, _ = _best(args.repeat, partial(_frames, path))
            tag = f"[{suffix}]"
            print(f"{tag} floor, python-can read + cantools decode: {floor:7.2f} s (CPU {floor_cpu:.2f} s)")
            print(f"{tag}   python-can read alone:        {read:7.2f} s  ({read / floor:.2f}x floor)")
            print(f"{tag}   LogFrames (the replay's input): {frames:7.2f} s  ({frames / floor:.2f}x floor)")
            estimators = ("ukf", "model") if suffix == ".log" else ("model",)
            for estimator in estimators:
                config = load_config({"estimator": estimator, "rate_hz": 1000.0}, {}, None)
                # What the command does before its clock starts: the estimators' compiled
                # code loaded from numba's cache (or compiled), outside the time it prints.
                warm = time.perf_counter()
                warm_up_core(db, config)
                warm = time.perf_counter() - warm
                out = Path(tmp) / f"out.{estimator}{suffix}"
                # As `clutch-gateway replay LOG --out OUT` calls it: a stop event (its Ctrl-C),
                # no progress bar off a terminal, and no per-tick series, which the command
                # keeps only for --report, --compare and --plot. Timed as the floor is: the
                # whole call, the fastest of --repeat.
                run = partial(replay, path, out, config, db=db, stop=threading.Event(), series=False)
                wall, cpu, result = _best(args.repeat, run)
                ratio = wall / floor
                verdict = "within" if ratio <= TARGET else "above"
                print(
                    f"{tag} replay, both clutches {estimator}, --out {suffix}: {wall:7.2f} s, "
                    f"{(result.end - result.start) / wall:.1f}x real time, {ratio:.2f}x floor "
                    f"({verdict} the {TARGET:g}x target); CPU {cpu:.2f} s, "
                    f"{cpu / floor_cpu:.2f}x the floor's; warm-up before it {warm:.2f} s"
                )
            print(f"load average {_load()}")


if __name__ == "__main__":
    main()
