"""Record a scenario to a CAN log file as fast as the physics runs.

The frames carry the timestamps at which they would appear on the bus (log time =
``start_time`` + scenario time + the position of the frame within its tick), so a
replay driven by log time sees exactly what a live run would have produced.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from clutch_gateway.dbc import load_database
from clutch_gateway.dbc.logwriter import LogWriter
from clutch_gateway.plant.effects import ALL_EFFECTS, CONDITIONS
from clutch_gateway.plant.errors import OutputError
from clutch_gateway.plant.fault_grammar import parse_faults
from clutch_gateway.plant.fault_injector import FaultCount, FaultInjector
from clutch_gateway.plant.frames import RigFramer
from clutch_gateway.plant.parameters import load_parameter_sets
from clutch_gateway.plant.rig import TICK, Rig
from clutch_gateway.plant.scenario import load_scenario

#: Ticks simulated per compiled call: large enough to hide Python's overhead.
BLOCK_TICKS = 1000


@dataclass(frozen=True)
class RecordSummary:
    """What a recording wrote and how fast, and what each injected fault changed."""

    path: Path
    frames: int
    duration: float
    wall_time: float
    clamped: int
    faults: tuple[FaultCount, ...] = ()
    #: Stopped before ``duration`` (``duration`` is then the scenario time reached).
    interrupted: bool = False

    @property
    def speed_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        return self.duration / self.wall_time if self.wall_time > 0 else float("inf")


def open_log_writer(path: Path) -> LogWriter:
    """Open a log writer chosen by the suffix of ``path`` (:class:`clutch_gateway.dbc.logwriter.LogWriter`).

    Its ``stop()`` closes the file and checks that it holds every frame written.

    Raises
    ------
    OutputError
        If no writer takes the format, its optional dependency is missing, or the file
        cannot be created; from ``stop()``, if the file does not hold what was written.
    """
    return LogWriter(path, error=OutputError)


def record(
    rig: Rig,
    framer: RigFramer,
    path: Path,
    duration: float,
    *,
    start_time: float = 0.0,
    faults: FaultInjector | None = None,
    stop: threading.Event | None = None,
    progress: Callable[[float], None] | None = None,
) -> RecordSummary:
    """Simulate ``duration`` s of ``rig`` and write every frame to ``path``.

    ``faults`` (the injector the rig was built with) disturbs the sealed frames; frames
    it delays are written at their later timestamps, so the log stays in time order.
    Without frame faults the frames are written from blocks (``RigFramer.block``): the
    same lines as through messages, framed and written in 10 µs a tick instead of 25.

    ``stop``, when set, ends the recording at the next block of :data:`BLOCK_TICKS`
    ticks: what was simulated so far (and the frames the injector still delays) is
    written, the file closed and verified, and the summary says ``interrupted``.
    ``progress`` is called after each block with the scenario time reached, s.

    Raises
    ------
    OutputError
        If the log cannot be written, or does not hold every frame written to it.
    """
    n_total = round(duration / TICK)
    if n_total < 1:
        raise OutputError(f"duration {duration!r} s is shorter than one tick")
    writer = open_log_writer(path)
    framed = faults if faults is not None and faults.has_frame_faults else None
    started = time.perf_counter()
    done = 0
    try:
        while done < n_total and not (stop is not None and stop.is_set()):
            block = rig.run(min(BLOCK_TICKS, n_total - done))
            if framed is None:
                writer.on_block(framer.block(block.ticks, block.measured, start_time + block.times))
            else:
                msgs = framer.frames(block.ticks, block.measured, start_time + block.times)
                horizon = start_time + float(block.times[-1]) + TICK
                for msg in framed.on_frames(msgs, origin=start_time, horizon=horizon):
                    writer.on_message_received(msg)
            done += len(block.ticks)
            if progress is not None:
                progress(done * TICK)
        for msg in framed.flush() if framed is not None else ():
            writer.on_message_received(msg)
    finally:
        writer.stop()
    return RecordSummary(
        path,
        writer.frames,
        done * TICK,
        time.perf_counter() - started,
        framer.clamped,
        faults.counts() if faults is not None else (),
        interrupted=done < n_total,
    )


def record_scenario(
    scenario: str,
    path: Path,
    *,
    duration: float | None = None,
    seed: int = 0,
    mismatch: float = 0.0,
    faults: Sequence[str] = (),
    effects: frozenset[str] = ALL_EFFECTS,
    condition: str | None = None,
) -> RecordSummary:
    """Record a shipped scenario to ``path`` as ``clutch-plant record`` does with these options.

    ``clutch-plant record --scenario S --duration D --seed N --mismatch M --fault F ...``
    with the shipped parameters: the rig's model error, sensor noise and the random faults
    all follow ``seed``; ``duration`` is the scenario's own when omitted. ``effects`` are
    the rig's (:mod:`clutch_gateway.plant.effects`; ``IDEAL`` is ``--ideal``), ``condition``
    a named driving condition (``--condition``; None: the scenario's).
    """
    sc = load_scenario(scenario)
    chosen = None if condition is None else CONDITIONS[condition]
    db = load_database()
    injector = FaultInjector(parse_faults(faults), db, seed=seed)
    rig = Rig(
        sc,
        load_parameter_sets(),
        seed=seed,
        mismatch=mismatch,
        faults=injector,
        effects=effects,
        condition=chosen,
    )
    return record(rig, RigFramer(db), path, sc.duration if duration is None else duration, faults=injector)
