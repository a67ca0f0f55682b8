"""Record a scenario to a CAN log file as fast as the physics runs.

The frames carry the timestamps at which they would appear on the bus (log time =
``start_time`` + scenario time + the position of the frame within its tick), so a
replay driven by log time sees exactly what a live run would have produced.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import can

from plant.errors import OutputError
from plant.frames import RigFramer
from plant.rig import TICK, Rig

#: Ticks simulated per compiled call: large enough to hide Python's overhead.
BLOCK_TICKS = 1000


@dataclass(frozen=True)
class RecordSummary:
    """What a recording wrote and how fast."""

    path: Path
    frames: int
    duration: float
    wall_time: float
    clamped: int

    @property
    def speed_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        return self.duration / self.wall_time if self.wall_time > 0 else float("inf")


def open_log_writer(path: Path) -> can.io.generic.MessageWriter:
    """Open a python-can writer chosen by the suffix of ``path``.

    Raises
    ------
    OutputError
        If python-can writes no such format or the file cannot be created.
    """
    try:
        return can.Logger(str(path))
    except ValueError as err:
        raise OutputError(f"cannot write {path}: {err}") from err
    except (OSError, ImportError) as err:
        raise OutputError(f"cannot write {path}: {err}") from err


def record(
    rig: Rig, framer: RigFramer, path: Path, duration: float, *, start_time: float = 0.0
) -> RecordSummary:
    """Simulate ``duration`` s of ``rig`` and write every frame to ``path``."""
    n_total = round(duration / TICK)
    if n_total < 1:
        raise OutputError(f"duration {duration!r} s is shorter than one tick")
    writer = open_log_writer(path)
    frames = 0
    started = time.perf_counter()
    try:
        done = 0
        while done < n_total:
            block = rig.run(min(BLOCK_TICKS, n_total - done))
            for msg in framer.frames(block.ticks, block.measured, start_time + block.times):
                writer.on_message_received(msg)
                frames += 1
            done += len(block.ticks)
    except OSError as err:
        raise OutputError(f"writing {path} failed: {err}") from err
    finally:
        writer.stop()
    return RecordSummary(path, frames, n_total * TICK, time.perf_counter() - started, framer.clamped)
