"""Replay a CAN log through the gateway on log time, as fast as it runs.

The same :class:`~clutch_gateway.gateway.core.GatewayCore` as the live daemon is driven by the log's
timestamps: ticks at ``k / rate_hz`` after the first frame, interleaved with the
frames, a frame stamped at or before a tick being seen by that tick, as the live loop
drains everything received before its deadline. Frames and ticks are placed in integer
nanoseconds since the first frame (:class:`clutch_gateway.gateway.logs.LogClock`), and the core sees
that time in seconds, small floats whose differences are exact: the same frames stamped
from 0 s or from the Unix epoch give the same estimates, byte for byte. The output log,
if asked for, holds the input frames and the gateway's own frames at the times it would
have sent them (the first frame's timestamp plus the tick's time), in any format
python-can writes (by suffix; candump ``.log`` files in blocks, byte for byte as
python-can writes them: :mod:`clutch_gateway.dbc.candump`).

The frames are read :data:`PRECHECK_FRAMES` at a time, and what the input checks compute
of each payload alone (its CRC, its values) is computed for all of them at once
(:meth:`~clutch_gateway.gateway.inputs.InputMonitor.precheck`); the frames then go to the
core one by one, between the ticks, as before, and the core's state after each is the
one the live loop's frame-by-frame checks give. A candump input's frames written to a
candump output are their own lines when python-can would write them back so
(:class:`~clutch_gateway.dbc.candump.CandumpLine`).

Frames the DBC does not know, error, remote and CAN FD frames are counted and passed
through. A record python-can cannot read, a line that is malformed or cut off, a
timestamp that is not a time or comes more than :data:`MAX_GAP` after the frames
before it, ends the replay with a :class:`~clutch_gateway.gateway.errors.LogError` naming the file and
the line; with ``skip_bad`` it is counted instead and, for candump ``.log`` files and
timestamps, the replay goes on with the next record. Other formats cannot be resumed
inside python-can's readers, so there a bad record ends the input early
(``ReplayResult.truncated``), as does a BLF shorter than its header states;
:mod:`clutch_gateway.gateway.logs` has the details, and the rules for channels (``channel``).

Per clutch, the result keeps time series of PS3 (the rig's truth, decoded from the log
but never given to an estimator), PS4, and the estimate with its std and status, at the
ticks' times in the log's own time base (the first frame's timestamp plus the tick's
time), which the report's ``--phases`` windows and the plot use.
"""

from __future__ import annotations

import threading
import time
from array import array
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from types import MappingProxyType

import can
import numpy as np
from cantools.database.can import Database
from numpy.typing import NDArray

from clutch_gateway.dbc import load_database
from clutch_gateway.dbc.logwriter import LogWriter
from clutch_gateway.gateway.config import GatewayConfig, load_config
from clutch_gateway.gateway.core import GatewayCore, GatewayCounts
from clutch_gateway.gateway.errors import LogError
from clutch_gateway.gateway.estimators.base import Estimate
from clutch_gateway.gateway.logs import MAX_GAP, LogFrames

#: Input frames between two calls of ``replay``'s progress callback (about 0.2 s of rig log).
PROGRESS_FRAMES = 1024

#: Input frames read ahead and prechecked together (:meth:`InputMonitor.precheck`).
PRECHECK_FRAMES = 1024


@dataclass(frozen=True)
class ClutchSeries:
    """Time series of one clutch at the gateway's ticks (Pa; NaN where there is no value).

    Attributes
    ----------
    time : ndarray
        Tick times, s, in the log's time base (the first frame's timestamp plus the
        tick's time since it; at epoch scale resolved to ~0.2 µs, for plots and phases).
    ps3 : ndarray
        Clutch pressure measured by the rig (the truth), NaN while its frame is invalid.
    ps4 : ndarray
        PS4 as the estimator saw it.
    pressure, std : ndarray
        The estimate and its standard deviation, NaN when there is none (status invalid,
        or init before the estimator's first value; a ``ukf`` converging from its initial
        state sends values marked init, which a TCU does not use).
    status : ndarray of int8
        The estimate's :class:`~clutch_gateway.gateway.estimators.base.Status`.
    source : ndarray of int8
        Its :class:`~clutch_gateway.gateway.estimators.base.Source` (``model`` while a UKF falls back).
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
        Clutch -> :class:`ClutchSeries`; empty when ``replay`` was asked to keep none.
    interrupted : bool
        The replay was stopped before the end of the input (``end`` is the time reached).
    rig_frames : int
        Frames of the rig's messages among ``frames_in``, valid or not (0: nothing to
        estimate from).
    channel : str or None
        The channel replayed, None for all.
    other_channels : int
        Frames on other channels than ``channel``, not replayed.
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
    rig_frames: int = 0
    channel: str | None = None
    other_channels: int = 0

    @property
    def speed_factor(self) -> float:
        """Log seconds replayed per wall-clock second."""
        return (self.end - self.start) / self.wall_time if self.wall_time > 0 else float("inf")


class _Series:
    """One clutch's columns as they grow: machine numbers (8 bytes a value, 1 a status), not objects."""

    def __init__(self) -> None:
        self.floats: tuple[array[float], ...] = tuple(array("d") for _ in range(5))
        self.codes: tuple[array[int], ...] = (array("b"), array("b"))

    def freeze(self) -> ClutchSeries:
        # Views of the columns' memory, not copies: a long replay's series are its largest output.
        t, ps3, ps4, p, s = (np.frombuffer(c, dtype=np.float64) for c in self.floats)
        st, src = (np.frombuffer(c, dtype=np.int8) for c in self.codes)
        return ClutchSeries(t, ps3, ps4, p, s, st, src)


#: Ticks whose values the series hold as they came before putting them into the columns.
SERIES_BATCH = 1024


class _Recorder:
    """Every clutch's series at the ticks: a tick's values kept as they come, in three calls,
    and put into each clutch's :class:`_Series` :data:`SERIES_BATCH` ticks at a time.

    Parameters
    ----------
    clutches : sequence of str
        The clutches, in the order of the estimates ``estimates.values()`` gives.
    """

    def __init__(self, clutches: Sequence[str]) -> None:
        self.series = {c: _Series() for c in clutches}
        #: Each tick's stamp (s).
        self.stamps: list[float] = []
        #: Each tick's PS3 and PS4 of every clutch, in that order.
        self.pressures: list[float] = []
        #: Each tick's estimate of every clutch.
        self.estimates: list[Estimate] = []

    def flush(self) -> None:
        """Put the ticks kept into the columns."""
        stamps, pressures, estimates = self.stamps, self.pressures, self.estimates
        if not stamps:
            return
        n = len(self.series)
        for j, s in enumerate(self.series.values()):
            t, ps3, ps4, p, sd = s.floats
            status, source = s.codes
            t.extend(stamps)
            ps3.extend(pressures[2 * j :: 2 * n])
            ps4.extend(pressures[2 * j + 1 :: 2 * n])
            values, stds, sources, statuses = zip(*estimates[j::n], strict=True)
            p.extend(values)
            sd.extend(stds)
            status.extend(statuses)
            source.extend(sources)
        stamps.clear()
        pressures.clear()
        estimates.clear()

    def freeze(self) -> dict[str, ClutchSeries]:
        """Every clutch's :class:`ClutchSeries` of the ticks so far."""
        self.flush()
        return {c: s.freeze() for c, s in self.series.items()}


def _open_writer(path: Path) -> LogWriter:
    # clutch_gateway.dbc.logwriter, not can.Logger: python-can's SQLite writer drops what it still has
    # queued when stopped, and the writer's stop() checks the file holds every frame.
    return LogWriter(path, error=LogError)


def replay(
    in_path: Path,
    out_path: Path | None = None,
    config: GatewayConfig | None = None,
    *,
    db: Database | None = None,
    core: GatewayCore | None = None,
    channel: str | None = None,
    stop: threading.Event | None = None,
    progress: Callable[[float], None] | None = None,
    series: bool = True,
) -> ReplayResult:
    """Run the gateway over the log at ``in_path`` on log time.

    Parameters
    ----------
    in_path : Path
        Any log python-can reads (``.log .asc .blf .csv .trc .db``, optionally ``.gz``).
    out_path : Path, optional
        Where to write the input frames interleaved with the gateway's; format by suffix.
    config : GatewayConfig, optional
        Rate, checks, estimators, ``skip_bad``; by default
        :func:`~clutch_gateway.gateway.config.load_config`'s.
    db : cantools Database, optional
        The contract; by default :func:`clutch_gateway.dbc.load_database`'s.
    core : GatewayCore, optional
        A core built by the caller (for estimators not in the registry); by default one
        is built from ``config``.
    channel : str, optional
        Replay only the frames of this channel of the log (as
        :func:`clutch_gateway.gateway.logs.channel_name` names it); the others are counted, not written.
    stop : threading.Event, optional
        When set, the replay ends before the next input frame: the output log holds
        the frames replayed and sent until then (not those read ahead for the
        precheck), and the result says ``interrupted``.
    progress : callable, optional
        Called every :data:`PROGRESS_FRAMES` input frames with the log time replayed, s
        (since the first frame).
    series : bool
        Keep the per-tick :class:`ClutchSeries` (what the report and the plot read,
        84 bytes a tick for two clutches); False keeps none (``series`` is empty), and
        the replay's memory is then the same for a log of any length.

    Raises
    ------
    LogError
        If the input cannot be read, holds no frames, holds a bad record (without
        ``skip_bad``), carries the rig's messages on several channels and no ``channel``
        is chosen, or the output cannot be written.
    """
    if config is None:
        config = core.config if core is not None else load_config()
    frames = LogFrames(in_path, config.skip_bad, MAX_GAP, channel=channel)
    if out_path is not None and out_path.resolve() == in_path.resolve():
        raise LogError(f"cannot write {out_path}: it is the input log")
    core = core or GatewayCore(db or load_database(), config)
    frames.rig_ids = frozenset(st.frame_id for st in core.inputs.messages.values())
    writer = _open_writer(out_path) if out_path is not None else None
    last = core.last_estimates
    # In the order of last's values, which the recorder takes as they are each tick.
    recorder = _Recorder(tuple(last)) if series else None
    # Tick k is k / rate_hz after the first frame, to the ns below: integers, so that the
    # frames a tick sees do not depend on where the log's clock started.
    tick_num, tick_den = (Fraction(10**9) / Fraction(config.rate_hz)).as_integer_ratio()
    wall0 = time.perf_counter()
    origin = 0.0
    k = frames_in = frames_out = 0
    next_tick_ns = 0
    latest_ns = -1

    kept = recorder.series if recorder is not None else {}
    # read_pressures gives the PS3 and PS4 of each clutch, in that order.
    pressures_of = [(f"RIG_Pressures{c}", s) for c in kept for s in ("PS3", "PS4")]
    read_pressures = core.inputs.value_reader(pressures_of)
    estimates = last.values()
    if recorder is not None:
        stamps_kept = recorder.stamps
        keep_stamp, keep_pressures = stamps_kept.append, recorder.pressures.extend
        keep_estimates, flush_series = recorder.estimates.extend, recorder.flush
    on_frame = core.on_frame
    tick = core.tick_frames
    # The input frames read since the last tick, written in one call before its frames.
    pending: list[can.Message] = []
    keep = pending.append if writer is not None else None
    write_frames = writer.on_frames if writer is not None else None
    gateway_channel = core.channel

    def flush_inputs() -> None:
        if writer is not None and pending:
            try:
                writer.on_messages(pending)
            finally:
                pending.clear()

    def run_ticks_until(t_ns: int, inclusive: bool) -> None:
        nonlocal k, frames_out, next_tick_ns
        flush_inputs()
        while next_tick_ns < t_ns or (inclusive and next_tick_ns == t_ns):
            # The core sees log time, s since the first frame: small floats whose
            # differences are exact whatever the log's epoch.
            now = next_tick_ns * 1e-9
            stamp = origin + now
            # core.tick's frames, as (ID, payload): the log gets each as the message
            # tick would have built, stamped with the log's time of the tick.
            sent = tick(now)
            frames_out += len(sent)
            if write_frames is not None:
                write_frames(stamp, gateway_channel, sent)
            if recorder is not None:
                keep_stamp(stamp)
                keep_pressures(read_pressures(now))
                keep_estimates(estimates)
                if len(stamps_kept) >= SERIES_BATCH:
                    flush_series()
            k += 1
            next_tick_ns = k * tick_num // tick_den

    precheck = core.inputs.precheck
    interrupted = False
    try:
        for times, msgs in frames.timed_chunks(PRECHECK_FRAMES):
            for t_ns, msg, checked in zip(times, msgs, precheck(msgs), strict=True):
                if stop is not None and stop.is_set():
                    interrupted = True
                    break
                if frames_in == 0:
                    origin = msg.timestamp
                frames_in += 1
                if progress is not None and frames_in % PROGRESS_FRAMES == 0:
                    progress(latest_ns * 1e-9)
                latest_ns = t_ns
                if next_tick_ns < t_ns:
                    run_ticks_until(t_ns, inclusive=False)
                on_frame(msg, t_ns * 1e-9, checked)
                if keep is not None:
                    keep(msg)
            if interrupted:
                break
        if frames_in and not interrupted:
            run_ticks_until(latest_ns, inclusive=True)
    finally:
        if writer is not None:
            try:
                # What was read before an error or a stop is kept, as it always was.
                flush_inputs()
            finally:
                writer.stop()
    return ReplayResult(
        path=in_path,
        out_path=out_path,
        config=config,
        frames_in=frames_in,
        frames_out=frames_out,
        ticks=k,
        start=origin,
        end=origin + max(latest_ns, 0) * 1e-9,
        wall_time=time.perf_counter() - wall0,
        bad_records=frames.bad_records,
        truncated=frames.truncated,
        reordered=frames.clock.out_of_order,
        counts=core.counts(),
        series=MappingProxyType(recorder.freeze() if recorder is not None else {}),
        interrupted=interrupted,
        rig_frames=sum(st.frames for st in core.inputs.messages.values()),
        channel=channel,
        other_channels=frames.other_channels,
    )
