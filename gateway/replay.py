"""Replay a CAN log through the gateway on log time, as fast as it runs.

The same :class:`~gateway.core.GatewayCore` as the live daemon is driven by the log's
timestamps: ticks at ``t0 + k / rate_hz`` (``t0`` the first frame's timestamp),
interleaved with the frames, a frame stamped at or before a tick being seen by that
tick, as the live loop drains everything received before its deadline. The output log,
if asked for, holds the input frames and the gateway's own frames at the times it
would have sent them, in any format python-can writes (by suffix).

Frames the DBC does not know, error, remote and CAN FD frames are counted and passed
through. A record python-can cannot read, or a candump line that is malformed or cut
off, ends the replay with a :class:`~gateway.errors.LogError` naming the file and the
line; with ``skip_bad`` it is counted instead and, for candump ``.log`` files, the
replay goes on with the next line. Other formats cannot be resumed inside python-can's
readers, so there a bad record ends the input early (``ReplayResult.truncated``).

Per clutch, the result keeps time series of PS3 (the rig's truth, decoded from the log
but never given to an estimator), PS4, and the estimate with its std and status.
"""

from __future__ import annotations

import gzip
import re
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import IO, TextIO, cast

import can
import numpy as np
from cantools.database.can import Database
from numpy.typing import NDArray

from dbc import load_database
from gateway.config import GatewayConfig, load_config
from gateway.core import GatewayCore, GatewayCounts
from gateway.errors import LogError

#: One candump ``-L`` record, as can-utils and python-can write it:
#: ``(timestamp) channel id#data [R|T]``, with ``id#R[dlc]`` for remote frames and
#: ``id##<flags>data`` for CAN FD. Data must be whole bytes.
_CANDUMP_LINE = re.compile(
    r"\(\d+(?:\.\d*)?\)\s+\S+\s+(?:[0-9A-Fa-f]{3}|[0-9A-Fa-f]{8})#"
    r"(?:[Rr][0-9A-Fa-f]?|#[0-9A-Fa-f](?:[0-9A-Fa-f]{2})*|(?:[0-9A-Fa-f]{2})*)(?:\s+[RrTt])?"
)

_TEXT_READERS: Mapping[str, type[can.io.generic.TextIOMessageReader]] = MappingProxyType(
    {".log": can.CanutilsLogReader, ".asc": can.ASCReader, ".csv": can.CSVReader, ".trc": can.TRCReader}
)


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
    """

    time: NDArray[np.float64]
    ps3: NDArray[np.float64]
    ps4: NDArray[np.float64]
    pressure: NDArray[np.float64]
    std: NDArray[np.float64]
    status: NDArray[np.int8]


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

    @property
    def speed_factor(self) -> float:
        """Log seconds replayed per wall-clock second."""
        return (self.end - self.start) / self.wall_time if self.wall_time > 0 else float("inf")


class _Lines:
    """A text file as an iterator of lines that knows the number of the last one read.

    python-can's text readers iterate over their file; handing them this object instead
    is what lets an error name its line, and, for candump files, lets each line be
    checked before python-can parses it (python-can reads a line cut off inside its
    data as a shorter frame without complaint).
    """

    def __init__(
        self, file: IO[str], path: Path, check: Callable[[str], str | None] | None, skip_bad: bool
    ) -> None:
        self._file = file
        self._path = path
        self._check = check
        self._skip_bad = skip_bad
        self.lineno = 0
        self.bad = 0

    def __iter__(self) -> _Lines:
        return self

    def __next__(self) -> str:
        while True:
            line = next(self._file)
            self.lineno += 1
            problem = self._check(line) if self._check is not None else None
            if problem is None:
                return line
            if not self._skip_bad:
                raise LogError(f"{self._path}, line {self.lineno}: {problem}: {line.rstrip()!r}")
            self.bad += 1

    def close(self) -> None:
        self._file.close()


def _check_candump(line: str) -> str | None:
    if not line.strip():
        return None
    if not line.endswith("\n"):
        # candump and python-can end every record with a newline: a last line without
        # one was cut off mid-write, even when what is left happens to parse.
        return "truncated record (no end of line)"
    if _CANDUMP_LINE.fullmatch(line.strip()) is None:
        return "not a candump -L record"
    return None


class _Frames:
    """The frames of a log, with bad records handled as :func:`replay` documents."""

    def __init__(self, path: Path, skip_bad: bool) -> None:
        self.path = path
        self.skip_bad = skip_bad
        self.truncated = False
        self._bad_records = 0
        self._lines: _Lines | None = None
        suffixes = [s.lower() for s in path.suffixes]
        self._gzip = bool(suffixes) and suffixes[-1] == ".gz"
        self.suffix = suffixes[-2] if self._gzip and len(suffixes) > 1 else (suffixes[-1] if suffixes else "")
        if not path.is_file():
            raise LogError(f"cannot read {path}: no such file")

    @property
    def bad_records(self) -> int:
        return self._bad_records + (self._lines.bad if self._lines is not None else 0)

    def _where(self, index: int) -> str:
        if self._lines is not None:
            return f"{self.path}, line {self._lines.lineno}"
        return f"{self.path}, after frame {index}"

    def _open(self) -> can.io.generic.MessageReader:
        try:
            if self.suffix in _TEXT_READERS:
                # The reader closes the file when it stops.
                if self._gzip:
                    raw: IO[str] = gzip.open(self.path, "rt", encoding="utf-8")  # noqa: SIM115
                else:
                    raw = self.path.open(encoding="utf-8")
                check = _check_candump if self.suffix == ".log" else None
                self._lines = _Lines(raw, self.path, check, self.skip_bad)
                return _TEXT_READERS[self.suffix](file=cast("TextIO", self._lines))
            return can.LogReader(str(self.path))
        except (ValueError, OSError, ImportError) as err:
            raise LogError(f"cannot read {self.path}: {err}") from err

    def __iter__(self) -> Iterator[can.Message]:
        index = 0
        reader = self._open()
        try:
            while True:
                try:
                    for msg in reader:
                        index += 1
                        yield msg
                    return
                except LogError:
                    raise
                except (ValueError, IndexError, KeyError, OSError, EOFError) as err:
                    where = self._where(index)
                    if not self.skip_bad:
                        raise LogError(f"{where}: unreadable record: {err}") from err
                    self._bad_records += 1
                    if self.suffix != ".log" or self._lines is None:
                        self.truncated = True
                        return
                    # The candump reader holds no state between lines: a new one on the
                    # same line iterator resumes after the bad line.
                    reader = can.CanutilsLogReader(file=cast("TextIO", self._lines))
        finally:
            reader.stop()


class _Series:
    def __init__(self) -> None:
        self.cols: tuple[list[float], ...] = ([], [], [], [], [], [])

    def freeze(self) -> ClutchSeries:
        t, ps3, ps4, p, s, st = self.cols
        return ClutchSeries(
            np.asarray(t),
            np.asarray(ps3),
            np.asarray(ps4),
            np.asarray(p),
            np.asarray(s),
            np.asarray(st, dtype=np.int8),
        )


def _open_writer(path: Path) -> can.io.generic.MessageWriter:
    try:
        return can.Logger(str(path))
    except (ValueError, OSError, ImportError) as err:
        raise LogError(f"cannot write {path}: {err}") from err


def replay(
    in_path: Path,
    out_path: Path | None = None,
    config: GatewayConfig | None = None,
    *,
    db: Database | None = None,
    core: GatewayCore | None = None,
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

    Raises
    ------
    LogError
        If the input cannot be read, holds a bad record (without ``skip_bad``), or the
        output cannot be written.
    """
    if config is None:
        config = core.config if core is not None else load_config()
    frames = _Frames(in_path, config.skip_bad)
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
                t_, ps3, ps4, p, sd, st = s.cols
                t_.append(tick_time)
                ps3.append(core.inputs.measurement(f"RIG_Pressures{clutch}", "PS3", tick_time).value)
                ps4.append(core.inputs.measurement(f"RIG_Pressures{clutch}", "PS4", tick_time).value)
                p.append(e.pressure)
                sd.append(e.std)
                st.append(int(e.status))
            k += 1

    try:
        for msg in frames:
            frames_in += 1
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
    )
