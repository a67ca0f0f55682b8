"""``clutch-gateway check``: every frame decoded and E2E-checked; foreign frames counted, never fatal."""

from __future__ import annotations

from pathlib import Path

import can
import cantools
import pytest

from dbc.codec import MessageCodec
from gateway.cli import main
from gateway.logcheck import check_messages

SPEEDS = {"EngineSpeed": 800.0, "TurbineSpeed": 0.0, "OutputSpeed": 0.0}


def _speeds(db: cantools.database.can.Database, counter: int, t: float) -> can.Message:
    msg = db.get_message_by_name("RIG_Speeds")
    return can.Message(
        timestamp=t,
        arbitration_id=msg.frame_id,
        is_extended_id=False,
        data=MessageCodec(msg).encode_one(SPEEDS, counter),
    )


def _frames(db: cantools.database.can.Database) -> list[can.Message]:
    frames = [_speeds(db, c, 0.01 * c) for c in range(5)]
    bad = frames[2]
    frames[2] = can.Message(
        timestamp=bad.timestamp,
        arbitration_id=bad.arbitration_id,
        is_extended_id=False,
        data=bytes([bad.data[0] ^ 0x01]) + bytes(bad.data[1:]),
    )
    frames += [
        can.Message(timestamp=0.05, arbitration_id=0x7FF, is_extended_id=False, data=b"\x00" * 8),
        can.Message(timestamp=0.05, arbitration_id=0x120, is_extended_id=True, data=b"\x00" * 8),
        can.Message(timestamp=0.05, is_error_frame=True),
        can.Message(timestamp=0.05, arbitration_id=0x110, is_remote_frame=True, is_extended_id=False),
        can.Message(
            timestamp=0.05, arbitration_id=0x110, is_fd=True, is_extended_id=False, data=b"\x00" * 12
        ),
        can.Message(timestamp=0.06, arbitration_id=0x120, is_extended_id=False, data=b"\x00" * 3),
    ]
    return frames


def test_counts_each_kind_of_frame(db: cantools.database.can.Database) -> None:
    result = check_messages(db, _frames(db))
    speeds = result.messages["RIG_Speeds"]
    assert speeds.frames == 6
    assert speeds.crc_errors == 1
    assert speeds.decode_errors == 1
    # The corrupted frame 2 changes no counter state, so 1 -> 3 is one counter error too.
    assert speeds.counter_errors == 1
    assert (result.unknown, result.error_frames, result.remote_frames, result.fd_frames) == (2, 1, 1, 1)
    assert result.failures == 3


def test_a_skipped_counter_is_an_error(db: cantools.database.can.Database) -> None:
    frames = [_speeds(db, c, 0.01 * i) for i, c in enumerate([0, 1, 2, 5, 6])]
    assert check_messages(db, frames).messages["RIG_Speeds"].counter_errors == 1


def test_cli_on_a_good_and_a_corrupt_log(
    tmp_path: Path, db: cantools.database.can.Database, capsys: pytest.CaptureFixture[str]
) -> None:
    good = tmp_path / "good.log"
    with can.Logger(str(good)) as writer:
        for c in range(20):
            writer.on_message_received(_speeds(db, c, 0.01 * c))
    assert main(["check", str(good)]) == 0
    out = capsys.readouterr().out
    assert "RIG_Speeds" in out and "10.000" in out
    corrupt = tmp_path / "corrupt.log"
    with can.Logger(str(corrupt)) as writer:
        for msg in _frames(db):
            writer.on_message_received(msg)
    assert main(["check", str(corrupt)]) == 1


def test_cli_missing_log_is_one_error_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", str(tmp_path / "absent.log")]) == 1
    assert capsys.readouterr().err.strip() == f"error: cannot read {tmp_path / 'absent.log'}: no such file"
