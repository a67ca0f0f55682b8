"""Reading CAN logs for ``replay`` and ``check``: python-can's readers, with bad records named.

python-can reads every format the gateway takes (candump ``-L`` ``.log``, ``.asc``,
``.blf``, ``.csv``, ``.trc``, ``.db``; text formats optionally ``.gz``), but on a damaged
file its readers raise whatever their parser met (``struct.error`` and ``zlib.error``
inside a BLF container, ``BLFParseError``, ``sqlite3.DatabaseError``), read a candump line
cut off inside its data as a shorter frame, and drop a TRC line they cannot split with
no more than a log message. :class:`LogFrames` makes each of these a bad record: a
:class:`~gateway.errors.LogError` naming the file and the line (text formats) or the
frame it follows (binary ones), or with ``skip_bad`` a count. For candump ``.log`` files
the reading goes on with the next line; the other formats cannot be resumed inside
python-can's readers, so there a bad record ends the input early (``truncated``).

A frame whose timestamp is not a finite number within :data:`MAX_TIMESTAMP`, or whose
ID or DLC is not one a CAN controller could deliver, is a bad record too (its reader
holds no state that it spoils, so reading goes on after it in every format), and so,
when a ``max_gap`` is given, is one stamped more than ``max_gap`` after the latest frame
before it: replay runs every tick of a silence, and one wrong digit in a timestamp asks
for years of them.
"""

from __future__ import annotations

import gzip
import math
import re
import sqlite3
import struct
import zlib
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from types import MappingProxyType
from typing import IO, TextIO, cast

import can
from can.io.blf import BLFParseError

from gateway.errors import LogError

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

#: What opening a log may raise besides: a format whose optional dependency is missing.
_OPEN_ERRORS: tuple[type[Exception], ...] = (*READ_ERRORS, ImportError)

#: Largest timestamp magnitude taken, s: 2**32 s of Unix time is the year 2106, and beyond
#: it a float no longer resolves a microsecond, nor lets a 1 kHz tick grid advance.
MAX_TIMESTAMP = 2.0**32

#: One candump ``-L`` record, as can-utils and python-can write it:
#: ``(timestamp) channel id#data [R|T]``, with ``id#R[dlc]`` for remote frames and
#: ``id##<flags>data`` for CAN FD. Data must be whole bytes.
CANDUMP_LINE = re.compile(
    r"\(\d+(?:\.\d*)?\)\s+\S+\s+(?:[0-9A-Fa-f]{3}|[0-9A-Fa-f]{8})#"
    r"(?:[Rr][0-9A-Fa-f]?|#[0-9A-Fa-f](?:[0-9A-Fa-f]{2})*|(?:[0-9A-Fa-f]{2})*)(?:\s+[RrTt])?"
)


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
    and read only up to such an object, which is then an error.
    """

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
            pos = found + size
        yield from super()._parse_container(data)


_TEXT_READERS: Mapping[str, type[can.io.generic.TextIOMessageReader]] = MappingProxyType(
    {".log": can.CanutilsLogReader, ".asc": can.ASCReader, ".csv": can.CSVReader, ".trc": _TRCReader}
)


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
    if CANDUMP_LINE.fullmatch(line.strip()) is None:
        return "not a candump -L record"
    return None


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


class LogFrames:
    """The frames of the log at ``path``, with bad records handled as the module describes.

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

    Raises
    ------
    LogError
        If ``path`` is not a file; while iterating, if it cannot be opened or (without
        ``skip_bad``) holds a bad record.
    """

    def __init__(self, path: Path, skip_bad: bool, max_gap: float | None = None) -> None:
        self.path = path
        self.skip_bad = skip_bad
        self.max_gap = max_gap
        #: The input ended early at a bad record of a format that cannot be resumed.
        self.truncated = False
        self._bad_records = 0
        self._lines: _Lines | None = None
        self._latest: float | None = None
        suffixes = [s.lower() for s in path.suffixes]
        self._gzip = bool(suffixes) and suffixes[-1] == ".gz"
        self.suffix = suffixes[-2] if self._gzip and len(suffixes) > 1 else (suffixes[-1] if suffixes else "")
        if not path.is_file():
            raise LogError(f"cannot read {path}: no such file")

    @property
    def bad_records(self) -> int:
        """Bad records counted so far (``skip_bad``)."""
        return self._bad_records + (self._lines.bad if self._lines is not None else 0)

    def _where(self, index: int, *, after: bool) -> str:
        if self._lines is not None:
            return f"{self.path}, line {self._lines.lineno + (1 if self._lines.broken else 0)}"
        return f"{self.path}, {'after frame' if after else 'frame'} {index}"

    def _open(self) -> can.io.generic.MessageReader:
        try:
            if self.suffix in _TEXT_READERS:
                # The reader closes the file when it stops. Undecodable bytes become U+FFFD,
                # so that they fail the parse of their own line, which the error can name.
                if self._gzip:
                    raw: IO[str] = gzip.open(self.path, "rt", encoding="utf-8", errors="replace")  # noqa: SIM115
                else:
                    raw = self.path.open(encoding="utf-8", errors="replace")
                check = _check_candump if self.suffix == ".log" else None
                self._lines = _Lines(raw, self.path, check, self.skip_bad)
                return _TEXT_READERS[self.suffix](file=cast("TextIO", self._lines))
            if self.suffix == ".blf" and not self._gzip:
                return _BLFReader(self.path)
            return can.LogReader(str(self.path))
        except _OPEN_ERRORS as err:
            raise LogError(f"cannot read {self.path}: {err}") from err

    def _problem(self, msg: can.Message) -> str | None:
        """Why ``msg`` is not a frame the gateway can take, or None."""
        t = msg.timestamp
        if not (_is_number(t) and math.isfinite(t) and abs(t) <= MAX_TIMESTAMP):
            return f"timestamp {t!r} is not a time (finite, at most {MAX_TIMESTAMP:.0f} s)"
        ident, dlc = msg.arbitration_id, msg.dlc
        if not (_is_int(ident) and 0 <= ident < 1 << 29 and _is_int(dlc) and 0 <= dlc <= 64):
            return f"not a CAN frame: arbitration ID {ident!r}, DLC {dlc!r}"
        if self.max_gap is not None and self._latest is not None and t - self._latest > self.max_gap:
            return (
                f"timestamp {t!r} is {t - self._latest:.6g} s after the latest frame before it "
                f"(more than {self.max_gap:g} s: a corrupt timestamp, or recordings to split)"
            )
        return None

    def __iter__(self) -> Iterator[can.Message]:
        index = 0
        reader = self._open()
        try:
            while True:
                try:
                    for msg in reader:
                        index += 1
                        problem = self._problem(msg)
                        if problem is not None:
                            if not self.skip_bad:
                                raise LogError(f"{self._where(index, after=False)}: {problem}")
                            self._bad_records += 1
                            continue
                        latest = self._latest
                        self._latest = msg.timestamp if latest is None else max(latest, msg.timestamp)
                        yield msg
                    return
                except LogError:
                    raise
                except READ_ERRORS as err:
                    where = self._where(index, after=True)
                    if not self.skip_bad:
                        detail = str(err) or type(err).__name__
                        raise LogError(f"{where}: unreadable record: {detail}") from err
                    self._bad_records += 1
                    if self.suffix != ".log" or self._lines is None or self._lines.broken:
                        self.truncated = True
                        return
                    # The candump reader holds no state between lines: a new one on the
                    # same line iterator resumes after the bad line.
                    reader = can.CanutilsLogReader(file=cast("TextIO", self._lines))
        finally:
            reader.stop()
