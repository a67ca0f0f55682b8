"""Writing CAN logs completely, and proving it: the writer both ``record`` and ``replay`` use.

python-can writes every format the tools take, but its SQLite writer
(:class:`can.io.sqlite.SqliteWriter`) is a :class:`can.BufferedReader` whose background
thread inserts what it finds in its queue, and its ``stop()`` stops the queue first: every
message still queued when it is called is dropped (a 3 s recording kept 1503 or 2505 of
9300 frames, a different number each run). Draining that queue before ``stop()`` would
lean on the thread's timing and on private attributes; instead ``.db`` files are written
here synchronously through the same table python-can creates (``messages``: ``ts``,
``arbitration_id``, ``extended``, ``remote``, ``error``, ``dlc``, ``data``), so that
:class:`can.SqliteReader` and any SQLite client read them back. Candump ``.log`` files
are written in blocks by :class:`clutch_gateway.dbc.candump.CandumpWriter`, byte for
byte what python-can's writer writes, at a fraction of its cost per frame. Every other
format is python-can's own writer.

Nothing is taken on trust: :meth:`LogWriter.stop` closes the file and then counts what it
holds, cheaply for each format (the SQLite row count; the object count and file size a BLF
header states; the records of a text log), and a count that differs from the frames
written is an error naming the file.

The module lives in :mod:`dbc`, the contract package the rig emulator and the gateway both
import, because the two must not import each other and both write logs of the contract's
frames; it depends on python-can alone.
"""

from __future__ import annotations

import gzip
import sqlite3
import struct
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from types import TracebackType
from typing import IO

import can

from clutch_gateway.dbc.candump import CandumpWriter
from clutch_gateway.dbc.frame_block import FrameBlock

#: Formats whose completeness :meth:`LogWriter.stop` verifies; text ones also as ``.gz``.
TEXT_SUFFIXES = (".log", ".asc", ".csv", ".trc", ".txt")
SUFFIXES = (*TEXT_SUFFIXES, ".blf", ".db", ".mf4")

#: Rows inserted per ``executemany`` and committed together: a killed process loses at
#: most one batch, and a commit per frame would cost a disk sync each.
_SQLITE_BATCH = 10_000


class LogWriteError(OSError):
    """A log cannot be written, or holds fewer or more frames than were written to it."""


def log_suffix(path: Path) -> tuple[str, bool]:
    """The format suffix of ``path`` (lower case) and whether it is gzip-compressed."""
    suffixes = [s.lower() for s in path.suffixes]
    if suffixes and suffixes[-1] == ".gz":
        return (suffixes[-2] if len(suffixes) > 1 else ""), True
    return (suffixes[-1] if suffixes else ""), False


class _SqliteSink:
    """python-can's SQLite table, written synchronously (see the module docstring)."""

    def __init__(self, path: Path) -> None:
        # Replaced, as every other format's writer truncates its file: rows appended to an
        # older recording would make one log of two.
        path.unlink(missing_ok=True)
        self._conn = sqlite3.connect(path)
        self._conn.execute(
            "CREATE TABLE messages (ts REAL, arbitration_id INTEGER, extended INTEGER, "
            "remote INTEGER, error INTEGER, dlc INTEGER, data BLOB)"
        )
        self._rows: list[tuple[float, int, bool, bool, bool, int, bytes]] = []

    def on_message_received(self, msg: can.Message) -> None:
        self._rows.append(
            (
                msg.timestamp,
                msg.arbitration_id,
                msg.is_extended_id,
                msg.is_remote_frame,
                msg.is_error_frame,
                msg.dlc,
                bytes(msg.data),
            )
        )
        if len(self._rows) >= _SQLITE_BATCH:
            self._flush()

    def _flush(self) -> None:
        with self._conn:
            self._conn.executemany("INSERT INTO messages VALUES (?, ?, ?, ?, ?, ?, ?)", self._rows)
        self._rows.clear()

    def stop(self) -> None:
        try:
            self._flush()
        finally:
            self._conn.close()


def _text_records(path: Path, suffix: str, compressed: bool) -> int:
    """Records in a text log as python-can's writers lay it out (header and event lines excluded)."""
    file: IO[str] = gzip.open(path, "rt") if compressed else path.open()  # noqa: SIM115
    with file:
        lines: Iterable[str] = (line for line in file if line.strip())
        if suffix == ".log":
            return sum(1 for line in lines if line.startswith("("))
        if suffix == ".trc":
            return sum(1 for line in lines if not line.startswith(";"))
        if suffix == ".csv":
            return max(sum(1 for _ in lines) - 1, 0)
        if suffix == ".asc":
            # A frame's second column is its channel number (or CANFD); events such as
            # "Start of measurement" and the header lines have none.
            return sum(1 for line in lines if _asc_frame(line))
        return sum(1 for _ in lines)


#: Bytes read at a time when counting the records of a candump log.
_COUNT_CHUNK = 1 << 20


def _candump_records(path: Path) -> int:
    """Lines starting with ``(`` in an uncompressed candump log, as :func:`_text_records` counts them.

    Counted on the bytes, a chunk at a time, without decoding: a line begins at the start
    of the file or after ``\n`` or ``\r`` (text mode's ends of line), and the byte of
    ``(`` is never part of another character in UTF-8 or any locale's ASCII superset.
    """
    records = 0
    previous = b"\n"
    with path.open("rb") as file:
        while chunk := file.read(_COUNT_CHUNK):
            records += chunk.count(b"\n(") + chunk.count(b"\r(")
            if chunk[:1] == b"(" and previous in (b"\n", b"\r"):
                records += 1
            previous = chunk[-1:]
    return records


def _asc_frame(line: str) -> bool:
    cols = line.split(maxsplit=2)
    return len(cols) >= 2 and (cols[1].isdigit() or cols[1] == "CANFD")


def _blf_objects(path: Path) -> int:
    """The object count a BLF header states; -1 when the file is shorter than the header says."""
    header = can.io.blf.FILE_HEADER_STRUCT
    with path.open("rb") as file:
        fields = header.unpack(file.read(header.size))
    file_size, object_count = fields[10], fields[12]
    return int(object_count) if path.stat().st_size == file_size else -1


def count_frames(path: Path) -> int:
    """Frames the log at ``path`` holds, counted the cheap way for its format.

    Raises
    ------
    OSError, ValueError, sqlite3.Error, struct.error
        If the file cannot be read as its format.
    """
    suffix, compressed = log_suffix(path)
    if suffix == ".db":
        conn = sqlite3.connect(path)
        try:
            return int(conn.execute("SELECT COUNT(*) FROM messages").fetchone()[0])
        finally:
            conn.close()
    if suffix == ".blf":
        return _blf_objects(path)
    if suffix == ".log" and not compressed:
        return _candump_records(path)
    if suffix in TEXT_SUFFIXES:
        return _text_records(path, suffix, compressed)
    with can.LogReader(str(path)) as reader:
        return sum(1 for _ in reader)


class LogWriter:
    """A CAN log being written; format by the suffix of ``path``, verified on :meth:`stop`.

    The interface is python-can's ``Listener`` (``on_message_received``, ``stop``), so it
    takes the place of a ``can.Logger``; a ``with`` block stops it.

    Parameters
    ----------
    path : Path
        The log; an existing file is replaced. ``.log`` (candump ``-L``), ``.asc``,
        ``.blf``, ``.csv``, ``.trc``, ``.txt``, ``.db`` (SQLite), ``.mf4`` (needs asammdf);
        text formats also gzip-compressed (``.log.gz``).
    error : callable, optional
        Builds the exception raised, from its one-line message: the caller's own error
        type (the rig emulator's and the gateway's differ); :class:`LogWriteError` by default.

    Raises
    ------
    Exception
        ``error(message)``, raised from the cause: if the format is not one of these, its
        optional dependency is missing, or the file cannot be created.
    """

    def __init__(self, path: Path, error: Callable[[str], Exception] = LogWriteError) -> None:
        self.path = path
        self._error = error
        #: Frames written so far.
        self.frames = 0
        self._stopped = False
        suffix, compressed = log_suffix(path)
        if suffix not in SUFFIXES:
            raise error(
                f"cannot write {path}: no writer for {suffix or 'files without a suffix'!r} "
                f"(formats: {' '.join(SUFFIXES)}; text ones also .gz)"
            )
        self._sink: can.Listener | _SqliteSink | CandumpWriter
        try:
            if suffix == ".db" and not compressed:
                self._sink = _SqliteSink(path)
            elif suffix == ".log" and not compressed:
                self._sink = CandumpWriter(path)
            else:
                self._sink = can.Logger(str(path))
        except (ValueError, OSError, ImportError, NotImplementedError, sqlite3.Error) as err:
            # NotImplementedError: python-can's answer when an optional dependency (asammdf
            # for MF4) is missing; its message names the extra to install.
            raise error(f"cannot write {path}: {err}") from err

    def on_message_received(self, msg: can.Message) -> None:
        """Write one frame.

        Raises
        ------
        Exception
            ``error(message)`` if the write fails (a full disk).
        """
        try:
            self._sink.on_message_received(msg)
        except (OSError, sqlite3.Error) as err:
            raise self._error(f"writing {self.path} failed: {err}") from err
        self.frames += 1

    def on_messages(self, messages: Sequence[can.Message]) -> None:
        """Write each of ``messages``, as :meth:`on_message_received` would one by one.

        Raises
        ------
        Exception
            ``error(message)`` if the write fails (a full disk).
        """
        sink = self._sink
        try:
            if isinstance(sink, CandumpWriter):
                sink.on_messages(messages)
            else:
                for msg in messages:
                    sink.on_message_received(msg)
        except (OSError, sqlite3.Error) as err:
            raise self._error(f"writing {self.path} failed: {err}") from err
        self.frames += len(messages)

    def on_frames(
        self, stamp: float, channel: str | None, frames: Sequence[tuple[int, bytes]], *, is_rx: bool = False
    ) -> None:
        """Write ``(arbitration ID, payload)`` standard-ID data frames, all stamped ``stamp`` (s).

        Each frame as :meth:`on_message_received` writes ``can.Message(stamp, frame_id,
        False, False, False, channel, len(payload), payload, False, is_rx)``; a candump
        log formats them without the message.

        Raises
        ------
        Exception
            ``error(message)`` if the write fails (a full disk).
        """
        sink = self._sink
        try:
            if isinstance(sink, CandumpWriter):
                sink.write_frames(stamp, channel, frames, is_rx)
            else:
                for frame_id, payload in frames:
                    sink.on_message_received(
                        can.Message(
                            stamp, frame_id, False, False, False, channel, len(payload), payload, False, is_rx
                        )
                    )
        except (OSError, sqlite3.Error) as err:
            raise self._error(f"writing {self.path} failed: {err}") from err
        self.frames += len(frames)

    def on_block(self, block: FrameBlock) -> None:
        """Write every frame of ``block``: a candump log formats them from the block's lists.

        Raises
        ------
        Exception
            ``error(message)`` if the write fails (a full disk).
        """
        sink = self._sink
        try:
            if isinstance(sink, CandumpWriter):
                sink.on_block(block)
            else:
                for msg in block.messages():
                    sink.on_message_received(msg)
        except (OSError, sqlite3.Error) as err:
            raise self._error(f"writing {self.path} failed: {err}") from err
        self.frames += len(block)

    def stop(self) -> None:
        """Close the file and check that it holds every frame written; only the first call acts.

        Raises
        ------
        Exception
            ``error(message)`` if closing fails, the file cannot be read back as its
            format, or it holds another number of frames than were written.
        """
        if self._stopped:
            return
        self._stopped = True
        try:
            self._sink.stop()
            held = count_frames(self.path)
        except (OSError, ValueError, sqlite3.Error, struct.error) as err:
            raise self._error(f"writing {self.path} failed: {err}") from err
        if held != self.frames:
            found = "a BLF header that does not match its size" if held < 0 else f"{held} frames"
            raise self._error(
                f"writing {self.path} failed: {self.frames} frames written, the file holds {found}"
            )

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()
