"""Reading logs for replay and check: every bad record is a LogError naming its place, or a count.

One test per way a damaged log used to get past the reader as another exception, a hang,
a silent drop or a wrong line number (found by ``test_fuzz_inputs``).
"""

from __future__ import annotations

import gzip
import sqlite3
import struct
import zlib
from pathlib import Path
from typing import Any

import can
import cantools
import pytest
from can.io.blf import BLFParseError

from dbc.e2e import profile2_crc
from gateway.config import GatewayConfig
from gateway.errors import LogError
from gateway.logcheck import check_log, check_messages
from gateway.replay import MAX_GAP, ReplayResult, replay

from .conftest import RigFrames
from .watchdog import watchdog

TICKS = 50


def _write(path: Path, frames: list[can.Message], **options: Any) -> None:
    with can.Logger(str(path), **options) as writer:
        for m in frames:
            writer.on_message_received(m)


def _rig(rig: RigFrames, ticks: int = TICKS, t0: float = 1.0) -> list[can.Message]:
    return [m for k in range(ticks) for m in rig.tick(k, t0 + k * 1e-3)]


def _replay(path: Path, db: cantools.database.can.Database, *, skip_bad: bool = False) -> ReplayResult:
    return replay(path, None, GatewayConfig(estimators={"A": "echo", "B": "echo"}, skip_bad=skip_bad), db=db)


def _lines(path: Path) -> list[str]:
    return path.read_text().splitlines(keepends=True)


def test_a_corrupt_blf_container_is_a_log_error_not_a_zlib_or_struct_error(
    tmp_path: Path, db: cantools.database.can.Database, rig: RigFrames, echo: str
) -> None:
    src = tmp_path / "in.blf"
    _write(src, _rig(rig, 200))
    data = bytearray(src.read_bytes())
    data[len(data) // 2 : len(data) // 2 + 16] = b"\xff" * 16
    src.write_bytes(bytes(data))
    with pytest.raises(LogError, match=r"in\.blf, after frame \d+: unreadable record") as raised:
        _replay(src, db)
    assert isinstance(raised.value.__cause__, zlib.error | struct.error | BLFParseError)
    with pytest.raises(LogError, match=r"in\.blf, after frame \d+: unreadable record"):
        check_log(db, src)
    lenient = _replay(src, db, skip_bad=True)
    assert (lenient.bad_records, lenient.truncated) == (1, True)


def test_a_blf_object_of_size_zero_ends_the_input_instead_of_repeating(
    tmp_path: Path, db: cantools.database.can.Database, rig: RigFrames, echo: str
) -> None:
    # python-can's reader stepped by the object's size and read the third frame for ever.
    src = tmp_path / "in.blf"
    _write(src, _rig(rig), compression_level=0)
    data = bytearray(src.read_bytes())
    container = data.index(b"LOBJ")
    third = data.index(b"LOBJ", data.index(b"LOBJ", data.index(b"LOBJ", container + 1) + 1) + 1)
    data[third + 8 : third + 12] = bytes(4)
    src.write_bytes(bytes(data))
    with watchdog(30.0):
        with pytest.raises(LogError, match=r"in\.blf, after frame 2: unreadable record: object of 0 bytes"):
            _replay(src, db)
        lenient = _replay(src, db, skip_bad=True)
    assert (lenient.bad_records, lenient.truncated, lenient.frames_in) == (1, True, 2)


@pytest.mark.parametrize(("suffix", "stamp"), [(".csv", "nan"), (".csv", "-inf"), (".csv", "5e9"),
                                               (".log", "9" * 400)])
def test_a_timestamp_that_is_not_a_time_is_a_bad_record(
    tmp_path: Path, db: cantools.database.can.Database, rig: RigFrames, echo: str, suffix: str, stamp: str
) -> None:
    # NaN once looped for ever in the tick loop; inf and 400 digits asked for endless ticks.
    src = tmp_path / f"in{suffix}"
    _write(src, _rig(rig))
    lines = _lines(src)
    bad = 11
    old = lines[bad - 1]
    rest = old[old.index(",") :] if suffix == ".csv" else old[old.index(")") + 1 :]
    lines[bad - 1] = f"{stamp}{rest}" if suffix == ".csv" else f"({stamp}){rest}"
    src.write_text("".join(lines))
    with watchdog(30.0):
        with pytest.raises(LogError, match=rf"in\{suffix}, line {bad}: timestamp .* is not a time"):
            _replay(src, db)
        with pytest.raises(LogError, match=rf"line {bad}: timestamp"):
            check_log(db, src)
        lenient = _replay(src, db, skip_bad=True)
    frames = len(lines) - (1 if suffix == ".csv" else 0)
    assert (lenient.bad_records, lenient.truncated, lenient.frames_in) == (1, False, frames - 1)


def test_a_frame_more_than_max_gap_after_the_others_is_a_bad_record(
    tmp_path: Path, db: cantools.database.can.Database, rig: RigFrames, echo: str
) -> None:
    # One wrong digit in a candump timestamp: the replay ran every tick of the jump, and a
    # fuzzed log filled 12 GB of memory before it was stopped.
    frames = _rig(rig)
    jump = frames[20]
    frames[20] = can.Message(timestamp=jump.timestamp + MAX_GAP + 1.0, arbitration_id=jump.arbitration_id,
                             is_extended_id=False, data=jump.data, channel=jump.channel)
    src = tmp_path / "in.log"
    _write(src, sorted(frames, key=lambda m: m.timestamp))
    with watchdog(30.0):
        latest = rf"in\.log, line {len(frames)}: timestamp .* after the latest frame"
        with pytest.raises(LogError, match=latest):
            _replay(src, db)
        lenient = _replay(src, db, skip_bad=True)
    assert (lenient.bad_records, lenient.frames_in) == (1, len(frames) - 1)
    assert lenient.end - lenient.start < 0.1
    # A silence shorter than the limit is replayed tick by tick, and check has no limit.
    frames[20] = can.Message(timestamp=jump.timestamp + MAX_GAP / 60, arbitration_id=jump.arbitration_id,
                             is_extended_id=False, data=jump.data, channel=jump.channel)
    _write(src, sorted(frames, key=lambda m: m.timestamp))
    assert _replay(src, db).ticks > 1000
    check_log(db, src)


def test_a_trc_line_python_can_cannot_split_is_named_not_dropped(
    tmp_path: Path, db: cantools.database.can.Database, rig: RigFrames, echo: str
) -> None:
    src = tmp_path / "in.trc"
    _write(src, _rig(rig))
    lines = _lines(src)
    first = next(i for i, line in enumerate(lines) if not line.startswith(";"))
    lines[first + 5] = lines[first + 5][:20] + "\n"
    src.write_text("".join(lines))
    with pytest.raises(LogError, match=rf"in\.trc, line {first + 6}: unreadable record"):
        _replay(src, db)
    lenient = _replay(src, db, skip_bad=True)
    assert (lenient.bad_records, lenient.truncated, lenient.frames_in) == (1, True, 5)


def test_a_trc_start_time_out_of_range_is_a_log_error(
    tmp_path: Path, db: cantools.database.can.Database, rig: RigFrames, echo: str
) -> None:
    src = tmp_path / "in.trc"
    _write(src, _rig(rig))
    text = src.read_text()
    start = text.index(";$STARTTIME=")
    src.write_text(text[:start] + ";$STARTTIME=inf" + text[text.index("\n", start):])
    with pytest.raises(LogError, match=r"in\.trc, line \d+: unreadable record") as raised:
        check_log(db, src)
    assert isinstance(raised.value.__cause__, OverflowError)


def test_a_broken_gzip_stream_ends_a_lenient_replay(
    tmp_path: Path, db: cantools.database.can.Database, rig: RigFrames, echo: str
) -> None:
    # With skip_bad, a new candump reader on the same broken stream failed again, for ever.
    plain = tmp_path / "in.log"
    _write(plain, _rig(rig, 400))
    packed = gzip.compress(plain.read_bytes(), mtime=0)
    src = tmp_path / "in.log.gz"
    src.write_bytes(packed[: len(packed) // 2])
    with pytest.raises(LogError, match=r"in\.log\.gz, line \d+: unreadable record"):
        _replay(src, db)
    with watchdog(30.0):
        lenient = _replay(src, db, skip_bad=True)
    assert (lenient.bad_records, lenient.truncated) == (1, True)
    assert 0 < lenient.frames_in < len(_lines(plain))


def test_undecodable_bytes_fail_their_own_line_only(
    tmp_path: Path, db: cantools.database.can.Database, rig: RigFrames, echo: str
) -> None:
    # The UTF-8 error was raised for a whole chunk of the file, named "line 0", and with
    # skip_bad every frame of that chunk was lost with it.
    src = tmp_path / "in.log"
    _write(src, _rig(rig))
    lines = _lines(src)
    raw = [line.encode() for line in lines]
    raw[8] = raw[8][:5] + b"\xff\xfe" + raw[8][5:]
    src.write_bytes(b"".join(raw))
    with pytest.raises(LogError, match=r"in\.log, line 9: not a candump -L record"):
        _replay(src, db)
    lenient = _replay(src, db, skip_bad=True)
    assert (lenient.bad_records, lenient.frames_in) == (1, len(lines) - 1)


def test_sqlite_values_of_the_wrong_type_are_bad_records(
    tmp_path: Path, db: cantools.database.can.Database, rig: RigFrames, echo: str
) -> None:
    src = tmp_path / "in.db"
    frames = _rig(rig)
    _write(src, frames)
    with sqlite3.connect(src) as conn:
        conn.execute("UPDATE messages SET ts = NULL WHERE rowid = 4")
    with pytest.raises(LogError, match=r"in\.db, frame 4: timestamp None is not a time"):
        _replay(src, db)
    assert _replay(src, db, skip_bad=True).bad_records == 1
    with sqlite3.connect(src) as conn:
        conn.execute("UPDATE messages SET ts = (SELECT ts FROM messages WHERE rowid = 3) WHERE rowid = 4")
        conn.execute("UPDATE messages SET data = 3.5 WHERE rowid = 7")
    with pytest.raises(LogError, match=r"in\.db, after frame 6: unreadable record") as raised:
        check_log(db, src)
    assert isinstance(raised.value.__cause__, TypeError)
    lenient = _replay(src, db, skip_bad=True)
    assert (lenient.bad_records, lenient.truncated, lenient.frames_in) == (1, True, 6)


def test_check_names_the_line_of_a_record_cut_off(
    tmp_path: Path, db: cantools.database.can.Database, rig: RigFrames
) -> None:
    # check read the cut line as a shorter frame, a decode error among the counts.
    src = tmp_path / "in.log"
    _write(src, _rig(rig))
    lines = _lines(src)
    lines[6] = lines[6][:30] + "\n"
    src.write_text("".join(lines))
    with pytest.raises(LogError, match=r"in\.log, line 7: not a candump -L record"):
        check_log(db, src)


@pytest.mark.parametrize("length", [9, 12, 64])
def test_check_counts_a_payload_longer_than_its_message_as_a_decode_error(
    db: cantools.database.can.Database, rig: RigFrames, length: int
) -> None:
    # cantools decoded the first 8 bytes, and a CRC over all of them passed as a good frame.
    good = rig.frame("RIG_Speeds", 0.0)
    payload = bytearray(bytes(good.data) + bytes(length - 8))
    payload[0] = profile2_crc(payload, 19)
    long = can.Message(timestamp=0.01, arbitration_id=good.arbitration_id, is_extended_id=False,
                       data=payload, dlc=length, check=False)
    stats = check_messages(db, [good, long]).messages["RIG_Speeds"]
    assert (stats.frames, stats.decode_errors, stats.crc_errors, stats.counter_errors) == (2, 1, 0, 0)
