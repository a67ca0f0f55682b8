"""Replay a CAN log through the gateway on log time, as fast as it runs.

The same :class:`~gateway.core.GatewayCore` as the live daemon is driven by the log's
timestamps: ticks at ``t0 + k / rate_hz`` (``t0`` the first frame's timestamp),
interleaved with the frames, a frame stamped at or before a tick being seen by that
tick, as the live loop drains everything received before its deadline. The output log,
if asked for, holds the input frames and the gateway's own frames at the times it
would have sent them, in any format python-can writes (by suffix).

Frames the DBC does not know, error, remote and CAN FD frames are counted and passed
through. A record python-can cannot read, a candump line that is malformed or cut off,
a timestamp that is not a time or comes more than :data:`MAX_GAP` after the frames
before it, ends the replay with a :class:`~gateway.errors.LogError` naming the file and
the line; with ``skip_bad`` it is counted instead and, for candump ``.log`` files and
timestamps, the replay goes on with the next record. Other formats cannot be resumed
inside python-can's readers, so there a bad record ends the input early
(``ReplayResult.truncated``); :mod:`gateway.logs` has the details.

Per clutch, the result keeps time series of PS3 (the rig's truth, decoded from the log
but never given to an estimator), PS4, and the estimate with its std and status.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

import numpy as np
from cantools.database.can import Database
from numpy.typing import NDArray

from dbc import load_database
from dbc.logwriter import LogWriter
from gateway.config import GatewayConfig, load_config
from gateway.core import GatewayCore, GatewayCounts
from gateway.errors import LogError
from gateway.logs import LogFrames

#: Longest silence between two frames the replay ticks through, s. Every tick of it is run
#: and kept (60 000 a minute at 1 kHz); a frame stamped later is a bad record.
MAX_GAP = 60.0

#: Input frames between two calls of ``replay``'s progress callback (about 0.2 s of rig log).
PROGRESS_FRAMES = 1024


@dataclass(frozen=True)
class ClutchSeries:
    """Time series of one clutch at the gateway's ticks (Pa; NaN where there is no value).

    Attributes
    ----------
    time : ndarray
        Tick times, s (log time).
    ps3 : ndarray
        Clutch pressure measured by the rig (the truth), NaN while its frame is invalid.
    ps4 : ndarray
        PS4 as the estimator saw it.
    pressure, std : ndarray
        The estimate and its standard deviation, NaN when its status is init or invalid.
    status : ndarray of int8
        The estimate's :class:`~gateway.estimators.base.Status`.
    source : ndarray of int8
        Its :class:`~gateway.estimators.base.Source` (``model`` while a UKF falls back).
    """

    time: NDArray[np.float64]
    ps3: NDArray[np.float64]
    ps4: NDArray[np.float64]
    pressure: NDArray[np.float64]
    std: NDArray[np.float64]
    status: NDArray[np.int8]
    source: NDArray[np.int8]


@dataclass(frozen=True)
class ReplayResult:
    """What a replay read, sent and counted.

    Attributes
    ----------
    path, out_path : Path
        The input log and the output log (None when not written).
    config : GatewayConfig
        The configuration it ran with (``settle`` is for the report).
    frames_in : int
        Frames read from the log.
    frames_out : int
        Frames the gateway produced.
    ticks : int
        Gateway ticks run.
    start, end : float
        Log time of the first and last frame, s.
    wall_time : float
        Seconds the replay took.
    bad_records : int
        Unreadable records skipped (``skip_bad``).
    truncated : bool
        The input ended early at a bad record of a format that cannot be resumed.
    reordered : int
        Frames stamped earlier than the time already reached, taken as arriving then.
    counts : GatewayCounts
        The gateway's counts at the end.
    series : mapping
        Clutch -> :class:`ClutchSeries`.
    interrupted : bool
        The replay was stopped before the end of the input (``end`` is the time reached).
    """

    path: Path
    out_path: Path | None
    config: GatewayConfig
    frames_in: int
    frames_out: int
    ticks: int
    start: float
    end: float
    wall_time: float
    bad_records: int
    truncated: bool
    reordered: int
    counts: GatewayCounts
    series: Mapping[str, ClutchSeries] = field(repr=False)
    interrupted: bool = False

    @property
    def speed_factor(self) -> float:
        """Log seconds replayed per wall-clock second."""
        return (self.end - self.start) / self.wall_time if self.wall_time > 0 else float("inf")


class _Series:
    def __init__(self) -> None:
        self.cols: tuple[list[float], ...] = ([], [], [], [], [], [], [])

    def freeze(self) -> ClutchSeries:
        t, ps3, ps4, p, s, st, src = self.cols
        return ClutchSeries(
            np.asarray(t),
            np.asarray(ps3),
            np.asarray(ps4),
            np.asarray(p),
            np.asarray(s),
            np.asarray(st, dtype=np.int8),
            np.asarray(src, dtype=np.int8),
        )


def _open_writer(path: Path) -> LogWriter:
    # dbc.logwriter, not can.Logger: python-can's SQLite writer drops what it still has
    # queued when stopped, and the writer's stop() checks the file holds every frame.
    return LogWriter(path, error=LogError)


def replay(
    in_path: Path,
    out_path: Path | None = None,
    config: GatewayConfig | None = None,
    *,
    db: Database | None = None,
    core: GatewayCore | None = None,
    stop: threading.Event | None = None,
    progress: Callable[[float], None] | None = None,
) -> ReplayResult:
    """Run the gateway over the log at ``in_path`` on log time.

    Parameters
    ----------
    in_path : Path
        Any log python-can reads (``.log .asc .blf .csv .trc .db``, optionally ``.gz``).
    out_path : Path, optional
        Where to write the input frames interleaved with the gateway's; format by suffix.
    config : GatewayConfig, optional
        Rate, checks, estimators, ``skip_bad``; by default :func:`~gateway.config.load_config`'s.
    db : cantools Database, optional
        The contract; by default :func:`dbc.load_database`'s.
    core : GatewayCore, optional
        A core built by the caller (for estimators not in the registry); by default one
        is built from ``config``.
    stop : threading.Event, optional
        When set, the replay ends before the next input frame: the output log holds
        what was read and sent until then, and the result says ``interrupted``.
    progress : callable, optional
        Called every :data:`PROGRESS_FRAMES` input frames with the log time replayed, s
        (since the first frame).

    Raises
    ------
    LogError
        If the input cannot be read, holds a bad record (without ``skip_bad``), or the
        output cannot be written.
    """
    if config is None:
        config = core.config if core is not None else load_config()
    frames = LogFrames(in_path, config.skip_bad, MAX_GAP)
    if out_path is not None and out_path.resolve() == in_path.resolve():
        raise LogError(f"cannot write {out_path}: it is the input log")
    core = core or GatewayCore(db or load_database(), config)
    writer = _open_writer(out_path) if out_path is not None else None
    series = {c: _Series() for c in core.estimators}
    period = 1.0 / config.rate_hz
    wall0 = time.perf_counter()
    t0: float | None = None
    start = end = 0.0
    k = frames_in = frames_out = reordered = 0
    now = -np.inf

    def run_ticks_until(t: float, inclusive: bool) -> None:
        nonlocal k, frames_out
        assert t0 is not None
        while True:
            tick_time = t0 + k * period
            if tick_time > t or (tick_time == t and not inclusive):
                return
            sent = core.tick(tick_time)
            frames_out += len(sent)
            if writer is not None:
                for m in sent:
                    writer.on_message_received(m)
            for clutch, s in series.items():
                e = core.last_estimates[clutch]
                t_, ps3, ps4, p, sd, st, src = s.cols
                t_.append(tick_time)
                ps3.append(core.inputs.measurement(f"RIG_Pressures{clutch}", "PS3", tick_time).value)
                ps4.append(core.inputs.measurement(f"RIG_Pressures{clutch}", "PS4", tick_time).value)
                p.append(e.pressure)
                sd.append(e.std)
                st.append(int(e.status))
                src.append(int(e.source))
            k += 1

    interrupted = False
    try:
        for msg in frames:
            if stop is not None and stop.is_set():
                interrupted = True
                break
            frames_in += 1
            if progress is not None and frames_in % PROGRESS_FRAMES == 0:
                progress(now - start)
            if t0 is None:
                t0 = start = now = msg.timestamp
            if msg.timestamp < now:
                reordered += 1
            else:
                now = msg.timestamp
            run_ticks_until(now, inclusive=False)
            core.on_frame(msg, now)
            if writer is not None:
                writer.on_message_received(msg)
        if t0 is not None:
            end = now
            if not interrupted:
                run_ticks_until(end, inclusive=True)
    finally:
        if writer is not None:
            writer.stop()
    return ReplayResult(
        path=in_path,
        out_path=out_path,
        config=config,
        frames_in=frames_in,
        frames_out=frames_out,
        ticks=k,
        start=start,
        end=end,
        wall_time=time.perf_counter() - wall0,
        bad_records=frames.bad_records,
        truncated=frames.truncated,
        reordered=reordered,
        counts=core.counts(),
        series=MappingProxyType({c: s.freeze() for c, s in series.items()}),
        interrupted=interrupted,
    )
