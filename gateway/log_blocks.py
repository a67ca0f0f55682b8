"""candump ``-L`` logs read a block of lines at a time, frame for frame as python-can reads them.

python-can's :class:`can.CanutilsLogReader` splits, converts and builds each line's
frame in Python, several microseconds a line, more than decoding the frame costs.
:class:`CandumpBlocks` reads :data:`BLOCK_LINES` lines at once and matches the whole
block with one regular expression (:data:`PLAIN_LINE`), the records can-utils and
python-can write: ``(seconds) channel id#data [R|T]``, single spaces, ASCII, an ID of 3
or 8 hex digits, at most 64 data bytes, remote frames ``id#R`` with an optional decimal
DLC, CAN FD ``id##<decimal flags>data``. A block whose every line is such a record
becomes frames directly, each the very :class:`can.Message` python-can builds from
that line (same fields, same types: ``channel`` an ``int`` for a channel of digits,
``data`` a ``bytearray``, error frames with python-can's defaults).

The common frame (a standard ID's classic data frame) comes as a
:class:`~clutch_gateway.dbc.candump.CandumpLine`, that message with its line when the
line is the one python-can's writer would give back: a timestamp of exactly six
decimals that a float holds to the µs (at most ten digits before the point, ten only
up to 1999999999, no leading zero), upper-case hex, a channel that is not a number
(python-can writes those ``can<N>``) and a direction ``R`` or ``T``. A replay then
writes the input frames' own lines.

A block of lines in the writer's own form (:data:`WRITTEN_LINE`: those timestamps,
upper-case hex, standard IDs, a direction) is matched by a simpler expression first,
about half the cost; a line of it whose data is not whole bytes, or more than 64, is
not a plain record and goes the way of the lines below.

Any other block goes line by line: each is checked as before (``check``: a record cut
off, a line that is not a candump record, each a :class:`~clutch_gateway.gateway.errors.LogError`
naming its line or, with ``skip_bad``, a count), a plain record is built as above, and
any other record (blank-padded, tab-separated, hex FD flags...) is parsed by
python-can's reader itself, which raises what it always raised. The lenient and strict
behaviours, line numbers and errors are therefore those of python-can's reader fed
through :class:`clutch_gateway.gateway.logs.LogFrames`; the tests hold the two readers
to that, frame for frame.
"""

from __future__ import annotations

import io
import re
from collections.abc import Callable, Iterator
from itertools import islice
from pathlib import Path
from typing import IO, cast

import can
from can.io.canutils import CAN_ERR_BUSERROR, CAN_ERR_FLAG, CANFD_BRS, CANFD_ESI

from clutch_gateway.dbc.candump import CandumpLine
from clutch_gateway.gateway.errors import LogError

#: Lines read and matched at once: about 150 kB of a rig log, a few ms of work.
BLOCK_LINES = 4096

#: A candump record as can-utils and python-can write it, one per line of a block
#: (``re.MULTILINE``; no part of it matches an end of line, so each match is one line).
#: Groups: timestamp, channel, ID, FD flags, FD data, remote (``R`` and DLC), data, direction.
PLAIN_LINE = re.compile(
    r"^\(([0-9]+(?:\.[0-9]*)?)\) ([!-~]+) ([0-9A-Fa-f]{3}|[0-9A-Fa-f]{8})#"
    r"(?:#([0-9])((?:[0-9A-Fa-f]{2}){0,64})|([Rr][0-9]?)|((?:[0-9A-Fa-f]{2}){0,64}))"
    r"(?: ([RrTt]))?$",
    re.MULTILINE,
)

#: The records of a standard ID's data frame in python-can's writer's form, data of any
#: length. Groups: timestamp, channel, ID, data, direction. A line it matches whose data is
#: 0-64 whole bytes is one :data:`PLAIN_LINE` matches, with the same groups (the others
#: are not plain records); it is matched in half the time (no alternatives, no repeated
#: group).
WRITTEN_LINE = re.compile(
    r"^\(((?:0|[1-9][0-9]{0,9})\.[0-9]{6})\) ([!-~]+) ([0-9A-F]{3})#([0-9A-F]*) ([RT])$", re.MULTILINE
)

_ID_MASK = 0x1FFFFFFF
_Row = tuple[str, str, str, str, str, str, str, str]
_WrittenRow = tuple[str, str, str, str, str]


def _channel(name: str) -> tuple[int | str, bool]:
    """The message's channel of ``name``, and whether a candump writer writes it as ``name``."""
    # python-can's rule: a channel of digits is a number (written back as can<N>).
    return (int(name), False) if name.isdigit() else (name, True)


def _rare_frame(row: _Row, channel: int | str) -> can.Message:
    """The frame of a plain record with an extended ID, remote or CAN FD, as python-can builds it."""
    stamp, _, ident, fd_flags, fd_data, remote, data, direction = row
    can_id = int(ident, 16)
    timestamp = float(stamp)
    if can_id & CAN_ERR_FLAG and can_id & CAN_ERR_BUSERROR:
        return can.Message(timestamp=timestamp, is_error_frame=True)
    is_rx = direction not in ("T", "t")
    extended = len(ident) > 3
    if fd_flags:
        flags = int(fd_flags)
        return can.Message(
            timestamp, can_id & _ID_MASK, extended, False, False, channel, len(fd_data) // 2,
            bytearray.fromhex(fd_data), True, is_rx, bool(flags & CANFD_BRS), bool(flags & CANFD_ESI),
        )  # fmt: skip
    if remote:
        dlc = int(remote[1:]) if len(remote) > 1 else 0
        return can.Message(
            timestamp, can_id & _ID_MASK, extended, True, False, channel, dlc, None, False, is_rx
        )
    return can.Message(
        timestamp, can_id & _ID_MASK, extended, False, False, channel, len(data) // 2,
        bytearray.fromhex(data), False, is_rx,
    )  # fmt: skip


class CandumpBlocks:
    """The frames of a candump ``-L`` text stream, read in blocks (see the module docstring).

    The interface of the line source :class:`clutch_gateway.gateway.logs.LogFrames` hands
    python-can (``lineno``, ``bad``, ``broken``) and of a python-can reader (iteration,
    ``stop``). Iterating again after an exception goes on with the next line, as a new
    python-can reader on the same lines does.

    Parameters
    ----------
    file : text file
        The log, opened for reading; closed by :meth:`stop`.
    path : Path
        Its name, for errors.
    check : callable
        ``check(line, lineno)``: why a line is a bad record, or None (a plain record
        always passes).
    skip_bad : bool
        Count a line ``check`` refuses instead of raising.
    """

    def __init__(
        self, file: IO[str], path: Path, check: Callable[[str, int], str | None], skip_bad: bool
    ) -> None:
        self._file = file
        self._path = path
        self._check = check
        self._skip_bad = skip_bad
        #: Lines read so far, the last one included.
        self.lineno = 0
        #: Lines ``check`` refused (``skip_bad``).
        self.bad = 0
        #: The file itself failed (a corrupt gzip stream): no line after it can be read.
        self.broken = False
        self._rows: Iterator[tuple[_Row, str]] = iter(())
        self._written: Iterator[tuple[_WrittenRow, str]] = iter(())
        #: Whether the next block is tried against WRITTEN_LINE: until one is not all of its form.
        self._try_written = True
        self._lines: Iterator[str] = iter(())
        self._read_error: Exception | None = None
        #: Channel name -> the message's channel, and whether the writer writes it as the name.
        self._channels: dict[str, tuple[int | str, bool]] = {}

    def __iter__(self) -> Iterator[can.Message]:
        message = CandumpLine
        fromhex = bytearray.fromhex
        channels = self._channels
        while True:
            # Shared iterators: a generator abandoned at an exception leaves them where it was.
            for (stamp, name, ident, data, direction), line in self._written:
                self.lineno += 1
                known = channels.get(name)
                if known is None:
                    known = channels[name] = _channel(name)
                channel, named = known
                size = len(data)
                if size % 2 or size > 128:
                    # Not whole bytes, or more than 64: not a plain record.
                    frame = self._line(line)
                    if frame is not None:
                        yield frame
                    continue
                msg = message(
                    float(stamp), int(ident, 16), False, False, False, channel, size // 2, fromhex(data),
                    False, direction == "R",
                )  # fmt: skip
                # The form is the writer's: only the channel and a ten-digit second remain to check.
                msg.line = line if named and (len(stamp) < 17 or stamp[0] == "1") else None
                yield msg
            for row, line in self._rows:
                self.lineno += 1
                stamp, name, ident, fd_flags, _, remote, data, direction = row
                known = channels.get(name)
                if known is None:
                    known = channels[name] = _channel(name)
                channel, named = known
                if fd_flags or remote or len(ident) > 3:
                    yield _rare_frame(row, channel)
                else:
                    # The common frame inline: a standard ID is never an error frame.
                    msg = message(
                        float(stamp), int(ident, 16), False, False, False, channel, len(data) // 2,
                        fromhex(data), False, direction not in ("T", "t"),
                    )  # fmt: skip
                    # The module docstring's rules for a line the writer gives back.
                    n = len(stamp)
                    msg.line = (
                        line
                        if named
                        and (direction == "R" or direction == "T")
                        and stamp[-7:-6] == "."
                        and (n <= 16 or (n == 17 and stamp[0] == "1"))
                        and (stamp[0] != "0" or n == 8)
                        and ident == ident.upper()
                        and data == data.upper()
                        else None
                    )
                    yield msg
            for line in self._lines:
                self.lineno += 1
                frame = self._line(line)
                if frame is not None:
                    yield frame
            if not self._fill():
                return

    def _line(self, line: str) -> can.Message | None:
        problem = self._check(line, self.lineno)
        if problem is not None:
            if not self._skip_bad:
                raise LogError(f"{self._path}, line {self.lineno}: {problem}: {line.rstrip()!r}")
            self.bad += 1
            return None
        if not line.strip():
            return None
        if line.endswith("\n") and (match := PLAIN_LINE.match(line)) is not None:
            return self._frame(cast("_Row", match.groups(default="")))
        # Anything else is python-can's to parse, and to refuse.
        return next(iter(can.CanutilsLogReader(file=io.StringIO(line))), None)

    def _frame(self, row: _Row) -> can.Message:
        known = self._channels.get(row[1])
        if known is None:
            known = self._channels[row[1]] = _channel(row[1])
        channel = known[0]
        if row[3] or row[5] or len(row[2]) > 3:
            return _rare_frame(row, channel)
        return can.Message(
            float(row[0]), int(row[2], 16), False, False, False, channel, len(row[6]) // 2,
            bytearray.fromhex(row[6]), False, row[7] not in ("T", "t"),
        )  # fmt: skip

    def _fill(self) -> bool:
        """Read the next block; False at the end of the file."""
        if self._read_error is not None:
            self.broken = True
            raise self._read_error
        lines: list[str] = []
        try:
            lines.extend(islice(self._file, BLOCK_LINES))
        except Exception as err:  # re-raised once the lines read before it are taken
            self._read_error = err
        if not lines:
            return self._fill() if self._read_error is not None else False
        text = "".join(lines)
        # Every match is within one line, so as many matches as lines means every line
        # matched; the file's last line must also be whole (a cut-off record is a bad one).
        whole = lines[-1].endswith("\n")
        if self._try_written and whole:
            written = WRITTEN_LINE.findall(text)
            if len(written) == len(lines):
                self._written = iter(zip(written, lines, strict=True))
                return True
            # A log not (all) in the writer's form: one block matched twice, not every block.
            self._try_written = False
        rows = PLAIN_LINE.findall(text)
        if len(rows) == len(lines) and whole:
            self._rows = iter(zip(rows, lines, strict=True))
        else:
            self._lines = iter(lines)
        return True

    def stop(self) -> None:
        """Close the file."""
        self._file.close()
