"""Memory of a replay against the length of its log: flat, but for the per-tick series it returns.

Usage::

    python benchmarks/bench_memory.py [--minutes 1,10,60] [--estimator model] [--log FILE]
                                      [--tracemalloc-minutes 10] [--modes io,replay,series]

Records 60 s of ``shift-1-2`` (seed 5) as ``clutch-plant record`` does (or takes
``--log``, a candump log) and makes logs of each length in ``--minutes`` from shifted
copies of it (60 min of the rig is 11 M frames; the copies' E2E counters run on, since
60 s holds a whole number of counter cycles). Each run is a fresh subprocess, which
prints its peak resident set (``VmHWM``) and, for logs up to ``--tracemalloc-minutes``
long, the peak of Python's own allocations (tracemalloc, which slows it 2-3x; its own
run, so that the RSS figure is not inflated by it), and the wall and CPU seconds of the
run itself (``time.process_time``: what the length of the log costs whatever else runs on
the machine). The runs load the gateway's kernels as its commands do (compiled ahead of
time, ``clutch_gateway.dbc.kernels``), after one untimed run that compiles them on an empty
cache. Modes:

``io``
    the replay's input and output alone: :class:`~clutch_gateway.gateway.logs.LogFrames`
    reading the log into :class:`~clutch_gateway.dbc.logwriter.LogWriter` (a candump log).
``replay``
    ``replay(log, out.log, estimator, series=False)``: the whole gateway, no series kept.
``series``
    the same with the series kept (what ``clutch-gateway replay`` keeps for its report and
    plot): 84 bytes a tick, the replay's output, growing with the log by design.

The UKF replays ~1x real time on a loaded 2-core machine, so the default estimator is
``model`` (the same replay loop, I/O and core; only the estimator step differs, and it
keeps no history either). Prints figures and the growth per minute of log; asserts nothing.
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import tempfile
from pathlib import Path

from clutch_gateway.plant.recorder import record_scenario

#: One run, in a fresh interpreter: argv = mode, log, out, estimator, tracemalloc (0/1).
_CHILD = r"""
import logging, sys, time, tracemalloc
from pathlib import Path
mode, log, out, estimator, trace = sys.argv[1:6]
if trace == "1":
    tracemalloc.start()
if mode != "io":
    # As `clutch-gateway replay` does before it builds anything: the kernels compiled ahead of time.
    from clutch_gateway.dbc.kernels import load_ahead_of_time
    load_ahead_of_time(logging.getLogger("bench_memory"))
from clutch_gateway.dbc.logwriter import LogWriter
from clutch_gateway.gateway.config import load_config
from clutch_gateway.gateway.logs import LogFrames
from clutch_gateway.gateway.replay import replay
started = time.perf_counter()
cpu0 = time.process_time()
if mode == "io":
    n = 0
    with LogWriter(Path(out)) as writer:
        for msg in LogFrames(Path(log), False):
            writer.on_message_received(msg)
            n += 1
    ticks = 0
else:
    config = load_config({"estimator": estimator}, {}, None)
    # The series mode passes no option, so that it also runs on code without it.
    options = {} if mode == "series" else {"series": False}
    result = replay(Path(log), Path(out), config, **options)
    n, ticks = result.frames_in, result.ticks
wall = time.perf_counter() - started
cpu = time.process_time() - cpu0
peak = tracemalloc.get_traced_memory()[1] if trace == "1" else -1
hwm = next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmHWM:"))
print(n, ticks, wall, cpu, hwm, peak)
"""


def _make_log(base: Path, path: Path, minutes: float) -> None:
    """``minutes`` of log from whole copies of ``base``, each shifted by its length (whole ms)."""
    lines = base.read_text().splitlines(keepends=True)
    stamps = [float(line[1 : line.index(")")]) for line in lines]
    span = math.ceil((stamps[-1] - stamps[0]) * 1e3) * 1e-3
    copies = max(1, round(minutes * 60.0 / span))
    rests = [line[line.index(")") :] for line in lines]
    with path.open("w") as out:
        for c in range(copies):
            shift = c * span
            out.writelines(f"({t + shift:f}{rest}" for t, rest in zip(stamps, rests, strict=True))


def _run(mode: str, log: Path, out: Path, estimator: str,
         trace: bool) -> tuple[int, int, float, float, int, int]:
    done = subprocess.run(
        [sys.executable, "-c", _CHILD, mode, str(log), str(out), estimator, "1" if trace else "0"],
        check=True,
        capture_output=True,
        text=True,
    )
    n, ticks, wall, cpu, hwm, peak = done.stdout.split()
    return int(n), int(ticks), float(wall), float(cpu), int(hwm), int(peak)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--minutes", default="1,10,60")
    parser.add_argument("--estimator", default="model")
    parser.add_argument("--log", type=Path, help="a 60 s candump log to copy (default: record one)")
    parser.add_argument("--tracemalloc-minutes", type=float, default=10.0)
    parser.add_argument("--modes", default="io,replay,series")
    args = parser.parse_args()
    minutes = [float(m) for m in args.minutes.split(",")]
    with tempfile.TemporaryDirectory() as tmp:
        base = args.log
        if base is None:
            base = Path(tmp) / "base.log"
            record_scenario("shift-1-2", base, duration=60.0, seed=5)
        logs = {}
        for m in minutes:
            logs[m] = Path(tmp) / f"{m:g}min.log"
            _make_log(base, logs[m], m)
        out = Path(tmp) / "out.log"
        modes = args.modes.split(",")
        if any(mode != "io" for mode in modes):
            # Untimed, its figures not kept: on an empty cache (a fresh install) this run
            # compiles the kernels, and the figures are of runs that load them, as a service's are.
            _run("replay", logs[minutes[0]], out, args.estimator, trace=False)
        for mode in modes:
            print(f"mode {mode}" + ("" if mode == "io" else f", both clutches {args.estimator}"))
            print("  minutes    frames     ticks    wall s     cpu s   VmHWM MB  tracemalloc peak MB")
            rows = []
            for m in minutes:
                n, ticks, wall, cpu, hwm, _ = _run(mode, logs[m], out, args.estimator, trace=False)
                peak = -1
                if m <= args.tracemalloc_minutes:
                    peak = _run(mode, logs[m], out, args.estimator, trace=True)[5]
                rows.append((m, hwm))
                traced = f"{peak / 2**20:19.1f}" if peak >= 0 else f"{'(not run)':>19s}"
                print(f"  {m:7g} {n:9d} {ticks:9d} {wall:9.1f} {cpu:9.1f} {hwm / 1024:10.1f} {traced}")
            (m0, h0), (m1, h1) = rows[0], rows[-1]
            if m1 > m0:
                slope = (h1 - h0) / 1024 / (m1 - m0)
                print(
                    f"  peak RSS {h0 / 1024:.1f} MB at {m0:g} min, {h1 / 1024:.1f} MB at {m1:g} min: "
                    f"{slope:+.2f} MB per minute of log"
                )


if __name__ == "__main__":
    main()
