"""Soak: the rig and the gateway live for ten minutes with a fault every second, then the replay.

Usage::

    .venv/bin/python benchmarks/bench_soak.py [--minutes 10] [--scenario sine] [--estimator E]

Runs ``clutch-gateway demo`` (rig and gateway in one 1 kHz loop on python-can's virtual
bus, :func:`clutch_gateway.hil.demo.run_demo`) for ``--minutes`` with one fault every second, cycling
through the communication faults (CRC, short frame, counter jump, counter freeze, dropped
frame) and sensor faults on PS4 (spike, stuck-at), then replays its capture through the
same gateway configuration (the demo's own end). Prints:

* resident memory (``VmRSS``, sampled every 5 s by a thread that sleeps in between) over
  the live run and the replay, and its growth per minute after the first minute;
* for each kind of fault, what the rig injected and what the gateway counted, live and
  in the replay, against what the counting rules of docs/faults.md predict from the
  injection alone.

Asserts nothing: it prints the figures and ``counts as injected: yes/no``.
"""

from __future__ import annotations

import argparse
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

from clutch_gateway.hil.demo import DemoSettings, run_demo

#: One fault a second, in turn; each is a single frame or sample so that the counting
#: rules give exact numbers (a CRC or short frame is also one counter error at the next
#: frame; a jump, a frozen counter or a dropped frame, one counter error).
CYCLE = (
    ("crc", "crc:RIG_PressuresA@{t}x1"),
    ("dlc", "dlc:RIG_PressuresB=6@{t}x1"),
    ("counter-jump", "counter-jump:RIG_Solenoid=3@{t}x1"),
    ("counter-freeze", "counter-freeze:RIG_Speeds@{t}x1"),
    ("drop", "drop:RIG_PressuresA@{t}x1"),
    ("spike", "spike:ps4_a=0.3MPa@{t}"),
    ("stuck", "stuck:ps4_b@{t}+0.3"),
)
#: Gateway counters each kind of fault adds to, per frame it changed.
PREDICTED = {
    "crc": {"crc_errors": 1, "counter_errors": 1},
    "dlc": {"malformed": 1, "counter_errors": 1},
    "counter-jump": {"counter_errors": 1},
    "counter-freeze": {"counter_errors": 1},
    "drop": {"counter_errors": 1},
}
RSS_PERIOD = 5.0


def rss_kb() -> int:
    """This process's resident set size, kB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise RuntimeError("no VmRSS in /proc/self/status")


class RssSampler(threading.Thread):
    """(monotonic time, RSS kB) every :data:`RSS_PERIOD` s until stopped."""

    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.samples: list[tuple[float, int]] = []
        self._done = threading.Event()

    def run(self) -> None:
        while not self._done.is_set():
            self.samples.append((time.monotonic(), rss_kb()))
            self._done.wait(RSS_PERIOD)

    def finish(self) -> None:
        self._done.set()
        self.join()


def faults_for(seconds: int) -> tuple[list[str], list[str]]:
    """The fault specifications, one a second from 1.5 s, and the kind of each."""
    specs, kinds = [], []
    for k in range(1, seconds):
        kind, template = CYCLE[(k - 1) % len(CYCLE)]
        specs.append(template.format(t=f"{k + 0.5:g}"))
        kinds.append(kind)
    return specs, kinds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--scenario", default="sine")
    parser.add_argument("--estimator", default=None)
    args = parser.parse_args()
    seconds = round(args.minutes * 60)
    specs, kinds = faults_for(seconds)
    sampler = RssSampler()
    with tempfile.TemporaryDirectory() as tmp:
        settings = DemoSettings(duration=float(seconds), out_dir=Path(tmp), scenario=args.scenario,
                                estimator=args.estimator, faults=tuple(specs))
        sampler.start()
        started = time.monotonic()
        result = run_demo(settings)
        sampler.finish()
    live_end = started + seconds
    live = [(t - started, kb) for t, kb in sampler.samples if t <= live_end]
    replay = [kb for t, kb in sampler.samples if t > live_end]
    after_first_minute = [(t, kb) for t, kb in live if t >= 60.0]
    print(f"soak: {args.scenario}, {seconds} s live, {len(specs)} faults, estimators "
          f"{dict(result.replayed.config.estimators)}")
    p50, p99, worst = result.percentiles()
    print(f"live loop: {result.ticks} ticks, overruns {result.overruns}; lateness p50 {p50 * 1e6:.0f} us, "
          f"p99 {p99 * 1e6:.0f} us, max {worst * 1e6:.0f} us")
    if len(after_first_minute) >= 2:
        (t0, kb0), (t1, kb1) = after_first_minute[0], after_first_minute[-1]
        slope = (kb1 - kb0) / ((t1 - t0) / 60.0)
        print(f"RSS live: {live[0][1]} kB at start, {kb0} kB at {t0:.0f} s, {kb1} kB at {t1:.0f} s "
              f"({slope:+.0f} kB/min after the first minute; the lateness record alone is 8 B/tick, "
              f"{8 * 60_000 / 1024:.0f} kB/min)")
    if replay:
        print(f"RSS replay: max {max(replay)} kB (its per-tick series are its output: "
              f"{result.replayed.ticks} ticks)")
    replay_s = result.replayed.wall_time
    print(f"replay of the capture: {replay_s:.1f} s, {result.replayed.speed_factor:.1f}x real time")

    injected: Counter[str] = Counter()
    predicted: Counter[str] = Counter()
    for kind, count in zip(kinds, result.faults, strict=True):
        injected[kind] += count.count
        for counter, per in PREDICTED.get(kind, {}).items():
            predicted[counter] += per * count.count
    print("fault kind        injected (frames or ticks)")
    for kind, _ in CYCLE:
        print(f"  {kind:15s} {injected[kind]:8d}")
    exact = True
    print("gateway count     predicted      live    replay")
    for name in ("crc_errors", "malformed", "counter_errors", "timeouts"):
        live_n = getattr(result.counts.inputs, name)
        replay_n = getattr(result.replayed.counts.inputs, name)
        guess = str(predicted[name]) if name != "timeouts" else "-"
        print(f"  {name:15s} {guess:>9s} {live_n:9d} {replay_n:9d}")
        if name != "timeouts":
            exact = exact and live_n == replay_n == predicted[name]
    print(f"counts as injected (CRC, malformed, counter errors, live and replay): {'yes' if exact else 'no'}")
    print(f"other counts, live: {result.counts}")


if __name__ == "__main__":
    main()
