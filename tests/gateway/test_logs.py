"""Reading logs for replay and check: every bad record is a LogError naming its place, or a count.

One test per way a damaged log used to get past the reader as another exception, a hang,
a silent drop or a wrong line number (found by ``test_fuzz_inputs``).
"""

from __future__ import annotations

import base64
import gzip
import re
import sqlite3
import struct
import zlib
from pathlib import Path
from typing import Any

import can
import cantools
import pytest
from can.io.blf import BLFParseError

from clutch_gateway.dbc.e2e import profile2_crc
from clutch_gateway.gateway.config import GatewayConfig
from clutch_gateway.gateway.errors import LogError
from clutch_gateway.gateway.logcheck import check_log, check_messages
from clutch_gateway.gateway.replay import MAX_GAP, ReplayResult, replay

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


def test_a_blf_cut_off_is_an_input_ended_early(
    tmp_path: Path, db: cantools.database.can.Database, rig: RigFrames, echo: str
) -> None:
    # The head of a BLF was read as a shorter log: exit 0, a few hundred frames of thousands.
    whole = tmp_path / "whole.blf"
    _write(whole, _rig(rig, 1000))
    src = tmp_path / "in.blf"
    src.write_bytes(whole.read_bytes()[:3000])
    ended = rf"in\.blf: input ended early: its header states {whole.stat().st_size} bytes, the file has 3000"
    with pytest.raises(LogError, match=ended):
        _replay(src, db)
    with pytest.raises(LogError, match=ended):
        check_log(db, src)
    lenient = _replay(src, db, skip_bad=True)
    assert (lenient.bad_records, lenient.truncated) == (1, True)
    assert 0 < lenient.frames_in < _replay(whole, db).frames_in


def test_a_blf_with_fewer_objects_than_its_header_states_ended_early(
    tmp_path: Path, db: cantools.database.can.Database, rig: RigFrames, echo: str
) -> None:
    # A file cut and its header's size made to match: the object count still tells.
    src = tmp_path / "in.blf"
    _write(src, _rig(rig, 1000), max_container_size=4096)
    data = bytearray(src.read_bytes())
    last = data.rindex(b"LOBJ")
    cut = data[:last]
    header = list(can.io.blf.FILE_HEADER_STRUCT.unpack_from(cut))
    stated = header[12]
    header[10] = len(cut)
    cut[: can.io.blf.FILE_HEADER_STRUCT.size] = can.io.blf.FILE_HEADER_STRUCT.pack(*header)
    src.write_bytes(bytes(cut))
    with pytest.raises(LogError, match=rf"in\.blf: input ended early: its header states {stated} objects"):
        _replay(src, db)
    assert _replay(src, db, skip_bad=True).truncated


@pytest.mark.parametrize("suffix", [".asc", ".log", ".blf"])
def test_a_file_without_can_records_is_an_error(
    tmp_path: Path, db: cantools.database.can.Database, echo: str, suffix: str
) -> None:
    # A README saved as x.asc replayed as "0 frames", exit 0; so did an empty log.
    src = tmp_path / f"x{suffix}"
    if suffix == ".asc":
        src.write_text("# clutch-gateway\n\nA hardware-in-the-loop CAN rig.\n")
    else:
        _write(src, [])
    message = rf"^{re.escape(str(src))} holds no CAN frames$"
    with pytest.raises(LogError, match=message):
        _replay(src, db)
    with pytest.raises(LogError, match=message):
        _replay(src, db, skip_bad=True)
    with pytest.raises(LogError, match=message):
        check_log(db, src)


def test_an_error_frame_of_any_id_and_dlc_is_an_error_frame(
    tmp_path: Path, db: cantools.database.can.Database, rig: RigFrames, echo: str
) -> None:
    # A logger's CAN_ERROR_EXT object holds the error's own fields: python-can read one as
    # an error frame with ID 429496729 and DLC 102, and the whole file failed ("not a CAN
    # frame: arbitration ID 429496729, DLC 102").
    frames = _rig(rig)
    error = can.Message(timestamp=frames[10].timestamp, is_error_frame=True, arbitration_id=0x19999999,
                        is_extended_id=True, dlc=8, data=bytes(8), channel=0)
    src = tmp_path / "in.blf"
    _write(src, [*frames[:11], error, *frames[11:]], compression_level=0)
    data = bytearray(src.read_bytes())
    at = next(i for i in range(len(data)) if data[i : i + 4] == b"LOBJ" and data[i + 12] == 73)
    data[at + 32 + 10] = 102  # the DLC byte of CAN_ERROR_EXT, past the base and v1 headers
    src.write_bytes(bytes(data))
    with can.LogReader(str(src)) as reader:
        odd = [(m.arbitration_id, m.dlc) for m in reader if m.is_error_frame]
    assert odd == [(429496729, 102)]
    result = _replay(src, db)
    assert (result.counts.inputs.error_frames, result.frames_in) == (1, len(frames) + 1)
    assert (result.counts.inputs.malformed, result.counts.inputs.counter_errors) == (0, 0)
    checked = check_log(db, src)
    assert (checked.error_frames, checked.failures) == (1, 0)


def test_an_impossible_dlc_is_named_with_its_id_in_hex(
    tmp_path: Path, db: cantools.database.can.Database, rig: RigFrames, echo: str
) -> None:
    frames = _rig(rig)
    bad = frames[5]
    frames[5] = can.Message(timestamp=bad.timestamp, arbitration_id=bad.arbitration_id, is_extended_id=False,
                            dlc=102, data=bad.data, channel=bad.channel, check=False)
    src = tmp_path / "in.blf"
    _write(src, frames)
    named = rf"in\.blf, frame 6: not a CAN frame: arbitration ID 0x{bad.arbitration_id:X}, DLC 102$"
    with pytest.raises(LogError, match=named):
        _replay(src, db)


@pytest.mark.parametrize("suffix", [".asc", ".trc", ".csv"])
def test_a_last_line_cut_off_is_a_truncated_record_in_every_text_format(
    tmp_path: Path, db: cantools.database.can.Database, rig: RigFrames, echo: str, suffix: str
) -> None:
    # A cut ASC line was read as a shorter frame: one "malformed", exit 0.
    src = tmp_path / f"in{suffix}"
    frames = _rig(rig)
    _write(src, frames)
    lines = _lines(src)
    last = max(i for i, line in enumerate(lines) if line.rstrip().endswith(_last_data(suffix, frames[-1])))
    src.write_text("".join(lines[:last]) + lines[last].rstrip()[:-7])
    with pytest.raises(LogError, match=rf"in\{suffix}, line {last + 1}: truncated record \(no end of line\)"):
        _replay(src, db)
    with pytest.raises(LogError, match=rf"line {last + 1}: truncated record"):
        check_log(db, src)
    lenient = _replay(src, db, skip_bad=True)
    counted = (lenient.bad_records, lenient.frames_in, lenient.counts.inputs.malformed)
    assert counted == (1, len(frames) - 1, 0)


def _last_data(suffix: str, msg: can.Message) -> str:
    """How the last frame's payload ends its line in a log of ``suffix``."""
    if suffix == ".csv":
        return base64.b64encode(bytes(msg.data)).decode()
    return bytes(msg.data).hex(" ").upper()


def test_a_text_log_may_end_without_a_newline_after_its_last_record(
    tmp_path: Path, db: cantools.database.can.Database, rig: RigFrames, echo: str
) -> None:
    src = tmp_path / "in.asc"
    frames = _rig(rig)
    _write(src, frames)
    src.write_text(src.read_text().rstrip("\n"))  # "End TriggerBlock" is not a record
    assert _replay(src, db).frames_in == len(frames)
