"""Start-up of both command lines: --help, a replay of a short log once compiled, a first run.

Usage::

    python benchmarks/bench_startup.py [--runs 7] [--cold]

Times, as separate processes, each ``--runs`` times, and prints the median and the
fastest: ``python -c pass`` (the interpreter's own start), ``clutch-plant --help``,
``clutch-gateway --help``, and ``clutch-gateway -q replay`` of a 0.1 s ``step`` log recorded
first, on the kernels compiled ahead of time (as the command runs by default; a first
replay builds them) and with ``CLUTCH_KERNELS=jit`` (numba's cache filled by a first run),
then two floors: a process that imports what a replay cannot do without (numpy, cantools,
python-can), and the same calling one trivial numba function from numba's cache (numba
then loads its own implementations, and checks for a BLAS by importing ``scipy.linalg``,
whatever the function): what the replay paid before its kernels were compiled ahead of
time. Then what the replay's start-up imports cost, from ``python -X importtime``
(cumulative per module: those import each other, so they overlap). ``--cold`` also times
one ``clutch-plant record`` and one replay with an empty ``NUMBA_CACHE_DIR``, and shows the
notes they printed.
Asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

from clutch_gateway.dbc.kernels import KERNELS_ENV

#: Modules whose cumulative import time the replay's start-up shows.
IMPORTS = (
    "numpy",
    "scipy.stats",
    "numba",
    "filterpy",
    "cantools",
    "can",
    "matplotlib",
    "clutch_gateway.gateway.replay",
    "clutch_gateway.gateway.estimators.ukf",
)

#: A module of one trivial compiled function, cached: the floor's numba call.
FLOOR_MODULE = """from numba import njit


@njit(cache=True)
def one(x):
    return x + 1.0
"""
#: The floor: the imports a replay cannot do without.
FLOOR = "import numpy, cantools, can"
#: The same, then that function from numba's cache.
NUMBA_FLOOR = (
    "import sys; sys.path.insert(0, {path!r}); "
    "import numpy, cantools, can, floor_module; floor_module.one(1.0)"
)


def tool(name: str) -> list[str]:
    """The installed console script next to this interpreter, else ``python -m`` of its package."""
    script = Path(sys.executable).parent / name
    if script.exists():
        return [str(script)]
    return [sys.executable, "-m", f"clutch_gateway.{name.removeprefix('clutch-')}"]


def timed(command: Sequence[str], env: Mapping[str, str]) -> tuple[float, subprocess.CompletedProcess[str]]:
    """Wall time of one run of ``command``, s, and what it printed; it must exit 0."""
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True, env=dict(env), check=True)
    return time.perf_counter() - start, done


def median_of(label: str, command: Sequence[str], env: Mapping[str, str], runs: int) -> None:
    """Print the median and the fastest of ``runs`` runs of ``command``."""
    times = [timed(command, env)[0] for _ in range(runs)]
    print(f"{label:34s} median {statistics.median(times):6.3f} s  fastest {min(times):6.3f} s  ({runs} runs)")


def import_times(command: Sequence[str], env: Mapping[str, str]) -> dict[str, float]:
    """Cumulative import time of each of :data:`IMPORTS` in one run of ``command`` (Python), s."""
    done = subprocess.run(
        [sys.executable, "-X", "importtime", *command],
        capture_output=True,
        text=True,
        env=dict(env),
        check=True,
    )
    found = {}
    for line in done.stderr.splitlines():
        if not line.startswith("import time:") or "|" not in line:
            continue
        _, cumulative, name = (part.strip() for part in line.removeprefix("import time:").split("|"))
        if name in IMPORTS and cumulative.isdigit():
            found[name] = int(cumulative) * 1e-6
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=7)
    parser.add_argument("--cold", action="store_true", help="also time a first run with an empty numba cache")
    args = parser.parse_args()
    env = dict(os.environ)
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "t.log"
        recording = ["record", "--scenario", "step", "--duration", "0.1", "--out", str(log)]
        record = [*tool("clutch-plant"), "-q", *recording]
        replay = [*tool("clutch-gateway"), "-q", "replay", str(log)]
        timed(record, env)
        timed(replay, env)
        (Path(tmp) / "floor_module.py").write_text(FLOOR_MODULE)
        floor_env = {**env, "NUMBA_CACHE_DIR": str(Path(tmp) / "floor-cache")}
        floor = [sys.executable, "-c", FLOOR]
        numba_floor = [sys.executable, "-c", NUMBA_FLOOR.format(path=tmp)]
        timed(numba_floor, floor_env)
        jit_env = {**env, KERNELS_ENV: "jit"}
        timed(replay, jit_env)
        median_of("python -c pass", [sys.executable, "-c", "pass"], env, args.runs)
        median_of("clutch-plant --help", [*tool("clutch-plant"), "--help"], env, args.runs)
        median_of("clutch-gateway --help", [*tool("clutch-gateway"), "--help"], env, args.runs)
        median_of("clutch-gateway replay (0.1 s log)", replay, env, args.runs)
        median_of(f"  the same, {KERNELS_ENV}=jit", replay, jit_env, args.runs)
        median_of("floor: numpy, cantools, can", floor, env, args.runs)
        median_of("  and 1 cached numba call", numba_floor, floor_env, args.runs)
        found = import_times(["-m", "clutch_gateway.gateway", "-q", "replay", str(log)], env)
        print("replay's imports, cumulative: " + ", ".join(f"{m} {s:.2f} s" for m, s in found.items()))
        if args.cold:
            cold = {**env, "NUMBA_CACHE_DIR": str(Path(tmp) / "numba-cache")}
            # Not quiet: the notes are the point.
            first = (
                ("clutch-plant record, empty cache", [*tool("clutch-plant"), *recording]),
                ("clutch-gateway replay, empty cache", [*tool("clutch-gateway"), "replay", str(log)]),
            )
            for label, command in first:
                seconds, done = timed(command, cold)
                notes = " / ".join(line for line in done.stderr.splitlines() if "compil" in line)
                print(f"{label:34s} {seconds:6.1f} s: {notes or 'no note'}")


if __name__ == "__main__":
    main()
