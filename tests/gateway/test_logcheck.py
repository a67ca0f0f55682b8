"""``clutch-gateway check``: every frame decoded and E2E-checked; foreign frames counted, never fatal."""

from __future__ import annotations

from pathlib import Path

import can
import cantools
import pytest

from clutch_gateway.dbc.codec import MessageCodec
from clutch_gateway.gateway.cli import main
from clutch_gateway.gateway.logcheck import check_log, check_messages

from .conftest import RigFrames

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


def _log(path: Path, frames: list[can.Message]) -> Path:
    with can.Logger(str(path)) as writer:
        for msg in frames:
            writer.on_message_received(msg)
    return path


def test_a_period_off_the_dbc_cycle_is_a_failure(
    tmp_path: Path, db: cantools.database.can.Database, rig: RigFrames, capsys: pytest.CaptureFixture[str]
) -> None:
    # A 1 ms message seen every 3.2 ms passed with "failures 0".
    slow = _log(tmp_path / "slow.log", [rig.frame("RIG_Solenoid", 3.2e-3 * k) for k in range(20)])
    assert main(["check", str(slow)]) == 1
    out = capsys.readouterr().out
    assert "period: RIG_Solenoid 3.200 ms, DBC 1 ms: off by more than 10%" in out
    assert out.rstrip().endswith("periods off 1; failures 1")
    result = check_log(db, slow)
    assert (result.failures, [m.name for m in result.period_failures]) == (0, ["RIG_Solenoid"])
    assert result.messages["RIG_Solenoid"].mean_period == pytest.approx(3.2e-3)
    assert main(["check", str(slow), "--no-period-check"]) == 0
    assert "not judged (--no-period-check)" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("period", "ok"), [(1.09e-3, True), (0.91e-3, True), (1.11e-3, False), (0.89e-3, False)]
)
def test_the_period_tolerance_is_ten_percent(
    tmp_path: Path, db: cantools.database.can.Database, rig: RigFrames, period: float, ok: bool
) -> None:
    log = _log(tmp_path / "in.log", [rig.frame("RIG_PressuresA", 1.0 + period * k) for k in range(50)])
    assert check_log(db, log).messages["RIG_PressuresA"].period_ok is ok


def test_estimates_at_the_estimator_rate_and_short_runs_are_not_judged(
    tmp_path: Path, db: cantools.database.can.Database, capsys: pytest.CaptureFixture[str]
) -> None:
    # TCU_EstimateB of the ISS observer goes every 10 ms; the DBC gives the 1 ms default.
    estimate = MessageCodec(db.get_message_by_name("TCU_EstimateB"))
    values = {"ClutchPressure": 0.5, "ClutchPressureStd": 0.01, "Source": 4, "Status": 1}
    frames = [
        can.Message(timestamp=0.01 * k, arbitration_id=estimate.frame_id, is_extended_id=False,
                    data=estimate.encode_one(values, k % 16))
        for k in range(30)
    ]
    frames += [_speeds(db, c, 0.05 * c) for c in range(5)]  # 50 ms, but only 5 frames
    log = _log(tmp_path / "in.log", sorted(frames, key=lambda m: m.timestamp))
    assert check_log(db, log).period_failures == []
    assert main(["check", str(log)]) == 0
    out = capsys.readouterr().out
    assert "period: TCU_EstimateB 10.000 ms, DBC 1 ms: the estimator's rate, not judged" in out
    assert "period: RIG_Speeds 50.000 ms, DBC 10 ms: fewer than 10 frames, not judged" in out
