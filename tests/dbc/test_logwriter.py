"""The log writer of ``record`` and ``replay``: every frame written is in the file, and that is checked."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import can
import pytest

from clutch_gateway.dbc import logwriter
from clutch_gateway.dbc.logwriter import LogWriteError, LogWriter, count_frames


def _frames(n: int) -> list[can.Message]:
    return [
        can.Message(
            timestamp=1.7e9 + k * 1e-3,
            arbitration_id=0x100 + k % 3,
            is_extended_id=False,
            data=bytes([k % 256] * 8),
            channel="vcan0",
        )
        for k in range(n)
    ]


def _read(path: Path) -> list[can.Message]:
    with can.LogReader(str(path)) as reader:
        return list(reader)


@pytest.mark.parametrize(
    "name", ["x.db", "x.blf", "x.log", "x.asc", "x.csv", "x.trc", "x.log.gz", "x.asc.gz"]
)
def test_every_frame_is_in_the_file_and_counted(tmp_path: Path, name: str) -> None:
    path = tmp_path / name
    frames = _frames(25_003)  # more than python-can's SQLite writer keeps, and than one SQLite batch
    with LogWriter(path) as writer:
        for msg in frames:
            writer.on_message_received(msg)
    assert writer.frames == len(frames)
    assert count_frames(path) == len(frames)
    back = _read(path)
    assert [(m.arbitration_id, bytes(m.data)) for m in back] == [
        (m.arbitration_id, bytes(m.data)) for m in frames
    ]


def test_sqlite_is_python_cans_table(tmp_path: Path) -> None:
    path = tmp_path / "x.db"
    path.write_bytes(b"")  # an existing file is replaced, not appended to
    frames = _frames(7)
    with LogWriter(path) as writer:
        for msg in frames:
            writer.on_message_received(msg)
    with can.SqliteReader(str(path)) as reader:
        back = list(reader)
    assert [(m.timestamp, m.arbitration_id, m.is_extended_id, m.dlc, bytes(m.data)) for m in back] == [
        (m.timestamp, m.arbitration_id, m.is_extended_id, m.dlc, bytes(m.data)) for m in frames
    ]


def test_a_file_holding_fewer_frames_than_written_is_an_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    class Lossy(logwriter._SqliteSink):
        """Loses every tenth frame, as python-can's SQLite writer loses what it still has queued."""

        def __init__(self, path: Path) -> None:
            super().__init__(path)
            self.seen = 0

        def on_message_received(self, msg: can.Message) -> None:
            self.seen += 1
            if self.seen % 10:
                super().on_message_received(msg)

    monkeypatch.setattr(logwriter, "_SqliteSink", Lossy)
    path = tmp_path / "x.db"
    writer = LogWriter(path)
    for msg in _frames(100):
        writer.on_message_received(msg)
    with pytest.raises(LogWriteError, match=r"x\.db failed: 100 frames written, the file holds 90 frames"):
        writer.stop()


def test_the_callers_error_type_is_raised(tmp_path: Path) -> None:
    class MyError(Exception):
        pass

    with pytest.raises(MyError, match=r"cannot write .*x\.xyz: no writer for '\.xyz'"):
        LogWriter(tmp_path / "x.xyz", error=MyError)
    with pytest.raises(MyError, match="cannot write"):
        LogWriter(tmp_path / "missing" / "x.db", error=MyError)


def test_a_blf_cut_short_of_its_header_size_counts_as_incomplete(tmp_path: Path) -> None:
    path = tmp_path / "x.blf"
    with LogWriter(path) as writer:
        for msg in _frames(5000):
            writer.on_message_received(msg)
    assert count_frames(path) == 5000
    path.write_bytes(path.read_bytes()[:-100])
    assert count_frames(path) == -1


def test_sqlite_count_is_of_the_rows(tmp_path: Path) -> None:
    path = tmp_path / "x.db"
    with LogWriter(path) as writer:
        for msg in _frames(3):
            writer.on_message_received(msg)
    conn = sqlite3.connect(path)
    with conn:
        conn.execute("DELETE FROM messages WHERE rowid = 1")
    conn.close()
    assert count_frames(path) == 2
