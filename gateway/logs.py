"""Reading CAN logs for ``replay`` and ``check``: python-can's readers, with bad records named.

python-can reads every format the gateway takes (candump ``-L`` ``.log``, ``.asc``,
``.blf``, ``.csv``, ``.trc``, ``.db``; text formats optionally ``.gz``); candump logs
are read a block of lines at a time (:mod:`clutch_gateway.gateway.log_blocks`), frame
for frame and error for error as python-can's reader reads them, which stays the
reader of every other format and of any candump line outside the plain records. On a
damaged file its readers raise whatever their parser met (``struct.error`` and ``zlib.error``
inside a BLF container, ``BLFParseError``, ``sqlite3.DatabaseError``), read a line cut
off inside its data as a shorter frame, read a BLF cut off inside a container as a
shorter log, and drop a TRC line they cannot split with no more than a log message.
:class:`LogFrames` makes each of these a bad record: a :class:`~clutch_gateway.gateway.errors.LogError`
naming the file and the line (text formats) or the frame it follows (binary ones), or
with ``skip_bad`` a count. For candump ``.log`` files the reading goes on with the next
line; the other formats cannot be resumed inside python-can's readers, so there a bad
record ends the input early (``truncated``). A text log's last line without an end of
line, when it is a record (a candump, ASC, CSV or TRC frame line), was cut off mid-write
and is a bad record too. A BLF shorter than its header states, or holding fewer objects
than it states, ended early in the same way.

A frame whose timestamp is not a finite number within :data:`MAX_TIMESTAMP`, or whose
ID or DLC is not one a CAN controller could deliver, is a bad record too (its reader
holds no state that it spoils, so reading goes on after it in every format). Error
frames are exempt from the ID and DLC rule: they are not inputs, and their ID and DLC
fields hold whatever the logging tool put there. A file that holds no record at all (a
text file with a log's suffix) is an error: ``FILE holds no CAN frames``.

Log time (:class:`LogClock`, the one set of timestamp rules of ``replay`` and ``check``)
is an integer number of nanoseconds since the first frame, quantised to
:data:`TIME_RESOLUTION_NS` (1 µs, what candump, ASC, TRC and CSV carry; a BLF's
nanoseconds are rounded to it): python-can gives float seconds, which at epoch scale
resolve only ~0.2 µs, so the frames of one recording stamped from 0 or from 1.7e9 s
would otherwise be different inputs. ``round((t - t0) * 1e6)`` is exact for stamps on a
microsecond grid below 2**31 s (2038): the two floats' errors add up to at most 0.48 µs.
A frame stamped earlier than the latest one before it is counted out of order and taken
at the latest time; one stamped more than ``max_gap`` (:data:`MAX_GAP`) after it is a
bad record: replay runs every tick of a silence, and one wrong digit in a timestamp
asks for years of them.

Channels, as the log names them (:func:`channel_name`): a candump log's interface name
(``can0``), the channel number an ASC, BLF or TRC file shows (1, 2, ...; python-can
numbers ASC and BLF channels from 0, TRC ones from 1). CSV and SQLite logs record none.
With ``channel`` given, frames on other channels are counted (``other_channels``) and
not read; without it, frames of one of the rig's messages on more than one channel are
an error naming the channels, since one message's counters from two buses interleaved
are nothing but counter errors.

:meth:`LogFrames.timed_chunks` gives the frames with their log times a chunk at a time,
what ``replay`` reads. A chunk of the block reader's common frames on one channel is
judged at once, by the same rules and arithmetic (the times, counts and errors are those
of the frames judged one by one); any other chunk frame by frame.
"""

from __future__ import annotations

import gzip
import math
import re
import sqlite3
import struct
import zlib
from collections.abc import Callable, Collection, Iterable, Iterator, Mapping
from itertools import chain
from pathlib import Path
from types import MappingProxyType
from typing import IO, TextIO, TypeGuard, cast

import can
import numpy as np
from can.io.asc import ASC_MESSAGE_REGEX
from can.io.blf import BLFParseError

from clutch_gateway.dbc.candump import CandumpLine
from clutch_gateway.gateway.errors import LogError
from clutch_gateway.gateway.log_blocks import CandumpBlocks

#: What python-can's readers raise on a record they cannot read, in any format (TypeError:
#: a SQLite column holding a value of another type than the frame field it fills).
READ_ERRORS: tuple[type[Exception], ...] = (
    ValueError,
    IndexError,
    KeyError,
    OSError,
    EOFError,
    NotImplementedError,
    OverflowError,
    TypeError,
    struct.error,
    zlib.error,
    sqlite3.Error,
    BLFParseError,
)

#: What reading on to name the channels of a log may meet: a bad record ends the scan.
_SCAN_ERRORS: tuple[type[Exception], ...] = (LogError, *READ_ERRORS)

#: What opening a log may raise besides: a format whose optional dependency is missing.
_OPEN_ERRORS: tuple[type[Exception], ...] = (*READ_ERRORS, ImportError)

#: Largest timestamp magnitude taken, s: 2**32 s of Unix time is the year 2106, and beyond
#: it a float no longer resolves a microsecond, nor lets a 1 kHz tick grid advance.
MAX_TIMESTAMP = 2.0**32

#: Longest silence between two frames taken, s. Replay runs and keeps every tick of it
#: (60 000 a minute at 1 kHz); a frame stamped later is a bad record.
MAX_GAP = 60.0

#: Resolution of log time, ns: the microsecond candump, ASC, TRC and CSV logs carry.
TIME_RESOLUTION_NS = 1_000

#: One candump ``-L`` record, as can-utils and python-can write it:
#: ``(timestamp) channel id#data [R|T]``, with ``id#R[dlc]`` for remote frames and
#: ``id##<flags>data`` for CAN FD. Data must be whole bytes.
CANDUMP_LINE = re.compile(
    r"\(\d+(?:\.\d*)?\)\s+\S+\s+(?:[0-9A-Fa-f]{3}|[0-9A-Fa-f]{8})#"
    r"(?:[Rr][0-9A-Fa-f]?|#[0-9A-Fa-f](?:[0-9A-Fa-f]{2})*|(?:[0-9A-Fa-f]{2})*)(?:\s+[RrTt])?"
)

#: Formats whose python-can reader numbers channels from 0, where the file counts from 1.
_CHANNELS_FROM_ZERO = frozenset({".asc", ".blf"})
#: Formats that record no channel.
_NO_CHANNELS = frozenset({".csv", ".db"})

_CUT_OFF = "truncated record (no end of line)"

#: Arbitration IDs a CAN controller delivers are below this (29 bits).
_ID_LIMIT = 1 << 29

#: Frames read and judged at once by :meth:`LogFrames.timed_chunks` unless asked otherwise.
CHUNK_FRAMES = 1024

#: The type of each frame of a chunk judged at once: the block reader's common frame.
_PLAIN_TYPES = frozenset({CandumpLine})


def _is_number(value: object) -> TypeGuard[float]:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _is_int(value: object) -> TypeGuard[int]:
    return isinstance(value, int) and not isinstance(value, bool)


def _hex(value: object) -> str:
    return f"0x{value:X}" if _is_int(value) and value >= 0 else repr(value)


def channel_name(channel: object, suffix: str) -> str | None:
    """The channel of a frame as the log of format ``suffix`` names it (None: no channel).

    python-can's ``msg.channel`` is an int for ASC, BLF and TRC (ASC and BLF from 0,
    TRC from 1) and the interface name for candump: the name returned is what the file
    itself shows, ``1`` for an ASC's first channel as for a TRC's, ``can0`` in a candump log.
    """
    if channel is None or suffix in _NO_CHANNELS:
        return None
    if _is_int(channel) and suffix in _CHANNELS_FROM_ZERO:
        return str(channel + 1)
    return str(channel)


def timestamp_problem(t: object) -> str | None:
    """Why ``t`` is not a frame's timestamp (finite, s, within :data:`MAX_TIMESTAMP`), or None."""
    if not (_is_number(t) and math.isfinite(t) and abs(t) <= MAX_TIMESTAMP):
        return f"timestamp {t!r} is not a time (finite, at most {MAX_TIMESTAMP:.0f} s)"
    return None


class LogClock:
    """Log time of a sequence of frames, in integer ns since the first one.

    Parameters
    ----------
    max_gap : float, optional
        Longest time, s, a frame may be stamped after the latest one before it
        (:meth:`problem`); None for no limit.
    """

    def __init__(self, max_gap: float | None = MAX_GAP) -> None:
        self.max_gap_us = None if max_gap is None else round(max_gap * 1e6)
        #: Timestamp of the first frame, s, as the log has it: log time 0.
        self.origin: float | None = None
        #: Frames stamped earlier than the latest one before them.
        self.out_of_order = 0
        self._latest_us = 0

    def _us(self, t: float) -> int:
        assert self.origin is not None
        return round((t - self.origin) * 1e6)

    def problem(self, t: object) -> str | None:
        """Why a frame stamped ``t`` (s) is a bad record, or None."""
        if (problem := timestamp_problem(t)) is not None or not _is_number(t):
            return problem
        if self.origin is not None and self.max_gap_us is not None:
            gap = self._us(t) - self._latest_us
            if gap > self.max_gap_us:
                return (
                    f"timestamp {t!r} is {gap * 1e-6:.6g} s after the latest frame before it "
                    f"(more than {self.max_gap_us * 1e-6:g} s: a corrupt timestamp, or recordings to split)"
                )
        return None

    def take(self, t: float) -> int:
        """Log time, ns, of the next frame, stamped ``t`` (s; :meth:`problem` found none).

        A frame stamped earlier than the latest one is counted out of order and taken at
        the latest time, as a receiver sees it when it arrives.
        """
        if self.origin is None:
            self.origin = t
            return 0
        us = self._us(t)
        if us < self._latest_us:
            self.out_of_order += 1
        else:
            self._latest_us = us
        return self._latest_us * TIME_RESOLUTION_NS

    def advance(self, t: float) -> int | None:
        """:meth:`take` of a frame stamped ``t`` (a time: :func:`timestamp_problem` found none),
        or None, taking nothing, when :meth:`problem` finds one: both in one call, per frame.
        """
        origin = self.origin
        if origin is None:
            self.origin = t
            return 0
        us = round((t - origin) * 1e6)
        latest = self._latest_us
        if us < latest:
            self.out_of_order += 1
        elif us > latest:
            if self.max_gap_us is not None and us - latest > self.max_gap_us:
                return None
            self._latest_us = latest = us
        return latest * TIME_RESOLUTION_NS

    def advance_all(self, stamps: list[float]) -> list[int] | None:
        """:meth:`advance` of each of ``stamps`` in turn (times, as there), or None, taking
        nothing, when it would be None for one of them.

        The same arithmetic, elementwise (``np.rint`` rounds half to even, as ``round``
        does), so the same times and count.
        """
        latest0 = self._latest_us
        origin = stamps[0] if self.origin is None else self.origin
        us = np.rint((np.array(stamps) - origin) * 1e6).astype(np.int64)
        # The latest time with each frame, and before it.
        latest = np.maximum(np.maximum.accumulate(us), latest0)
        before = np.concatenate(([latest0], latest[:-1]))
        if self.max_gap_us is not None and np.any(us - before > self.max_gap_us):
            return None
        self.origin = origin
        self.out_of_order += int(np.count_nonzero(us < before))
        self._latest_us = int(latest[-1])
        times: list[int] = (latest * TIME_RESOLUTION_NS).tolist()
        return times

    def timed(self, frames: Iterable[can.Message]) -> Iterator[tuple[int, can.Message]]:
        """``(log time ns, frame)`` of frames whose timestamps are known to be times."""
        for msg in frames:
            yield self.take(msg.timestamp), msg


class _TRCReader(can.TRCReader):
    """python-can's TRC reader, raising on a line it cannot split instead of logging and dropping it."""

    def _parse_line(self, line: str) -> can.Message | None:
        msg: can.Message | None = self._parse_cols(tuple(line.split(maxsplit=self._num_columns)))
        return msg


class _BLFReader(can.BLFReader):
    """python-can's BLF reader, stopping at an object too small to hold its own header.

    python-can steps from one object of a container to the next by the object's size, so
    a size of 0 makes it read the same object for ever (yielding the same frame again and
    again, or nothing at all). Each container is walked here first as python-can walks it,
    and read only up to such an object, which is then an error. The walk also counts the
    whole objects in the containers, for :meth:`ended_early`.
    """

    def __init__(self, file: Path) -> None:
        super().__init__(file)
        self.objects = 0

    def _parse_container(self, data: bytes) -> Iterator[can.Message]:
        whole = b"".join((self._tail, data))
        header = can.io.blf.OBJ_HEADER_BASE_STRUCT
        pos = 0
        while (found := whole.find(b"LOBJ", pos, pos + 8)) >= 0 and found + header.size <= len(whole):
            size = header.unpack_from(whole, found)[3]
            if size < header.size:
                self._tail = b""
                yield from super()._parse_container(whole[:found])
                raise BLFParseError(f"object of {size} bytes, smaller than its header")
            if found + size <= len(whole):
                # An object cut by the container's end is counted with the next container.
                self.objects += 1
            pos = found + size
        yield from super()._parse_container(data)

    def short_file(self, actual: int) -> str | None:
        """Why a file of ``actual`` bytes is shorter than its header states, or None.

        python-can writes the size when it closes the file (144, the header's own, until
        then): a smaller stated size says nothing.
        """
        if self.file_size > actual:
            return f"input ended early: its header states {self.file_size} bytes, the file has {actual}"
        return None

    def ended_early(self) -> str | None:
        """Why the objects read fall short of what the header states, or None.

        The count is of the objects written into the containers (python-can's and
        Vector's writers count no container), whatever their type.
        """
        if self.objects < self.object_count:
            return (
                f"input ended early: its header states {self.object_count} objects, "
                f"the file holds {self.objects}"
            )
        return None


_TEXT_READERS: Mapping[str, type[can.io.generic.TextIOMessageReader]] = MappingProxyType(
    {".log": can.CanutilsLogReader, ".asc": can.ASCReader, ".csv": can.CSVReader, ".trc": _TRCReader}
)


class _Lines:
    """A text file as an iterator of lines that knows the number of the last one read.

    python-can's text readers iterate over their file; handing them this object instead
    is what lets an error name its line, and lets each line be checked before python-can
    parses it (python-can reads a line cut off inside its data as a shorter frame
    without complaint).
    """

    def __init__(
        self, file: IO[str], path: Path, check: Callable[[str, int], str | None], skip_bad: bool
    ) -> None:
        self._file = file
        self._path = path
        self._check = check
        self._skip_bad = skip_bad
        self.lineno = 0
        self.bad = 0
        #: The file itself failed (a corrupt gzip stream): no line after it can be read.
        self.broken = False

    def __iter__(self) -> _Lines:
        return self

    def __next__(self) -> str:
        while True:
            try:
                line = next(self._file)
            except READ_ERRORS:
                self.broken = True
                raise
            self.lineno += 1
            problem = self._check(line, self.lineno)
            if problem is None:
                return line
            if not self._skip_bad:
                raise LogError(f"{self._path}, line {self.lineno}: {problem}: {line.rstrip()!r}")
            self.bad += 1

    def close(self) -> None:
        self._file.close()


def _check_candump(line: str, lineno: int) -> str | None:
    if not line.strip():
        return None
    if not line.endswith("\n"):
        # candump and python-can end every record with a newline: a last line without
        # one was cut off mid-write, even when what is left happens to parse.
        return _CUT_OFF
    if CANDUMP_LINE.fullmatch(line.strip()) is None:
        return "not a candump -L record"
    return None


# Only a line without an end of line can be the last one; the writers end every record
# with one, so such a line that is a record was cut off mid-write. Other lines (an ASC's
# "End TriggerBlock", comments) may end a file without one.
def _check_asc(line: str, lineno: int) -> str | None:
    return _CUT_OFF if not line.endswith("\n") and ASC_MESSAGE_REGEX.match(line.strip()) else None


def _check_trc(line: str, lineno: int) -> str | None:
    record = line.strip() and not line.lstrip().startswith(";")
    return _CUT_OFF if not line.endswith("\n") and record else None


def _check_csv(line: str, lineno: int) -> str | None:
    # python-can's CSV reader skips the first line, its header.
    return _CUT_OFF if not line.endswith("\n") and line.strip() and lineno > 1 else None


_LINE_CHECKS: Mapping[str, Callable[[str, int], str | None]] = MappingProxyType(
    {".log": _check_candump, ".asc": _check_asc, ".csv": _check_csv, ".trc": _check_trc}
)


class LogFrames:
    """The frames of the log at ``path``, with bad records handled as the module describes.

    Iterating gives the frames; :meth:`timed` gives each with its log time.

    Parameters
    ----------
    path : Path
        Any log python-can reads, by suffix (``.log .asc .blf .csv .trc .db``; text
        formats optionally ``.gz``).
    skip_bad : bool
        Count bad records instead of raising on the first one.
    max_gap : float, optional
        Longest time, s, a frame may be stamped after the latest one before it; None
        for no limit.
    channel : str, optional
        Read only the frames of this channel, as :func:`channel_name` names it.
    rig_ids : collection of int
        Standard IDs of the rig's messages: without ``channel``, frames of one of them
        on more than one channel are an error.
    blocks : bool
        Read candump ``.log`` files in blocks (:mod:`clutch_gateway.gateway.log_blocks`);
        False: line by line through python-can's reader, the reference the block reader
        is tested against (same frames, same errors).

    Raises
    ------
    LogError
        If ``path`` is not a file, or ``channel`` is given for a format without
        channels; while iterating, if it cannot be opened, holds no record, holds no
        frame on ``channel``, carries a rig message on several channels or (without
        ``skip_bad``) holds a bad record.
    """

    def __init__(
        self,
        path: Path,
        skip_bad: bool,
        max_gap: float | None = MAX_GAP,
        *,
        channel: str | None = None,
        rig_ids: Collection[int] = frozenset(),
        blocks: bool = True,
    ) -> None:
        self.path = path
        self.skip_bad = skip_bad
        self.channel = channel
        self.clock = LogClock(max_gap)
        #: The input ended early at a bad record of a format that cannot be resumed.
        self.truncated = False
        #: Frames on other channels than ``channel``, not read.
        self.other_channels = 0
        #: Standard IDs of the rig's messages, which must not come on two channels.
        self.rig_ids = frozenset(rig_ids)
        self._bad_records = 0
        #: Frames read, and frames taken, by the iteration under way.
        self._index = 0
        self._taken = 0
        self._blocks = blocks
        self._lines: _Lines | CandumpBlocks | None = None
        self._names: dict[object, str | None] = {}
        self._seen: set[str] = set()
        self._message_channel: dict[int, str | None] = {}
        suffixes = [s.lower() for s in path.suffixes]
        self._gzip = bool(suffixes) and suffixes[-1] == ".gz"
        self.suffix = suffixes[-2] if self._gzip and len(suffixes) > 1 else (suffixes[-1] if suffixes else "")
        if not path.is_file():
            raise LogError(f"cannot read {path}: no such file")
        if channel is not None and self.suffix in _NO_CHANNELS:
            raise LogError(f"--channel {channel}: {path} is a {self.suffix} log, which records no channels")

    @property
    def bad_records(self) -> int:
        """Bad records counted so far (``skip_bad``)."""
        return self._bad_records + (self._lines.bad if self._lines is not None else 0)

    @property
    def channels(self) -> list[str]:
        """The channels of the frames read so far, as :func:`channel_name` names them."""
        return sorted(self._seen, key=lambda c: (len(c), c))

    def _where(self, index: int, *, after: bool, lineno: int | None = None) -> str:
        if self._lines is not None:
            if lineno is None:
                lineno = self._lines.lineno + (1 if self._lines.broken else 0)
            return f"{self.path}, line {lineno}"
        return f"{self.path}, {'after frame' if after else 'frame'} {index}"

    def _open(self) -> can.io.generic.MessageReader | CandumpBlocks:
        try:
            if self.suffix in _TEXT_READERS:
                # The reader closes the file when it stops. Undecodable bytes become U+FFFD,
                # so that they fail the parse of their own line, which the error can name.
                if self._gzip:
                    raw: IO[str] = gzip.open(self.path, "rt", encoding="utf-8", errors="replace")  # noqa: SIM115
                else:
                    raw = self.path.open(encoding="utf-8", errors="replace")
                if self.suffix == ".log" and self._blocks:
                    self._lines = CandumpBlocks(raw, self.path, _check_candump, self.skip_bad)
                    return self._lines
                lines = self._lines = _Lines(raw, self.path, _LINE_CHECKS[self.suffix], self.skip_bad)
                return _TEXT_READERS[self.suffix](file=cast("TextIO", lines))
            if self.suffix == ".blf" and not self._gzip:
                blf = _BLFReader(self.path)
                size = self.path.stat().st_size
            else:
                return can.LogReader(str(self.path))
        except _OPEN_ERRORS as err:
            raise LogError(f"cannot read {self.path}: {err}") from err
        short = blf.short_file(size)
        if short is not None:
            try:
                self._ended_early(short)
            except LogError:
                blf.stop()
                raise
        return blf

    def _ended_early(self, why: str) -> None:
        if not self.skip_bad:
            raise LogError(f"{self.path}: {why}")
        if not self.truncated:
            self.truncated = True
            self._bad_records += 1

    def _invalid(self, msg: can.Message) -> str | None:
        """Why ``msg`` is not a frame at all, or None."""
        if (problem := timestamp_problem(msg.timestamp)) is not None:
            return problem
        ident, dlc = msg.arbitration_id, msg.dlc
        if not msg.is_error_frame and not (
            _is_int(ident) and 0 <= ident < _ID_LIMIT and _is_int(dlc) and 0 <= dlc <= 64
        ):
            return f"not a CAN frame: arbitration ID {_hex(ident)}, DLC {dlc!r}"
        return None

    def _name(self, channel: object) -> str | None:
        if channel not in self._names:
            self._names[channel] = channel_name(channel, self.suffix)
        return self._names[channel]

    def _is_rig_frame(self, msg: can.Message) -> bool:
        return (
            not (msg.is_error_frame or msg.is_remote_frame or msg.is_fd or msg.is_extended_id)
            and msg.arbitration_id in self.rig_ids
        )

    def _conflict(
        self,
        reader: Iterable[can.Message],
        ident: int,
        first: str | None,
        second: str | None,
    ) -> LogError:
        """The error of a rig message on two channels, naming every channel that carries rig frames."""
        found = {c for c in (first, second) if c is not None}
        try:
            for msg in reader:
                if self._is_rig_frame(msg) and (name := self._name(msg.channel)) is not None:
                    found.add(name)
        except _SCAN_ERRORS:
            pass  # the channels found up to a bad record are still worth naming
        listed = ", ".join(sorted(found, key=lambda c: (len(c), c)))
        return LogError(
            f"{self.path}: rig frames (ID {_hex(ident)} first) on {len(found)} channels: {listed}; "
            f"choose one with --channel"
        )

    def __iter__(self) -> Iterator[can.Message]:
        for _, msg in self.timed():
            yield msg

    def timed(self) -> Iterator[tuple[int, can.Message]]:
        """Each frame with its log time, ns since the first frame (:class:`LogClock`)."""
        for times, msgs in self.timed_chunks():
            yield from zip(times, msgs, strict=True)

    def timed_chunks(self, size: int = CHUNK_FRAMES) -> Iterator[tuple[list[int], list[can.Message]]]:
        """:meth:`timed` in chunks of at most ``size`` frames: their log times, and the frames.

        The frames are read ``size`` at a time and judged together where each is plain
        (:meth:`_take_plain`), else one by one (:meth:`_take_each`), with the same times,
        counts and errors either way. At an error, the frames read before it come first.
        """
        self._index = self._taken = 0
        reader = self._open()
        try:
            frames = iter(reader)
            while True:
                batch, linenos, failure, ended = _pull(frames, size, self._lines)
                if batch:
                    taken = self._take_plain(batch)
                    if taken is not None:
                        yield taken
                    else:
                        times, msgs, error = self._take_each(batch, linenos, reader)
                        if msgs:
                            yield times, msgs
                        if error is not None:
                            raise error
                if failure is None:
                    if ended:
                        break
                    continue
                if isinstance(failure, LogError) or not isinstance(failure, READ_ERRORS):
                    raise failure
                where = self._where(self._index, after=True)
                if not self.skip_bad:
                    detail = str(failure) or type(failure).__name__
                    raise LogError(f"{where}: unreadable record: {detail}") from failure
                if self.suffix != ".log" or self._lines is None or self._lines.broken:
                    self._ended_early("unreadable record")
                    break
                self._bad_records += 1
                # The candump readers hold no state between lines: the block reader
                # iterated again, or a new python-can reader on the same line
                # iterator, resumes after the bad line.
                if not isinstance(reader, CandumpBlocks):
                    reader = can.CanutilsLogReader(file=cast("TextIO", self._lines))
                frames = iter(reader)
            if isinstance(reader, _BLFReader) and (early := reader.ended_early()) is not None:
                self._ended_early(early)
        finally:
            reader.stop()
        if self._index == 0 and self.bad_records == 0:
            raise LogError(f"{self.path} holds no CAN frames")
        if self.channel is not None and self._taken == 0 and self.other_channels:
            raise LogError(
                f"{self.path} holds no frames on channel {self.channel} "
                f"(its channels: {', '.join(self.channels)})"
            )

    def _take_plain(self, batch: list[can.Message]) -> tuple[list[int], list[can.Message]] | None:
        """The times of ``batch``, its frames judged at once; None, taking nothing, unless each is plain.

        Plain: a frame the block reader builds of a standard ID's data frame (a
        :class:`~clutch_gateway.dbc.candump.CandumpLine`: a float timestamp, an ID and a
        DLC in range), within :data:`MAX_TIMESTAMP`, all of them on one channel, with no
        ``channel`` to choose, no rig message on a second channel and no gap beyond the
        clock's limit (:meth:`LogClock.advance_all`). :meth:`_take_each` would take each
        of them, with the same times.
        """
        if self.channel is not None or set(map(type, batch)) != _PLAIN_TYPES:
            return None
        stamps = [m.timestamp for m in batch]
        if not (min(stamps) >= -MAX_TIMESTAMP and max(stamps) <= MAX_TIMESTAMP):
            return None
        channels = {m.channel for m in batch}
        if len(channels) != 1:
            return None
        (channel,) = channels
        name = self._names[channel] if channel in self._names else self._name(channel)
        rig = self.rig_ids.intersection({m.arbitration_id for m in batch})
        owners = self._message_channel
        if any(owners.get(ident, name) != name for ident in rig):
            return None
        times = self.clock.advance_all(stamps)
        if times is None:
            return None
        if name is not None:
            self._seen.add(name)
        for ident in rig:
            owners.setdefault(ident, name)
        self._index += len(batch)
        self._taken += len(batch)
        return times, batch

    def _take_each(
        self,
        batch: list[can.Message],
        linenos: list[int],
        reader: can.io.generic.MessageReader | CandumpBlocks,
    ) -> tuple[list[int], list[can.Message], LogError | None]:
        """The frames of ``batch`` judged one by one: their times, those taken, the error that stopped them.

        ``linenos`` holds the line of each frame of a text log (empty for others), which
        the errors name; ``reader`` is read on after ``batch`` for the channels a
        conflict names.
        """
        times: list[int] = []
        msgs: list[can.Message] = []
        clock = self.clock
        names = self._names
        wanted = self.channel
        message_channel = self._message_channel
        for at, msg in enumerate(batch):
            self._index += 1
            t = msg.timestamp
            ident, dlc = msg.arbitration_id, msg.dlc
            # _invalid's rules, without its calls, for the frames every reader gives: a
            # float timestamp, integer ID and DLC.
            if (
                type(t) is float
                and -MAX_TIMESTAMP <= t <= MAX_TIMESTAMP
                and (
                    msg.is_error_frame
                    or (type(ident) is int and 0 <= ident < _ID_LIMIT and type(dlc) is int and 0 <= dlc <= 64)
                )
            ):
                problem = None
            else:
                problem = self._invalid(msg)
            if problem is None:
                channel = msg.channel
                name = names[channel] if channel in names else self._name(channel)
                if name is not None:
                    self._seen.add(name)
                if wanted is not None and name != wanted:
                    self.other_channels += 1
                    continue
                # _is_rig_frame, inlined: this runs on every frame of a log in another format.
                if (
                    wanted is None
                    and not msg.is_error_frame
                    and not (msg.is_remote_frame or msg.is_fd or msg.is_extended_id)
                    and ident in self.rig_ids
                ):
                    first = message_channel.setdefault(ident, name)
                    if first != name:
                        return times, msgs, self._conflict(chain(batch[at + 1 :], reader), ident, first, name)
                t_ns = clock.advance(t)
                if t_ns is not None:
                    self._taken += 1
                    times.append(t_ns)
                    msgs.append(msg)
                    continue
                problem = clock.problem(t)
            if not self.skip_bad:
                where = self._where(self._index, after=False, lineno=linenos[at] if linenos else None)
                return times, msgs, LogError(f"{where}: {problem}")
            self._bad_records += 1
        return times, msgs, None


def _pull(
    frames: Iterator[can.Message], size: int, lines: _Lines | CandumpBlocks | None
) -> tuple[list[can.Message], list[int], Exception | None, bool]:
    """Up to ``size`` more frames of ``frames``, their lines, what stopped the reading, whether it ended.

    The lines are each frame's ``lines.lineno`` after it was read (none without
    ``lines``). An exception of the reader is returned, not raised: the frames read
    before it are taken first.
    """
    batch: list[can.Message] = []
    linenos: list[int] = []
    try:
        for msg in frames:
            batch.append(msg)
            if lines is not None:
                linenos.append(lines.lineno)
            if len(batch) == size:
                return batch, linenos, None, False
    except Exception as err:
        return batch, linenos, err, False
    return batch, linenos, None, True
